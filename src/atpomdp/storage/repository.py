"""The database-backed :class:`~atpomdp.tutoring.store.TutorStore`.

:class:`SqlStore` behaves exactly like :class:`~atpomdp.tutoring.store.InMemoryStore` (a
shared test holds it to that), and adds what a study needs on top: tables derived from the
events (sessions, belief history, attempt times), look-ups for the web app, researcher
accounts, optimistic concurrency for commits, and the tests set for children to take on the
tablet (kept beside the engine's snapshot, which they leave alone).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, cast

from sqlalchemy import CursorResult, Engine, Update, delete, func, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from atpomdp.storage.db import write_engine
from atpomdp.storage.tables import (
    AttemptTimeRow,
    BeliefRow,
    EventRow,
    FitRow,
    LoginSessionRow,
    PendingTestRow,
    PolicyRow,
    PolicySwitchRow,
    ResearcherRow,
    SessionRow,
    SetupTokenRow,
    StudentRow,
    StudentStateRow,
    StudySettingRow,
)
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.store import StudentRecord, UnknownStudentError

_INT32 = (-(2**31), 2**31 - 1)
_INT64 = (-(2**63), 2**63 - 1)
_ATTEMPT_TYPES = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
#: The tests a child can be set to take on the tablet.
TEST_KINDS = ("pretest", "posttest")


class StaleStateError(RuntimeError):
    """A commit expected a snapshot version that another commit has already replaced."""

    def __init__(self, student_id: str, expected_version: int, stored_version: int) -> None:
        self.student_id = student_id
        self.expected_version = expected_version
        self.stored_version = stored_version
        super().__init__(
            f"The stored state of student {student_id!r} is at version {stored_version}, not the "
            f"expected {expected_version}: another commit came first. Nothing was written; "
            "reload the state and try again."
        )


class StalePendingTestError(StaleStateError):
    """A write of a pending test expected a version (0: no pending test) that another write
    has already replaced or removed; nothing was written."""

    def __init__(self, student_id: str, expected_version: int, stored_version: int) -> None:
        super().__init__(student_id, expected_version, stored_version)
        message = (
            f"The pending test of student {student_id!r} is at version {stored_version} "
            f"(0: none), not the expected {expected_version}: another write came first. "
            "Nothing was written; read it again and retry."
        )
        self.args = (message,)


@dataclass(frozen=True)
class PendingTestRecord:
    """A test set for a student to take on the tablet: ``kind`` is ``"pretest"`` or
    ``"posttest"``, ``state`` the engine's test-run state (JSON data, as put), ``version``
    counts its writes from 1."""

    student_id: str
    kind: str
    state: dict[str, Any]
    version: int
    created_at: datetime
    updated_at: datetime


@dataclass(frozen=True)
class SessionRecord:
    """A session as derived from its start and end events (``ended_ms`` ``None``: open)."""

    student_id: str
    session_number: int
    started_ms: int
    ended_ms: int | None
    policy_id: str | None = None


@dataclass(frozen=True)
class FitRecord:
    """Parameters fitted to the study's log: ``params`` the parameter file's JSON text,
    ``report`` the fit report (:meth:`atpomdp.fitting.report.FitReport.to_dict`)."""

    id: int
    created_at: datetime
    requested_by: str
    start_policy_id: str
    params: str
    report: dict[str, Any]


@dataclass(frozen=True)
class PolicyRecord:
    """A stored policy: ``params`` the parameter file's JSON text it was solved for, ``policy``
    its alpha vectors (:meth:`atpomdp.pomdp.policy.AlphaVectorPolicy.to_dict`)."""

    id: str
    created_at: datetime
    label: str
    params: str
    policy: dict[str, Any]
    fit_id: int | None


@dataclass(frozen=True)
class PolicySwitchRecord:
    """Who switched the study from which policy to which, and when."""

    id: int
    switched_at: datetime
    researcher: str
    from_policy_id: str
    to_policy_id: str


@dataclass(frozen=True)
class BeliefRecord:
    """A belief logged with an observation; ``seq`` counts the student's beliefs from 0."""

    student_id: str
    seq: int
    session_number: int
    timestamp_ms: int
    belief: Any


@dataclass(frozen=True)
class AttemptTimeRecord:
    """Seconds taken on one attempt; ``seq`` counts the student's attempts from 0."""

    student_id: str
    seq: int
    session_number: int
    seconds: float


@dataclass(frozen=True)
class ResearcherRecord:
    """A dashboard account; ``password_hash`` is whatever the service layer's hasher produced;
    ``disabled_at`` is set while an administrator has disabled the account."""

    id: int
    username: str
    password_hash: str
    created_at: datetime
    disabled_at: datetime | None = None


@dataclass(frozen=True)
class LoginSessionRecord:
    """A researcher's login: ``id`` names it on the dashboard (never the cookie's token, of
    which only ``token_digest`` is stored)."""

    id: int
    username: str
    csrf_token: str
    client: str
    user_agent: str
    created_at: datetime
    last_seen_at: datetime
    expires_at: datetime


@dataclass(frozen=True)
class StudentActivity:
    """What a student has done so far: sessions ended, the open session's number (``None``:
    none open), attempts and right attempts."""

    sessions_done: int
    open_session: int | None
    attempts: int
    right: int


def utc_now() -> datetime:
    return datetime.now(UTC)


