"""How long simulated children take: attempts by engagement, help actions and breaks.

The engine turns attempt times into the model's speed observations with the child's own
z-score (:mod:`atpomdp.tutoring.speed`), so the simulated times must look like a classroom's:

- **engaged** attempts are lognormal around the child's typical time for the problem's level:
  ``median = LEVEL_SECONDS[level] * pace`` (``pace`` is the child's own lognormal factor, drawn
  once), times ``retry_factor`` on a second or third attempt at the same problem;
- **disengaged** attempts are a mixture: with probability ``rapid_guess_share`` a rapid guess
  (lognormal around ``rapid_guess_seconds``, whatever the problem), otherwise an off-task time
  (lognormal around ``off_task_factor`` times the engaged median).

Help takes time out of the session too. Each help action has a median duration
(:data:`HELP_SECONDS`: a tutorial takes far longer than a hint) and each occurrence is drawn
lognormal around it. The defaults are rough classroom figures in line with the study's
reports (children made roughly 8 to 23 attempts per 15-minute session).

All draws take a ``numpy.random.Generator`` and work elementwise on arrays, so the reference
simulator (one child) and the vectorised one (many children) share them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from atpomdp.tutoring.actions import HelpAction

#: Median engaged first-attempt time (seconds) of a child with pace 1, by problem level 1..5.
LEVEL_SECONDS: tuple[float, ...] = (20.0, 30.0, 45.0, 60.0, 80.0)

#: Median duration (seconds) of each help action, in :class:`HelpAction` order.
HELP_SECONDS: tuple[float, ...] = (
    2.0,  # no-action: the robot moves straight on (or says "have another go")
    120.0,  # interactive-tutorial: a comparable problem filled in box by box by the child
    60.0,  # worked-example: the robot narrates a comparable problem's steps
    15.0,  # hint: the box structure or a spoken rule
    25.0,  # think-aloud: the child says how they would solve it
    60.0,  # break: a game of tic-tac-toe
)


def _positive(name: str, value: float) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not np.isfinite(value)
        or value <= 0
    ):
        raise ValueError(
            f"The '{name}' timing setting must be a positive number. Got {value!r} instead."
        )


def _non_negative(name: str, value: float) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not np.isfinite(value)
        or value < 0
    ):
        raise ValueError(
            f"The '{name}' timing setting must be a number >= 0. Got {value!r} instead."
        )


@dataclass(frozen=True)
class TimingSettings:
    """The time distributions of simulated children (defaults documented in the module).

    Attributes
    ----------
    level_seconds : tuple of float, length 5
        Median engaged first-attempt seconds by problem level 1..5 (pace 1).
    pace_sigma : float
        Spread (sigma of the log) of each child's pace factor around 1.
    attempt_sigma : float
        Spread of one engaged attempt's time around the child's median.
    retry_factor : float
        Second and third attempts at a problem take this fraction of a first attempt's time.
    rapid_guess_share : float
        Share of disengaged attempts that are rapid guesses (the rest are off-task).
    rapid_guess_seconds, rapid_guess_sigma : float
        Median and spread of a rapid guess.
    off_task_factor, off_task_sigma : float
        An off-task attempt's median is this many times the engaged median; and its spread.
    help_seconds : tuple of float, length 6
        Median seconds of each help action, in :class:`HelpAction` order.
    help_sigma : float
        Spread of one help action's duration around its median.
    minimum_seconds : float
        No attempt or help is shorter than this.
    """

    level_seconds: tuple[float, ...] = LEVEL_SECONDS
    pace_sigma: float = 0.3
    attempt_sigma: float = 0.3
    retry_factor: float = 0.7
    rapid_guess_share: float = 0.5
    rapid_guess_seconds: float = 5.0
    rapid_guess_sigma: float = 0.5
    off_task_factor: float = 3.0
    off_task_sigma: float = 0.4
    help_seconds: tuple[float, ...] = field(default=HELP_SECONDS)
    help_sigma: float = 0.25
    minimum_seconds: float = 1.0

    def __post_init__(self) -> None:
        if len(self.level_seconds) != 5:
            raise ValueError(
                "The 'level_seconds' timing setting needs one median per level 1..5. Got "
                f"{list(self.level_seconds)} instead."
            )
        for level, seconds in enumerate(self.level_seconds, start=1):
            _positive(f"level_seconds[{level}]", seconds)
        if len(self.help_seconds) != len(HelpAction):
            raise ValueError(
                "The 'help_seconds' timing setting needs one median per help action "
                f"({len(HelpAction)}). "
                f"Got {list(self.help_seconds)} instead."
            )
        for action, seconds in zip(HelpAction, self.help_seconds, strict=True):
            _positive(f"help_seconds[{action.label}]", seconds)
        for name in ("retry_factor", "rapid_guess_seconds", "off_task_factor", "minimum_seconds"):
            _positive(name, getattr(self, name))
        for name in (
            "pace_sigma",
            "attempt_sigma",
            "rapid_guess_sigma",
            "off_task_sigma",
            "help_sigma",
        ):
            _non_negative(name, getattr(self, name))
        share = self.rapid_guess_share
        if (
            isinstance(share, bool)
            or not isinstance(share, (int, float))
            or not 0.0 <= share <= 1.0
        ):
            raise ValueError(
                f"The 'rapid_guess_share' timing setting must be in [0, 1]. Got {share!r} instead."
            )


DEFAULT_TIMING = TimingSettings()


def draw_paces(
    rng: np.random.Generator, n: int, settings: TimingSettings = DEFAULT_TIMING
) -> np.ndarray:
    """Each child's pace factor (median 1), shape (n,)."""
    return np.exp(settings.pace_sigma * rng.standard_normal(n))


