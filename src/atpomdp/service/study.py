"""The study's rules about students: creating them (join codes, balanced randomisation), when a
pretest or posttest may be entered or set for the tablet, and recording a result.

Each rule is written here once; the dashboard, the tablet and the hub call it. Every write is
one transaction of :class:`~atpomdp.storage.SqlStore` (a student with the pretest event entered
with them; a score with its PRETEST/POSTTEST event and the removal of the pending tablet test).

Randomisation is concealed by default: the tie-breaks of the balanced randomisation come from
the operating system's cryptographic random source, so the next allocation cannot be predicted
from the code or from earlier allocations. A seed is used only when a researcher asks for a
reproducible allocation (setting ``randomisation_seed``); the seed is then recorded with the
study (``study_settings``), and a server started later with a different seed is refused.
"""

from __future__ import annotations

import secrets
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, cast

import numpy as np

from atpomdp.storage import SqlStore, StudentActivity
from atpomdp.storage.repository import PendingTestRecord, StalePendingTestError
from atpomdp.tutoring.assessment import (
    TEST_KINDS,
    TestKind,
    TestRun,
    TestScore,
    knowledge_level_for_score,
)
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.session import Clock
from atpomdp.tutoring.store import StudentRecord, UnknownStudentError
from atpomdp.tutoring.vocabulary import CONDITIONS, DIFFICULTY_GROUPS, Condition, DifficultyGroup

ConditionChoice = Literal["balanced", "pomdp", "fixed"]
#: Demo students are marked by this id prefix, so exports and the dashboard leave them out.
DEMO_PREFIX = "demo-"
#: Letters and digits a child cannot confuse (no 0/O, 1/I/L).
JOIN_CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
JOIN_CODE_LENGTH = 6
GENERATED_ID_LENGTH = 6
#: Draws of a fresh id and join code before giving up (each is taken with odds of about
#: students / 31**6, so a second draw is already rare).
CODE_DRAWS = 20
#: The study setting recording how balanced allocations are made: ``{"method": "concealed"}``
#: or ``{"method": "seeded", "seed": N}``, written by the first balanced allocation.
ALLOCATION = "allocation"
#: The event logged for each kind of test.
TEST_EVENTS: dict[TestKind, EventType] = {
    "pretest": EventType.PRETEST,
    "posttest": EventType.POSTTEST,
}


class StudyRuleError(ValueError):
    """The study's rules refuse the request; the message says why, for the researcher."""


class SeedMismatchError(StudyRuleError):
    """The study's allocation was recorded under another seed (or concealed)."""


def describe_allocation(recorded: dict[str, Any]) -> str:
    """A recorded allocation in words."""
    if recorded.get("method") == "seeded":
        return f"reproducibly from the seed {recorded.get('seed')}"
    return "concealed (from the cryptographic random source)"


def is_demo(student_id: str) -> bool:
    return student_id.startswith(DEMO_PREFIX)


def random_code(length: int = JOIN_CODE_LENGTH) -> str:
    """A code of letters and digits children do not confuse, from the operating system's
    secure randomness: a join code lets a tablet act for a child, so it must not be guessable
    from earlier ones."""
    return "".join(secrets.choice(JOIN_CODE_ALPHABET) for _ in range(length))


def balanced_condition(
    students: Sequence[StudentRecord], group: str, seed: int | None = None
) -> Condition:
    """The condition for the next student of ``group``: balanced randomisation in blocks of two.

    Within each difficulty group the condition with fewer students so far comes next; when
    both have as many, one is drawn: from the cryptographic random source (``seed`` ``None``:
    concealed), or from a generator seeded with (seed, group, number of students in the group),
    reproducible from the seed. So the conditions stay within one student of each other in
    every group, and conditions set by hand count toward the balance. ``students`` are the
    study's students so far (demo students left out).
    """
    if group not in DIFFICULTY_GROUPS:
        raise ValueError(f"The difficulty group must be 'easy' or 'hard'. Got {group!r} instead.")
    counts = Counter(s.condition for s in students if s.difficulty_group == group)
    pomdp, fixed = counts["pomdp"], counts["fixed"]
    if pomdp != fixed:
        return "pomdp" if pomdp < fixed else "fixed"
    if seed is None:
        return CONDITIONS[secrets.randbelow(len(CONDITIONS))]
    group_index = DIFFICULTY_GROUPS.index(cast(DifficultyGroup, group))
    rng = np.random.default_rng([seed, group_index, pomdp + fixed])
    return CONDITIONS[int(rng.integers(len(CONDITIONS)))]


@dataclass(frozen=True)
class TestResult:
    """A test result to record: the overall score in [0, 1] and the event's data (the points
    of each question and the score, or just the score)."""

    score: float
    data: dict[str, Any]

    @classmethod
    def from_score(cls, score: TestScore) -> TestResult:
        return cls(score.score, score.to_dict())


