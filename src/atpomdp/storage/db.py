"""Engines and schema migrations.

SQLite (one file, the default for a classroom laptop) and PostgreSQL (for a server with many
tablets) are supported. A SQLite engine from :func:`make_engine` is set up so that a commit
that returned has reached the disk: write-ahead logging with ``synchronous=FULL`` fsyncs the
log on every commit, so the commit survives a killed process and a power cut alike.

The schema is created and changed only by the Alembic migrations shipped inside this package;
:func:`upgrade` runs them without needing an ``alembic.ini`` in the current directory.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import sqlalchemy.exc
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import URL, Engine, create_engine, event, make_url, text
from sqlalchemy.engine import Connection

SQLITE_BUSY_TIMEOUT_MS = 30_000
"""How long a SQLite writer waits for another writer's lock before failing."""

WRITE_OPTION = "atpomdp_write"
"""Execution option marking transactions that will write (see :func:`write_engine`)."""

# Any fixed 64-bit number: serialises concurrent `upgrade` calls on one PostgreSQL database.
_MIGRATION_LOCK_KEY = 0x61745F706F6D6470


def default_sqlite_url(path: str | Path) -> str:
    """The URL of a SQLite database file (made absolute, so it does not depend on the
    current directory)."""
    absolute = Path(path).expanduser().resolve()
    return URL.create("sqlite", database=str(absolute)).render_as_string(hide_password=False)


#: Errors that mean the database cannot take work just now (unreachable, restarting, its disk
#: full or read-only), as opposed to a bug: the input was not stored and may be sent again.
UNAVAILABLE_ERRORS: tuple[type[Exception], ...] = (
    sqlalchemy.exc.OperationalError,
    sqlalchemy.exc.InterfaceError,
    sqlalchemy.exc.TimeoutError,
)


def make_engine(url: str | URL) -> Engine:
    """An engine for a SQLite file (``sqlite:///path``) or PostgreSQL
    (``postgresql+psycopg://user@host/db``).

    SQLite connections get ``journal_mode=WAL``, ``synchronous=FULL``, ``foreign_keys=ON`` and
    a busy timeout, and transactions are begun explicitly (``BEGIN``, or ``BEGIN IMMEDIATE``
    through :func:`write_engine`) so that reads within a transaction are repeatable and a
    writer never has to upgrade a read lock.
    """
    parsed = make_url(url)
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        return _make_sqlite_engine(parsed)
    if backend == "postgresql":
        return create_engine(parsed, pool_pre_ping=True)
    raise ValueError(
        "The database URL given to make_engine must be a 'sqlite' or 'postgresql' URL. "
        f"Got {parsed.render_as_string(hide_password=True)!r} instead."
    )


def write_engine(engine: Engine) -> Engine:
    """The same engine (sharing its pool) whose transactions start as writers.

    On SQLite a write transaction begins with ``BEGIN IMMEDIATE``, taking the write lock up
    front (waiting up to the busy timeout); elsewhere the option changes nothing.
    """
    return engine.execution_options(**{WRITE_OPTION: True})


def _make_sqlite_engine(url: URL) -> Engine:
    if url.get_driver_name() != "pysqlite":
        raise ValueError(
            "The SQLite driver in the database URL must be the standard 'pysqlite' "
            f"(sqlite:///path). Got {url.drivername!r} instead."
        )
    database = url.database or ""
    if database in ("", ":memory:") or url.query.get("mode") == "memory":
        raise ValueError(
            "The SQLite database in the URL must be a file (sqlite:///path/to/tutor.db). "
            f"Got {url.render_as_string(hide_password=True)!r} instead; for a store in memory "
            "use atpomdp.tutoring.store.InMemoryStore."
        )
    if not database.startswith("file:"):
        directory = Path(database).expanduser().resolve().parent
        if not directory.is_dir():
            raise FileNotFoundError(
                f"The folder of the SQLite database {database!r} does not exist ({directory})."
            )
    engine = create_engine(url)
    event.listen(engine, "connect", _configure_sqlite_connection)
    event.listen(engine, "begin", _begin_sqlite_transaction)
    return engine


def _configure_sqlite_connection(dbapi_connection: Any, _connection_record: Any) -> None:
    # Take BEGIN/COMMIT out of the sqlite3 module's hands; _begin_sqlite_transaction emits BEGIN.
    dbapi_connection.isolation_level = None
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
        (journal_mode,) = cursor.execute("PRAGMA journal_mode = WAL").fetchone()
        if str(journal_mode).lower() != "wal":
            raise RuntimeError(
                "SQLite refused write-ahead logging for this database (journal_mode is "
                f"{journal_mode!r}); put the database file on a local disk."
            )
        cursor.execute("PRAGMA synchronous = FULL")
        cursor.execute("PRAGMA foreign_keys = ON")
    finally:
        cursor.close()


def _begin_sqlite_transaction(connection: Connection) -> None:
    writes = connection.get_execution_options().get(WRITE_OPTION, False)
    connection.exec_driver_sql("BEGIN IMMEDIATE" if writes else "BEGIN")


# --- migrations -------------------------------------------------------------------------


def _package_dir() -> Path:
    package = resources.files("atpomdp.storage")
    directory = Path(str(package))
    if not (directory / "migrations").is_dir():
        raise RuntimeError(
            "Running the database migrations needs atpomdp installed as files on disk; "
            f"atpomdp.storage was loaded from {package!r}."
        )
    return directory


def alembic_config() -> Config:
    """Alembic's configuration for the migrations inside this package (for ``command.*``)."""
    package = _package_dir()
    config = Config(str(package / "alembic.ini"))
    config.set_main_option("script_location", str(package / "migrations"))
    return config


def head_revision() -> str:
    """The newest migration shipped with this version of the code."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise RuntimeError("The package ships no database migrations.")
    return head


def current_revision(engine: Engine) -> str | None:
    """The migration the database is at, or ``None`` for a database never migrated."""
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def upgrade(engine_or_url: Engine | str | URL, revision: str = "head") -> None:
    """Migrate the database to ``revision`` (the newest by default); a database already
    there is left alone. Safe to call from several processes at once."""
    _migrate(engine_or_url, lambda config: command.upgrade(config, revision))


def downgrade(engine_or_url: Engine | str | URL, revision: str) -> None:
    """Migrate the database back to ``revision`` (``"base"`` drops every table)."""
    _migrate(engine_or_url, lambda config: command.downgrade(config, revision))


def _migrate(engine_or_url: Engine | str | URL, run: Callable[[Config], None]) -> None:
    if isinstance(engine_or_url, Engine):
        _migrate_with(engine_or_url, run)
        return
    engine = make_engine(engine_or_url)
    try:
        _migrate_with(engine, run)
    finally:
        engine.dispose()


def _migrate_with(engine: Engine, run: Callable[[Config], None]) -> None:
    config = alembic_config()
    with write_engine(engine).begin() as connection:
        if connection.dialect.name == "postgresql":
            connection.execute(
                text("SELECT pg_advisory_xact_lock(:key)"), {"key": _MIGRATION_LOCK_KEY}
            )
        config.attributes["connection"] = connection
        run(config)
