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
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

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
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import TestScore
from atpomdp.tutoring.events import Event, EventType, read_events

POMDP = "pomdp"
FIXED = "fixed"
#: Arms in the order the paper compares them (fixed first, so a POMDP advantage is t < 0).
ARM_ORDER = (FIXED, POMDP)
#: Help action labels in the model's action order.
ACTIONS: tuple[str, ...] = tuple(action.label for action in HelpAction)
#: The ``action`` of an :class:`ActionRate` row that totals every help action.
ALL_ACTIONS = "all"
PERFECT_PRETEST = "perfect pretest"

_ATTEMPTS = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
_TESTS = (EventType.PRETEST, EventType.POSTTEST)


class AnalysisError(ValueError):
    """The event log cannot be analysed as it is (the message names the student and event)."""


# --------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class StudentSummary:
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
    students: list[StudentSummary]
    help_counts: list[HelpCount]
    action_rates: list[ActionRate]
    score_summaries: list[ScoreSummary]
    comparisons: list[Comparison]
    action_distribution: ChiSquareResult | NotComputed
    alternative_distribution: ChiSquareResult | NotComputed
    policy_agreement: list[PolicyAgreement]
    cases: list[CaseAction]
    power: PowerResult | NotComputed
    notes: list[str] = field(default_factory=list)

    @property
    def sample(self) -> list[StudentSummary]:
        """Students in the analysis sample."""
        return [s for s in self.students if s.excluded is None]

    def comparison(self, measure: str, kind: str, within: str | None = None) -> Comparison:
        """The comparison of ``measure`` by test ``kind`` (and arm, for a paired test)."""
        for c in self.comparisons:
            if c.measure == measure and c.kind == kind and c.within == within:
                return c
        raise KeyError(f"no {kind} comparison of {measure!r}" + (f" within {within!r}" if within else ""))

    def excluded_count(self, reason: str = PERFECT_PRETEST) -> int:
        return sum(s.excluded == reason for s in self.students)


# --------------------------------------------------------------------------- reading


def load_events(source: str | Path) -> list[Event]:
    """Events from an exported log (``.csv`` / ``.jsonl``), a directory holding
    ``events.jsonl`` or ``events.csv``, a SQLite file (``.db`` / ``.sqlite`` / ``.sqlite3``)
    or a database URL (``sqlite:///...``, ``postgresql+psycopg://...``)."""
    text = str(source)
    if "://" in text:
        return _events_from_database(text, text)
    path = Path(source)
    if path.is_dir():
        for name in ("events.jsonl", "events.csv"):
            if (path / name).is_file():
                return read_events(path / name)
        raise AnalysisError(f"The directory {str(path)!r} holds neither events.jsonl nor events.csv.")
    if not path.is_file():
        raise AnalysisError(f"The event log {str(path)!r} does not exist.")
    suffix = path.suffix.lower()
    if suffix in (".csv", ".jsonl"):
        return read_events(path)
    if suffix in (".db", ".sqlite", ".sqlite3"):
        from atpomdp.storage import default_sqlite_url

        return _events_from_database(default_sqlite_url(path), str(path))
    raise AnalysisError(
        f"The event log must be a .csv or .jsonl file, a directory, a SQLite file (.db, .sqlite) "
        f"or a database URL. Got {str(path)!r} instead."
    )


def _events_from_database(url: str, shown: str) -> list[Event]:
    from sqlalchemy.exc import SQLAlchemyError

    from atpomdp.storage import SqlStore, make_engine

    engine = make_engine(url)
    try:
        return SqlStore(engine).events()
    except SQLAlchemyError as exc:
        raise AnalysisError(f"Could not read events from the database {shown!r}: {exc.__class__.__name__}: {exc}") from None
    finally:
        engine.dispose()


# --------------------------------------------------------------------------- parsing


@dataclass
class _Help:
    session: int
    action: str
    seconds_before: float | None
    next_correct: bool | None = None


