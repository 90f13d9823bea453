"""The database schema: one declarative class per table.

JSON payloads (snapshots, event extras, beliefs) are stored as JSON *text*, written with
``json.dumps`` and read with ``json.loads``, so floats come back bit for bit and every backend
holds the same bytes. Timestamps from the tutor (``*_ms``) are milliseconds since the Unix
epoch as the engine logged them; ``created_at``/``updated_at`` are wall-clock times in UTC.

Changing anything here needs a new Alembic revision in ``migrations/versions``; a test
checks that the migrated schema matches this metadata.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    DateTime,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# Deterministic constraint names, identical on SQLite and PostgreSQL, so that later migrations
# can refer to (and SQLite batch mode can rebuild) every constraint by name.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

# A 64-bit autoincrementing key; SQLite only autoincrements a column declared INTEGER.
BigIntegerKey = BigInteger().with_variant(Integer(), "sqlite")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class StudentRow(Base):
    """A study participant (pseudonymous) and the study set-up that decides their sessions."""

    __tablename__ = "students"
    __table_args__ = (
        CheckConstraint("condition IN ('pomdp', 'fixed')", name="condition"),
        CheckConstraint("difficulty_group IN ('easy', 'hard')", name="difficulty_group"),
        CheckConstraint("pretest_level BETWEEN 0 AND 3", name="pretest_level"),
    )

    id: Mapped[str] = mapped_column(String, primary_key=True)
    join_code: Mapped[str | None] = mapped_column(String, unique=True)
    condition: Mapped[str] = mapped_column(String)
    pretest_level: Mapped[int] = mapped_column(Integer)
    difficulty_group: Mapped[str] = mapped_column(String)
    pretest_score: Mapped[float | None] = mapped_column(Double)
    posttest_score: Mapped[float | None] = mapped_column(Double)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class StudentStateRow(Base):
    """The engine's snapshot of one student. Created with the student (``state`` NULL,
    ``version`` 0); every commit replaces ``state`` and adds one to ``version``."""

    __tablename__ = "student_states"

    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"), primary_key=True)
    state: Mapped[str | None] = mapped_column(Text)
    version: Mapped[int] = mapped_column(Integer)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class SessionRow(Base):
    """One tutoring session, derived from SESSION_START / SESSION_END events. ``policy_id``:
    the policy the session ran on (the start event's ``policy``; NULL when it named none)."""

    __tablename__ = "sessions"
    __table_args__ = (UniqueConstraint("student_id", "session_number"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"))
    session_number: Mapped[int] = mapped_column(Integer)
    started_ms: Mapped[int] = mapped_column(BigInteger)
    ended_ms: Mapped[int | None] = mapped_column(BigInteger)
    policy_id: Mapped[str | None] = mapped_column(String)


class EventRow(Base):
    """The event log. ``id`` increases in commit order (see :class:`SqlStore`)."""

    __tablename__ = "events"
    __table_args__ = (
        Index("ix_events_student_id_id", "student_id", "id"),
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(BigIntegerKey, primary_key=True, autoincrement=True)
    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"))
    condition: Mapped[str] = mapped_column(String)
    session_number: Mapped[int] = mapped_column(Integer)
    timestamp_ms: Mapped[int] = mapped_column(BigInteger)
    problem_id: Mapped[str | None] = mapped_column(String)
    type: Mapped[str] = mapped_column(String)
    data: Mapped[str] = mapped_column(Text)


class BeliefRow(Base):
    """A belief after an observation, from OBSERVATION events carrying ``data["belief"]``.
    ``seq`` counts a student's beliefs from 0 across all sessions."""

    __tablename__ = "beliefs"

    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"), primary_key=True)
    seq: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    session_number: Mapped[int] = mapped_column(Integer)
    timestamp_ms: Mapped[int] = mapped_column(BigInteger)
    belief: Mapped[str] = mapped_column(Text)


class AttemptTimeRow(Base):
    """Seconds a student took on an attempt, from attempt events carrying ``data["seconds"]``.
    ``seq`` counts a student's attempts from 0 across all sessions (speed uses the history)."""

    __tablename__ = "attempt_times"

    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"), primary_key=True)
    seq: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    session_number: Mapped[int] = mapped_column(Integer)
    seconds: Mapped[float] = mapped_column(Double)


class ResearcherRow(Base):
    """A dashboard account. Only a password hash is stored; hashing happens in the service
    layer. ``disabled_at`` set: the account cannot log in (an administrator disabled it)."""

    __tablename__ = "researchers"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    username: Mapped[str] = mapped_column(String, unique=True)
    password_hash: Mapped[str] = mapped_column(String)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    disabled_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class LoginSessionRow(Base):
    """A researcher's login on the dashboard. The cookie carries a random token; only its
    SHA-256 digest is kept here, so the table alone cannot be used to log in. Deleting the row
    ends the session (logout, password change, account disabled, ended from another session)."""

    __tablename__ = "login_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    token_digest: Mapped[str] = mapped_column(String, unique=True)
    researcher_id: Mapped[int] = mapped_column(ForeignKey("researchers.id"), index=True)
    csrf_token: Mapped[str] = mapped_column(String)
    client: Mapped[str] = mapped_column(String)
    user_agent: Mapped[str] = mapped_column(String)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    last_seen_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class SetupTokenRow(Base):
    """A one-time link that creates the first researcher account (the SHA-256 digest of its
    token). All rows are deleted once an account exists."""

    __tablename__ = "setup_tokens"

    token_digest: Mapped[str] = mapped_column(String, primary_key=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class StudySettingRow(Base):
    """Facts recorded with the study, by name (``allocation_seed``: the seed of a reproducible
    randomisation, when a researcher asked for one); ``value`` is JSON text."""

    __tablename__ = "study_settings"

    name: Mapped[str] = mapped_column(String, primary_key=True)
    value: Mapped[str] = mapped_column(Text)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class PendingTestRow(Base):
    """A test a researcher has set for a student to take on the tablet, and the child's
    progress in it so far (the engine's test-run state as JSON text). ``version`` counts the
    writes (1 when set); the row is deleted once the result is recorded, or when the
    researcher withdraws the test."""

    __tablename__ = "pending_tests"
    __table_args__ = (CheckConstraint("kind IN ('pretest', 'posttest')", name="kind"),)

    student_id: Mapped[str] = mapped_column(ForeignKey("students.id"), primary_key=True)
    kind: Mapped[str] = mapped_column(String)
    state: Mapped[str] = mapped_column(Text)
    version: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class FitRow(Base):
    """Parameters fitted to the study's event log: the parameter file (JSON text, the format
    ``--params`` reads), the fit report (JSON text) and the policy whose parameters it started
    from."""

    __tablename__ = "fits"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    requested_by: Mapped[str] = mapped_column(String)
    start_policy_id: Mapped[str] = mapped_column(String)
    params: Mapped[str] = mapped_column(Text)
    report: Mapped[str] = mapped_column(Text)


class PolicyRow(Base):
    """A solved policy the study's sessions may run on. ``id`` is its content digest (the
    ``policy`` the sessions log); ``params`` the parameter file it was solved for and
    ``policy`` its alpha vectors (both JSON text); ``fit_id`` the fit it was solved from (NULL:
    the policy a server started with)."""

    __tablename__ = "policies"

    id: Mapped[str] = mapped_column(String, primary_key=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    label: Mapped[str] = mapped_column(String)
    params: Mapped[str] = mapped_column(Text)
    policy: Mapped[str] = mapped_column(Text)
    fit_id: Mapped[int | None] = mapped_column(ForeignKey("fits.id"))


class PolicySwitchRow(Base):
    """A researcher switching the study to another policy (for the sessions that start from
    then on)."""

    __tablename__ = "policy_switches"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    switched_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    researcher: Mapped[str] = mapped_column(String)
    from_policy_id: Mapped[str] = mapped_column(ForeignKey("policies.id"))
    to_policy_id: Mapped[str] = mapped_column(ForeignKey("policies.id"))


metadata = Base.metadata
