"""The paper's analysis of a study, from its event log: tidy tables and tests.

Works the same on a simulated study and on a real one: the input is the engine's event log
(:class:`~atpomdp.tutoring.events.Event`), read from an exported file or from the database.
:func:`analyze_events` returns a :class:`StudyAnalysis` whose tables are lists of one-row
dataclasses (one per student, per student x session x action, per arm x action...), and whose
tests are :mod:`atpomdp.study.stats` results, or :class:`~atpomdp.study.stats.NotComputed`
with the reason when the data cannot support a test.

What is read from the log:
- pre/post scores: ``pretest`` / ``posttest`` events (``data["score"]``, or the score of
  ``data["accuracy"]`` and ``data["strategy"]``);
- help actions: ``help_started`` events (``data["action"]``); for a student with none, the
  ``decision`` events instead (an older or reduced log);
- policy disagreement: ``decision`` events, ``data["action"]`` against
  ``data["alternative_action"]`` (what the other condition's policy would have chosen);
- attempts: ``attempt_right`` / ``attempt_wrong`` (``data["seconds"]``).

The analysis sample follows the paper: a student with a perfect pretest is excluded from the
whole analysis (nlg is undefined for them); the report says how many. A student without a
pretest or a posttest stays in the action analyses but not in the score analyses.

Between-arm differences are ``fixed - pomdp`` and paired ones ``pretest - posttest``, which
gives the paper's signs.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import Any, TypeVar, overload

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from atpomdp.study.stats import (
    ChiSquareResult,
    NotComputed,
    PowerResult,
    StatsError,
    TTestResult,
    chi_square_independence,
    describe,
    independent_ttest,
    n_per_arm_for_power,
    paired_ttest,
)
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import TestScore, normalized_learning_gain
from atpomdp.tutoring.event_table import (
    OTHER_INFO,
    conform,
    events_to_table,
    labels,
    read_log,
    table_to_events,
)
from atpomdp.tutoring.events import Event, EventLogError, EventType

POMDP = "pomdp"
FIXED = "fixed"
#: Arms in the order the paper compares them (fixed first, so a POMDP advantage is t < 0).
ARM_ORDER = (FIXED, POMDP)
#: Help action labels in the model's action order.
ACTIONS: tuple[str, ...] = tuple(action.label for action in HelpAction)
#: The ``action`` of an :class:`ActionRate` row that totals every help action.
ALL_ACTIONS = "all"
PERFECT_PRETEST = "perfect pretest"

R = TypeVar("R")


class AnalysisError(ValueError):
    """The event log cannot be analysed as it is (the message names the student and event)."""


# --------------------------------------------------------------------------- tables


class Rows(Sequence[R]):
    """A table kept as columns (one array per field of the row type ``R``), read as rows.

    The large per-student tables of a big study (student x session x action, student x action)
    stay as arrays; a row is built only when asked for. A NaN in a float column is a ``None``
    field. Two tables are equal when their rows are.
    """

    def __init__(self, row_type: type[R], columns: dict[str, np.ndarray]) -> None:
        names = [f.name for f in fields(row_type)]  # type: ignore[arg-type]
        if list(columns) != names:
            raise ValueError(
                f"The columns of a {row_type.__name__} table must be {names}. Got {list(columns)} "
                "instead."
            )
        self.row_type = row_type
        self.columns = columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values())))

    @overload
    def __getitem__(self, index: int) -> R: ...

    @overload
    def __getitem__(self, index: slice) -> list[R]: ...

    def __getitem__(self, index: int | slice) -> R | list[R]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        return self.row_type(
            **{name: _plain(column[index]) for name, column in self.columns.items()}
        )

    def plain_columns(self) -> dict[str, list[Any]]:
        """Each column as a list of plain Python values (``None`` for NaN)."""
        return {name: [_plain(v) for v in column.tolist()] for name, column in self.columns.items()}

    def __iter__(self) -> Iterator[R]:
        columns = self.plain_columns()
        names = list(columns)
        for values in zip(*columns.values(), strict=True):
            yield self.row_type(**dict(zip(names, values, strict=True)))

    def where(self, name: str, value: Any) -> list[R]:
        """The rows whose column ``name`` equals ``value``."""
        return [self[i] for i in np.flatnonzero(self.columns[name] == value).tolist()]

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Rows):
            return self.row_type is other.row_type and list(self) == list(other)
        return isinstance(other, list) and list(self) == other

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Rows({self.row_type.__name__}, {len(self)} rows)"


def _plain(value: Any) -> Any:
    """A column value as a plain Python value (NaN: ``None``)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


@dataclass(frozen=True)
class StudentMeasures:
    """One student: scores, attempts and help.

    pretest, posttest: test scores in [0, 1], ``None`` when not logged. nlg: (post - pre) /
    (1 - pre), ``None`` without both scores or with a perfect pretest. excluded: why the
    student is outside the analysis sample (``"perfect pretest"``), or ``None``. sessions: the
    number of tutoring sessions logged. attempt_accuracy: right / attempts (``None`` without
    attempts). attempts_per_session, right_per_session: means over the sessions.
    mean_seconds, sd_seconds: of the attempt times (sd ``None`` below 2 attempts).
    help_actions: help actions received (no-action included, as in the paper).
    """

    student_id: str
    condition: str
    pretest: float | None
    posttest: float | None
    nlg: float | None
    excluded: str | None
    sessions: int
    attempts: int
    attempts_right: int
    attempt_accuracy: float | None
    attempts_per_session: float | None
    right_per_session: float | None
    mean_seconds: float | None
    sd_seconds: float | None
    help_actions: int