@dataclass
class _StudentLog:
    """What the analysis needs from one student's events."""

    student_id: str
    condition: str
    pretest: float | None = None
    posttest: float | None = None
    sessions: set[int] = field(default_factory=set)
    attempt_seconds: list[float] = field(default_factory=list)
    attempt_correct: list[bool] = field(default_factory=list)
    helps: list[_Help] = field(default_factory=list)
    decisions: list[tuple[str, str]] = field(default_factory=list)  # (action, alternative)
    help_from_decisions: bool = False


def _parse_students(events: Iterable[Event]) -> dict[str, _StudentLog]:
    by_student: dict[str, list[Event]] = defaultdict(list)
    for event in events:
        by_student[event.student_id].append(event)
    logs: dict[str, _StudentLog] = {}
    for student_id, student_events in by_student.items():
        conditions = sorted({e.condition for e in student_events})
        if len(conditions) != 1:
            raise AnalysisError(f"Student {student_id!r} has events in more than one condition: {conditions}.")
        # Sessions in number order; within a session the log's (commit) order, not timestamps,
        # which a wall clock set back mid-session would scramble.
        ordered = sorted(student_events, key=lambda e: e.session_number)
        logs[student_id] = _parse_student(student_id, conditions[0], ordered)
    return logs


def _parse_student(student_id: str, condition: str, events: Sequence[Event]) -> _StudentLog:
    log = _StudentLog(student_id, condition)
    types = {e.type for e in events}
    help_type = EventType.HELP_STARTED if EventType.HELP_STARTED in types else EventType.DECISION
    log.help_from_decisions = help_type is EventType.DECISION and EventType.DECISION in types
    right, wrong, decision = EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG, EventType.DECISION
    pretest, posttest = EventType.PRETEST, EventType.POSTTEST
    waiting: list[_Help] = []
    last_seconds: float | None = None
    session: int | None = None
    for event in events:
        kind = event.type
        if kind is pretest or kind is posttest:
            _record_test(log, event)
            continue
        if event.session_number != session:
            session, waiting, last_seconds = event.session_number, [], None
            log.sessions.add(session)
        if kind is right or kind is wrong:
            correct = kind is right
            seconds = _number(event, "seconds")
            log.attempt_correct.append(correct)
            log.attempt_seconds.append(seconds)
            for help_ in waiting:
                help_.next_correct = correct
            waiting, last_seconds = [], seconds
        elif kind is decision:
            action = _action(event, "action")
            log.decisions.append((action, _action(event, "alternative_action")))
            if help_type is decision:
                help_ = _Help(session, action, last_seconds)
                log.helps.append(help_)
                waiting.append(help_)
        elif kind is help_type:
            help_ = _Help(session, _action(event, "action"), last_seconds)
            log.helps.append(help_)
            waiting.append(help_)
    return log


def _record_test(log: _StudentLog, event: Event) -> None:
    name = "pretest" if event.type is EventType.PRETEST else "posttest"
    if getattr(log, name) is not None:
        raise AnalysisError(f"Student {log.student_id!r} has more than one {name} event; expected at most one.")
    data = event.data
    try:
        score = float(data["score"]) if "score" in data else TestScore.from_dict(data).score
    except (KeyError, TypeError, ValueError) as exc:
        raise AnalysisError(
            f"The {name} event of student {log.student_id!r} needs a 'score' or 'accuracy' and "
            f"'strategy' points. Got {data!r} instead ({exc})."
        ) from None
    if not (math.isfinite(score) and 0.0 <= score <= 1.0):
        raise AnalysisError(f"The {name} 'score' of student {log.student_id!r} must be in [0, 1]. Got {score!r} instead.")
    setattr(log, name, score)


