"""The hint: the long-division structure of the current problem, or a spoken rule at level 1.

For levels 2-5 the help panel shows the empty boxes of the current problem (divisor and dividend
in place) while the robot suggests how to begin. The boxes are a picture of where each step goes,
not a form: the child works the steps out and types the answer, so the words never ask them to
fill the boxes in. Level-1 problems take a single step, so the
boxes would add little: the robot says a rule built from the problem's numbers instead
("Division is the opposite of multiplication: what times 4 makes 28?"). Passive: the activity is
finished as soon as it is opened.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from atpomdp.tutoring.actions import HelpAction, Utterance
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.content.talk import pick
from atpomdp.tutoring.help.base import HelpActivity

#: Levels at which the hint is a spoken rule rather than the box structure.
RULE_LEVELS = (1,)


def _rule_text(problem: DivisionProblem, variant: int) -> str:
    v, d = problem.divisor, problem.dividend
    if problem.remainder == 0:
        options: tuple[str, ...] = (
            f"Division is the opposite of multiplication: what times {v} makes {d}?",
            f"Think of your {v} times table: which number times {v} gives {d}?",
            f"Dividing undoes multiplying. Count up in {v}s until you reach {d}: how many {v}s "
            "did you count?",
        )
    else:
        options = (
            f"Division is the opposite of multiplication: what times {v} gets closest to {d} "
            "without going over? What is left over is the remainder.",
            f"Think of your {v} times table: which number times {v} comes closest to {d} without "
            "going past it? Then see how many are left over.",
        )
    return pick(options, variant)


def _structure_text(problem: DivisionProblem, variant: int) -> str:
    v, first = problem.divisor, problem.steps()[0].partial_dividend
    # The boxes are shown, not filled in: the words ask the child to look at them and work the
    # steps out, then type the answer, never to write in them.
    options = (
        f"Look at the long-division boxes: they show where each step goes. Start on the left: "
        f"how many times does {v} go into {first}?",
        f"Here are the long-division boxes for {problem.dividend} divided by {v}. Remember the "
        "steps: divide, multiply, subtract, bring down.",
        "The boxes show the steps, one at a time: divide, multiply, subtract, then bring down "
        f"the next digit. Begin with {first} divided by {v}.",
    )
    return pick(options, variant)


class _HintState(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    action: Literal["hint"]
    problem: dict[str, Any]
    variant: int = Field(ge=0)


class Hint(HelpActivity):
    """A hint about the current problem; ``variant`` picks the phrasing."""

    action: ClassVar[HelpAction] = HelpAction.HINT

    def __init__(self, problem: DivisionProblem, variant: int = 0) -> None:
        if not isinstance(problem, DivisionProblem):
            raise TypeError(
                f"The 'problem' of a Hint must be a DivisionProblem. Got {type(problem).__name__} "
                "instead."
            )
        if isinstance(variant, bool) or not isinstance(variant, int) or variant < 0:
            raise ValueError(
                f"The 'variant' of a Hint must be a non-negative integer. Got {variant!r} instead."
            )
        self.problem = problem
        self.variant = variant

    @property
    def mode(self) -> Literal["rule", "structure"]:
        """``rule`` (spoken rule, no boxes) or ``structure`` (the empty long-division boxes)."""
        return "rule" if self.problem.level in RULE_LEVELS else "structure"

    @property
    def text(self) -> str:
        """What the robot says (and the panel shows as a caption)."""
        if self.mode == "rule":
            return _rule_text(self.problem, self.variant)
        return _structure_text(self.problem, self.variant)

    def opening(self) -> list[Utterance]:
        return [Utterance(self.text, "point")]

    def view(self) -> dict[str, Any]:
        layout = (
            None if self.mode == "rule" else self.problem.layout().to_dict(include_values=False)
        )
        return {
            "action": self.action.label,
            "mode": self.mode,
            "problem": self.problem.to_dict(),
            "text": self.text,
            "layout": layout,
        }

    @property
    def finished(self) -> bool:
        return True

    def summary(self) -> dict[str, Any]:
        return {"problem_id": self.problem.problem_id, "mode": self.mode, "variant": self.variant}

    def to_state(self) -> dict[str, Any]:
        return {
            "action": self.action.label,
            "problem": self.problem.to_dict(),
            "variant": self.variant,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Hint:
        try:
            saved = _HintState.model_validate(state)
        except ValidationError as exc:
            raise ValueError(f"A saved hint state is not valid: {exc}") from None
        return cls(DivisionProblem.from_dict(saved.problem), saved.variant)
