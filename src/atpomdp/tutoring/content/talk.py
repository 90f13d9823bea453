"""What the robot says about the boxes of a long division: prompts, explanations, feedback.

Shared by the help activities so that the hint, the worked example and the tutorial describe a
step in the same words. ``variant`` picks among phrasings deterministically, so a saved activity
says the same thing when restored.
"""

from __future__ import annotations

from collections.abc import Sequence

from atpomdp.tutoring.content.division import (
    Box,
    BoxKind,
    DivisionProblem,
    DivisionStep,
    LongDivisionLayout,
)

PRAISE = ("Yes, that's right!", "Great job!", "Well done!", "Exactly right!", "You got it!")
ENCOURAGE = ("Not quite.", "Almost, let's look again.", "Good try, but not yet.")


def pick(options: Sequence[str], variant: int, salt: int = 0) -> str:
    """One of ``options``, chosen by ``variant`` (and ``salt``, to vary along a sequence)."""
    return options[(variant + salt) % len(options)]


def spoken_answer(problem: DivisionProblem) -> str:
    """The answer as the robot says it: ``16 remainder 1``, or ``16``."""
    if problem.remainder:
        return f"{problem.quotient} remainder {problem.remainder}"
    return str(problem.quotient)


def times_count(count: int) -> str:
    """``1 time``, ``3 times``: how often the divisor goes into a number, said properly."""
    return f"{count} time" if count == 1 else f"{count} times"


def _start_note(layout: LongDivisionLayout, step: DivisionStep) -> str:
    """At the first step, why the division starts where it does ("" when it starts at digit 1)."""
    if step.index != 0 or step.column == 0 or step.partial_dividend < layout.divisor:
        return ""
    too_small = str(layout.dividend)[: step.column]
    return (
        f"{layout.divisor} doesn't go into {too_small}, so we start with {step.partial_dividend}. "
    )


def box_prompt(layout: LongDivisionLayout, box: Box, variant: int = 0) -> str:
    """The question that asks the child for this box's number."""
    step = layout.steps[box.step]
    v, partial = layout.divisor, step.partial_dividend
    if box.kind is BoxKind.QUOTIENT:
        options = (
            f"How many times does {v} go into {partial}?",
            f"How many {v}s fit into {partial}?",
        )
        return _start_note(layout, step) + pick(options, variant)
    if box.kind is BoxKind.PRODUCT:
        q = step.quotient_digit
        return pick(
            (f"Now multiply: what is {q} times {v}?", f"Multiply {q} by {v}. What do you get?"),
            variant,
        )
    if box.kind is BoxKind.DIFFERENCE:
        p = step.product
        return pick(
            (
                f"Now subtract: what is {partial} take away {p}?",
                f"Subtract {p} from {partial}. What is left?",
            ),
            variant,
        )
    return pick(
        (
            "Which digit do we bring down next?",
            f"Bring down the next digit of {layout.dividend}. Which digit is it?",
        ),
        variant,
    )


def box_explanation(layout: LongDivisionLayout, box: Box) -> str:
    """Why this box holds its number, as one sentence the robot can say."""
    step = layout.steps[box.step]
    v, partial, q = layout.divisor, step.partial_dividend, step.quotient_digit
    if box.kind is BoxKind.QUOTIENT:
        if q == 0:
            return f"{v} doesn't go into {partial}, so the digit on top is 0."
        return (
            f"{_start_note(layout, step)}{v} goes into {partial} {times_count(q)}, so the digit "
            f"on top is {q}."
        )
    if box.kind is BoxKind.PRODUCT:
        return f"{q} times {v} is {step.product}, so we write {step.product} under {partial}."
    if box.kind is BoxKind.DIFFERENCE:
        return f"{partial} take away {step.product} leaves {step.difference}."
    return f"We bring down the {step.brought_down}, which makes {step.next_partial_dividend}."


def wrong_entry_feedback(layout: LongDivisionLayout, box: Box, value: int, variant: int = 0) -> str:
    """Feedback on a wrong number in this box that points at the mistake without giving it away."""
    step = layout.steps[box.step]
    v, partial, q = layout.divisor, step.partial_dividend, step.quotient_digit
    opener = pick(ENCOURAGE, variant)
    if box.kind is BoxKind.QUOTIENT:
        if value * v > partial:
            return (
                f"{opener} {value} times {v} is {value * v}, which is more than {partial}. Try a "
                "smaller number."
            )
        left = partial - value * v
        return (
            f"{opener} {value} times {v} is {value * v}, and {partial} take away {value * v} "
            f"leaves {left}: another {v} still fits. Try a bigger number."
        )
    if box.kind is BoxKind.PRODUCT:
        return f"{opener} Check your multiplication: {q} times {v} is...?"
    if box.kind is BoxKind.DIFFERENCE:
        extra = f" What is left must be smaller than {v}." if value >= v else ""
        return f"{opener} Check your subtraction: {partial} take away {step.product} is...?{extra}"
    return (
        f"{opener} Look at {layout.dividend} again: which digit comes right after the ones we "
        "have used?"
    )