class SqlStore:
    """A :class:`~atpomdp.tutoring.store.TutorStore` in a SQL database.

    ``engine`` should come from :func:`atpomdp.storage.db.make_engine` and be migrated with
    :func:`atpomdp.storage.db.upgrade`. ``clock`` gives the wall-clock times stored in
    ``created_at``/``updated_at`` (timezone-aware).

    Every method is one transaction. :meth:`commit` writes the snapshot, the events and the
    rows derived from them all together or not at all. Commits for one student are
    serialised by the database (the snapshot row is locked first), so that student's events
    are stored, and come back, in commit order. Across students, event ids follow commit
    order on SQLite (one writer at a time) and insertion order on PostgreSQL.
    """

    def __init__(self, engine: Engine, *, clock: Callable[[], datetime] = utc_now) -> None:
        self._engine = engine
        self._writer = write_engine(engine)
        self._clock = clock

    @property
    def engine(self) -> Engine:
        return self._engine

    # --- students ----------------------------------------------------------------------

    def add_student(self, student: StudentRecord, *, events: Sequence[Event] = ()) -> None:
        """Register a student (with an empty snapshot at version 0) and append ``events``
        about them (a PRETEST entered with the student), in one transaction.

        Raises ``ValueError`` if the id or the join code is taken.
        """
        _check_student(student)
        event_rows = [_event_columns(index, event) for index, event in enumerate(events)]
        if any(event.student_id != student.student_id for event in events):
            raise ValueError(
                f"Events added with student {student.student_id!r} must be about them."
            )
        now = self._now()
        try:
            with Session(self._writer) as session, session.begin():
                if session.get(StudentRow, student.student_id) is not None:
                    raise ValueError(f"student {student.student_id!r} already exists")
                _check_join_code_free(session, student)
                session.add(
                    StudentRow(id=student.student_id, created_at=now, **_student_columns(student))
                )
                session.flush()
                session.add(
                    StudentStateRow(
                        student_id=student.student_id, state=None, version=0, updated_at=now
                    )
                )
                session.flush()
                if event_rows:
                    session.execute(insert(EventRow), event_rows)
        except IntegrityError as exc:  # a concurrent add_student won the race
            raise ValueError(
                f"student {student.student_id!r} or join code {student.join_code!r} already exists"
            ) from exc

    def get_student(self, student_id: str) -> StudentRecord | None:
        with Session(self._engine) as session:
            row = session.get(StudentRow, student_id)
            return None if row is None else _student_record(row)

    def update_student(self, student: StudentRecord) -> None:
        """Replace a student's study set-up and scores (the id stays; the snapshot is untouched)."""
        _check_student(student)
        try:
            with Session(self._writer) as session, session.begin():
                row = session.get(StudentRow, student.student_id)
                if row is None:
                    raise UnknownStudentError(student.student_id)
                _check_join_code_free(session, student)
                for name, value in _student_columns(student).items():
                    setattr(row, name, value)
        except IntegrityError as exc:
            raise ValueError(f"join code {student.join_code!r} already exists") from exc

    def record_test_result(
        self, student: StudentRecord, event: Event, *, clear_pending_test: bool = False
    ) -> bool:
        """Save a student's test score and its PRETEST/POSTTEST event in one transaction (and
        remove their pending tablet test with ``clear_pending_test``); returns whether the
        event was appended.

        Idempotent: when an event of that type is already logged for the student, only the
        student's record is written (so a retry after a crash never logs the test twice). The
        engine's snapshot is left as it is (its version too, so a session in memory can still
        commit); its row is locked, keeping the student's events in commit order.
        """
        _check_student(student)
        if event.student_id != student.student_id or event.type not in (
            EventType.PRETEST,
            EventType.POSTTEST,
        ):
            raise ValueError(
                "record_test_result takes a PRETEST or POSTTEST event of the same student. "
                f"Got a {event.type} event of student {event.student_id!r} instead."
            )
        row_values = _event_columns(0, event)
        with Session(self._writer) as session, session.begin():
            locked = _rows_matched(
                session,
                update(StudentStateRow)
                .where(StudentStateRow.student_id == student.student_id)
                .values(updated_at=self._now()),
            )
            row = session.get(StudentRow, student.student_id)
            if not locked or row is None:
                raise UnknownStudentError(student.student_id)
            for name, value in _student_columns(student).items():
                setattr(row, name, value)
            logged = session.scalar(
                select(EventRow.id).where(
                    EventRow.student_id == student.student_id, EventRow.type == str(event.type)
                )
            )
            if logged is None:
                session.execute(insert(EventRow), [row_values])
            if clear_pending_test:
                session.execute(
                    delete(PendingTestRow).where(PendingTestRow.student_id == student.student_id)
                )
            return logged is None

    def student_activity(self) -> dict[str, StudentActivity]:
        """Per student with sessions or attempts: what they have done (two queries, however
        many students). Students who have done nothing are left out."""
        sessions: dict[str, list[tuple[int, int | None]]] = {}
        counts: dict[tuple[str, str], int] = {}
        attempt_types = [str(kind) for kind in _ATTEMPT_TYPES]
        with Session(self._engine) as session:
            for row in session.scalars(select(SessionRow)):
                sessions.setdefault(row.student_id, []).append((row.session_number, row.ended_ms))
            grouped = (
                select(EventRow.student_id, EventRow.type, func.count())
                .where(EventRow.type.in_(attempt_types))
                .group_by(EventRow.student_id, EventRow.type)
            )
            for student_id, type_, n in session.execute(grouped):
                counts[(student_id, type_)] = int(n)
        out = {}
        for student_id in sorted(set(sessions) | {key[0] for key in counts}):
            own = sessions.get(student_id, [])
            open_numbers = [number for number, ended in own if ended is None]
            right = counts.get((student_id, str(EventType.ATTEMPT_RIGHT)), 0)
            wrong = counts.get((student_id, str(EventType.ATTEMPT_WRONG)), 0)
            out[student_id] = StudentActivity(
                sessions_done=sum(ended is not None for _, ended in own),
                open_session=max(open_numbers) if open_numbers else None,
                attempts=right + wrong,
                right=right,
            )
        return out

    def open_session_students(self) -> list[str]:
        """Students with a session started and not ended, by id."""
        query = select(SessionRow.student_id).where(SessionRow.ended_ms.is_(None)).distinct()
        with Session(self._engine) as session:
            return sorted(session.scalars(query))

    def list_students(self) -> list[StudentRecord]:
        """All students, by id (compared as Python strings)."""
        with Session(self._engine) as session:
            records = [_student_record(row) for row in session.scalars(select(StudentRow))]
        # Sorted here, not by the database, whose collation differs between backends.
        return sorted(records, key=lambda record: record.student_id)

    def join_codes(self) -> list[str]:
        """Every student's join code (students without one left out)."""
        query = select(StudentRow.join_code).where(StudentRow.join_code.is_not(None))
        with Session(self._engine) as session:
            return [code for code in session.scalars(query) if code is not None]

    def student_by_join_code(self, join_code: str) -> StudentRecord | None:
        with Session(self._engine) as session:
            row = session.scalars(
                select(StudentRow).where(StudentRow.join_code == join_code)
            ).first()
            return None if row is None else _student_record(row)

    # --- snapshots and events ----------------------------------------------------------

    def load_state(self, student_id: str) -> dict[str, Any] | None:
        """The snapshot last committed for this student, or ``None``."""
        with Session(self._engine) as session:
            text = session.scalar(
                select(StudentStateRow.state).where(StudentStateRow.student_id == student_id)
            )
            return None if text is None else json.loads(text)

    def state_version(self, student_id: str) -> int:
        """How many commits the student's snapshot has had (0 before the first)."""
        with Session(self._engine) as session:
            version = session.scalar(
                select(StudentStateRow.version).where(StudentStateRow.student_id == student_id)
            )
        if version is None:
            raise UnknownStudentError(student_id)
        return version

    def commit(
        self,
        student_id: str,
        state: dict[str, Any] | None,
        events: Sequence[Event],
        *,
        expected_version: int | None = None,
    ) -> None:
        """Atomically replace the student's snapshot, append the events and the rows derived
        from them.

        With ``expected_version`` (from :meth:`state_version` when the state was loaded),
        raises :class:`StaleStateError` and writes nothing if another commit came in between.
        Events must name students that exist; raises ``UnknownStudentError`` otherwise.
        """
        try:
            state_text = json.dumps(state)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"The state of student {student_id!r} is not JSON-serialisable: {exc}"
            ) from exc
        if expected_version is not None:
            _check_int("expected_version", expected_version, "the commit", (0, _INT32[1]))
        event_rows = [_event_columns(index, event) for index, event in enumerate(events)]
        now = self._now()
        with Session(self._writer) as session, session.begin():
            _write_state(session, student_id, state_text, now, expected_version)
            _check_event_students(session, student_id, events)
            if event_rows:
                session.execute(insert(EventRow), event_rows)
            _write_derived_rows(session, events, event_rows)

    def events(self, student_id: str | None = None) -> list[Event]:
        """Events in the order they were committed, for one student or all."""
        query = select(EventRow).order_by(EventRow.id)
        if student_id is not None:
            query = query.where(EventRow.student_id == student_id)
        with Session(self._engine) as session:
            return [_event(row) for row in session.scalars(query)]

    # --- derived tables ----------------------------------------------------------------

    def sessions(self, student_id: str) -> list[SessionRecord]:
        """The student's sessions by number."""
        query = (
            select(SessionRow)
            .where(SessionRow.student_id == student_id)
            .order_by(SessionRow.session_number)
        )
        with Session(self._engine) as session:
            return [
                SessionRecord(
                    row.student_id, row.session_number, row.started_ms, row.ended_ms, row.policy_id
                )
                for row in session.scalars(query)
            ]

    def open_session_policies(self) -> dict[str, int]:
        """How many sessions in progress run on each policy (of those that named one)."""
        query = (
            select(SessionRow.policy_id, func.count())
            .where(SessionRow.ended_ms.is_(None), SessionRow.policy_id.is_not(None))
            .group_by(SessionRow.policy_id)
        )
        with Session(self._engine) as session:
            return {policy: int(n) for policy, n in session.execute(query) if policy is not None}

    def belief_history(self, student_id: str) -> list[BeliefRecord]:
        """Every belief logged with the student's observations, oldest first."""
        query = select(BeliefRow).where(BeliefRow.student_id == student_id).order_by(BeliefRow.seq)
        with Session(self._engine) as session:
            return [
                BeliefRecord(
                    row.student_id,
                    row.seq,
                    row.session_number,
                    row.timestamp_ms,
                    json.loads(row.belief),
                )
                for row in session.scalars(query)
            ]

    def attempt_times(self, student_id: str) -> list[AttemptTimeRecord]:
        """Seconds of every timed attempt of the student, across sessions, oldest first."""
        query = (
            select(AttemptTimeRow)
            .where(AttemptTimeRow.student_id == student_id)
            .order_by(AttemptTimeRow.seq)
        )
        with Session(self._engine) as session:
            return [
                AttemptTimeRecord(row.student_id, row.seq, row.session_number, row.seconds)
                for row in session.scalars(query)
            ]

    # --- researchers -------------------------------------------------------------------

    def add_researcher(self, *, username: str, password_hash: str) -> ResearcherRecord:
        """Create a dashboard account; raises ``ValueError`` if the username is taken."""
        _check_text("username", username, "the researcher", non_empty=True)
        _check_text("password_hash", password_hash, f"researcher {username!r}", non_empty=True)
        now = self._now()
        try:
            with Session(self._writer) as session, session.begin():
                if (
                    session.scalar(
                        select(ResearcherRow.id).where(ResearcherRow.username == username)
                    )
                    is not None
                ):
                    raise ValueError(f"researcher {username!r} already exists")
                row = ResearcherRow(username=username, password_hash=password_hash, created_at=now)
                session.add(row)
                session.flush()
                return _researcher_record(row)
        except IntegrityError as exc:
            raise ValueError(f"researcher {username!r} already exists") from exc

    def get_researcher(self, username: str) -> ResearcherRecord | None:
        with Session(self._engine) as session:
            row = session.scalars(
                select(ResearcherRow).where(ResearcherRow.username == username)
            ).first()
            return None if row is None else _researcher_record(row)

    def list_researchers(self) -> list[ResearcherRecord]:
        """Every account, by username."""
        with Session(self._engine) as session:
            rows = session.scalars(select(ResearcherRow))
            return sorted((_researcher_record(row) for row in rows), key=lambda r: r.username)

    def researcher_count(self) -> int:
        with Session(self._engine) as session:
            return int(session.scalar(select(func.count()).select_from(ResearcherRow)) or 0)

    def set_password_hash(self, username: str, password_hash: str) -> int:
        """Replace the account's password hash and end every login session of the account,
        in one transaction; returns how many sessions ended. ``KeyError`` for an unknown
        account."""
        _check_text("password_hash", password_hash, f"researcher {username!r}", non_empty=True)
        with Session(self._writer) as session, session.begin():
            row = _researcher_row(session, username)
            row.password_hash = password_hash
            return _end_sessions_of(session, row.id)

    def set_researcher_disabled(self, username: str, disabled: bool) -> int:
        """Disable (ending every login session, in the same transaction) or enable the
        account; returns how many sessions ended. ``KeyError`` for an unknown account."""
        with Session(self._writer) as session, session.begin():
            row = _researcher_row(session, username)
            if not disabled:
                row.disabled_at = None
                return 0
            row.disabled_at = row.disabled_at or self._now()
            return _end_sessions_of(session, row.id)

    def add_first_researcher(
        self, *, setup_token_digest: str, username: str, password_hash: str
    ) -> bool:
        """Create the first account with a set-up token, and forget every set-up token, in one
        transaction. Returns ``False`` (and writes nothing) if the token is unknown or an
        account exists already; ``ValueError`` if the username is taken."""
        _check_text("username", username, "the researcher", non_empty=True)
        _check_text("password_hash", password_hash, f"researcher {username!r}", non_empty=True)
        now = self._now()
        with Session(self._writer) as session, session.begin():
            token = session.get(SetupTokenRow, setup_token_digest, with_for_update=True)
            if token is None or session.scalar(select(func.count()).select_from(ResearcherRow)):
                return False
            session.add(
                ResearcherRow(username=username, password_hash=password_hash, created_at=now)
            )
            session.execute(delete(SetupTokenRow))
            return True

    # --- set-up tokens and login sessions ----------------------------------------------------

    def add_setup_token(self, token_digest: str, *, keep: int) -> None:
        """Keep a new set-up token's digest, and only the ``keep`` newest digests."""
        _check_text("token_digest", token_digest, "a set-up token", non_empty=True)
        with Session(self._writer) as session, session.begin():
            session.add(SetupTokenRow(token_digest=token_digest, created_at=self._now()))
            session.flush()
            newest = select(SetupTokenRow.token_digest).order_by(
                SetupTokenRow.created_at.desc(), SetupTokenRow.token_digest
            )
            stale = list(session.scalars(newest.offset(keep)))
            if stale:
                session.execute(delete(SetupTokenRow).where(SetupTokenRow.token_digest.in_(stale)))

    def has_setup_token(self, token_digest: str) -> bool:
        with Session(self._engine) as session:
            return session.get(SetupTokenRow, token_digest) is not None

    def clear_setup_tokens(self) -> None:
        with Session(self._writer) as session, session.begin():
            session.execute(delete(SetupTokenRow))

    def add_login_session(
        self,
        *,
        token_digest: str,
        username: str,
        csrf_token: str,
        client: str,
        user_agent: str,
        lifetime: timedelta,
    ) -> LoginSessionRecord:
        """Start a login session of an enabled account, ending ``lifetime`` from now (and drop
        every expired one). ``KeyError`` for an unknown account, ``PermissionError`` for a
        disabled one."""
        now = self._now()
        with Session(self._writer) as session, session.begin():
            researcher = _researcher_row(session, username)
            if researcher.disabled_at is not None:
                raise PermissionError(f"The account {username!r} is disabled.")
            session.execute(delete(LoginSessionRow).where(LoginSessionRow.expires_at <= now))
            row = LoginSessionRow(
                token_digest=token_digest,
                researcher_id=researcher.id,
                csrf_token=csrf_token,
                client=client[:200],
                user_agent=user_agent[:200],
                created_at=now,
                last_seen_at=now,
                expires_at=now + lifetime,
            )
            session.add(row)
            session.flush()
            return _login_session_record(row, username)

    def login_session(
        self, token_digest: str, *, touch_after_s: float = 60.0
    ) -> LoginSessionRecord | None:
        """The live login session with this token digest, or ``None`` (unknown, expired, or its
        account disabled). Its ``last_seen_at`` is brought up to now when older than
        ``touch_after_s`` (so not every request writes)."""
        now = self._now()
        query = (
            select(LoginSessionRow, ResearcherRow)
            .join(ResearcherRow, ResearcherRow.id == LoginSessionRow.researcher_id)
            .where(LoginSessionRow.token_digest == token_digest)
        )
        with Session(self._engine) as session:
            found = session.execute(query).first()
            if found is None:
                return None
            row, researcher = found
            if researcher.disabled_at is not None or _as_utc(row.expires_at) <= now:
                return None
            record = _login_session_record(row, researcher.username)
        if (now - record.last_seen_at).total_seconds() >= touch_after_s:
            with Session(self._writer) as session, session.begin():
                session.execute(
                    update(LoginSessionRow)
                    .where(LoginSessionRow.id == record.id)
                    .values(last_seen_at=now)
                )
            record = LoginSessionRecord(**{**record.__dict__, "last_seen_at": now})
        return record

    def login_sessions(self, username: str) -> list[LoginSessionRecord]:
        """The account's live login sessions, most recently seen first."""
        now = self._now()
        query = (
            select(LoginSessionRow)
            .join(ResearcherRow, ResearcherRow.id == LoginSessionRow.researcher_id)
            .where(ResearcherRow.username == username)
        )
        with Session(self._engine) as session:
            records = [_login_session_record(row, username) for row in session.scalars(query)]
        live = [record for record in records if record.expires_at > now]
        return sorted(live, key=lambda record: (record.last_seen_at, record.id), reverse=True)

    def end_login_session(
        self, *, username: str, session_id: int | None = None, token_digest: str | None = None
    ) -> bool:
        """End one login session of the account, named by its id or its token digest;
        returns whether there was one."""
        where = [ResearcherRow.username == username]
        if session_id is not None:
            where.append(LoginSessionRow.id == session_id)
        if token_digest is not None:
            where.append(LoginSessionRow.token_digest == token_digest)
        if len(where) == 1:
            raise ValueError("end_login_session needs the session's id or its token digest.")
        owned = (
            select(LoginSessionRow.id)
            .join(ResearcherRow, ResearcherRow.id == LoginSessionRow.researcher_id)
            .where(*where)
        )
        with Session(self._writer) as session, session.begin():
            ids = list(session.scalars(owned))
            if ids:
                session.execute(delete(LoginSessionRow).where(LoginSessionRow.id.in_(ids)))
            return bool(ids)

    # --- facts recorded with the study -------------------------------------------------------

    def study_setting(self, name: str) -> Any:
        """The JSON value recorded under ``name``, or ``None``."""
        with Session(self._engine) as session:
            text = session.scalar(select(StudySettingRow.value).where(StudySettingRow.name == name))
        return None if text is None else json.loads(text)

    def record_study_setting(self, name: str, value: Any) -> Any:
        """Record ``value`` under ``name`` unless something is recorded already; returns what
        is recorded now (the earlier value wins)."""
        text = json.dumps(value, allow_nan=False)
        try:
            with Session(self._writer) as session, session.begin():
                row = session.get(StudySettingRow, name, with_for_update=True)
                if row is not None:
                    return json.loads(row.value)
                session.add(StudySettingRow(name=name, value=text, updated_at=self._now()))
                return value
        except IntegrityError:  # recorded by a concurrent call
            return self.study_setting(name)

    # --- fitted parameters, policies and the switches between them -------------------------

    def add_fit(
        self, *, requested_by: str, start_policy_id: str, params: str, report: dict[str, Any]
    ) -> FitRecord:
        """Keep a fit of the study's log; returns it with its id."""
        with Session(self._writer) as session, session.begin():
            row = FitRow(
                created_at=self._now(),
                requested_by=requested_by,
                start_policy_id=start_policy_id,
                params=params,
                report=json.dumps(report, allow_nan=False),
            )
            session.add(row)
            session.flush()
            return _fit_record(row)

    def latest_fit(self) -> FitRecord | None:
        with Session(self._engine) as session:
            row = session.scalars(select(FitRow).order_by(FitRow.id.desc()).limit(1)).first()
            return None if row is None else _fit_record(row)

    def get_fit(self, fit_id: int) -> FitRecord | None:
        with Session(self._engine) as session:
            row = session.get(FitRow, fit_id)
            return None if row is None else _fit_record(row)

    def add_policy(
        self,
        *,
        policy_id: str,
        label: str,
        params: str,
        policy: dict[str, Any],
        fit_id: int | None = None,
    ) -> PolicyRecord:
        """Keep a policy under its id; a policy already kept under that id stays as it is
        (the id is its content digest)."""
        try:
            with Session(self._writer) as session, session.begin():
                row = session.get(PolicyRow, policy_id)
                if row is None:
                    row = PolicyRow(
                        id=policy_id,
                        created_at=self._now(),
                        label=label,
                        params=params,
                        policy=json.dumps(policy, allow_nan=False),
                        fit_id=fit_id,
                    )
                    session.add(row)
                    session.flush()
                return _policy_record(row)
        except IntegrityError:  # kept by a concurrent call
            record = self.get_policy(policy_id)
            assert record is not None
            return record

    def get_policy(self, policy_id: str) -> PolicyRecord | None:
        with Session(self._engine) as session:
            row = session.get(PolicyRow, policy_id)
            return None if row is None else _policy_record(row)

    def policy_labels(self) -> dict[str, str]:
        """Every kept policy's label, by id (without the vectors)."""
        with Session(self._engine) as session:
            return {
                row.id: row.label for row in session.execute(select(PolicyRow.id, PolicyRow.label))
            }

    def latest_policy_of_fit(self, fit_id: int) -> PolicyRecord | None:
        with Session(self._engine) as session:
            row = session.scalars(
                select(PolicyRow)
                .where(PolicyRow.fit_id == fit_id)
                .order_by(PolicyRow.created_at.desc())
                .limit(1)
            ).first()
            return None if row is None else _policy_record(row)

    def add_policy_switch(
        self, *, researcher: str, from_policy_id: str, to_policy_id: str
    ) -> PolicySwitchRecord:
        """Log a switch of the study's policy (both policies must be kept)."""
        with Session(self._writer) as session, session.begin():
            row = PolicySwitchRow(
                switched_at=self._now(),
                researcher=researcher,
                from_policy_id=from_policy_id,
                to_policy_id=to_policy_id,
            )
            session.add(row)
            session.flush()
            return _switch_record(row)

    def policy_switches(self) -> list[PolicySwitchRecord]:
        """The switch log, oldest first."""
        with Session(self._engine) as session:
            rows = session.scalars(select(PolicySwitchRow).order_by(PolicySwitchRow.id))
            return [_switch_record(row) for row in rows]

    # --- tests taken on the tablet -----------------------------------------------------------

    def get_pending_test(self, student_id: str) -> PendingTestRecord | None:
        """The test the student is set to take on the tablet, or ``None``."""
        with Session(self._engine) as session:
            row = session.get(PendingTestRow, student_id)
            return None if row is None else _pending_test_record(row)

    def put_pending_test(
        self,
        student_id: str,
        *,
        kind: str,
        state: dict[str, Any],
        expected_version: int | None = None,
    ) -> int:
        """Set the student's pending test, or save the child's progress in it; returns the
        new version (1 for a test just set).

        With ``expected_version`` the write happens only if the stored test is at that version
        and of that kind (0: only if there is no pending test yet), so a test withdrawn or
        set again meanwhile is never overwritten; otherwise raises
        :class:`StalePendingTestError` and writes nothing. Raises ``UnknownStudentError`` for an
        unknown student. The engine's snapshot and the events are left alone.
        """
        if kind not in TEST_KINDS:
            raise ValueError(
                f"The 'kind' of a pending test must be one of {list(TEST_KINDS)}. Got {kind!r} "
                "instead."
            )
        if not isinstance(state, dict):
            raise TypeError(
                f"The 'state' of a pending test must be a JSON object (dict). Got {state!r} "
                "instead."
            )
        try:
            state_text = json.dumps(state, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"The pending test state of student {student_id!r} is not JSON-serialisable: {exc}"
            ) from exc
        if expected_version is not None:
            _check_int("expected_version", expected_version, "the pending test", (0, _INT32[1]))
        now = self._now()
        try:
            with Session(self._writer) as session, session.begin():
                if session.get(StudentRow, student_id) is None:
                    raise UnknownStudentError(student_id)
                row = session.get(PendingTestRow, student_id, with_for_update=True)
                stored = 0 if row is None else row.version
                if expected_version is not None and (
                    stored != expected_version or (row is not None and row.kind != kind)
                ):
                    raise StalePendingTestError(student_id, expected_version, stored)
                if row is None:
                    session.add(
                        PendingTestRow(
                            student_id=student_id,
                            kind=kind,
                            state=state_text,
                            version=1,
                            created_at=now,
                            updated_at=now,
                        )
                    )
                    return 1
                row.kind, row.state, row.version, row.updated_at = kind, state_text, stored + 1, now
                return stored + 1
        except IntegrityError as exc:  # a concurrent put set the first test
            raise StalePendingTestError(student_id, expected_version or 0, 1) from exc

    def clear_pending_test(self, student_id: str, *, expected_version: int | None = None) -> bool:
        """Remove the student's pending test; returns whether there was one.

        With ``expected_version`` only a test still at that version is removed (another
        version raises :class:`StalePendingTestError` and is kept).
        """
        if expected_version is not None:
            _check_int("expected_version", expected_version, "the pending test", (1, _INT32[1]))
        with Session(self._writer) as session, session.begin():
            row = session.get(PendingTestRow, student_id, with_for_update=True)
            if row is None:
                return False
            if expected_version is not None and row.version != expected_version:
                raise StalePendingTestError(student_id, expected_version, row.version)
            session.delete(row)
            return True

    def _now(self) -> datetime:
        now = self._clock()
        if now.tzinfo is None or now.utcoffset() is None:
            raise ValueError(
                f"The clock of SqlStore must return timezone-aware datetimes. Got {now!r} instead."
            )
        return now.astimezone(UTC)


