"""What the session engine needs from persistence, and an in-memory implementation.

The engine keeps one JSON-compatible snapshot per student (belief carried between sessions,
attempt times, progress, and the session in progress if any) and appends events. Both are
written together by :meth:`TutorStore.commit`, so a store that commits atomically loses
nothing on a crash: the engine calls it before it answers an attempt.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

from atpomdp.tutoring.events import Event
from atpomdp.tutoring.vocabulary import CONDITIONS, DIFFICULTY_GROUPS, Condition, DifficultyGroup


@dataclass(frozen=True)
class StudentRecord:
    """A student as set up for a study (pseudonymous: no names needed)."""

    student_id: str
    condition: Condition = "pomdp"
    pretest_level: int = 0
    difficulty_group: DifficultyGroup = "easy"
    pretest_score: float | None = None
    posttest_score: float | None = None
    join_code: str | None = None

    def __post_init__(self) -> None:
        if not self.student_id:
            raise ValueError("student_id must be non-empty")
        if self.condition not in CONDITIONS:
            raise ValueError(f"condition must be 'pomdp' or 'fixed'; got {self.condition!r}")
        if self.difficulty_group not in DIFFICULTY_GROUPS:
            raise ValueError(
                f"difficulty_group must be 'easy' or 'hard'; got {self.difficulty_group!r}"
            )
        if not 0 <= self.pretest_level <= 3:
            raise ValueError(f"pretest_level must be in 0..3; got {self.pretest_level}")


class UnknownStudentError(KeyError):
    pass


class TutorStore(Protocol):
    def add_student(self, student: StudentRecord) -> None: ...

    def get_student(self, student_id: str) -> StudentRecord | None: ...

    def update_student(self, student: StudentRecord) -> None: ...

    def load_state(self, student_id: str) -> dict[str, Any] | None:
        """The snapshot last committed for this student, or ``None``."""
        ...

    def commit(
        self, student_id: str, state: dict[str, Any] | None, events: Sequence[Event]
    ) -> None:
        """Atomically replace the student's snapshot (``None`` before any session) and append the
        events."""
        ...

    def events(self, student_id: str | None = None) -> list[Event]:
        """Events in the order they were committed, for one student or all."""
        ...


class InMemoryStore:
    """A :class:`TutorStore` in memory, for tests and simulation. Snapshots go through JSON so
    that what comes back is exactly what a database would return; events are kept as given
    (they are immutable by convention: nothing changes an event once it is logged)."""

    def __init__(self) -> None:
        self._students: dict[str, StudentRecord] = {}
        self._states: dict[str, str] = {}
        self._events: list[Event] = []

    def add_student(self, student: StudentRecord) -> None:
        if student.student_id in self._students:
            raise ValueError(f"student {student.student_id!r} already exists")
        self._students[student.student_id] = student

    def get_student(self, student_id: str) -> StudentRecord | None:
        return self._students.get(student_id)

    def update_student(self, student: StudentRecord) -> None:
        if student.student_id not in self._students:
            raise UnknownStudentError(student.student_id)
        self._students[student.student_id] = replace(student)

    def load_state(self, student_id: str) -> dict[str, Any] | None:
        text = self._states.get(student_id)
        return None if text is None else json.loads(text)

    def commit(
        self, student_id: str, state: dict[str, Any] | None, events: Sequence[Event]
    ) -> None:
        if student_id not in self._students:
            raise UnknownStudentError(student_id)
        self._states[student_id] = json.dumps(state)
        self._events.extend(events)

    def events(self, student_id: str | None = None) -> list[Event]:
        return [e for e in self._events if student_id is None or e.student_id == student_id]