def _action(event: Event, key: str) -> str:
    label = event.data.get(key)
    if label not in ACTIONS:
        raise AnalysisError(
            f"The {event.type} event of student {event.student_id!r} (session {event.session_number}) "
            f"needs a help action in {key!r}, one of {', '.join(ACTIONS)}. Got {label!r} instead."
        )
    return str(label)


def _number(event: Event, key: str) -> float:
    value = event.data.get(key)
    if type(value) is float and 0.0 <= value < math.inf:
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise AnalysisError(
            f"The {event.type} event of student {event.student_id!r} (session {event.session_number}) "
            f"needs a number of seconds >= 0 in {key!r}. Got {value!r} instead."
        )
    return float(value)


# --------------------------------------------------------------------------- the analysis


def analyze_events(events: Iterable[Event]) -> StudyAnalysis:
    """The paper's analysis of a study's event log (simulated or real)."""
    logs = _parse_students(events)
    if not logs:
        raise AnalysisError("The event log is empty: there is no student to analyse.")
    conditions = _ordered_conditions({log.condition for log in logs.values()})
    students = [_summarise(log) for log in sorted(logs.values(), key=lambda g: (conditions.index(g.condition), g.student_id))]
    sample_ids = {s.student_id for s in students if s.excluded is None}
    sample_logs = [logs[s.student_id] for s in students if s.student_id in sample_ids]
    sample = [s for s in students if s.excluded is None]
    arms = (conditions[0], conditions[1]) if len(conditions) == 2 else None

    notes = _notes(students, conditions, arms, logs)
    comparisons = _paired_comparisons(sample, conditions) + _between_arm_comparisons(sample, arms)
    nlg_student = next(c.result for c in comparisons if c.measure == "nlg" and c.kind == "student")
    return StudyAnalysis(
        conditions=conditions,
        arms=arms,
        students=students,
        help_counts=_help_counts(sample_logs),
        action_rates=_action_rates(sample_logs, conditions),
        score_summaries=_score_summaries(sample, conditions),
        comparisons=comparisons,
        action_distribution=_action_distribution(sample_logs, conditions),
        alternative_distribution=_alternative_distribution(sample_logs),
        policy_agreement=_policy_agreement(sample_logs, conditions),
        cases=_cases(logs, students),
        power=_power(nlg_student),
        notes=notes,
    )


def _ordered_conditions(found: set[str]) -> tuple[str, ...]:
    known = [c for c in ARM_ORDER if c in found]
    return tuple(known + sorted(found - set(ARM_ORDER)))


def _summarise(log: _StudentLog) -> StudentSummary:
    excluded = PERFECT_PRETEST if log.pretest is not None and log.pretest >= 1.0 else None
    nlg = None
    if log.pretest is not None and log.posttest is not None and excluded is None:
        nlg = (log.posttest - log.pretest) / (1.0 - log.pretest)
    attempts = len(log.attempt_correct)
    right = sum(log.attempt_correct)
    sessions = len(log.sessions)
    seconds = describe(log.attempt_seconds) if attempts else None
    return StudentSummary(
        student_id=log.student_id,
        condition=log.condition,
        pretest=log.pretest,
        posttest=log.posttest,
        nlg=nlg,
        excluded=excluded,
        sessions=sessions,
        attempts=attempts,
        attempts_right=right,
        attempt_accuracy=right / attempts if attempts else None,
        attempts_per_session=attempts / sessions if sessions else None,
        right_per_session=right / sessions if sessions else None,
        mean_seconds=seconds.mean if seconds else None,
        sd_seconds=seconds.sd if seconds else None,
        help_actions=len(log.helps),
    )