@dataclass(frozen=True)
class StudentProgress:
    """A study student with what they have done, for the overview table."""

    record: StudentRecord
    sessions_done: int
    open_session: int | None
    attempts: int
    right: int


def _add_with_fresh_codes(
    store: SqlStore,
    make: Callable[[str], StudentRecord],
    events: Callable[[StudentRecord], list[Event]] = lambda _: [],
) -> StudentRecord:
    """Add the student ``make(join_code)`` returns, drawing again while the id (when drawn)
    or the join code is taken."""
    for _ in range(CODE_DRAWS):
        record = make(random_code())
        try:
            store.add_student(record, events=events(record))
            return record
        except ValueError:
            continue
    raise RuntimeError(
        f"Could not draw an unused student code and join code in {CODE_DRAWS} tries."
    )


class StudyService:
    """The study's students, through one store.

    ``allocation_seed`` ``None``: concealed randomisation; an int: reproducible, recorded with
    the study. Creating students is serialised (the balance counts the students so far).
    """

    def __init__(
        self, store: SqlStore, clock: Clock, *, allocation_seed: int | None = None
    ) -> None:
        self.store = store
        self.clock = clock
        self.allocation_seed = allocation_seed
        self._create_lock = threading.Lock()

    # --- reading -------------------------------------------------------------------------

    def students(self) -> list[StudentRecord]:
        """Every student but the demo ones, by id."""
        return [s for s in self.store.list_students() if not is_demo(s.student_id)]

    def summaries(self) -> list[StudentProgress]:
        activity = self.store.student_activity()
        none = StudentActivity(0, None, 0, 0)
        return [
            StudentProgress(record, **vars(activity.get(record.student_id, none)))
            for record in self.students()
        ]

    def student(self, student_id: str) -> StudentRecord | None:
        return self.store.get_student(student_id) if len(student_id) <= 64 else None

    def study_events(self) -> list[Event]:
        """The event log without the demo students' events."""
        return [e for e in self.store.events() if not is_demo(e.student_id)]

    # --- creating students -----------------------------------------------------------------

    def create_student(
        self,
        *,
        group: DifficultyGroup,
        condition: ConditionChoice = "balanced",
        student_id: str | None = None,
        pretest: TestResult | None = None,
    ) -> StudentRecord:
        """Add a study student with a fresh join code (and a generated id unless one is given),
        and the PRETEST event of a pretest entered with them, in one transaction.

        ``condition`` ``"balanced"``: :func:`balanced_condition`. ``StudyRuleError`` if the
        given id is taken or is a demo id.
        """
        if student_id is not None and is_demo(student_id):
            raise StudyRuleError(
                f"A student code must not start with {DEMO_PREFIX!r} (kept for demo sessions)."
            )
        level = 0 if pretest is None else knowledge_level_for_score(pretest.score)
        taken = (
            f"The student code {student_id!r} is already taken; choose another or leave it empty."
        )
        with self._create_lock:
            chosen: Condition = self._balanced(group) if condition == "balanced" else condition
            if student_id is not None and self.store.get_student(student_id) is not None:
                raise StudyRuleError(taken)

            def make(join_code: str) -> StudentRecord:
                return StudentRecord(
                    student_id=student_id or "S" + random_code(GENERATED_ID_LENGTH),
                    condition=chosen,
                    pretest_level=level,
                    difficulty_group=group,
                    pretest_score=None if pretest is None else pretest.score,
                    join_code=join_code,
                )

            def events(record: StudentRecord) -> list[Event]:
                if pretest is None:
                    return []
                return [self._test_event(record, "pretest", 0, pretest)]

            try:
                return _add_with_fresh_codes(self.store, make, events)
            except RuntimeError:
                if student_id is not None and self.store.get_student(student_id) is not None:
                    raise StudyRuleError(taken) from None
                raise

    def create_students(
        self, count: int, *, group: DifficultyGroup, condition: ConditionChoice = "balanced"
    ) -> list[StudentRecord]:
        return [self.create_student(group=group, condition=condition) for _ in range(count)]

    def create_demo_student(self) -> StudentRecord:
        """A throw-away student for the start page's demo (left out of the study)."""
        return _add_with_fresh_codes(
            self.store,
            lambda join_code: StudentRecord(
                student_id=DEMO_PREFIX + secrets.token_hex(6),
                condition="pomdp",
                pretest_level=1,
                difficulty_group="easy",
                join_code=join_code,
            ),
        )

    def _balanced(self, group: DifficultyGroup) -> Condition:
        """The next balanced condition, after checking that this server allocates the way the
        study's first balanced allocation was recorded (concealed, or from the same seed)."""
        seed = self.allocation_seed
        wanted = {"method": "concealed"} if seed is None else {"method": "seeded", "seed": seed}
        recorded = self.store.record_study_setting(ALLOCATION, wanted)
        if recorded != wanted:
            raise SeedMismatchError(
                f"This study's conditions were allocated {describe_allocation(recorded)}, but this "
                f"server allocates {describe_allocation(wanted)}. Start the server with the "
                "study's randomisation setting, or use a new database for a new study."
            )
        return balanced_condition(self.students(), group, seed)

    def recorded_allocation(self) -> str | None:
        """How the study's balanced allocations are made, as recorded (``None``: none yet)."""
        recorded = self.store.study_setting(ALLOCATION)
        return None if recorded is None else describe_allocation(recorded)

    # --- tests -------------------------------------------------------------------------------

    def test_refusal(self, student: StudentRecord, kind: TestKind) -> str | None:
        """Why the ``kind`` test cannot be entered, or set for the tablet, now (``None``: it can).

        The pretest comes before the first session (whose belief starts from its level); the
        posttest once the student has had a session and none is in progress; one of each per
        student, and not while a test is waiting on the student's tablet.
        """
        pending = self.store.get_pending_test(student.student_id)
        if pending is not None:
            return (
                f"A {pending.kind} is already waiting on the student's tablet; withdraw it first "
                "to enter a score or set another test."
            )
        sessions = self.store.sessions(student.student_id)
        if kind == "pretest":
            if student.pretest_score is not None:
                return "The pretest has already been recorded; a student has one pretest."
            if sessions:
                return (
                    "The pretest can only be entered or taken before the first session: that "
                    "session's belief has already started from the level set earlier."
                )
            return None
        if student.posttest_score is not None:
            return "The posttest has already been recorded; a student has one posttest."
        if not sessions or any(s.ended_ms is None for s in sessions):
            return (
                "The posttest can be entered or taken once the student has had a session and "
                "none is in progress."
            )
        return None

    def enter_test(self, student_id: str, kind: TestKind, result: TestResult) -> StudentRecord:
        """Record a score a researcher entered, if the rules allow it now."""
        student = self._student_or_raise(student_id)
        reason = self.test_refusal(student, _checked_kind(kind))
        if reason is not None:
            raise StudyRuleError(reason)
        return self._record(student, kind, result, clear_pending_test=False)

    def record_tablet_result(
        self, student_id: str, kind: TestKind, score: TestScore
    ) -> StudentRecord:
        """Record a test the child finished on the tablet and remove it from the pending tests.

        Safe to call again after a crash: a score already saved is kept and the event is not
        logged twice."""
        student = self._student_or_raise(student_id)
        return self._record(student, kind, TestResult.from_score(score), clear_pending_test=True)

    def set_tablet_test(self, student_id: str, kind: TestKind) -> PendingTestRecord:
        """Set ``kind`` for the student to take on the tablet; ``StudyRuleError`` with the
        reason when the rules refuse it (nothing is written then)."""
        student = self._student_or_raise(student_id)
        checked = _checked_kind(kind)
        reason = self.test_refusal(student, checked)
        if reason is not None:
            raise StudyRuleError(reason)
        try:
            self.store.put_pending_test(
                student_id, kind=checked, state=TestRun(checked).to_state(), expected_version=0
            )
        except StalePendingTestError:
            raise StudyRuleError(
                "Another test was set for this student at the same moment; reload the page."
            ) from None
        record = self.store.get_pending_test(student_id)
        if record is None:  # withdrawn in between
            raise StudyRuleError("The test was withdrawn at the same moment; reload the page.")
        return record

    def withdraw_tablet_test(self, student_id: str) -> None:
        """Withdraw the test waiting on the child's tablet (with the answers given so far)."""
        self._student_or_raise(student_id)
        if not self.store.clear_pending_test(student_id):
            raise StudyRuleError("No test is waiting on this student's tablet.")

    def _record(
        self,
        student: StudentRecord,
        kind: TestKind,
        result: TestResult,
        *,
        clear_pending_test: bool,
    ) -> StudentRecord:
        if kind == "pretest":
            number = 0
            if student.pretest_score is None:
                level = knowledge_level_for_score(result.score)
                student = replace(student, pretest_score=result.score, pretest_level=level)
        else:
            sessions = self.store.sessions(student.student_id)
            number = max((s.session_number for s in sessions), default=0) + 1
            if student.posttest_score is None:
                student = replace(student, posttest_score=result.score)
        event = self._test_event(student, kind, number, result)
        self.store.record_test_result(student, event, clear_pending_test=clear_pending_test)
        return student

    def _test_event(
        self, student: StudentRecord, kind: TestKind, number: int, result: TestResult
    ) -> Event:
        return Event(
            student.student_id,
            student.condition,
            number,
            self.clock.now_ms(),
            TEST_EVENTS[kind],
            None,
            result.data,
        )

    def _student_or_raise(self, student_id: str) -> StudentRecord:
        student = self.student(student_id)
        if student is None:
            raise UnknownStudentError(student_id)
        return student


def _checked_kind(kind: object) -> TestKind:
    if kind not in TEST_KINDS:
        raise StudyRuleError(f"The test must be 'pretest' or 'posttest'. Got {kind!r} instead.")
    return kind
