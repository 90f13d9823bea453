"""The worked example: a comparable problem narrated step by step while its boxes fill in.

The engine chooses the example (see :func:`~atpomdp.tutoring.content.bank.comparable_problem`);
this activity only tells it. The narration is a list of steps, each one utterance and the ids
of the boxes the screen fills in once the robot has said it. Passive: finished once opened.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from atpomdp.tutoring.actions import HelpAction, Utterance
from atpomdp.tutoring.content.division import Box, BoxKind, DivisionProblem, LongDivisionLayout
from atpomdp.tutoring.content.talk import pick, spoken_answer, times_count
from atpomdp.tutoring.help.base import HelpActivity, check_example_arguments


@dataclass(frozen=True)
class NarrationStep:
    """One thing the robot says, and the boxes filled in after it (in filling order)."""

    utterance: Utterance
    fills: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {**self.utterance.to_dict(), "fills": list(self.fills)}


def _introduction(example: DivisionProblem, variant: int) -> str:
    d, v = example.dividend, example.divisor
    if example.word_text is not None:
        return (
            f"Let's look at a problem like yours. {example.word_text} That is {d} divided by {v}."
        )
    options = (
        f"Let's look at a problem like yours: {d} divided by {v}.",
        f"Watch how I solve one like yours: {d} divided by {v}.",
        f"Here is a problem a lot like yours: {d} divided by {v}. Let's work it out.",
    )
    return pick(options, variant)


def _box_narration(layout: LongDivisionLayout, box: Box, variant: int) -> str:
    step = layout.steps[box.step]
    v, partial, q = layout.divisor, step.partial_dividend, step.quotient_digit
    salt = box.step
    if box.kind is BoxKind.QUOTIENT:
        start = ""
        if step.index == 0 and step.column > 0 and partial >= v:
            start = (
                f"{v} doesn't go into {str(layout.dividend)[: step.column]}, so I start with "
                f"{partial}. "
            )
        if q == 0:
            return f"{start}{v} doesn't go into {partial}, so I write 0 on top."
        options = (
            f"How many times does {v} go into {partial}? {times_count(q).capitalize()}, so I "
            f"write {q} on top.",
            f"{v} goes into {partial} {times_count(q)}. I write {q} on top.",
        )
        return start + pick(options, variant, salt)
    if box.kind is BoxKind.PRODUCT:
        options = (
            f"{q} times {v} is {step.product}, so I write {step.product} underneath.",
            f"Now I multiply: {q} times {v} makes {step.product}.",
        )
        return pick(options, variant, salt)
    if box.kind is BoxKind.DIFFERENCE:
        options = (
            f"{partial} take away {step.product} leaves {step.difference}.",
            f"Then I subtract: {partial} minus {step.product} is {step.difference}.",
        )
        return pick(options, variant, salt)
    options = (
        f"Next I bring down the {step.brought_down}, which makes {step.next_partial_dividend}.",
        f"I bring down the {step.brought_down}. Now I have {step.next_partial_dividend}.",
    )
    return pick(options, variant, salt)


def _conclusion(example: DivisionProblem, variant: int, problem: DivisionProblem | None) -> str:
    """The last line: the example's answer, then what the child does next, which is to answer
    their own problem in the answer box (the example's boxes are not theirs to fill)."""
    d, v, answer = example.dividend, example.divisor, spoken_answer(example)
    yours = (
        "your problem" if problem is None else f"{problem.dividend} divided by {problem.divisor}"
    )
    options = (
        f"So {d} divided by {v} is {answer}. Now use the same steps for {yours}, and type your "
        "answer!",
        f"That's it: {d} divided by {v} is {answer}. Your turn: work out {yours} the same way and "
        "type your answer.",
    )
    return pick(options, variant)


def narrate(
    example: DivisionProblem, variant: int = 0, problem: DivisionProblem | None = None
) -> list[NarrationStep]:
    """The narration of ``example``: an introduction, one step per box, and the answer, with
    what to do next on ``problem`` (the child's own)."""
    layout = example.layout()
    steps = [NarrationStep(Utterance(_introduction(example, variant), "wave"))]
    for box in layout.boxes:
        steps.append(
            NarrationStep(Utterance(_box_narration(layout, box, variant), "point"), (box.box_id,))
        )
    steps.append(NarrationStep(Utterance(_conclusion(example, variant, problem), "nod")))
    return steps


class _WorkedExampleState(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    action: Literal["worked-example"]
    problem: dict[str, Any]
    example: dict[str, Any]
    variant: int = Field(ge=0)


class WorkedExample(HelpActivity):
    """A worked example for ``problem`` (the child's current one), told on ``example``."""

    action: ClassVar[HelpAction] = HelpAction.WORKED_EXAMPLE

    def __init__(
        self, problem: DivisionProblem, example: DivisionProblem, variant: int = 0
    ) -> None:
        check_example_arguments("a WorkedExample", problem, example, variant)
        self.problem = problem
        self.example = example
        self.variant = variant
        self.narration = narrate(example, variant, problem)

    def opening(self) -> list[Utterance]:
        return [step.utterance for step in self.narration]

    def view(self) -> dict[str, Any]:
        return {
            "action": self.action.label,
            "problem": self.problem.to_dict(),
            "example": self.example.to_dict(),
            "layout": self.example.layout().to_dict(include_values=True),
            "narration": [step.to_dict() for step in self.narration],
        }

    @property
    def finished(self) -> bool:
        return True

    def summary(self) -> dict[str, Any]:
        return {
            "problem_id": self.problem.problem_id,
            "example_id": self.example.problem_id,
            "example": self.example.expression,
            "narration_steps": len(self.narration),
            "variant": self.variant,
        }

    def to_state(self) -> dict[str, Any]:
        return {
            "action": self.action.label,
            "problem": self.problem.to_dict(),
            "example": self.example.to_dict(),
            "variant": self.variant,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> WorkedExample:
        try:
            saved = _WorkedExampleState.model_validate(state)
        except ValidationError as exc:
            raise ValueError(f"A saved worked-example state is not valid: {exc}") from None
        return cls(
            DivisionProblem.from_dict(saved.problem),
            DivisionProblem.from_dict(saved.example),
            saved.variant,
        )
