"""What the model sees of each child in an event log: (help action, observation) steps.

The AT-POMDP read as an input-output hidden Markov model: the input before each attempt is
the help action just given (no-action before a first attempt), the output is the attempt's
observation (right/wrong and slow/medium/fast). The log is turned into these steps with the
deployed tutor's own rules, called from the tutoring layer, never restated here:

- the speed half of each observation comes from the attempt's seconds through the deployed
  speed rule, with the child's attempt times kept across sessions
  (:func:`~atpomdp.tutoring.rules.classify_speeds` over all children at once, attempt by
  attempt), and the observation index from :func:`~atpomdp.tutoring.rules.observation_indices`;
- a new session is a step of its own, with no observation, where the carry-over rule applies
  (:func:`~atpomdp.tutoring.rules.carry_over_attempts`: a problem left unfinished is not
  resumed, the attempt kind A1/A2 becomes A0w).

When the log also holds the tutor's ``observation`` events, each reconstructed observation
and action must match them; a mismatch (another speed rule, a reordered log) is an error
naming the child and attempt rather than a silently different fit.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from atpomdp.domain.params import ATPOMDPParams
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import Event, EventType

#: ``ChildSequences.step`` codes.
PAD, ATTEMPT, NEW_SESSION = 0, 1, 2


class FitDataError(ValueError):
    """The event log cannot be turned into model steps (the message names child and event)."""


@dataclass(frozen=True)
class ChildSequences:
    """Every child's steps, padded to a common length (children on axis 0, steps on axis 1).

    Attributes
    ----------
    student_ids : tuple of str, length N
    conditions : tuple of str, length N
    pretest_level : ndarray of int, shape (N,)
        The knowledge level the child's pretest put them at (what the tutor started from).
    step : ndarray of int8, shape (N, L)
        :data:`ATTEMPT`, :data:`NEW_SESSION` (the carry-over between sessions) or :data:`PAD`.
    action : ndarray of int64, shape (N, L)
        The help action given before the attempt (model action index; 0 off attempts).
    observation : ndarray of int64, shape (N, L)
        The attempt's observation index, correctness * n_speeds + speed (0 off attempts).
    speed_known : ndarray of bool, shape (N, L)
        False for attempts in the speed rule's warm-up: their speed is medium by rule, not by
        the child, so the likelihood uses their correctness alone.
    """

    student_ids: tuple[str, ...]
    conditions: tuple[str, ...]
    pretest_level: np.ndarray
    step: np.ndarray
    action: np.ndarray
    observation: np.ndarray
    speed_known: np.ndarray

    def __len__(self) -> int:
        return len(self.student_ids)

    @property
    def n_attempts(self) -> int:
        return int((self.step == ATTEMPT).sum())

    def subset(self, index: Sequence[int] | np.ndarray) -> ChildSequences:
        """The children at ``index`` (in that order; repeats allowed, as a bootstrap needs)."""
        index = np.asarray(index, dtype=np.int64)
        step = self.step[index]
        used = int((step != PAD).any(axis=0).nonzero()[0].max(initial=-1)) + 1
        return ChildSequences(
            tuple(self.student_ids[i] for i in index),
            tuple(self.conditions[i] for i in index),
            self.pretest_level[index],
            step[:, :used],
            self.action[index, :used],
            self.observation[index, :used],
            self.speed_known[index, :used],
        )


@dataclass
class _Child:
    condition: str
    pretest_level: int | None = None
    pretest_score: float | None = None
    steps: list[tuple[int, int]] = field(default_factory=list)  # (step code, action)
    correct: list[bool] = field(default_factory=list)  # per attempt
    seconds: list[float] = field(default_factory=list)  # per attempt
    logged: list[tuple[str, str, int]] = field(
        default_factory=list
    )  # (action, observation, session)


def sequences_from_events(
    events: Iterable[Event],
    params: ATPOMDPParams,
    speed: rules.SpeedSettings = rules.SpeedSettings(),
) -> ChildSequences:
    """Each child's (action, observation) steps, in the log's order within each session.

    Sessions are taken in number order and events within a session in the log's order (the
    order they were committed), as the study analysis reads them. A child needs a pretest
    level: the ``pretest_level`` of their first ``session_start`` event or, failing that, the
    level of their ``pretest`` score (:func:`~atpomdp.tutoring.rules.knowledge_levels`).
    """
    by_student: dict[str, list[Event]] = defaultdict(list)
    for event in events:
        by_student[event.student_id].append(event)
    if not by_student:
        raise FitDataError("The event log is empty: there is no child to fit.")
    ids = sorted(by_student)
    children = [_parse_child(i, sorted(by_student[i], key=lambda e: e.session_number)) for i in ids]
    n_speeds = len(params.speed_obs)
    observations, known = _observations(children, speed, n_speeds)
    length = max(max(len(c.steps) for c in children), 1)
    shape = (len(ids), length)
    step = np.zeros(shape, dtype=np.int8)
    action = np.zeros(shape, dtype=np.int64)
    observation = np.zeros(shape, dtype=np.int64)
    speed_known = np.zeros(shape, dtype=bool)
    for row, child in enumerate(children):
        codes = np.array([c for c, _ in child.steps], dtype=np.int8)
        step[row, : len(codes)] = codes
        action[row, : len(codes)] = [a for _, a in child.steps]
        on_attempt = np.flatnonzero(codes == ATTEMPT)
        observation[row, on_attempt] = observations[row, : len(on_attempt)]
        speed_known[row, on_attempt] = known[row, : len(on_attempt)]
        _check_logged(
            ids[row], child, params, observation[row, on_attempt], action[row, on_attempt]
        )
    levels = np.array(
        [_pretest_level(i, c, len(params.knowledge_states)) for i, c in zip(ids, children)],
        dtype=np.int64,
    )
    return ChildSequences(
        tuple(ids),
        tuple(c.condition for c in children),
        levels,
        step,
        action,
        observation,
        speed_known,
    )


def _observations(
    children: list[_Child], speed: rules.SpeedSettings, n_speeds: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(observation index, speed classified)`` of every child's attempts, each (N, max attempts):
    the deployed speed rule applied to all children at once, one attempt position at a time."""
    n = len(children)
    width = max(max(len(c.seconds) for c in children), 1)
    seconds = np.zeros((n, width))
    correct = np.zeros((n, width), dtype=bool)
    made = np.zeros((n, width), dtype=bool)
    for row, child in enumerate(children):
        seconds[row, : len(child.seconds)] = child.seconds
        correct[row, : len(child.correct)] = child.correct
        made[row, : len(child.seconds)] = True
    history = np.full((n, width + 1), np.inf)
    counts = np.zeros(n, dtype=np.int64)
    speeds = np.zeros((n, width), dtype=np.int64)
    known = np.zeros((n, width), dtype=bool)
    for j in range(width):
        rows = np.flatnonzero(made[:, j])
        speeds[rows, j] = rules.classify_speeds(
            history[rows], counts[rows], seconds[rows, j], speed
        )
        known[rows, j] = counts[rows] >= speed.warmup_attempts
        history[rows] = rules.insert_times(history[rows], seconds[rows, j])
        counts[rows] += 1
    return rules.observation_indices(correct, speeds, n_speeds), known


