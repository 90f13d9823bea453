"""The deployed tutor's rules, each written once, as pure functions over batches of children.

Every function here takes arrays with the children on axis 0 and returns new arrays; nothing
is kept between calls. :class:`~atpomdp.tutoring.session.TutorSession` calls them with a batch
of one child; the vectorised study simulator (:mod:`atpomdp.study.vectorized`) composes the
same calls over thousands. The rules (REFERENCE.md, "How the deployed tutor behaved"):

- the first session's belief from the pretest level, and its carry-over between sessions
  (:func:`initial_beliefs`, :func:`carry_over_beliefs`; :func:`carry_over_attempts` for a
  simulated child's true attempt state);
- the belief update after every attempt on (last help, observation) (:func:`update_beliefs`,
  :func:`observation_indices`);
- the speed of an attempt against the child's earlier times (:func:`speed_z_scores`,
  :func:`classify_speeds`, :func:`insert_times`; :class:`SpeedSettings`);
- the POMDP condition's choice (:func:`greedy_actions`) and the fixed condition's
  progression and break (:func:`fixed_choices`, :func:`fixed_after_help`,
  :func:`fixed_after_attempt`);
- help before attempts 2 and 3, moving on after a right answer or the last attempt, the time
  limit (:func:`needs_help`, :func:`problem_done`, :func:`time_up`, :func:`ends_mid_problem`);
- test scoring, the pretest's knowledge level and the normalised learning gain
  (:func:`scores_from_points`, :func:`knowledge_levels`, :func:`learning_gains`).

The state arithmetic is :class:`~atpomdp.domain.model.StateLayout`'s (the model's own layout).

Shapes: ``n`` children, ``S`` states, ``A`` actions, ``Q`` test questions, ``W`` the width of a
padded history of attempt times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from atpomdp.domain.model import (
    A0R,
    A0W,
    A1,
    A2,
    NEXT_ATTEMPT_AFTER_WRONG,
    StateLayout,
    deployed_initial_belief,
)
from atpomdp.domain.params import ATPOMDPParams
from atpomdp.pomdp.belief import ImpossibleObservationError
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.tutoring.actions import HelpAction

__all__ = [
    "ATTEMPT_NUMBER_OF_KIND",
    "FIXED_PROGRESSION",
    "LEVEL_BANDS",
    "MAX_ATTEMPTS",
    "RETRY_KIND",
    "SPEED_FAST",
    "SPEED_MEDIUM",
    "SPEED_SLOW",
    "StateLayout",
    "attempt_kinds",
    "carry_over_attempts",
    "carry_over_beliefs",
    "SpeedSettings",
    "classify_speeds",
    "ends_mid_problem",
    "fixed_after_attempt",
    "fixed_after_help",
    "fixed_choices",
    "greedy_actions",
    "initial_beliefs",
    "insert_times",
    "knowledge_levels",
    "learning_gains",
    "needs_help",
    "next_attempts",
    "observation_indices",
    "problem_done",
    "sorted_history",
    "speed_z_scores",
    "scores_from_points",
    "time_up",
    "update_beliefs",
]

#: Attempts at a problem before the tutor moves on (the model's attempt kinds model three).
MAX_ATTEMPTS = 3

#: The fixed condition's progression after each wrong attempt; the last one repeats.
FIXED_PROGRESSION = (
    HelpAction.THINK_ALOUD,
    HelpAction.HINT,
    HelpAction.WORKED_EXAMPLE,
    HelpAction.INTERACTIVE_TUTORIAL,
)
_FIXED_ORDER = np.array([int(a) for a in FIXED_PROGRESSION], dtype=np.int64)

#: Upper edges of the pretest score bands for knowledge levels K0, K1, K2 (K3 above the last).
LEVEL_BANDS = (0.25, 0.5, 0.75)

#: Speed indices, in the parameter file's ``speed_obs`` order (slow, med, fast).
SPEED_SLOW, SPEED_MEDIUM, SPEED_FAST = 0, 1, 2

_NEXT_AFTER_WRONG = np.array(NEXT_ATTEMPT_AFTER_WRONG, dtype=np.int64)
#: The attempt number at a problem (1-3) of each attempt kind A0r, A0w, A1, A2.
ATTEMPT_NUMBER_OF_KIND = np.array([1, 1, 2, 3], dtype=np.int64)
#: The attempt kind of attempts 2 and 3 (the first is A0r or A0w, by the previous problem).
RETRY_KIND = {2: A1, 3: A2}


# --------------------------------------------------------------------------- the belief
def initial_beliefs(
    params: ATPOMDPParams, pretest_levels: np.ndarray, confidence: float
) -> np.ndarray:
    """The first session's belief of each child, shape (n, S): ``confidence`` on the child's
    pretest knowledge level (engaged, A0r), the rest spread evenly over the other levels."""
    levels = np.asarray(pretest_levels, dtype=np.int64)
    starting = np.stack(
        [
            deployed_initial_belief(params, level, confidence)
            for level in range(len(params.knowledge_states))
        ]
    )
    return starting[levels]


def carry_over_beliefs(beliefs: np.ndarray, layout: StateLayout) -> np.ndarray:
    """The belief each child's next session starts from, shape (n, S): the saved one with the
    mass on A1/A2 (a session that ended mid-problem) moved onto A0w, since a new problem starts."""
    grid = layout.grid(np.array(beliefs, dtype=float))
    grid[..., A0W] += grid[..., A1] + grid[..., A2]
    grid[..., A1] = 0.0
    grid[..., A2] = 0.0
    return grid.reshape(np.shape(beliefs))


def carry_over_attempts(attempts: np.ndarray) -> np.ndarray:
    """The same carry-over for children's true attempt kinds (n,): A1/A2 become A0w."""
    attempts = np.asarray(attempts, dtype=np.int64)
    return np.where((attempts == A1) | (attempts == A2), A0W, attempts)


