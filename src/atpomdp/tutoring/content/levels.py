"""The five difficulty levels of the deployed tutor's division problems, as exact predicates.

The deployed tutor described its levels in words (level 1: small two-digit divisions with
single-digit quotients; 2: two/three-digit by 2-4 with no regrouping; 3: two/three-digit by 3-8
with regrouping; 4: with remainders; 5: four/five-digit dividends). Here each becomes a precise
rule on ``(dividend, divisor)``, stated in terms of the standard long-division steps of
:func:`~atpomdp.tutoring.content.division.long_division_steps`. "Regrouping" means that some
step leaves a non-zero difference that is carried into the next partial dividend.

The rules are chosen so that no pair belongs to two levels:

1. dividend 10..99, divisor 2..9, no remainder, quotient 1..9 (a single step).
2. dividend 10..999, divisor 2..4, quotient at least 10, and every step's difference is 0
   (each partial dividend divides exactly: no regrouping, no remainder), e.g. 84 ÷ 4.
3. dividend 10..999, divisor 3..8, quotient at least 10, no remainder, and some step before the
   last leaves a non-zero difference (regrouping), e.g. 72 ÷ 3.
4. dividend 10..999, divisor 2..9, quotient at least 10, non-zero remainder, e.g. 73 ÷ 3.
5. dividend 1000..99999 (four or five digits), divisor 2..9, any remainder, e.g. 4821 ÷ 7.

Divisors stop at 9 in every level: the levels practise long division by a single digit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from atpomdp.tutoring.content.division import MAX_LEVEL, MIN_LEVEL, long_division_steps


def _level_1(dividend: int, divisor: int) -> bool:
    return dividend % divisor == 0 and dividend // divisor <= 9


def _level_2(dividend: int, divisor: int) -> bool:
    if dividend // divisor < 10:
        return False
    return all(step.difference == 0 for step in long_division_steps(dividend, divisor))


def _level_3(dividend: int, divisor: int) -> bool:
    if dividend // divisor < 10 or dividend % divisor != 0:
        return False
    return any(step.difference != 0 for step in long_division_steps(dividend, divisor)[:-1])


def _level_4(dividend: int, divisor: int) -> bool:
    return dividend // divisor >= 10 and dividend % divisor != 0


def _level_5(dividend: int, divisor: int) -> bool:
    return True


@dataclass(frozen=True)
class Level:
    """One difficulty level: its ranges and the rule beyond them that a division must meet."""

    number: int
    description: str
    min_dividend: int
    max_dividend: int
    divisors: tuple[int, ...]
    _rule: Callable[[int, int], bool]

    def matches(self, dividend: int, divisor: int) -> bool:
        """Whether ``dividend ÷ divisor`` is a problem of this level."""
        if not self.min_dividend <= dividend <= self.max_dividend or divisor not in self.divisors:
            return False
        return self._rule(dividend, divisor)


LEVELS: dict[int, Level] = {
    1: Level(
        1,
        "two-digit dividend, single-digit quotient, no remainder",
        10,
        99,
        tuple(range(2, 10)),
        _level_1,
    ),
    2: Level(
        2,
        "two/three-digit dividend by 2-4, every step exact (no regrouping)",
        10,
        999,
        (2, 3, 4),
        _level_2,
    ),
    3: Level(
        3,
        "two/three-digit dividend by 3-8 with regrouping, no remainder",
        10,
        999,
        tuple(range(3, 9)),
        _level_3,
    ),
    4: Level(
        4,
        "two/three-digit dividend by 2-9 with a remainder",
        10,
        999,
        tuple(range(2, 10)),
        _level_4,
    ),
    5: Level(5, "four/five-digit dividend by 2-9", 1000, 99999, tuple(range(2, 10)), _level_5),
}

#: Levels whose problems are few enough to list (all but level 5).
LISTABLE_LEVELS = (1, 2, 3, 4)


def get_level(level: int) -> Level:
    if isinstance(level, bool) or not isinstance(level, int) or level not in LEVELS:
        raise ValueError(
            f"The 'level' must be an integer in {MIN_LEVEL}..{MAX_LEVEL}. Got {level!r} instead."
        )
    return LEVELS[level]


def matches(level: int, dividend: int, divisor: int) -> bool:
    """Whether ``dividend ÷ divisor`` belongs to ``level``."""
    return get_level(level).matches(dividend, divisor)


def level_of(dividend: int, divisor: int) -> int | None:
    """The level ``dividend ÷ divisor`` belongs to, or ``None`` when it fits none."""
    for number, level in LEVELS.items():
        if level.matches(dividend, divisor):
            return number
    return None


@cache
def level_members(level: int) -> tuple[tuple[int, int], ...]:
    """Every ``(dividend, divisor)`` of a listable level, sorted by dividend then divisor."""
    spec = get_level(level)
    if level not in LISTABLE_LEVELS:
        raise ValueError(
            f"Level {level} has too many problems to list; use generate({level}, rng) instead."
        )
    return tuple(
        (dividend, divisor)
        for dividend in range(spec.min_dividend, spec.max_dividend + 1)
        for divisor in spec.divisors
        if spec.matches(dividend, divisor)
    )


def generate(level: int, rng: np.random.Generator) -> tuple[int, int]:
    """A ``(dividend, divisor)`` drawn uniformly from all the problems of ``level``."""
    spec = get_level(level)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"The 'rng' of generate must be a numpy.random.Generator. Got {type(rng).__name__} "
            "instead."
        )
    if level in LISTABLE_LEVELS:
        members = level_members(level)
        return members[int(rng.integers(len(members)))]
    dividend = int(rng.integers(spec.min_dividend, spec.max_dividend + 1))
    divisor = spec.divisors[int(rng.integers(len(spec.divisors)))]
    return dividend, divisor
