"""Persistence for the tutoring engine: SQLite by default, PostgreSQL where it scales.

Typical use::

    engine = make_engine(default_sqlite_url("tutor.db"))
    upgrade(engine)
    store = SqlStore(engine)
"""

from atpomdp.storage.db import (
    UNAVAILABLE_ERRORS,
    current_revision,
    default_sqlite_url,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)
from atpomdp.storage.repository import (
    AttemptTimeRecord,
    BeliefRecord,
    LoginSessionRecord,
    ResearcherRecord,
    SessionRecord,
    SqlStore,
    StaleStateError,
    StudentActivity,
)

__all__ = [
    "UNAVAILABLE_ERRORS",
    "AttemptTimeRecord",
    "BeliefRecord",
    "LoginSessionRecord",
    "ResearcherRecord",
    "SessionRecord",
    "SqlStore",
    "StaleStateError",
    "StudentActivity",
    "current_revision",
    "default_sqlite_url",
    "downgrade",
    "head_revision",
    "make_engine",
    "upgrade",
]