@dataclass(frozen=True)
class HelpCount:
    """How often one student received one help action in one session (zeros included)."""

    student_id: str
    condition: str
    session_number: int
    action: str
    count: int


@dataclass(frozen=True)
class ActionRate:
    """Figure 3a: help actions of one kind per student per session, in one arm.

    action: a help label, or ``"all"`` for every help action. students: students with at
    least one session. total: actions given in the arm. mean, sd, sem: over students of
    (the student's count / the student's sessions); sd and sem ``None`` below 2 students.
    """

    condition: str
    action: str
    students: int
    total: int
    mean: float
    sd: float | None
    sem: float | None


@dataclass(frozen=True)
class ScoreSummary:
    """Figures 3b and 3c: one measure (``pretest``, ``posttest`` or ``nlg``) in one arm."""

    condition: str
    measure: str
    n: int
    mean: float
    sd: float | None
    sem: float | None


@dataclass(frozen=True)
class Comparison:
    """One t-test of the study.

    measure: ``test score`` (paired, pretest vs posttest), ``pretest``, ``help actions``
    (total per student) or ``nlg``. a, b: the two samples (arms, or ``pretest`` and
    ``posttest``); the test is about a - b. within: the arm of a paired test, ``None`` for a
    between-arm test. kind: ``paired``, ``student`` or ``welch``.
    """

    measure: str
    a: str
    b: str
    within: str | None
    kind: str
    result: TTestResult | NotComputed


@dataclass(frozen=True)
class PolicyAgreement:
    """How often an arm's decisions differ from what the other condition's policy would have
    chosen (``decision`` events: action != alternative_action)."""

    condition: str
    decisions: int
    differing: int
    share_differing: float | None


@dataclass(frozen=True)
class CaseAction:
    """Case summary of one student x one help action (like the paper's case studies).

    received: times given. alternative: times the other condition's policy would have chosen
    it at the same decisions (from ``decision`` events; for a POMDP-arm student, what the
    fixed policy would have given). next_attempts, next_right: the attempts right after this
    help in the same session, and how many were right; next_accuracy = next_right /
    next_attempts (``None`` if there was none). mean_seconds_before: mean time of the attempt
    just before this help in the same session (``None`` if none; e.g. fast guesses before
    breaks).
    """

    student_id: str
    condition: str
    action: str
    received: int
    alternative: int
    next_attempts: int
    next_right: int
    next_accuracy: float | None
    mean_seconds_before: float | None


@dataclass(frozen=True)
class StudyAnalysis:
    """Everything the report shows, as tidy tables and test results.

    conditions: the arms in the log, fixed and pomdp first. arms: the two arms compared by
    the between-arm tests (``None`` unless there are exactly two). students: every student,
    with ``excluded`` set for those outside the sample. help_counts, action_rates,
    score_summaries: the sample only. comparisons: the t-tests. action_distribution:
    chi-square of help-action counts, arm x action, N = students in the sample.
    alternative_distribution: POMDP-arm actions received vs what the fixed policy would have
    chosen at the same decisions, N = POMDP-arm students. policy_agreement: one row per arm.
    cases: student x action. power: children per arm for the observed nlg effect (Cohen's d
    of the Student test) at alpha .05 and power .8. notes: what was excluded or missing.
    """

    conditions: tuple[str, ...]
    arms: tuple[str, str] | None
    students: list[StudentMeasures]
    help_counts: Rows[HelpCount]
    action_rates: list[ActionRate]
    score_summaries: list[ScoreSummary]
    comparisons: list[Comparison]
    action_distribution: ChiSquareResult | NotComputed
    alternative_distribution: ChiSquareResult | NotComputed
    policy_agreement: list[PolicyAgreement]
    cases: Rows[CaseAction]
    power: PowerResult | NotComputed
    notes: list[str] = field(default_factory=list)

    @property
    def sample(self) -> list[StudentMeasures]:
        """Students in the analysis sample."""
        return [s for s in self.students if s.excluded is None]

    def comparison(self, measure: str, kind: str, within: str | None = None) -> Comparison:
        """The comparison of ``measure`` by test ``kind`` (and arm, for a paired test)."""
        for c in self.comparisons:
            if c.measure == measure and c.kind == kind and c.within == within:
                return c
        raise KeyError(
            f"no {kind} comparison of {measure!r}" + (f" within {within!r}" if within else "")
        )

    def excluded_count(self, reason: str = PERFECT_PRETEST) -> int:
        return sum(s.excluded == reason for s in self.students)


# --------------------------------------------------------------------------- reading


def load_log(source: str | Path) -> pa.Table:
    """The event table (:mod:`atpomdp.tutoring.event_table`) of an exported log (``.parquet``,
    ``.csv`` or ``.jsonl``), a directory holding ``events.parquet``, ``events.jsonl`` or
    ``events.csv``, a SQLite file (``.db`` / ``.sqlite`` / ``.sqlite3``) or a database URL
    (``sqlite:///...``, ``postgresql+psycopg://...``)."""
    path = _log_file(source)
    if path is None:
        return events_to_table(_events_from_database(str(source), str(source)))
    if path.suffix.lower() in (".db", ".sqlite", ".sqlite3"):
        from atpomdp.storage import default_sqlite_url

        return events_to_table(_events_from_database(default_sqlite_url(path), str(path)))
    try:
        return read_log(path)
    except EventLogError as exc:
        raise AnalysisError(str(exc)) from None


def load_events(source: str | Path) -> list[Event]:
    """The events of a log, as :func:`load_log` finds it (for small logs and other tools)."""
    return list(table_to_events(load_log(source)))