# --- validation and conversion ------------------------------------------------------------


def _check_text(
    field: str, value: object, owner: str, *, optional: bool = False, non_empty: bool = False
) -> None:
    """Strings must be storable in every backend: no NUL characters, valid Unicode."""
    if value is None and optional:
        return
    if not isinstance(value, str) or (non_empty and not value):
        kind = "a non-empty string" if non_empty else "a string"
        raise ValueError(f"The {field!r} of {owner} must be {kind}. Got {value!r} instead.")
    if "\x00" in value:
        raise ValueError(
            f"The {field!r} of {owner} must not contain NUL characters. Got {value!r} instead."
        )
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(
            f"The {field!r} of {owner} must be valid Unicode text. Got {value!r} instead."
        ) from None


def _check_int(field: str, value: object, owner: str, bounds: tuple[int, int]) -> None:
    low, high = bounds
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(
            f"The {field!r} of {owner} must be an integer in {low}..{high}. Got {value!r} instead."
        )


def _is_finite_number(value: object) -> bool:
    """An int or float (not a bool) that is a finite double: what a Double column can hold."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an int beyond the range of doubles
        return False


def _check_score(field: str, value: object, owner: str) -> None:
    if value is None:
        return
    if not _is_finite_number(value):
        raise ValueError(
            f"The {field!r} of {owner} must be a finite number or None. Got {value!r} instead."
        )


def _check_student(student: StudentRecord) -> None:
    owner = f"student {student.student_id!r}"
    _check_text("student_id", student.student_id, "a student", non_empty=True)
    _check_text("join_code", student.join_code, owner, optional=True)
    _check_score("pretest_score", student.pretest_score, owner)
    _check_score("posttest_score", student.posttest_score, owner)


def _check_join_code_free(session: Session, student: StudentRecord) -> None:
    if student.join_code is None:
        return
    holder = session.scalar(
        select(StudentRow.id).where(
            StudentRow.join_code == student.join_code, StudentRow.id != student.student_id
        )
    )
    if holder is not None:
        raise ValueError(
            f"The join code {student.join_code!r} is already used by student {holder!r}."
        )


def _student_columns(student: StudentRecord) -> dict[str, Any]:
    return {
        "join_code": student.join_code,
        "condition": student.condition,
        "pretest_level": student.pretest_level,
        "difficulty_group": student.difficulty_group,
        "pretest_score": None if student.pretest_score is None else float(student.pretest_score),
        "posttest_score": None if student.posttest_score is None else float(student.posttest_score),
    }


def _student_record(row: StudentRow) -> StudentRecord:
    return StudentRecord(
        student_id=row.id,
        condition=row.condition,  # type: ignore[arg-type]  # the table's CHECK keeps it a Condition
        pretest_level=row.pretest_level,
        difficulty_group=row.difficulty_group,  # type: ignore[arg-type]
        pretest_score=row.pretest_score,
        posttest_score=row.posttest_score,
        join_code=row.join_code,
    )


def _researcher_record(row: ResearcherRow) -> ResearcherRecord:
    disabled = None if row.disabled_at is None else _as_utc(row.disabled_at)
    return ResearcherRecord(
        row.id, row.username, row.password_hash, _as_utc(row.created_at), disabled
    )


def _researcher_row(session: Session, username: str) -> ResearcherRow:
    row = session.scalars(
        select(ResearcherRow).where(ResearcherRow.username == username).with_for_update()
    ).first()
    if row is None:
        raise KeyError(f"There is no researcher account {username!r}.")
    return row


def _end_sessions_of(session: Session, researcher_id: int) -> int:
    result = session.execute(
        delete(LoginSessionRow).where(LoginSessionRow.researcher_id == researcher_id)
    )
    return cast(CursorResult[Any], result).rowcount


def _login_session_record(row: LoginSessionRow, username: str) -> LoginSessionRecord:
    return LoginSessionRecord(
        id=row.id,
        username=username,
        csrf_token=row.csrf_token,
        client=row.client,
        user_agent=row.user_agent,
        created_at=_as_utc(row.created_at),
        last_seen_at=_as_utc(row.last_seen_at),
        expires_at=_as_utc(row.expires_at),
    )


def _fit_record(row: FitRow) -> FitRecord:
    return FitRecord(
        row.id,
        _as_utc(row.created_at),
        row.requested_by,
        row.start_policy_id,
        row.params,
        json.loads(row.report),
    )


def _policy_record(row: PolicyRow) -> PolicyRecord:
    return PolicyRecord(
        row.id, _as_utc(row.created_at), row.label, row.params, json.loads(row.policy), row.fit_id
    )


def _switch_record(row: PolicySwitchRow) -> PolicySwitchRecord:
    return PolicySwitchRecord(
        row.id, _as_utc(row.switched_at), row.researcher, row.from_policy_id, row.to_policy_id
    )


def _pending_test_record(row: PendingTestRow) -> PendingTestRecord:
    return PendingTestRecord(
        row.student_id,
        row.kind,
        json.loads(row.state),
        row.version,
        _as_utc(row.created_at),
        _as_utc(row.updated_at),
    )


def _as_utc(moment: datetime) -> datetime:
    """SQLite hands datetimes back without their zone; they were stored in UTC."""
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)


def _event_columns(index: int, event: Event) -> dict[str, Any]:
    """The ``events`` row of the commit's ``index``-th event, validated."""
    owner = f"event {index} of the commit"
    try:
        kind = EventType(event.type)
    except ValueError:
        kinds = [str(kind) for kind in EventType]
        raise ValueError(
            f"The 'type' of {owner} must be one of {kinds}. Got {event.type!r} instead."
        ) from None
    owner = f"event {index} ({kind}) of the commit"
    _check_text("student_id", event.student_id, owner)
    _check_text("condition", event.condition, owner)
    _check_text("problem_id", event.problem_id, owner, optional=True)
    _check_int("session_number", event.session_number, owner, _INT32)
    _check_int("timestamp_ms", event.timestamp_ms, owner, _INT64)
    try:
        data = json.dumps(event.data)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"The 'data' of {owner} is not JSON-serialisable: {exc}") from exc
    if kind in _ATTEMPT_TYPES and event.data.get("seconds") is not None:
        seconds = event.data["seconds"]
        if not _is_finite_number(seconds):
            raise ValueError(
                f"The 'seconds' of {owner} must be a finite number. Got {seconds!r} instead."
            )
    return {
        "student_id": event.student_id,
        "condition": event.condition,
        "session_number": event.session_number,
        "timestamp_ms": event.timestamp_ms,
        "problem_id": event.problem_id,
        "type": str(kind),
        "data": data,
    }


