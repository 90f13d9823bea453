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
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np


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


@dataclass(frozen=True)
class SpeedSettings:
    """The rule's settings; the defaults are the deployed tutor's."""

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


DEFAULT_SETTINGS = SpeedSettings()


#: The longest an attempt may take (an hour; a session is 15 minutes). A longer report is an
#: error, not a time: one absurd time would skew the child's z-scores for every later attempt.
MAX_ATTEMPT_SECONDS = 3600.0


def checked_attempt_seconds(seconds: float) -> float:
    """``seconds`` as the time of a new attempt, or :class:`ValueError` saying the bounds."""
    value = _checked_seconds(seconds)
    if value > MAX_ATTEMPT_SECONDS:
        raise ValueError(
            f"The 'seconds' of an attempt must be at most {MAX_ATTEMPT_SECONDS:g}. Got {seconds!r} instead."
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


def reference_times(earlier: np.ndarray, settings: SpeedSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """The earlier times the mean and std are taken over: sorted, trimmed when there are enough.

    ``earlier`` has shape ``(n,)``; the result has shape ``(n - 2 * cut,)`` with
    ``cut = int(trim_fraction * n)`` when ``n > trim_above``, else ``cut = 0``.
    """
    ordered = np.sort(np.asarray(earlier, dtype=float))
    n = ordered.shape[0]
    if n <= settings.trim_above:
        return ordered
    cut = int(settings.trim_fraction * n)
    return ordered[cut : n - cut]


def z_score(
    earlier: np.ndarray, seconds: float, settings: SpeedSettings = DEFAULT_SETTINGS
) -> float | None:
    """``(seconds - mean) / std`` over the reference times, or ``None`` during the warm-up.

    With a zero spread (all reference times equal) the result is 0.0 for an equal time and
    ``+inf`` / ``-inf`` for a longer / shorter one.
    """
    t = _checked_seconds(seconds)
    earlier = np.asarray(earlier, dtype=float)
    if earlier.shape[0] < settings.warmup_attempts:
        return None
    ref = reference_times(earlier, settings)
    if ref[0] == ref[-1]:
        # Decided on the raw values: a mean of equal floats can be off by one rounding step.
        common = float(ref[0])
        return 0.0 if t == common else math.copysign(math.inf, t - common)
    return float((t - ref.mean()) / ref.std())


def classify_time(
    earlier: np.ndarray, seconds: float, settings: SpeedSettings = DEFAULT_SETTINGS
) -> Speed:
    """The speed of an attempt of ``seconds`` given the child's ``earlier`` times, shape (n,)."""
    z = z_score(earlier, seconds, settings)
    if z is None:
        return Speed.MEDIUM
    if z > settings.slow_z:
        return Speed.SLOW
    if z < settings.fast_z:
        return Speed.FAST
    return Speed.MEDIUM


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