#: The log files a study directory may hold, in the order they are looked for.
LOG_NAMES = ("events.parquet", "events.jsonl", "events.csv")


def _log_file(source: str | Path) -> Path | None:
    """The file a log source names (``None`` for a database URL), checked to exist."""
    text = str(source)
    if "://" in text:
        return None
    path = Path(source)
    if path.is_dir():
        for name in LOG_NAMES:
            if (path / name).is_file():
                return path / name
        raise AnalysisError(f"The directory {str(path)!r} holds none of {', '.join(LOG_NAMES)}.")
    if not path.is_file():
        raise AnalysisError(f"The event log {str(path)!r} does not exist.")
    if path.suffix.lower() not in (".parquet", ".csv", ".jsonl", ".db", ".sqlite", ".sqlite3"):
        raise AnalysisError(
            "The event log must be a .parquet, .csv or .jsonl file, a directory, a SQLite file "
            "(.db, .sqlite) "
            f"or a database URL. Got {str(path)!r} instead."
        )
    return path


def log_pieces(source: str | Path) -> Iterator[pa.Table]:
    """A log (as :func:`load_log` finds it) in pieces with the columns the analysis reads: a
    Parquet log one row group at a time, read column by column (a large log is never whole in
    memory); anything else in one piece."""
    path = _log_file(source)
    if path is None or path.suffix.lower() != ".parquet":
        yield load_log(source)
        return
    columns = [*READ_COLUMNS, *(f"other_info.{name}" for name in READ_FIELDS)]
    try:
        reader = pq.ParquetFile(
            path, read_dictionary=[f"other_info.{n}" for n in ("action", "alternative_action")]
        )
        for group in range(reader.metadata.num_row_groups):
            yield reader.read_row_group(group, columns=columns)
    except (OSError, pa.ArrowException, KeyError) as exc:
        raise AnalysisError(f"{path}: not a readable Parquet event log: {exc}") from None


def _events_from_database(url: str, shown: str) -> list[Event]:
    from sqlalchemy.exc import SQLAlchemyError

    from atpomdp.storage import SqlStore, make_engine

    engine = make_engine(url)
    try:
        return SqlStore(engine).events()
    except SQLAlchemyError as exc:
        raise AnalysisError(
            f"Could not read events from the database {shown!r}: {exc.__class__.__name__}: {exc}"
        ) from None
    finally:
        engine.dispose()


# --------------------------------------------------------------------------- the log as columns

#: The columns the analysis reads: the event's own, and the fields of ``other_info``.
READ_COLUMNS = ("participant_id", "condition", "session", "type")
READ_FIELDS = ("score", "accuracy", "strategy", "seconds", "action", "alternative_action")
#: Event types by their code in the compact arrays.
EVENT_TYPES = tuple(EventType)
_CODE = {t: i for i, t in enumerate(EVENT_TYPES)}


@dataclass(frozen=True)
class _Log:
    """What the analysis needs from an event log, as arrays over its helps, decisions and
    student-sessions, and over its students (indexed by student code, ``ids``). Helps and
    sessions are in student, then session order; within a session, the log's (commit) order,
    not timestamps, which a wall clock set back mid-session would scramble."""

    ids: list[str]
    condition: np.ndarray  # (students,) the student's condition label
    pretest: np.ndarray  # (students,) score, NaN when not logged
    posttest: np.ndarray
    sessions: np.ndarray  # (students,) tutoring sessions logged
    attempts: np.ndarray  # (students,)
    attempts_right: np.ndarray
    seconds_mean: np.ndarray  # (students,) NaN without attempts
    seconds_sd: np.ndarray  # (students,) NaN below 2 attempts
    help_from_decisions: np.ndarray  # (students,) bool: helps read from decision events
    help_student: np.ndarray  # (helps,) student code of each help action
    help_session: np.ndarray  # (helps,) its session number
    help_action: np.ndarray  # (helps,) action code (index in ACTIONS)
    help_next_correct: np.ndarray  # (helps,) 1 / 0 for the next attempt in the session, -1 none
    help_seconds_before: np.ndarray  # (helps,) the attempt before it in the session, NaN none
    decision_student: np.ndarray  # (decisions,)
    decision_action: np.ndarray  # (decisions,) action code
    decision_alternative: np.ndarray  # (decisions,) the other policy's action code
    session_student: np.ndarray  # (student-sessions,) sorted by student, then session
    session_number: np.ndarray