def _parse_child(student_id: str, events: Sequence[Event]) -> _Child:
    conditions = sorted({e.condition for e in events})
    if len(conditions) != 1:
        raise FitDataError(
            f"Child {student_id!r} has events in more than one condition: {conditions}."
        )
    child = _Child(conditions[0])
    types = {e.type for e in events}
    help_type = EventType.HELP_STARTED if EventType.HELP_STARTED in types else EventType.DECISION
    session: int | None = None
    pending = HelpAction.NO_ACTION
    for event in events:
        kind = event.type
        if kind is EventType.PRETEST:
            child.pretest_score = _score(student_id, event)
            continue
        if kind is EventType.POSTTEST:
            continue
        if event.session_number != session:
            if session is not None:
                child.steps.append((NEW_SESSION, 0))
            session, pending = event.session_number, HelpAction.NO_ACTION
        if kind is EventType.SESSION_START and child.pretest_level is None:
            level = event.data.get("pretest_level")
            if level is not None:
                child.pretest_level = _level(student_id, level)
        elif kind is help_type:
            pending = _help_action(student_id, event)
        elif kind is EventType.ATTEMPT_RIGHT or kind is EventType.ATTEMPT_WRONG:
            seconds = event.data.get("seconds")
            if (
                isinstance(seconds, bool)
                or not isinstance(seconds, (int, float))
                or not np.isfinite(seconds)
                or seconds < 0
            ):
                raise FitDataError(
                    f"The {kind} event of child {student_id!r} (session {event.session_number}) "
                    "needs "
                    f"a number of seconds >= 0 in 'seconds'. Got {seconds!r} instead."
                )
            child.steps.append((ATTEMPT, int(pending)))
            child.correct.append(kind is EventType.ATTEMPT_RIGHT)
            child.seconds.append(float(seconds))
            pending = HelpAction.NO_ACTION
        elif kind is EventType.OBSERVATION:
            child.logged.append(
                (
                    str(event.data.get("action")),
                    str(event.data.get("observation")),
                    event.session_number,
                )
            )
    return child