def _event(row: EventRow) -> Event:
    return Event(
        student_id=row.student_id,
        condition=row.condition,
        session_number=row.session_number,
        timestamp_ms=row.timestamp_ms,
        type=EventType(row.type),
        problem_id=row.problem_id,
        data=json.loads(row.data),
    )


# --- the parts of a commit ----------------------------------------------------------------


def _write_state(
    session: Session, student_id: str, state_text: str, now: datetime, expected_version: int | None
) -> None:
    """Replace the snapshot and bump its version; the row stays locked until the commit."""
    where = [StudentStateRow.student_id == student_id]
    if expected_version is not None:
        where.append(StudentStateRow.version == expected_version)
    replaced = _rows_matched(
        session,
        update(StudentStateRow)
        .where(*where)
        .values(state=state_text, version=StudentStateRow.version + 1, updated_at=now),
    )
    if replaced:
        return
    stored = session.scalar(
        select(StudentStateRow.version).where(StudentStateRow.student_id == student_id)
    )
    if stored is None or expected_version is None:
        raise UnknownStudentError(student_id)
    raise StaleStateError(student_id, expected_version, stored)


def _check_event_students(session: Session, student_id: str, events: Sequence[Event]) -> None:
    others = {event.student_id for event in events} - {student_id}
    if not others:
        return
    known = set(session.scalars(select(StudentRow.id).where(StudentRow.id.in_(others))))
    missing = sorted(others - known)
    if missing:
        raise UnknownStudentError(
            f"events in the commit for student {student_id!r} name unknown students {missing}"
        )