@dataclass
class _Compact:
    """A log reduced to what the analysis needs: its attempts, decisions and help_started
    events, one small array per column, in the log's order (student: a code into ``ids``,
    session, type code in :data:`EVENT_TYPES`, the attempt's seconds or NaN, the action and
    the other policy's action as an index in :data:`ACTIONS` or -1); the student-sessions
    that have any tutoring event; each student's condition and test scores."""

    ids: list[str] = field(default_factory=list)
    code_of: dict[str, int] = field(default_factory=dict)
    conditions: dict[int, set[str]] = field(default_factory=dict)
    scores: dict[tuple[int, EventType], float] = field(default_factory=dict)
    sessions: list[np.ndarray] = field(
        default_factory=list
    )  # (student << 32 | session + 2**31) keys
    student: list[np.ndarray] = field(default_factory=list)
    session: list[np.ndarray] = field(default_factory=list)
    kind: list[np.ndarray] = field(default_factory=list)
    seconds: list[np.ndarray] = field(default_factory=list)
    action: list[np.ndarray] = field(default_factory=list)
    alternative: list[np.ndarray] = field(default_factory=list)

    def add(self, piece: pa.Table) -> None:
        """Reduce one piece of the log (validated here, so an error can show its event)."""
        missing = [name for name in READ_COLUMNS if name not in piece.column_names]
        if missing:
            raise AnalysisError(f"The event log has no column {', '.join(map(repr, missing))}.")
        if piece.num_rows == 0:
            return
        local, names = labels(piece.column("participant_id"))
        for name in names:
            if name not in self.code_of:
                self.code_of[name] = len(self.ids)
                self.ids.append(name)
        student = np.array([self.code_of[name] for name in names], dtype=np.int32)[local]
        condition, condition_names = labels(piece.column("condition"))
        first = np.full(len(names), -1, dtype=np.int64)  # a condition of each student in the piece
        first[local] = condition
        clash = condition != first[local]
        for i in np.flatnonzero(np.bincount(local[clash], minlength=len(names)) > 0).tolist():
            found = {condition_names[c] for c in np.unique(condition[local == i]).tolist()}
            raise AnalysisError(
                f"Student {names[i]!r} has events in more than one condition: {sorted(found)}."
            )
        for i in np.flatnonzero(first >= 0).tolist():
            self.conditions.setdefault(self.code_of[names[i]], set()).add(condition_names[first[i]])
        type_local, type_names = labels(piece.column("type"))
        unknown = sorted(set(type_names) - {str(t) for t in EventType})
        if unknown:
            raise AnalysisError(f"The event log has unknown event types {unknown}.")
        kind = np.array([_CODE[EventType(name)] for name in type_names], dtype=np.int8)[type_local]
        session = piece.column("session").to_numpy().astype(np.int32)
        fields_ = _fields(piece)

        def is_(*types: EventType) -> np.ndarray:
            return np.isin(kind, [_CODE[t] for t in types])

        def refuse(rows: np.ndarray, what: str, key: str) -> None:
            at = int(np.flatnonzero(rows)[0])
            raise AnalysisError(
                f"The {EVENT_TYPES[kind[at]]} event of student {self.ids[student[at]]!r} (session "
                f"{session[at]}) "
                f"needs {what} in {key!r}. Got {_row_data(piece, at).get(key)!r} instead."
            )

        attempt = is_(EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
        seconds = fields_["seconds"].cast(pa.float64()).fill_null(math.nan).to_numpy()
        bad = attempt & ~(np.isfinite(seconds) & (seconds >= 0))
        if bad.any():
            refuse(bad, "a number of seconds >= 0", "seconds")
        action = _label_codes(fields_["action"], ACTIONS)
        alternative = _label_codes(fields_["alternative_action"], ACTIONS)
        decision, started = is_(EventType.DECISION), is_(EventType.HELP_STARTED)
        choice = f"a help action, one of {', '.join(ACTIONS)},"
        for rows, key in (
            ((decision | started) & (action < 0), "action"),
            (decision & (alternative < 0), "alternative_action"),
        ):
            if rows.any():
                refuse(rows, choice, key)
        self._add_tests(piece, fields_, student, kind)
        tutoring = ~is_(EventType.PRETEST, EventType.POSTTEST)
        self.sessions.append(
            np.unique(
                student[tutoring].astype(np.int64) << 32
                | session[tutoring].astype(np.int64) + 2**31
            )
        )
        # Only attempts and help decisions are kept event by event.
        keep = attempt | decision | started
        self.student.append(student[keep])
        self.session.append(session[keep])
        self.kind.append(kind[keep])
        self.seconds.append(np.where(attempt, seconds, math.nan)[keep])
        self.action.append(action[keep])
        self.alternative.append(np.where(decision, alternative, -1).astype(np.int8)[keep])

    def _add_tests(
        self,
        piece: pa.Table,
        fields_: dict[str, pa.ChunkedArray],
        student: np.ndarray,
        kind: np.ndarray,
    ) -> None:
        rows = np.flatnonzero(np.isin(kind, [_CODE[EventType.PRETEST], _CODE[EventType.POSTTEST]]))
        if not rows.size:
            return
        taken = pa.array(rows)
        score = fields_["score"].take(taken).to_pylist()
        accuracy = fields_["accuracy"].take(taken).to_pylist()
        strategy = fields_["strategy"].take(taken).to_pylist()
        for at, value, points, strategies in zip(
            rows.tolist(), score, accuracy, strategy, strict=True
        ):
            test = EVENT_TYPES[kind[at]]
            name, who = str(test), self.ids[student[at]]
            if (int(student[at]), test) in self.scores:
                raise AnalysisError(
                    f"Student {who!r} has more than one {name} event; expected at most one."
                )
            if value is None:
                try:
                    value = TestScore.from_dict({"accuracy": points, "strategy": strategies}).score
                except (KeyError, TypeError, ValueError) as exc:
                    raise AnalysisError(
                        f"The {name} event of student {who!r} needs a 'score' or 'accuracy' and "
                        f"'strategy' points. Got {_row_data(piece, at)!r} instead ({exc})."
                    ) from None
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise AnalysisError(
                    f"The {name} 'score' of student {who!r} must be in [0, 1]. Got {value!r} "
                    "instead."
                )
            self.scores[(int(student[at]), test)] = float(value)


def _fields(table: pa.Table) -> dict[str, pa.ChunkedArray]:
    """The ``other_info`` fields the analysis reads: from the struct column, or from columns of
    their own; a missing field is all null."""
    out = {}
    info = table.column("other_info") if "other_info" in table.column_names else None
    present = {f.name for f in info.type} if info is not None else set()
    for name in READ_FIELDS:
        if info is not None and name in present:
            out[name] = pc.struct_field(info, name)
        elif name in table.column_names:
            out[name] = table.column(name)
        else:
            out[name] = pa.chunked_array([pa.nulls(table.num_rows, OTHER_INFO.field(name).type)])
    return out


def _label_codes(column: pa.ChunkedArray, names: Sequence[str]) -> np.ndarray:
    """A text field as the index of each value in ``names`` (int8; -1 when it is not one)."""
    chunks = []
    for chunk in column.chunks:
        if pa.types.is_dictionary(chunk.type):
            known = pc.index_in(
                chunk.dictionary.cast(pa.string()), value_set=pa.array(names)
            ).fill_null(-1)
            codes = known.to_numpy(zero_copy_only=False).astype(np.int8)
            indices = chunk.indices.fill_null(0).to_numpy(zero_copy_only=False)
            valid = chunk.is_valid().to_numpy(zero_copy_only=False)
            chunks.append(np.where(valid, codes[indices] if codes.size else -1, -1).astype(np.int8))
        else:
            found = pc.index_in(chunk.cast(pa.string()), value_set=pa.array(names)).fill_null(-1)
            chunks.append(found.to_numpy(zero_copy_only=False).astype(np.int8))
    return np.concatenate(chunks) if chunks else np.zeros(0, dtype=np.int8)


def _row_data(table: pa.Table, row: int) -> dict[str, Any]:
    """One event's ``other_info`` (for an error message)."""
    piece = table.slice(row, 1)
    if "other_info" in piece.column_names and piece.column("other_info").type.equals(OTHER_INFO):
        return next(table_to_events(conform(piece, "<event>"))).data
    return {
        name: values[0].as_py() for name, values in _fields(piece).items() if values[0].is_valid
    }


def _read_log(pieces: Iterable[pa.Table]) -> _Log:
    compact = _Compact()
    for piece in pieces:
        compact.add(piece)
    if not compact.student:
        raise AnalysisError("The event log is empty: there is no student to analyse.")
    ids, n_students = compact.ids, len(compact.ids)
    for code, found in compact.conditions.items():
        if len(found) > 1:
            raise AnalysisError(
                f"Student {ids[code]!r} has events in more than one condition: {sorted(found)}."
            )
    condition = np.array(
        [next(iter(compact.conditions[i])) for i in range(n_students)], dtype=object
    )
    pretest, posttest = np.full(n_students, math.nan), np.full(n_students, math.nan)
    for (code, test), value in compact.scores.items():
        (pretest if test is EventType.PRETEST else posttest)[code] = value

    student, session = np.concatenate(compact.student), np.concatenate(compact.session)
    low = int(session.min(initial=0))
    key = student.astype(np.int64) * (int(session.max(initial=0)) - low + 1) + (session - low)
    order = np.arange(key.size)
    if not np.all(key[1:] >= key[:-1]):  # a simulated log is in this order already
        order = np.argsort(key, kind="stable")  # stable: the log's order within a session
    del key
    t_student, t_session = student[order], session[order]
    kind = np.concatenate(compact.kind)[order]
    del student, session
    seconds = np.concatenate(compact.seconds)[order]
    action = np.concatenate(compact.action)[order]
    alternative = np.concatenate(compact.alternative)[order]
    compact.seconds = compact.action = compact.alternative = []

    new_group = np.ones(order.size, dtype=bool)
    new_group[1:] = (t_student[1:] != t_student[:-1]) | (t_session[1:] != t_session[:-1])
    group = np.cumsum(new_group) - 1  # (kept events,) one number per student-session
    pairs = np.unique(np.concatenate(compact.sessions))
    session_student, session_number = pairs >> 32, (pairs & 0xFFFFFFFF) - 2**31
    sessions = np.bincount(session_student, minlength=n_students)

    attempt = np.isin(kind, [_CODE[EventType.ATTEMPT_RIGHT], _CODE[EventType.ATTEMPT_WRONG]])
    right = kind == _CODE[EventType.ATTEMPT_RIGHT]
    a_student = t_student[attempt]
    attempts = np.bincount(a_student, minlength=n_students)
    attempts_right = np.bincount(a_student, weights=right[attempt], minlength=n_students).astype(
        np.int64
    )
    a_seconds = seconds[attempt]
    total = np.bincount(a_student, weights=a_seconds, minlength=n_students)
    with np.errstate(invalid="ignore", divide="ignore"):
        seconds_mean = total / attempts
        squares = np.bincount(
            a_student, weights=(a_seconds - seconds_mean[a_student]) ** 2, minlength=n_students
        )
        seconds_sd = np.where(attempts >= 2, np.sqrt(squares / (attempts - 1)), math.nan)

    decision = kind == _CODE[EventType.DECISION]
    started = kind == _CODE[EventType.HELP_STARTED]
    has_started = np.bincount(t_student[started], minlength=n_students) > 0
    help_from_decisions = ~has_started & (
        np.bincount(t_student[decision], minlength=n_students) > 0
    )
    is_help = (started & has_started[t_student]) | (decision & ~has_started[t_student])

    # The attempt just before and just after each help in the same session.
    position = np.arange(order.size)
    before = np.maximum.accumulate(np.where(attempt, position, -1))
    after = np.minimum.accumulate(np.where(attempt, position, order.size)[::-1])[::-1]
    helps = np.flatnonzero(is_help)
    b, f = before[helps], after[helps]
    last = max(order.size - 1, 0)
    has_before = (b >= 0) & (group[np.maximum(b, 0)] == group[helps])
    has_after = (f < order.size) & (group[np.minimum(f, last)] == group[helps])
    next_correct = np.where(has_after, right[np.minimum(f, last)].astype(np.int64), -1)
    seconds_before = np.where(has_before, seconds[np.maximum(b, 0)], math.nan)
    return _Log(
        ids=ids,
        condition=condition,
        pretest=pretest,
        posttest=posttest,
        sessions=sessions,
        attempts=attempts,
        attempts_right=attempts_right,
        seconds_mean=seconds_mean,
        seconds_sd=seconds_sd,
        help_from_decisions=help_from_decisions,
        help_student=t_student[helps].astype(np.int64),
        help_session=t_session[helps].astype(np.int64),
        help_action=action[helps].astype(np.int64),
        help_next_correct=next_correct,
        help_seconds_before=seconds_before,
        decision_student=t_student[decision].astype(np.int64),
        decision_action=action[decision].astype(np.int64),
        decision_alternative=alternative[decision].astype(np.int64),
        session_student=session_student,
        session_number=session_number,
    )


# --------------------------------------------------------------------------- the analysis


def analyze_events(events: Iterable[Event]) -> StudyAnalysis:
    """The paper's analysis of a study's event log (simulated or real), given as events."""
    return analyze_table(events_to_table(events))


def analyze_table(table: pa.Table) -> StudyAnalysis:
    """The paper's analysis of a study's event table (:mod:`atpomdp.tutoring.event_table`),
    computed on its columns."""
    return analyze_pieces([table])


def analyze_log(source: str | Path) -> StudyAnalysis:
    """The paper's analysis of a log file, directory or database (see :func:`load_log`); a
    Parquet log is read a row group at a time."""
    return analyze_pieces(log_pieces(source))


def analyze_pieces(pieces: Iterable[pa.Table]) -> StudyAnalysis:
    """The paper's analysis of a log given in pieces (event tables, or tables with the
    :data:`READ_COLUMNS` and the :data:`READ_FIELDS` as columns), in the log's order."""
    log = _read_log(pieces)
    conditions = _ordered_conditions(set(log.condition.tolist()))
    order = _student_order(log, conditions)
    students = _summaries(log, order)
    sample_mask = rules.in_sample(log.pretest)
    sample = [s for s in students if s.excluded is None]
    arms = (conditions[0], conditions[1]) if len(conditions) == 2 else None
    counts = _action_counts(log)  # (students, actions)

    notes = _notes(students, conditions, arms, int(log.help_from_decisions.sum()))
    comparisons = _paired_comparisons(sample, conditions) + _between_arm_comparisons(sample, arms)
    nlg_student = next(c.result for c in comparisons if c.measure == "nlg" and c.kind == "student")
    return StudyAnalysis(
        conditions=conditions,
        arms=arms,
        students=students,
        help_counts=_help_counts(log, order, sample_mask),
        action_rates=_action_rates(log, counts, sample_mask, conditions),
        score_summaries=_score_summaries(sample, conditions),
        comparisons=comparisons,
        action_distribution=_action_distribution(log, counts, sample_mask, conditions),
        alternative_distribution=_alternative_distribution(log, sample_mask),
        policy_agreement=_policy_agreement(log, sample_mask, conditions),
        cases=_cases(log, order),
        power=_power(nlg_student),
        notes=notes,
    )


def _student_order(log: _Log, conditions: tuple[str, ...]) -> np.ndarray:
    """Student codes in the report's order: by condition (:func:`_ordered_conditions`), then id."""
    rank = {c: i for i, c in enumerate(conditions)}
    return np.array(
        sorted(range(len(log.ids)), key=lambda i: (rank[str(log.condition[i])], log.ids[i])),
        dtype=np.int64,
    )


def _ordered_conditions(found: set[str]) -> tuple[str, ...]:
    known = [c for c in ARM_ORDER if c in found]
    return tuple(known + sorted(found - set(ARM_ORDER)))


def _optional(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _summaries(log: _Log, order: np.ndarray) -> list[StudentMeasures]:
    """One summary per student, in ``order``."""
    helps = np.bincount(log.help_student, minlength=len(log.ids))
    out = []
    for i in order.tolist():
        pre, post = _optional(log.pretest[i]), _optional(log.posttest[i])
        excluded = None if rules.in_sample(log.pretest[i]) else PERFECT_PRETEST
        nlg = None
        if pre is not None and post is not None and excluded is None:
            nlg = normalized_learning_gain(pre, post)
        attempts, right, sessions = (
            int(log.attempts[i]),
            int(log.attempts_right[i]),
            int(log.sessions[i]),
        )
        out.append(
            StudentMeasures(
                student_id=log.ids[i],
                condition=str(log.condition[i]),
                pretest=pre,
                posttest=post,
                nlg=nlg,
                excluded=excluded,
                sessions=sessions,
                attempts=attempts,
                attempts_right=right,
                attempt_accuracy=right / attempts if attempts else None,
                attempts_per_session=attempts / sessions if sessions else None,
                right_per_session=right / sessions if sessions else None,
                mean_seconds=_optional(log.seconds_mean[i]),
                sd_seconds=_optional(log.seconds_sd[i]),
                help_actions=int(helps[i]),
            )
        )
    return out


def _notes(
    students: list[StudentMeasures],
    conditions: tuple[str, ...],
    arms: tuple[str, str] | None,
    from_decisions: int,
) -> list[str]:
    notes = []
    perfect = [s for s in students if s.excluded == PERFECT_PRETEST]
    if perfect:
        by_arm = Counter(s.condition for s in perfect)
        notes.append(
            f"{len(perfect)} student(s) with a perfect pretest excluded from the analysis, as in "
            "the paper "
            f"(nlg is undefined for them): "
            + ", ".join(f"{arm} {n}" for arm, n in sorted(by_arm.items()))
            + "."
        )
    for name in ("pretest", "posttest"):
        missing = [s for s in students if s.excluded is None and getattr(s, name) is None]
        if missing:
            notes.append(
                f"{len(missing)} student(s) have no {name}: left out of the score analyses."
            )
    if from_decisions:
        notes.append(
            f"{from_decisions} student(s) have no help_started events: their help actions are "
            "read from their decision events."
        )
    if arms is None:
        notes.append(
            f"The between-arm tests need exactly two conditions; the log has {len(conditions)}: "
            + ", ".join(repr(c) for c in conditions)
            + "."
        )
    unknown = [c for c in conditions if c not in ARM_ORDER]
    if unknown:
        notes.append(f"Conditions other than {FIXED!r} and {POMDP!r} in the log: {unknown}.")
    return notes


def _attempt(test: str, context: str, run: Callable[[], Any]) -> Any:
    try:
        return run()
    except StatsError as exc:
        return NotComputed(test, f"{context}: {exc}")


def _paired_comparisons(
    sample: list[StudentMeasures], conditions: tuple[str, ...]
) -> list[Comparison]:
    out = []
    for arm in conditions:
        pairs = [
            (s.pretest, s.posttest)
            for s in sample
            if s.condition == arm and s.pretest is not None and s.posttest is not None
        ]
        pre = [p for p, _ in pairs]
        post = [q for _, q in pairs]
        result = _attempt(
            f"paired t-test, pretest vs posttest, {arm}",
            f"{arm} arm, {len(pairs)} student(s) with both tests",
            partial(paired_ttest, pre, post),
        )
        out.append(Comparison("test score", "pretest", "posttest", arm, "paired", result))
    return out


def _between_arm_comparisons(
    sample: list[StudentMeasures], arms: tuple[str, str] | None
) -> list[Comparison]:
    measures: list[tuple[str, Callable[[StudentMeasures], float | None], tuple[bool, ...]]] = [
        ("pretest", lambda s: s.pretest, (True,)),
        ("help actions", lambda s: float(s.help_actions), (True,)),
        ("nlg", lambda s: s.nlg, (True, False)),
    ]
    out = []
    a_name, b_name = arms if arms is not None else ("", "")
    for measure, value, variants in measures:
        for equal_var in variants:
            kind = "student" if equal_var else "welch"
            test = f"{'Student' if equal_var else 'Welch'} t-test of {measure} between arms"
            if arms is None:
                out.append(
                    Comparison(
                        measure,
                        a_name,
                        b_name,
                        None,
                        kind,
                        NotComputed(test, "the log does not have exactly two conditions"),
                    )
                )
                continue
            a = [v for s in sample if s.condition == a_name and (v := value(s)) is not None]
            b = [v for s in sample if s.condition == b_name and (v := value(s)) is not None]
            result = _attempt(
                test,
                f"{a_name} n = {len(a)}, {b_name} n = {len(b)}",
                partial(independent_ttest, a, b, equal_var=equal_var),
            )
            out.append(Comparison(measure, a_name, b_name, None, kind, result))
    return out


def _action_counts(log: _Log) -> np.ndarray:
    """counts[student, action]: each student's help actions by kind, in :data:`ACTIONS` order."""
    n_actions = len(ACTIONS)
    flat = np.bincount(
        log.help_student * n_actions + log.help_action, minlength=len(log.ids) * n_actions
    )
    return flat.reshape(len(log.ids), n_actions)


def _help_counts(log: _Log, order: np.ndarray, sample: np.ndarray) -> Rows[HelpCount]:
    """Student x session x action counts (zeros included) for the sample, students in ``order``."""
    n_actions = len(ACTIONS)
    rank = np.empty(len(log.ids), dtype=np.int64)
    rank[order] = np.arange(order.size)
    keep = sample[log.session_student]
    s_student, s_number = log.session_student[keep], log.session_number[keep]
    by_rank = np.lexsort((s_number, rank[s_student]))
    s_student, s_number = s_student[by_rank], s_number[by_rank]
    # Each help's row: where its (student, session) key is among the rows' keys.
    low = int(log.session_number.min(initial=0))
    width = int(log.session_number.max(initial=0)) - low + 1
    row_keys = s_student * width + (s_number - low)
    by_key = np.argsort(row_keys, kind="stable")
    chosen = sample[log.help_student]
    help_keys = log.help_student[chosen] * width + (log.help_session[chosen] - low)
    row_of_help = by_key[np.searchsorted(row_keys[by_key], help_keys)]
    counts = np.bincount(
        row_of_help * n_actions + log.help_action[chosen], minlength=row_keys.size * n_actions
    )
    ids = np.array(log.ids, dtype=object)
    return Rows(
        HelpCount,
        {
            "student_id": np.repeat(ids[s_student], n_actions),
            "condition": np.repeat(log.condition[s_student], n_actions),
            "session_number": np.repeat(s_number, n_actions),
            "action": np.tile(np.array(ACTIONS, dtype=object), s_student.size),
            "count": counts,
        },
    )


def _action_rates(
    log: _Log, counts: np.ndarray, sample: np.ndarray, conditions: tuple[str, ...]
) -> list[ActionRate]:
    rows = []
    for arm in conditions:
        chosen = sample & (log.condition == arm) & (log.sessions > 0)
        if not chosen.any():
            continue
        arm_counts = counts[chosen].astype(float)
        sessions = log.sessions[chosen].astype(float)
        # rates[student, action]: that student's help of that kind per session.
        rates = arm_counts / sessions[:, None]
        columns = [*ACTIONS, ALL_ACTIONS]
        values = np.column_stack([rates, rates.sum(axis=1)])
        totals = [*arm_counts.sum(axis=0), arm_counts.sum()]
        for j, action in enumerate(columns):
            d = describe(values[:, j])
            rows.append(ActionRate(arm, action, d.n, int(totals[j]), d.mean, d.sd, d.sem))
    return rows


def _score_summaries(
    sample: list[StudentMeasures], conditions: tuple[str, ...]
) -> list[ScoreSummary]:
    rows = []
    for arm in conditions:
        for measure in ("pretest", "posttest", "nlg"):
            values = [
                v for s in sample if s.condition == arm and (v := getattr(s, measure)) is not None
            ]
            if values:
                d = describe(values)
                rows.append(ScoreSummary(arm, measure, d.n, d.mean, d.sd, d.sem))
    return rows


def _action_distribution(
    log: _Log, counts: np.ndarray, sample: np.ndarray, conditions: tuple[str, ...]
) -> ChiSquareResult | NotComputed:
    test = "chi-square of help-action counts, arm x action"
    table = [
        counts[sample & (log.condition == arm)].sum(axis=0).astype(int).tolist()
        for arm in conditions
    ]
    students = int((sample & np.isin(log.condition, conditions)).sum())
    return _attempt(
        test,
        f"{len(conditions)} arm(s), {sum(map(sum, table))} help actions",
        lambda: chi_square_independence(
            table, row_labels=conditions, column_labels=ACTIONS, n_reported=students
        ),
    )


def _alternative_distribution(log: _Log, sample: np.ndarray) -> ChiSquareResult | NotComputed:
    test = "chi-square of POMDP-arm actions vs the fixed policy's choices"
    chosen = (sample & (log.condition == POMDP))[log.decision_student]
    if not chosen.any():
        return NotComputed(test, f"no decision events in the {POMDP!r} arm")
    received = np.bincount(log.decision_action[chosen], minlength=len(ACTIONS))
    alternative = np.bincount(log.decision_alternative[chosen], minlength=len(ACTIONS))
    table = [received.tolist(), alternative.tolist()]
    students = int((sample & (log.condition == POMDP)).sum())
    return _attempt(
        test,
        f"{int(chosen.sum())} decisions",
        lambda: chi_square_independence(
            table,
            row_labels=("received", "fixed policy"),
            column_labels=ACTIONS,
            n_reported=students,
        ),
    )


def _policy_agreement(
    log: _Log, sample: np.ndarray, conditions: tuple[str, ...]
) -> list[PolicyAgreement]:
    rows = []
    differs = log.decision_action != log.decision_alternative
    for arm in conditions:
        chosen = (sample & (log.condition == arm))[log.decision_student]
        decisions, differing = int(chosen.sum()), int((chosen & differs).sum())
        rows.append(
            PolicyAgreement(arm, decisions, differing, differing / decisions if decisions else None)
        )
    return rows


def _cases(log: _Log, order: np.ndarray) -> Rows[CaseAction]:
    """Student x action case rows for every student, in ``order``."""
    n_students, n_actions = len(log.ids), len(ACTIONS)

    def per_cell(
        student: np.ndarray, action: np.ndarray, weights: np.ndarray | None = None
    ) -> np.ndarray:
        flat = np.bincount(
            student * n_actions + action, weights=weights, minlength=n_students * n_actions
        )
        return flat.reshape(n_students, n_actions)[order].reshape(-1)

    followed = log.help_next_correct >= 0
    timed = ~np.isnan(log.help_seconds_before)
    received = per_cell(log.help_student, log.help_action).astype(np.int64)
    alternative = per_cell(log.decision_student, log.decision_alternative).astype(np.int64)
    next_attempts = per_cell(log.help_student[followed], log.help_action[followed]).astype(np.int64)
    next_right = per_cell(
        log.help_student[followed],
        log.help_action[followed],
        log.help_next_correct[followed].astype(float),
    ).astype(np.int64)
    timed_count = per_cell(log.help_student[timed], log.help_action[timed])
    timed_total = per_cell(
        log.help_student[timed], log.help_action[timed], log.help_seconds_before[timed]
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        accuracy = np.where(next_attempts > 0, next_right / next_attempts, math.nan)
        before = np.where(timed_count > 0, timed_total / timed_count, math.nan)
    ids = np.array(log.ids, dtype=object)
    return Rows(
        CaseAction,
        {
            "student_id": np.repeat(ids[order], n_actions),
            "condition": np.repeat(log.condition[order], n_actions),
            "action": np.tile(np.array(ACTIONS, dtype=object), order.size),
            "received": received,
            "alternative": alternative,
            "next_attempts": next_attempts,
            "next_right": next_right,
            "next_accuracy": accuracy,
            "mean_seconds_before": before,
        },
    )


def _power(nlg_test: TTestResult | NotComputed) -> PowerResult | NotComputed:
    test = "children per arm for the observed nlg effect"
    if isinstance(nlg_test, NotComputed):
        return NotComputed(test, f"the nlg t-test was not computed ({nlg_test.reason})")
    return _attempt(
        test,
        f"observed Cohen's d = {nlg_test.cohen_d:.4g}",
        lambda: n_per_arm_for_power(nlg_test.cohen_d, alpha=0.05, power=0.8),
    )
