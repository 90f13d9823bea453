"""The Alembic migrations: they build exactly the schema the tables declare, run from
anywhere, and can be run again, undone and redone."""

from __future__ import annotations

import ast
import threading
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.config import main as alembic_main
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine, inspect, text

from atpomdp.storage import (
    SqlStore,
    current_revision,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)
from atpomdp.storage.tables import metadata
from atpomdp.tutoring.store import StudentRecord

PACKAGE = resources.files("atpomdp.storage")
TABLES = {
    "students",
    "student_states",
    "sessions",
    "events",
    "beliefs",
    "attempt_times",
    "fits",
    "policies",
    "policy_switches",
    "researchers",
    "pending_tests",
    "login_sessions",
    "setup_tokens",
    "study_settings",
}


def schema_differences(engine: Engine) -> list[object]:
    with engine.connect() as connection:
        return compare_metadata(MigrationContext.configure(connection), metadata)


def table_names(engine: Engine) -> set[str]:
    return set(inspect(engine).get_table_names())


def test_the_migrated_schema_is_the_declared_schema(engine: Engine) -> None:
    assert schema_differences(engine) == []
    assert table_names(engine) == TABLES | {"alembic_version"}


def test_the_declared_tables_are_the_ones_migrated() -> None:
    # compare_metadata would also report a table declared but never migrated; check both ways.
    assert set(metadata.tables) == TABLES


def test_the_head_is_the_last_revision_file() -> None:
    versions = Path(str(PACKAGE / "migrations" / "versions"))
    revisions = {}
    for path in versions.glob("*.py"):
        module = ast.parse(path.read_text())
        values = {
            node.targets[0].id if isinstance(node, ast.Assign) else node.target.id: node.value
            for node in module.body
            if isinstance(node, ast.Assign | ast.AnnAssign)
            and getattr(node, "value", None) is not None
        }
        revisions[ast.literal_eval(values["revision"])] = ast.literal_eval(values["down_revision"])
    pointed_to = set(revisions.values())
    heads = [revision for revision in revisions if revision not in pointed_to]
    assert heads == [head_revision()]


def test_upgrade_records_the_head_and_a_second_run_changes_nothing(database_url: str) -> None:
    engine = make_engine(database_url)
    assert current_revision(engine) is None
    upgrade(engine)
    assert current_revision(engine) == head_revision()
    SqlStore(engine).add_student(StudentRecord("kept"))
    upgrade(database_url)  # by URL this time
    assert SqlStore(engine).get_student("kept") == StudentRecord("kept")
    engine.dispose()


def test_downgrade_to_base_drops_everything_and_upgrade_rebuilds_it(database_url: str) -> None:
    engine = make_engine(database_url)
    upgrade(engine)
    downgrade(engine, "base")
    assert table_names(engine) == {"alembic_version"}
    assert current_revision(engine) is None
    upgrade(engine)
    assert schema_differences(engine) == []
    engine.dispose()


def test_concurrent_upgrades_of_a_fresh_database_all_succeed(database_url: str) -> None:
    failures: list[BaseException] = []

    def migrate() -> None:
        try:
            upgrade(database_url)
        except BaseException as exc:  # noqa: BLE001  (reported below)
            failures.append(exc)

    workers = [threading.Thread(target=migrate) for _ in range(3)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert failures == []
    engine = make_engine(database_url)
    assert current_revision(engine) == head_revision()
    assert schema_differences(engine) == []
    engine.dispose()


def test_upgrade_does_not_depend_on_the_current_directory(
    sqlite_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    assert current_revision(engine) == head_revision()
    engine.dispose()
    assert list(elsewhere.iterdir()) == []


def test_the_alembic_command_line_works_with_the_packaged_ini(
    sqlite_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    ini = str(PACKAGE / "alembic.ini")
    alembic_main(argv=["-c", ini, "-x", f"url={sqlite_url}", "upgrade", "head"])
    engine = make_engine(sqlite_url)
    assert current_revision(engine) == head_revision()
    assert schema_differences(engine) == []
    engine.dispose()


def test_the_migrations_can_be_written_out_as_sql(capsys: pytest.CaptureFixture[str]) -> None:
    ini = str(PACKAGE / "alembic.ini")
    alembic_main(
        argv=[
            "-c",
            ini,
            "-x",
            "url=postgresql+psycopg://nobody@nowhere/none",
            "upgrade",
            "head",
            "--sql",
        ]
    )
    sql = capsys.readouterr().out
    for table in TABLES:
        assert f"CREATE TABLE {table} (" in sql


def test_the_command_line_without_a_url_says_how_to_give_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(RuntimeError, match="-x url="):
        alembic_main(argv=["-c", str(PACKAGE / "alembic.ini"), "upgrade", "head"])


@pytest.mark.parametrize(
    "relative",
    [
        "alembic.ini",
        "migrations/env.py",
        "migrations/script.py.mako",
        "migrations/versions/0001_initial_schema.py",
        "migrations/versions/0002_pending_tests.py",
    ],
)
def test_the_migration_files_are_inside_the_package(relative: str) -> None:
    assert PACKAGE.joinpath(relative).is_file()


def test_migration_0003_moves_pending_setup_tokens_to_their_own_table_and_back_out(
    database_url: str,
) -> None:
    # Before 0003, a set-up token was a placeholder researcher "@setup:<digest>" whose
    # password hash was "sha256$<digest>"; a link printed then must keep working.
    engine = make_engine(database_url)
    upgrade(engine, "0002")
    digest = "ab" * 32
    with engine.begin() as connection:
        connection.execute(
            text(
                "INSERT INTO researchers (username, password_hash, created_at) VALUES "
                "(:name, :hash, :at), ('alice', 'scrypt$real-hash', :at)"
            ),
            {"name": "@setup:" + digest[:32], "hash": "sha256$" + digest, "at": datetime.now(UTC)},
        )
    upgrade(engine)
    store = SqlStore(engine)
    assert store.has_setup_token(digest)
    assert [r.username for r in store.list_researchers()] == ["alice"]
    assert store.get_researcher("alice").disabled_at is None  # type: ignore[union-attr]
    assert schema_differences(engine) == []
    downgrade(engine, "0002")
    assert {"login_sessions", "setup_tokens", "study_settings"}.isdisjoint(table_names(engine))
    assert "disabled_at" not in {c["name"] for c in inspect(engine).get_columns("researchers")}
    upgrade(engine)
    assert current_revision(engine) == head_revision()
    engine.dispose()
