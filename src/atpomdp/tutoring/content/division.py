"""Long-division problems and the exact steps of the standard (bracket, "bus stop") algorithm.

The steps and the box layout are the single source of truth for everything the tutor shows
about a division: the hint draws the empty boxes, the worked example fills them while the robot
narrates, and the interactive tutorial checks the child's entry in each box against them.

Layout coordinates: ``column`` c (0-based) is the c-th digit of the dividend, counted from the
left; the divisor is drawn to the left of column 0. Row 0 holds the quotient, row 1 the dividend;
step j writes its product on row ``2 + 2j`` and its difference on row ``3 + 2j``, and the digit
brought down after step j goes on the difference row, one column to the right, so that the
difference and the brought-down digit read together as the next partial dividend.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

#: The divisors a problem may have (the times tables up to 12).
MIN_DIVISOR, MAX_DIVISOR = 1, 12
#: The difficulty levels a problem may have (see :mod:`atpomdp.tutoring.content.levels`).
MIN_LEVEL, MAX_LEVEL = 1, 5


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class DivisionStep:
    """One quotient digit of the standard long-division algorithm: divide, multiply, subtract.

    ``partial_dividend`` is the number divided at this step, ``quotient_digit`` how many times
    the divisor goes into it, ``product`` that digit times the divisor and ``difference`` what is
    left after subtracting. ``brought_down`` is the dividend digit brought down after the
    subtraction (``None`` at the last step, whose difference is the remainder). ``column`` is
    the dividend column the quotient digit sits above; the product and the difference are
    right-aligned under it, and the brought-down digit sits in ``column + 1``.
    """

    index: int
    partial_dividend: int
    quotient_digit: int
    product: int
    difference: int
    brought_down: int | None
    column: int

    @property
    def bring_down_column(self) -> int | None:
        """The column of the digit brought down after this step (``None`` at the last step)."""
        return None if self.brought_down is None else self.column + 1

    @property
    def next_partial_dividend(self) -> int | None:
        """The partial dividend of the next step: the difference with the brought-down digit."""
        return None if self.brought_down is None else self.difference * 10 + self.brought_down


def _check_operands(dividend: object, divisor: object, where: str) -> None:
    if not _is_int(dividend) or dividend < 1:  # type: ignore[operator]
        raise ValueError(
            f"The 'dividend' of {where} must be a positive integer. Got {dividend!r} instead."
        )
    if not _is_int(divisor) or not MIN_DIVISOR <= divisor <= MAX_DIVISOR:  # type: ignore[operator]
        raise ValueError(
            f"The 'divisor' of {where} must be an integer in {MIN_DIVISOR}..{MAX_DIVISOR}. Got "
            f"{divisor!r} instead."
        )


def long_division_steps(dividend: int, divisor: int) -> list[DivisionStep]:
    """The steps of ``dividend ÷ divisor`` by the standard long-division algorithm.

    There is one step per quotient digit, starting at the first column where the leading digits
    of the dividend make a number at least as large as the divisor. When the whole dividend is
    smaller than the divisor there is a single step with quotient digit 0 and the dividend as
    its difference (the remainder).

    Examples
    --------
    >>> [(s.partial_dividend, s.quotient_digit, s.product, s.difference, s.brought_down)
    ...  for s in long_division_steps(156, 12)]
    [(15, 1, 12, 3, 6), (36, 3, 36, 0, None)]
    """
    _check_operands(dividend, divisor, "long_division_steps")
    digits = [int(ch) for ch in str(dividend)]
    last = len(digits) - 1

    # The first step divides the shortest prefix that is at least the divisor (or the whole
    # dividend when even that is smaller than the divisor).
    column, partial = 0, digits[0]
    while partial < divisor and column < last:
        column += 1
        partial = partial * 10 + digits[column]

    steps: list[DivisionStep] = []
    while True:
        quotient_digit = partial // divisor
        product = quotient_digit * divisor
        difference = partial - product
        brought_down = digits[column + 1] if column < last else None
        steps.append(
            DivisionStep(
                index=len(steps),
                partial_dividend=partial,
                quotient_digit=quotient_digit,
                product=product,
                difference=difference,
                brought_down=brought_down,
                column=column,
            )
        )
        if brought_down is None:
            return steps
        partial = difference * 10 + brought_down
        column += 1


class BoxKind(StrEnum):
    """What a box of the long-division structure holds."""

    QUOTIENT = "quotient"
    PRODUCT = "product"
    DIFFERENCE = "difference"
    BRING_DOWN = "bring-down"


#: The prefix of a box id by kind: step j's boxes are ``q{j}``, ``p{j}``, ``d{j}``, ``b{j}``.
BOX_ID_PREFIX = {
    BoxKind.QUOTIENT: "q",
    BoxKind.PRODUCT: "p",
    BoxKind.DIFFERENCE: "d",
    BoxKind.BRING_DOWN: "b",
}


@dataclass(frozen=True)
class Box:
    """One box of the long-division structure, with the number that belongs in it.

    ``column`` is the column of the box's rightmost digit (numbers are right-aligned under the
    digit they belong to) and ``width`` its number of digits, so it spans ``first_column`` to
    ``column``.
    """

    box_id: str
    kind: BoxKind
    step: int
    row: int
    column: int
    width: int
    value: int

    @property
    def first_column(self) -> int:
        return self.column - self.width + 1

    def to_dict(self, *, include_value: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.box_id,
            "kind": str(self.kind),
            "step": self.step,
            "row": self.row,
            "column": self.column,
            "width": self.width,
        }
        if include_value:
            out["value"] = self.value
        return out


def _box(kind: BoxKind, step: int, row: int, column: int, value: int) -> Box:
    return Box(f"{BOX_ID_PREFIX[kind]}{step}", kind, step, row, column, len(str(value)), value)


@dataclass(frozen=True)
class LongDivisionLayout:
    """The long-division box structure of one division.

    ``boxes`` are in the order a child fills them: for each step the quotient digit, the
    product, the difference, then the digit brought down. The grid has ``n_rows`` rows and
    ``n_columns`` dividend columns (see the module docstring for the coordinates).
    """

    dividend: int
    divisor: int
    steps: tuple[DivisionStep, ...]
    boxes: tuple[Box, ...]

    @property
    def n_rows(self) -> int:
        return 2 + 2 * len(self.steps)

    @property
    def n_columns(self) -> int:
        return len(str(self.dividend))

    def box(self, box_id: str) -> Box:
        for box in self.boxes:
            if box.box_id == box_id:
                return box
        raise KeyError(f"no box {box_id!r} in the layout of {self.dividend} ÷ {self.divisor}")

    def to_dict(self, *, include_values: bool = True) -> dict[str, Any]:
        """JSON-serialisable layout; ``include_values=False`` gives the empty structure."""
        return {
            "dividend": self.dividend,
            "divisor": self.divisor,
            "n_rows": self.n_rows,
            "n_columns": self.n_columns,
            "boxes": [box.to_dict(include_value=include_values) for box in self.boxes],
        }


def long_division_layout(dividend: int, divisor: int) -> LongDivisionLayout:
    """The boxes of ``dividend ÷ divisor`` in the standard structure, in filling order."""
    steps = long_division_steps(dividend, divisor)
    boxes: list[Box] = []
    for step in steps:
        j, column = step.index, step.column
        boxes.append(_box(BoxKind.QUOTIENT, j, 0, column, step.quotient_digit))
        boxes.append(_box(BoxKind.PRODUCT, j, 2 + 2 * j, column, step.product))
        boxes.append(_box(BoxKind.DIFFERENCE, j, 3 + 2 * j, column, step.difference))
        if step.brought_down is not None:
            boxes.append(_box(BoxKind.BRING_DOWN, j, 3 + 2 * j, column + 1, step.brought_down))
    return LongDivisionLayout(dividend, divisor, tuple(steps), tuple(boxes))


@dataclass(frozen=True)
class DivisionProblem:
    """One division the child solves: ``dividend ÷ divisor`` at a difficulty level.

    ``word_text`` is the problem told as a short story with a question (``None`` for a bare
    division). Validated on construction.
    """

    problem_id: str
    dividend: int
    divisor: int
    level: int
    word_text: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.problem_id, str) or not self.problem_id.strip():
            raise ValueError(
                "The 'problem_id' of a problem must be a non-empty string. Got "
                f"{self.problem_id!r} instead."
            )
        _check_operands(self.dividend, self.divisor, f"problem {self.problem_id!r}")
        if not _is_int(self.level) or not MIN_LEVEL <= self.level <= MAX_LEVEL:
            raise ValueError(
                f"The 'level' of problem {self.problem_id!r} must be an integer in "
                f"{MIN_LEVEL}..{MAX_LEVEL}. "
                f"Got {self.level!r} instead."
            )
        if self.word_text is not None and (
            not isinstance(self.word_text, str) or not self.word_text.strip()
        ):
            raise ValueError(
                f"The 'word_text' of problem {self.problem_id!r} must be a non-empty string or "
                "None. "
                f"Got {self.word_text!r} instead."
            )

    @property
    def quotient(self) -> int:
        return self.dividend // self.divisor

    @property
    def remainder(self) -> int:
        return self.dividend % self.divisor

    @property
    def numbers(self) -> tuple[int, int]:
        """``(dividend, divisor)``: two problems with the same numbers are the same division."""
        return (self.dividend, self.divisor)

    @property
    def expression(self) -> str:
        """The bare division as shown on screen, e.g. ``156 ÷ 12``."""
        return f"{self.dividend} ÷ {self.divisor}"

    @property
    def answer_text(self) -> str:
        """The answer as a child would write it, e.g. ``16 R 1`` (``16`` without a remainder)."""
        return f"{self.quotient} R {self.remainder}" if self.remainder else str(self.quotient)

    def steps(self) -> list[DivisionStep]:
        return long_division_steps(self.dividend, self.divisor)

    def layout(self) -> LongDivisionLayout:
        return long_division_layout(self.dividend, self.divisor)

    def to_dict(self) -> dict[str, Any]:
        return {
            "problem_id": self.problem_id,
            "dividend": self.dividend,
            "divisor": self.divisor,
            "level": self.level,
            "word_text": self.word_text,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DivisionProblem:
        """Rebuild a problem from :meth:`to_dict` output (validated like any new problem)."""
        if not isinstance(data, dict):
            raise ValueError(f"A saved problem must be a JSON object. Got {data!r} instead.")
        missing = [
            name for name in ("problem_id", "dividend", "divisor", "level") if name not in data
        ]
        if missing:
            raise ValueError(
                f"A saved problem is missing the field(s) {', '.join(map(repr, missing))}. Got "
                f"{data!r}."
            )
        unknown = sorted(set(data) - {"problem_id", "dividend", "divisor", "level", "word_text"})
        if unknown:
            raise ValueError(
                f"A saved problem has unknown field(s) {', '.join(map(repr, unknown))}. Got "
                f"{data!r}."
            )
        return cls(
            data["problem_id"],
            data["dividend"],
            data["divisor"],
            data["level"],
            data.get("word_text"),
        )