def next_attempts(attempts: np.ndarray, correct: np.ndarray) -> np.ndarray:
    """The attempt kind after an answer (n,): A0r when right, else A0r/A0w -> A1 -> A2 -> A0w."""
    attempts = np.asarray(attempts, dtype=np.int64)
    return np.where(correct, A0R, _NEXT_AFTER_WRONG[attempts]).astype(np.int64)


def attempt_kinds(beliefs: np.ndarray, layout: StateLayout) -> np.ndarray:
    """The attempt kind (A0r, A0w, A1, A2) each belief (n, S) is on, shape (n,).

    The attempt component is always observed, so a belief is on exactly one kind; a belief
    spread over several raises ``ValueError``.
    """
    on = layout.attempt_marginal(beliefs) > 0  # (n, n_attempt)
    if not np.all(on.sum(axis=-1) == 1):
        spread = [np.flatnonzero(row).tolist() for row in np.atleast_2d(on) if row.sum() != 1]
        raise ValueError(f"belief is spread over attempt kinds {spread[0]}")
    kinds: np.ndarray = np.argmax(on, axis=-1).astype(np.int64)
    return kinds


def observation_indices(correct: np.ndarray, speeds: np.ndarray, n_speeds: int) -> np.ndarray:
    """The model's observation index of each attempt (n,): correctness-major (R-slow ... W-fast)."""
    indices: np.ndarray = np.where(correct, 0, 1) * n_speeds + np.asarray(speeds, dtype=np.int64)
    return indices


def update_beliefs(
    model: TabularPOMDP, beliefs: np.ndarray, actions: np.ndarray, observations: np.ndarray
) -> np.ndarray:
    """Bayes' rule for each child, shape (n, S): ``b'(s') ∝ O[a, s', o] Σ_s T[a, s, s'] b(s)``.

    ``actions`` and ``observations`` (n,) are indices. Children are grouped by action, so the
    update is one matrix product per action. Raises the toolkit's
    :class:`~atpomdp.pomdp.belief.ImpossibleObservationError` (a ``ValueError`` holding the
    belief, action and observation) for the first child whose observation has probability 0.
    """
    beliefs = np.asarray(beliefs, dtype=float)
    actions = np.asarray(actions, dtype=np.int64)
    observations = np.asarray(observations, dtype=np.int64)
    out = np.empty_like(beliefs)
    for a in np.unique(actions):
        group = np.flatnonzero(actions == a)
        unnormalised = (beliefs[group] @ model.T[a]) * model.O[a].T[observations[group]]
        total = unnormalised.sum(axis=1, keepdims=True)
        if not np.all(total > 0):
            child = group[int(np.flatnonzero(~(total[:, 0] > 0))[0])]
            o = int(observations[child])
            raise ImpossibleObservationError(
                beliefs[child],
                int(a),
                o,
                f" ({model.observations[o]!r}, action {model.actions[int(a)]!r})",
            )
        out[group] = unnormalised / total
    return out