def engaged_median(
    pace: np.ndarray,
    level: np.ndarray,
    retry: np.ndarray,
    settings: TimingSettings = DEFAULT_TIMING,
) -> np.ndarray:
    """The child's median engaged time for a problem of ``level`` (1..5); arrays broadcast."""
    base = np.asarray(settings.level_seconds, dtype=float)[np.asarray(level, dtype=np.int64) - 1]
    return base * np.asarray(pace, dtype=float) * np.where(retry, settings.retry_factor, 1.0)


def draw_attempt_seconds(
    rng: np.random.Generator,
    pace: np.ndarray,
    level: np.ndarray,
    retry: np.ndarray,
    engaged: np.ndarray,
    settings: TimingSettings = DEFAULT_TIMING,
) -> np.ndarray:
    """Seconds of one attempt per child; all arguments broadcast to one shape (n,).

    Draws one standard normal and one uniform per child whatever the engagement, so how many
    random numbers are used does not depend on the children's states.
    """
    pace, level, retry, engaged = np.broadcast_arrays(
        np.asarray(pace, dtype=float),
        np.asarray(level),
        np.asarray(retry, dtype=bool),
        np.asarray(engaged, dtype=bool),
    )
    n = pace.shape
    normal = rng.standard_normal(n)
    guess = rng.random(n) < settings.rapid_guess_share
    median = engaged_median(pace, level, retry, settings)
    engaged_t = median * np.exp(settings.attempt_sigma * normal)
    rapid_t = settings.rapid_guess_seconds * np.exp(settings.rapid_guess_sigma * normal)
    off_task_t = settings.off_task_factor * median * np.exp(settings.off_task_sigma * normal)
    seconds = np.where(engaged, engaged_t, np.where(guess, rapid_t, off_task_t))
    return np.maximum(seconds, settings.minimum_seconds)


def draw_help_seconds(
    rng: np.random.Generator, actions: np.ndarray, settings: TimingSettings = DEFAULT_TIMING
) -> np.ndarray:
    """Seconds each help action takes (actions as :class:`HelpAction` values), same shape."""
    actions = np.asarray(actions, dtype=np.int64)
    median = np.asarray(settings.help_seconds, dtype=float)[actions]
    seconds = median * np.exp(settings.help_sigma * rng.standard_normal(actions.shape))
    return np.maximum(seconds, settings.minimum_seconds)