def _check_logged(
    student_id: str,
    child: _Child,
    params: ATPOMDPParams,
    observations: np.ndarray,
    actions: np.ndarray,
) -> None:
    """The reconstructed steps against the tutor's own ``observation`` events, when logged."""
    if not child.logged:
        return
    names = [f"{c}-{s}" for c in params.correctness_obs for s in params.speed_obs]
    if len(observations) != len(child.logged):
        raise FitDataError(
            f"Child {student_id!r} has {len(observations)} attempts but {len(child.logged)} "
            "observation events."
        )
    for number, (a, o, (action, observation, session)) in enumerate(
        zip(actions, observations, child.logged), start=1
    ):
        if (params.actions[a], names[o]) != (action, observation):
            raise FitDataError(
                f"Child {student_id!r}, attempt {number} (session {session}): the log's "
                "observation event "
                f"says {observation!r} after {action!r}, the deployed speed rule gives "
                f"{names[o]!r} after "
                f"{params.actions[a]!r}. The log was made with another speed rule or is out of "
                "order."
            )


def _help_action(student_id: str, event: Event) -> HelpAction:
    label = event.data.get("action")
    try:
        return HelpAction.from_label(str(label))
    except ValueError:
        raise FitDataError(
            f"The {event.type} event of child {student_id!r} (session {event.session_number}) "
            "needs a "
            f"help action in 'action'. Got {label!r} instead."
        ) from None


def _level(student_id: str, value: object) -> int:
    levels = len(rules.LEVEL_BANDS) + 1  # the pretest's knowledge levels
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < levels:
        raise FitDataError(
            f"The 'pretest_level' of child {student_id!r} must be an integer in 0..{levels - 1}. "
            f"Got {value!r} instead."
        )
    return value


def _score(student_id: str, event: Event) -> float:
    score = event.data.get("score")
    if isinstance(score, bool) or not isinstance(score, (int, float)) or not 0.0 <= score <= 1.0:
        raise FitDataError(
            f"The pretest 'score' of child {student_id!r} must be in [0, 1]. Got {score!r} instead."
        )
    return float(score)


def _pretest_level(student_id: str, child: _Child, n_knowledge: int) -> int:
    if child.pretest_level is not None:
        level = child.pretest_level
    elif child.pretest_score is not None:
        level = int(rules.knowledge_levels(np.array([child.pretest_score]))[0])
    else:
        raise FitDataError(
            f"Child {student_id!r} has neither a 'pretest_level' in a session_start event nor a "
            "pretest "
            "score: the fit needs the level the tutor started from."
        )
    if level >= n_knowledge:
        raise FitDataError(
            f"Child {student_id!r} has pretest level {level}; the model has {n_knowledge} "
            "knowledge levels."
        )
    return level
