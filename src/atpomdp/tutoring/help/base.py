"""The interface every help activity offers to the session engine and the screens."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

from atpomdp.tutoring.actions import HelpAction, Utterance
from atpomdp.tutoring.content.division import DivisionProblem


class InvalidHelpInput(ValueError):
    """Input an activity cannot take (not a number, an occupied square...). Nothing changes."""


@dataclass(frozen=True)
class Feedback:
    """The activity's answer to one input: what the robot says and whether the input was right."""

    utterances: tuple[Utterance, ...]
    accepted: bool
    finished: bool
    data: dict[str, Any] = field(default_factory=dict)


class HelpActivity(ABC):
    """One help action in progress.

    Passive activities (think-aloud, hint, worked example) are finished as soon as they are
    opened: the screen shows them while the child tries the problem again. Interactive ones
    (the tutorial, the tic-tac-toe break) take inputs through :meth:`submit` until finished.
    Every activity can be saved with :meth:`to_state` and restored with :meth:`from_state`
    exactly, so a session that crashes mid-activity resumes at the same point.
    """

    action: ClassVar[HelpAction]

    @abstractmethod
    def opening(self) -> list[Utterance]:
        """What the robot says when the activity starts."""

    @abstractmethod
    def view(self) -> dict[str, Any]:
        """JSON-serialisable description of what the help panel shows now."""

    @property
    @abstractmethod
    def finished(self) -> bool: ...

    def submit(self, value: str) -> Feedback:
        """Take one input from the child; raises :class:`InvalidHelpInput` for input it cannot
        use."""
        raise InvalidHelpInput("There is nothing to type here right now.")

    def summary(self) -> dict[str, Any]:
        """Facts for the event log when the activity finishes."""
        return {}

    @abstractmethod
    def to_state(self) -> dict[str, Any]:
        """JSON-serialisable state from which :meth:`from_state` rebuilds this activity exactly."""

    @classmethod
    @abstractmethod
    def from_state(cls, state: dict[str, Any]) -> HelpActivity: ...


def _division_problem(owner: str, name: str, value: object) -> DivisionProblem:
    if not isinstance(value, DivisionProblem):
        raise TypeError(
            f"The '{name}' of {owner} must be a DivisionProblem. Got {type(value).__name__} "
            "instead."
        )
    return value


def check_example_arguments(owner: str, problem: object, example: object, variant: object) -> None:
    """Validate what a help activity on a comparable problem is built from.

    ``owner`` names the activity with its article ("a WorkedExample") for the messages.
    """
    problem = _division_problem(owner, "problem", problem)
    example = _division_problem(owner, "example", example)
    if example.numbers == problem.numbers:
        raise ValueError(
            f"The 'example' of {owner} must differ from the current problem. "
            f"Got {example.expression} for both."
        )
    if isinstance(variant, bool) or not isinstance(variant, int) or variant < 0:
        raise ValueError(
            f"The 'variant' of {owner} must be a non-negative integer. Got {variant!r} instead."
        )