def _write_derived_rows(
    session: Session, events: Sequence[Event], event_rows: list[dict[str, Any]]
) -> None:
    """Sessions, beliefs and attempt times from the commit's events, in their order."""
    next_seq: dict[tuple[type, str], int] = {}

    def take_seq(table: type[BeliefRow | AttemptTimeRow], student_id: str) -> int:
        key = (table, student_id)
        if key not in next_seq:
            last = session.scalar(select(func.max(table.seq)).where(table.student_id == student_id))
            next_seq[key] = 0 if last is None else last + 1
        next_seq[key] += 1
        return next_seq[key] - 1

    beliefs: list[dict[str, Any]] = []
    attempts: list[dict[str, Any]] = []
    for event, row in zip(events, event_rows, strict=True):
        kind = row["type"]
        if kind == EventType.SESSION_START:
            _start_session(session, event)
        elif kind == EventType.SESSION_END:
            _end_session(session, event)
        elif kind == EventType.OBSERVATION and event.data.get("belief") is not None:
            beliefs.append(
                {
                    "student_id": event.student_id,
                    "seq": take_seq(BeliefRow, event.student_id),
                    "session_number": event.session_number,
                    "timestamp_ms": event.timestamp_ms,
                    "belief": json.dumps(event.data["belief"]),
                }
            )
        elif kind in _ATTEMPT_TYPES and event.data.get("seconds") is not None:
            attempts.append(
                {
                    "student_id": event.student_id,
                    "seq": take_seq(AttemptTimeRow, event.student_id),
                    "session_number": event.session_number,
                    "seconds": float(event.data["seconds"]),
                }
            )
    if beliefs:
        session.execute(insert(BeliefRow), beliefs)
    if attempts:
        session.execute(insert(AttemptTimeRow), attempts)


