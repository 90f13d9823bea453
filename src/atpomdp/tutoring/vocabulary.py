"""The tutoring layer's vocabulary: the names every other layer uses for the study's arms, the
difficulty groups and the help actions, defined once here.

- :data:`Condition` / :data:`CONDITIONS`: the two arms of the study, ``pomdp`` (the AT-POMDP
  policy) and ``fixed`` (the paper's fixed progression), in the order a seeded tie-break
  indexes them.
- :data:`DifficultyGroup` / :data:`DIFFICULTY_GROUPS`: the two problem sequences, and
  :data:`DIFFICULTY_LEVELS`, the problem levels each one cycles through.
- :class:`~atpomdp.tutoring.actions.HelpAction`: the six help actions, in the model's order.
"""

from __future__ import annotations

from typing import Literal, get_args

from atpomdp.tutoring.actions import HelpAction

__all__ = [
    "CONDITIONS",
    "DIFFICULTY_GROUPS",
    "DIFFICULTY_LEVELS",
    "Condition",
    "DifficultyGroup",
    "HelpAction",
    "as_condition",
    "as_difficulty_group",
]

Condition = Literal["pomdp", "fixed"]
CONDITIONS: tuple[Condition, ...] = get_args(Condition)

DifficultyGroup = Literal["easy", "hard"]
DIFFICULTY_GROUPS: tuple[DifficultyGroup, ...] = get_args(DifficultyGroup)
#: The levels each group cycles through, one problem of each level in turn.
DIFFICULTY_LEVELS: dict[DifficultyGroup, tuple[int, ...]] = {"easy": (1, 2, 3), "hard": (3, 4, 5)}


def as_condition(value: str) -> Condition:
    """``value`` as a :data:`Condition`; raises ``ValueError`` naming the known ones."""
    for condition in CONDITIONS:
        if value == condition:
            return condition
    raise ValueError(f"A condition must be one of {', '.join(CONDITIONS)}. Got {value!r} instead.")


def as_difficulty_group(value: str) -> DifficultyGroup:
    """``value`` as a :data:`DifficultyGroup`; raises ``ValueError`` naming the known ones."""
    for group in DIFFICULTY_GROUPS:
        if value == group:
            return group
    raise ValueError(
        f"A difficulty group must be one of {', '.join(DIFFICULTY_GROUPS)}. Got {value!r} instead."
    )
