"""How fast an attempt was, relative to the same child's earlier attempts.

This is the deployed tutor's rule, which turns an attempt time into the speed half of the
model's observation (``R-slow`` ... ``W-fast``):

- the first ``warmup_attempts`` (10) attempts of a child count as medium;
- after that, ``z = (t - mean) / std`` over the child's *earlier* attempt times. When there are
  more than ``trim_above`` (10) earlier times, ``floor(trim_fraction * n)`` of them (10%, the
  same count ``scipy.stats.trim_mean`` cuts) are dropped from each end of the sorted times first,
  and the mean and std are taken over what remains. The std is the population std (``ddof=0``,
  numpy's default);
- slow if ``z > slow_z`` (2.0), fast if ``z < fast_z`` (-1.0), medium otherwise (a z exactly
  on a threshold is medium).

When every remaining earlier time is the same value the std is zero: a time equal to that value
is medium, a longer one slow and a shorter one fast (z is taken as +/- infinity).

Attempt times persist across sessions: save :meth:`SpeedClassifier.to_state` with the student.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from enum import Enum
from typing import Any

import numpy as np

from atpomdp.tutoring import rules
from atpomdp.tutoring.rules import SpeedSettings


class Speed(Enum):
    """Speed of one attempt; the value is the model's speed observation name."""

    SLOW = "slow"
    MEDIUM = "med"
    FAST = "fast"

    @property
    def label(self) -> str:
        """The parameter file's ``speed_obs`` name (``slow``, ``med``, ``fast``)."""
        return self.value

    @property
    def index(self) -> int:
        """Position in the parameter file's ``speed_obs`` list (slow 0, med 1, fast 2)."""
        return _SPEED_ORDER.index(self)

    @classmethod
    def from_label(cls, label: str) -> Speed:
        for speed in cls:
            if speed.value == label:
                return speed
        raise ValueError(f"Unknown speed label {label!r}; known: slow, med, fast.")


_SPEED_ORDER = (Speed.SLOW, Speed.MEDIUM, Speed.FAST)


DEFAULT_SETTINGS = SpeedSettings()


#: The longest an attempt may take (an hour; a session is 15 minutes). A longer report is an
#: error, not a time: one absurd time would skew the child's z-scores for every later attempt.
MAX_ATTEMPT_SECONDS = 3600.0


def checked_attempt_seconds(seconds: float) -> float:
    """``seconds`` as the time of a new attempt, or :class:`ValueError` saying the bounds."""
    value = _checked_seconds(seconds)
    if value > MAX_ATTEMPT_SECONDS:
        raise ValueError(
            f"The 'seconds' of an attempt must be at most {MAX_ATTEMPT_SECONDS:g}. Got "
            f"{seconds!r} instead."
        )
    return value


def _checked_seconds(seconds: float, field: str = "seconds") -> float:
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float, np.integer, np.floating)):
        raise ValueError(
            f"The '{field}' of an attempt must be a finite number >= 0. Got {seconds!r} instead."
        )
    value = float(seconds)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(
            f"The '{field}' of an attempt must be a finite number >= 0. Got {seconds!r} instead."
        )
    return value


def z_score(
    earlier: np.ndarray, seconds: float, settings: SpeedSettings = DEFAULT_SETTINGS
) -> float | None:
    """One attempt's z-score by :func:`~atpomdp.tutoring.rules.speed_z_scores` (a batch of
    one), or ``None`` during the warm-up."""
    t = _checked_seconds(seconds)
    earlier = np.asarray(earlier, dtype=float)
    z = rules.speed_z_scores(
        rules.sorted_history(earlier), np.array([earlier.shape[0]]), np.array([t]), settings
    )[0]
    return None if math.isnan(z) else float(z)


def classify_time(
    earlier: np.ndarray, seconds: float, settings: SpeedSettings = DEFAULT_SETTINGS
) -> Speed:
    """The speed of an attempt of ``seconds`` given the child's ``earlier`` times, shape (n,),
    by :func:`~atpomdp.tutoring.rules.classify_speeds` (a batch of one)."""
    t = _checked_seconds(seconds)
    earlier = np.asarray(earlier, dtype=float)
    index = rules.classify_speeds(
        rules.sorted_history(earlier), np.array([earlier.shape[0]]), np.array([t]), settings
    )[0]
    return _SPEED_ORDER[int(index)]


class SpeedClassifier:
    """One child's attempt times and the speed rule applied to them.

    Parameters
    ----------
    times
        The child's earlier attempt times in seconds, oldest first (from earlier sessions).
    settings
        The rule's settings; configuration, so not part of :meth:`to_state`.

    Examples
    --------
    >>> speeds = SpeedClassifier([18.0, 22.0] * 6)
    >>> speeds.classify(60.0).label
    'slow'
    >>> speeds.record(20.0).label
    'med'
    >>> len(speeds.times)
    13
    """

    def __init__(
        self, times: Iterable[float] = (), settings: SpeedSettings = DEFAULT_SETTINGS
    ) -> None:
        self.settings = settings
        self._times: list[float] = [_checked_seconds(t, f"times[{i}]") for i, t in enumerate(times)]

    @property
    def times(self) -> tuple[float, ...]:
        """Every recorded attempt time, oldest first."""
        return tuple(self._times)

    @property
    def in_warmup(self) -> bool:
        """Whether the next attempt still counts as medium regardless of its time."""
        return len(self._times) < self.settings.warmup_attempts

    def z_score(self, seconds: float) -> float | None:
        """The z-score an attempt of ``seconds`` would get now (``None`` during the warm-up)."""
        return z_score(np.asarray(self._times, dtype=float), seconds, self.settings)

    def classify(self, seconds: float) -> Speed:
        """The speed of an attempt of ``seconds`` against the times so far; records nothing."""
        return classify_time(np.asarray(self._times, dtype=float), seconds, self.settings)

    def record(self, seconds: float) -> Speed:
        """Classify an attempt against the earlier times, then add it to them."""
        speed = self.classify(checked_attempt_seconds(seconds))
        self._times.append(float(seconds))
        return speed

    def to_state(self) -> dict[str, Any]:
        return {"times": list(self._times)}

    @classmethod
    def from_state(
        cls, state: dict[str, Any], settings: SpeedSettings = DEFAULT_SETTINGS
    ) -> SpeedClassifier:
        times = state.get("times") if isinstance(state, dict) else None
        if not isinstance(times, list):
            raise ValueError(
                "The 'times' of a speed classifier state must be a list of seconds. "
                f"Got {times!r} instead."
            )
        return cls(times, settings)