def _rows_matched(session: Session, statement: Update) -> int:
    """Run an UPDATE; how many rows its WHERE matched (no RETURNING: works on older SQLite)."""
    result = session.execute(statement.execution_options(synchronize_session=False))
    return cast(CursorResult[Any], result).rowcount


def _session_where(event: Event) -> tuple[Any, ...]:
    return (
        SessionRow.student_id == event.student_id,
        SessionRow.session_number == event.session_number,
    )


def _start_session(session: Session, event: Event) -> None:
    """A new session gets a row; starting a session again (resuming it) reopens the row and
    keeps the first start time."""
    reopened = _rows_matched(
        session, update(SessionRow).where(*_session_where(event)).values(ended_ms=None)
    )
    if not reopened:
        policy = event.data.get("policy")
        session.execute(
            insert(SessionRow).values(
                student_id=event.student_id,
                session_number=event.session_number,
                started_ms=event.timestamp_ms,
                ended_ms=None,
                policy_id=policy if isinstance(policy, str) else None,
            )
        )


def _end_session(session: Session, event: Event) -> None:
    """Close the session's row; an end without a start is kept in the event log only."""
    _rows_matched(
        session,
        update(SessionRow).where(*_session_where(event)).values(ended_ms=event.timestamp_ms),
    )