def _notes(students: list[StudentSummary], conditions: tuple[str, ...], arms: tuple[str, str] | None,
           logs: dict[str, _StudentLog]) -> list[str]:
    notes = []
    perfect = [s for s in students if s.excluded == PERFECT_PRETEST]
    if perfect:
        by_arm = Counter(s.condition for s in perfect)
        notes.append(
            f"{len(perfect)} student(s) with a perfect pretest excluded from the analysis, as in the paper "
            f"(nlg is undefined for them): " + ", ".join(f"{arm} {n}" for arm, n in sorted(by_arm.items())) + "."
        )
    for name in ("pretest", "posttest"):
        missing = [s for s in students if s.excluded is None and getattr(s, name) is None]
        if missing:
            notes.append(f"{len(missing)} student(s) have no {name}: left out of the score analyses.")
    from_decisions = [log for log in logs.values() if log.help_from_decisions]
    if from_decisions:
        notes.append(
            f"{len(from_decisions)} student(s) have no help_started events: their help actions are "
            "read from their decision events."
        )
    if arms is None:
        notes.append(
            f"The between-arm tests need exactly two conditions; the log has {len(conditions)}: "
            + ", ".join(repr(c) for c in conditions) + "."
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


def _paired_comparisons(sample: list[StudentSummary], conditions: tuple[str, ...]) -> list[Comparison]:
    out = []
    for arm in conditions:
        pairs = [(s.pretest, s.posttest) for s in sample
                 if s.condition == arm and s.pretest is not None and s.posttest is not None]
        pre = [p for p, _ in pairs]
        post = [q for _, q in pairs]
        result = _attempt(
            f"paired t-test, pretest vs posttest, {arm}",
            f"{arm} arm, {len(pairs)} student(s) with both tests",
            lambda pre=pre, post=post: paired_ttest(pre, post),
        )
        out.append(Comparison("test score", "pretest", "posttest", arm, "paired", result))
    return out


def _between_arm_comparisons(sample: list[StudentSummary], arms: tuple[str, str] | None) -> list[Comparison]:
    measures: list[tuple[str, Callable[[StudentSummary], float | None], tuple[bool, ...]]] = [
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
                out.append(Comparison(measure, a_name, b_name, None, kind,
                                      NotComputed(test, "the log does not have exactly two conditions")))
                continue
            a = [v for s in sample if s.condition == a_name and (v := value(s)) is not None]
            b = [v for s in sample if s.condition == b_name and (v := value(s)) is not None]
            result = _attempt(
                test, f"{a_name} n = {len(a)}, {b_name} n = {len(b)}",
                lambda a=a, b=b, equal_var=equal_var: independent_ttest(a, b, equal_var=equal_var),
            )
            out.append(Comparison(measure, a_name, b_name, None, kind, result))
    return out


def _action_counts(log: _StudentLog) -> list[int]:
    """The student's help actions counted by kind, in :data:`ACTIONS` order."""
    counts = Counter(h.action for h in log.helps)
    return [counts[a] for a in ACTIONS]


def _help_counts(logs: list[_StudentLog]) -> list[HelpCount]:
    rows: list[HelpCount] = []
    for log in logs:
        counts = Counter((h.session, h.action) for h in log.helps)
        for session in sorted(log.sessions):
            rows.extend(
                HelpCount(log.student_id, log.condition, session, action, counts[(session, action)])
                for action in ACTIONS
            )
    return rows


def _action_rates(logs: list[_StudentLog], conditions: tuple[str, ...]) -> list[ActionRate]:
    rows = []
    for arm in conditions:
        arm_logs = [log for log in logs if log.condition == arm and log.sessions]
        if not arm_logs:
            continue
        counts = np.array([_action_counts(log) for log in arm_logs], dtype=float)
        sessions = np.array([len(log.sessions) for log in arm_logs], dtype=float)
        # rates[student, action]: that student's help of that kind per session.
        rates = counts / sessions[:, None]
        columns = [*ACTIONS, ALL_ACTIONS]
        values = np.column_stack([rates, rates.sum(axis=1)])
        totals = [*counts.sum(axis=0), counts.sum()]
        for j, action in enumerate(columns):
            d = describe(values[:, j])
            rows.append(ActionRate(arm, action, d.n, int(totals[j]), d.mean, d.sd, d.sem))
    return rows


def _score_summaries(sample: list[StudentSummary], conditions: tuple[str, ...]) -> list[ScoreSummary]:
    rows = []
    for arm in conditions:
        for measure in ("pretest", "posttest", "nlg"):
            values = [v for s in sample if s.condition == arm and (v := getattr(s, measure)) is not None]
            if values:
                d = describe(values)
                rows.append(ScoreSummary(arm, measure, d.n, d.mean, d.sd, d.sem))
    return rows


def _action_distribution(logs: list[_StudentLog], conditions: tuple[str, ...]) -> ChiSquareResult | NotComputed:
    test = "chi-square of help-action counts, arm x action"
    table = [np.sum([_action_counts(log) for log in logs if log.condition == arm], axis=0, dtype=int).tolist()
             if any(log.condition == arm for log in logs) else [0] * len(ACTIONS) for arm in conditions]
    students = sum(1 for log in logs if log.condition in conditions)
    return _attempt(test, f"{len(conditions)} arm(s), {sum(map(sum, table))} help actions", lambda: chi_square_independence(
        table, row_labels=conditions, column_labels=ACTIONS, n_reported=students))


def _alternative_distribution(logs: list[_StudentLog]) -> ChiSquareResult | NotComputed:
    test = "chi-square of POMDP-arm actions vs the fixed policy's choices"
    pomdp_logs = [log for log in logs if log.condition == POMDP]
    decisions = [d for log in pomdp_logs for d in log.decisions]
    if not decisions:
        return NotComputed(test, f"no decision events in the {POMDP!r} arm")
    received = Counter(action for action, _ in decisions)
    alternative = Counter(alt for _, alt in decisions)
    table = [[received[a] for a in ACTIONS], [alternative[a] for a in ACTIONS]]
    return _attempt(test, f"{len(decisions)} decisions", lambda: chi_square_independence(
        table, row_labels=("received", "fixed policy"), column_labels=ACTIONS, n_reported=len(pomdp_logs)))


def _policy_agreement(logs: list[_StudentLog], conditions: tuple[str, ...]) -> list[PolicyAgreement]:
    rows = []
    for arm in conditions:
        decisions = [d for log in logs if log.condition == arm for d in log.decisions]
        differing = sum(action != alt for action, alt in decisions)
        rows.append(PolicyAgreement(arm, len(decisions), differing, differing / len(decisions) if decisions else None))
    return rows


def _cases(logs: dict[str, _StudentLog], students: list[StudentSummary]) -> list[CaseAction]:
    rows = []
    for student in students:
        log = logs[student.student_id]
        alternatives = Counter(alt for _, alt in log.decisions)
        by_action: dict[str, list[_Help]] = defaultdict(list)
        for h in log.helps:
            by_action[h.action].append(h)
        for action in ACTIONS:
            helps = by_action.get(action, [])
            followed = [h.next_correct for h in helps if h.next_correct is not None]
            before = [h.seconds_before for h in helps if h.seconds_before is not None]
            right = sum(followed)
            rows.append(CaseAction(
                student_id=log.student_id,
                condition=log.condition,
                action=action,
                received=len(helps),
                alternative=alternatives[action],
                next_attempts=len(followed),
                next_right=right,
                next_accuracy=right / len(followed) if followed else None,
                mean_seconds_before=sum(before) / len(before) if before else None,
            ))
    return rows


def _power(nlg_test: TTestResult | NotComputed) -> PowerResult | NotComputed:
    test = "children per arm for the observed nlg effect"
    if isinstance(nlg_test, NotComputed):
        return NotComputed(test, f"the nlg t-test was not computed ({nlg_test.reason})")
    return _attempt(test, f"observed Cohen's d = {nlg_test.cohen_d:.4g}",
                    lambda: n_per_arm_for_power(nlg_test.cohen_d, alpha=0.05, power=0.8))

