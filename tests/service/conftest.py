"""A migrated, empty database per test for the service tests, on SQLite and on PostgreSQL
(a schema of the run's PostgreSQL database, from the suite's top-level conftest)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade

BACKENDS = ["sqlite", "postgresql"]


@pytest.fixture(params=BACKENDS)
def sql_store(request: pytest.FixtureRequest, tmp_path) -> Iterator[SqlStore]:
    """A store on a migrated, empty database, once per backend."""
    if request.param == "postgresql":
        url = request.getfixturevalue("postgresql_url")
    else:
        url = default_sqlite_url(tmp_path / "tutor.db")
    engine = make_engine(url)
    upgrade(engine)
    yield SqlStore(engine)
    engine.dispose()
