"""Fixtures shared across the suite: one solved AT-POMDP policy for the whole run, and the
PostgreSQL database the storage and web tests use.

PostgreSQL is found at $ATPOMDP_TEST_POSTGRES_URL (default: the local server's ``test``
database, used only to create and drop this run's own database). If it cannot be reached the
PostgreSQL tests fail; they are never skipped.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import pytest
from hypothesis import settings as hypothesis_settings
from sqlalchemy import URL, Engine, create_engine, make_url
from sqlalchemy.exc import SQLAlchemyError

from atpomdp.domain import build_model, load_params
from atpomdp.domain.solved import cached_policy_path
from atpomdp.pomdp.policy import AlphaVectorPolicy

# Property tests: no per-example deadline on a loaded 2-core machine; on CI (CI=true) the
# examples are derandomised, so a run is repeatable and a failure can be reproduced.
hypothesis_settings.register_profile("dev", deadline=None)
hypothesis_settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
hypothesis_settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture(scope="session")
def policy_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A policy cache directory private to this test run (also exported for subprocesses)."""
    path = tmp_path_factory.mktemp("policy-cache")
    os.environ["ATPOMDP_CACHE_DIR"] = str(path)
    return path


@pytest.fixture(scope="session")
def paper_params():
    return load_params("paper")


@pytest.fixture(scope="session")
def paper_model(paper_params):
    return build_model(paper_params)


#: The paper's model solved briefly (``atpomdp solve --params paper --time-limit 3``), frozen in
#: a file so that no test depends on how fast the machine solves.
PAPER_POLICY_FILE = Path(__file__).parent / "data" / "paper-policy.json"
#: The solver time limit the tests give the tutor, the web app and the study runner.
TEST_SOLVER_TIME_LIMIT = 3.0


@pytest.fixture(scope="session")
def paper_policy(paper_model, policy_cache):
    """The committed policy of the paper's model, also placed in this run's policy cache under
    the tests' solver settings, so servers and CLIs started by the tests load it too."""
    policy = AlphaVectorPolicy.load(PAPER_POLICY_FILE)
    policy.check_model(paper_model)
    path = cached_policy_path(
        paper_model, time_limit=TEST_SOLVER_TIME_LIMIT, directory=policy_cache
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    policy.save(path)
    return policy


POSTGRES_URL_VARIABLE = "ATPOMDP_TEST_POSTGRES_URL"
DEFAULT_POSTGRES_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def _admin_engine(url: URL) -> Engine:
    return create_engine(url, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 5})


@pytest.fixture(scope="session")
def postgresql_database() -> Iterator[URL]:
    """A database of its own for this test run (parallel runs never share tables), dropped at the
    end."""
    maintenance = make_url(os.environ.get(POSTGRES_URL_VARIABLE, DEFAULT_POSTGRES_URL))
    shown = maintenance.render_as_string(hide_password=True)
    name = f"atpomdp_test_{uuid.uuid4().hex[:16]}"
    try:
        admin = _admin_engine(maintenance)
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
    except (SQLAlchemyError, ImportError) as exc:
        pytest.fail(
            f"The PostgreSQL tests need a server at {shown} (set {POSTGRES_URL_VARIABLE} to "
            f"another postgresql+psycopg:// URL, and install psycopg[binary]). "
            f"Connecting failed: {exc}",
            pytrace=False,
        )
    try:
        yield maintenance.set(database=name)
    finally:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


@pytest.fixture(scope="session")
def postgresql_schema(postgresql_database: URL) -> Callable[[], AbstractContextManager[str]]:
    """``with postgresql_schema() as url:`` a new, empty schema (first on the search path) of
    the run's database, dropped afterwards."""

    @contextmanager
    def empty_schema() -> Iterator[str]:
        schema = f"t_{uuid.uuid4().hex[:16]}"
        admin = _admin_engine(postgresql_database)
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
        try:
            # These tests check behaviour, not PostgreSQL's durability: not waiting for the WAL
            # flush at each commit makes them several times faster.
            options = f"-csearch_path={schema} -csynchronous_commit=off"
            yield postgresql_database.update_query_dict({"options": options}).render_as_string(
                hide_password=False
            )
        finally:
            with admin.connect() as connection:
                connection.exec_driver_sql(f'DROP SCHEMA "{schema}" CASCADE')
            admin.dispose()

    return empty_schema


@pytest.fixture
def postgresql_url(postgresql_schema: Callable[[], AbstractContextManager[str]]) -> Iterator[str]:
    """An empty PostgreSQL schema of this test's own."""
    with postgresql_schema() as url:
        yield url