# --------------------------------------------------------------------------- the speed rule
@dataclass(frozen=True)
class SpeedSettings:
    """The speed rule's settings; the defaults are the deployed tutor's."""

    #: Attempts before this many earlier times exist count as medium.
    warmup_attempts: int = 10
    #: Fraction of the earlier times cut from each end (``int(trim_fraction * n)`` of them).
    trim_fraction: float = 0.1
    #: Trimming starts once there are more than this many earlier times.
    trim_above: int = 10
    #: A z-score above this is slow.
    slow_z: float = 2.0
    #: A z-score below this is fast.
    fast_z: float = -1.0

    def __post_init__(self) -> None:
        for name, minimum in (("warmup_attempts", 1), ("trim_above", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(
                    f"The '{name}' setting must be an integer >= {minimum}. Got {value!r} instead."
                )
        if not 0.0 <= self.trim_fraction < 0.5:
            raise ValueError(
                "The 'trim_fraction' setting must be a float in [0, 0.5). "
                f"Got {self.trim_fraction!r} instead."
            )
        finite = math.isfinite(self.slow_z) and math.isfinite(self.fast_z)
        if not finite or self.fast_z > self.slow_z:
            raise ValueError(
                "The 'fast_z' and 'slow_z' settings must be finite with fast_z <= slow_z. "
                f"Got fast_z={self.fast_z!r}, slow_z={self.slow_z!r} instead."
            )


def speed_z_scores(
    history: np.ndarray, counts: np.ndarray, seconds: np.ndarray, settings: SpeedSettings
) -> np.ndarray:
    """Each attempt's z-score against the child's earlier times, shape (n,); NaN in the warm-up.

    ``history`` (n, W) holds each child's earlier times sorted ascending, padded with +inf;
    ``counts`` (n,) how many there are; ``seconds`` (n,) the attempts' times. The first
    ``warmup_attempts`` attempts have no z-score; after that ``z = (t - mean) / std`` over the
    earlier times, with ``int(trim_fraction * n)`` cut from each end once there are more than
    ``trim_above`` (population std). With all remaining times equal, z is 0 for an equal time
    and +/- infinity for a longer / shorter one.
    """
    counts = np.asarray(counts, dtype=np.int64)
    seconds = np.asarray(seconds, dtype=float)
    z_all = np.full(counts.shape[0], np.nan)
    ready = counts >= settings.warmup_attempts
    if not ready.any():
        return z_all
    rows = np.flatnonzero(ready)
    n = counts[rows]
    width = int(n.max())
    H = history[rows, :width]
    cut = np.where(n > settings.trim_above, (settings.trim_fraction * n).astype(np.int64), 0)
    lo, hi = cut, n - cut
    j = np.arange(width)[None, :]
    inside = (j >= lo[:, None]) & (j < hi[:, None])
    size = (hi - lo).astype(float)
    mean = np.where(inside, H, 0.0).sum(axis=1) / size
    std = np.sqrt((np.where(inside, H - mean[:, None], 0.0) ** 2).sum(axis=1) / size)
    first, last = H[np.arange(rows.shape[0]), lo], H[np.arange(rows.shape[0]), hi - 1]
    t = seconds[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (t - mean) / std
    tie = first == last
    # Decided on the raw values: a mean of equal floats can be off by one rounding step.
    z_all[rows] = np.where(tie, np.where(t == first, 0.0, np.copysign(np.inf, t - first)), z)
    return z_all


def classify_speeds(
    history: np.ndarray, counts: np.ndarray, seconds: np.ndarray, settings: SpeedSettings
) -> np.ndarray:
    """The speed index of each attempt (n,), from :func:`speed_z_scores`: medium in the
    warm-up, slow above ``slow_z``, fast below ``fast_z``, medium otherwise (a z exactly on
    a threshold is medium)."""
    z = speed_z_scores(history, counts, seconds, settings)
    with np.errstate(invalid="ignore"):
        return np.where(
            z > settings.slow_z, SPEED_SLOW, np.where(z < settings.fast_z, SPEED_FAST, SPEED_MEDIUM)
        ).astype(np.int64)


def sorted_history(times: npt.ArrayLike, width: int | None = None) -> np.ndarray:
    """One child's times as a history row, shape (1, W): sorted ascending, +inf padded."""
    row = np.sort(np.asarray(times, dtype=float))
    width = max(width or 0, row.shape[0] + 1)
    padded: np.ndarray = np.concatenate([row, np.full(width - row.shape[0], np.inf)])[None, :]
    return padded


def insert_times(history: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """Each row of ``history`` (n, W; sorted, +inf padded) with its ``seconds`` inserted in
    order; the last column falls off, so keep one +inf column spare."""
    position = (history <= seconds[:, None]).sum(axis=1)
    shifted = np.concatenate([np.full((history.shape[0], 1), np.inf), history[:, :-1]], axis=1)
    j = np.arange(history.shape[1])[None, :]
    return np.where(
        j < position[:, None], history, np.where(j == position[:, None], seconds[:, None], shifted)
    )


# --------------------------------------------------------------------------- the two policies
def greedy_actions(action_values: np.ndarray) -> np.ndarray:
    """The POMDP condition's choice (n,): the action with the highest value, first on ties."""
    actions: np.ndarray = np.argmax(action_values, axis=1).astype(np.int64)
    return actions


def fixed_choices(
    next_help: np.ndarray,
    break_given: np.ndarray,
    elapsed_ms: np.ndarray,
    session_ms: int,
    halfway_fraction: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The fixed condition's help before an attempt after a wrong one, and whether it is the
    session's break, both (n,).

    The next help in :data:`FIXED_PROGRESSION` (the last repeats), except that the first
    wrong attempt after ``halfway_fraction`` of the session gets the session's one break.
    """
    gives_break = ~np.asarray(break_given, dtype=bool) & (
        np.asarray(elapsed_ms) >= halfway_fraction * session_ms
    )
    progression = _FIXED_ORDER[np.minimum(np.asarray(next_help), len(_FIXED_ORDER) - 1)]
    return np.where(gives_break, int(HelpAction.BREAK), progression).astype(np.int64), gives_break


def fixed_after_help(
    next_help: np.ndarray, break_given: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The fixed condition's state ``(next_help, break_given)`` after its choice ``actions``:
    a break is marked given (and does not advance the progression); other help advances it."""
    actions = np.asarray(actions, dtype=np.int64)
    is_break = actions == int(HelpAction.BREAK)
    advances = ~is_break & (actions != int(HelpAction.NO_ACTION))
    return np.asarray(next_help) + advances, np.asarray(break_given, dtype=bool) | is_break


def fixed_after_attempt(next_help: np.ndarray, correct: np.ndarray) -> np.ndarray:
    """A right answer resets the fixed progression to its start."""
    return np.where(correct, 0, next_help).astype(np.int64)


# --------------------------------------------------------------------------- the session
def needs_help(attempt: npt.ArrayLike) -> np.ndarray:
    """Help is chosen before attempts 2 and 3; the first attempt at a problem gets none."""
    return np.asarray(attempt) > 1


def problem_done(correct: npt.ArrayLike, attempt: npt.ArrayLike) -> np.ndarray:
    """A right answer, or a wrong one on the last attempt, moves on to the next problem."""
    done: np.ndarray = np.asarray(correct, dtype=bool) | (np.asarray(attempt) >= MAX_ATTEMPTS)
    return done


def time_up(elapsed_ms: npt.ArrayLike, session_ms: int) -> np.ndarray:
    """The session's time is up (checked after each answer, and before the next attempt)."""
    return np.asarray(elapsed_ms) >= session_ms


def ends_mid_problem(attempt: npt.ArrayLike) -> np.ndarray:
    """A session ending before attempt 2 or 3 ends mid-problem; that problem is skipped."""
    return np.asarray(attempt) > 1


# --------------------------------------------------------------------------- tests
def scores_from_points(accuracy: np.ndarray, strategy: np.ndarray) -> np.ndarray:
    """Each child's test score (n,): points for accuracy and strategy (n, Q) over 2Q."""
    accuracy, strategy = np.asarray(accuracy), np.asarray(strategy)
    scores: np.ndarray = (accuracy.sum(axis=1) + strategy.sum(axis=1)) / (2.0 * accuracy.shape[1])
    return scores


def knowledge_levels(scores: np.ndarray) -> np.ndarray:
    """The knowledge level (0-3) each pretest score puts a child at, by :data:`LEVEL_BANDS`."""
    return np.searchsorted(
        np.array(LEVEL_BANDS), np.asarray(scores, dtype=float), side="right"
    ).astype(np.int64)


def learning_gains(pre: np.ndarray, post: np.ndarray) -> np.ndarray:
    """The normalised learning gain ``(post - pre) / (1 - pre)`` (n,); NaN for a perfect
    pretest, where it is undefined."""
    pre, post = np.asarray(pre, dtype=float), np.asarray(post, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(pre >= 1.0, np.nan, (post - pre) / (1.0 - pre))


def in_sample(pretest: np.ndarray) -> np.ndarray:
    """Who is in a study's analysis sample (the paper's rule), (n,) bool: everyone whose
    learning gain is defined, i.e. all but a perfect pretest (:func:`learning_gains`); a
    student without a pretest (NaN) stays in (and out of the score analyses). The report, the
    simulate summary and the sweep all use it, so they agree on the sample."""
    pre = np.asarray(pretest, dtype=float)
    kept: np.ndarray = np.isnan(pre) | ~np.isnan(learning_gains(pre, np.zeros_like(pre)))
    return kept
