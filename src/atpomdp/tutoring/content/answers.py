"""Reading the answers children type: ``16``, ``16 R 1``, ``16r1``, ``16 remainder 1``...

An answer is a whole-number quotient with an optional remainder, written after ``R``, ``r``,
``rem`` or ``remainder`` (a full stop or comma may follow the quotient or the word). Spaces
anywhere and leading zeros are fine; ``16 R 0`` is the same answer as ``16``. Anything else is
not an answer, and :class:`NotAnAnswer` says, in words a child can follow, how to type one.

Typed text longer than :data:`MAX_ANSWER_CHARS` is refused before any pattern runs, and every
pattern matches in time linear in its input (no two adjacent repeats can share characters, and
searches start only at the beginning of a digit run), so no input makes the parser slow.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from atpomdp.tutoring.content.division import DivisionProblem

#: The longest text read as an answer ("123456 remainder 11" has 19 characters).
MAX_ANSWER_CHARS = 40

_REMAINDER_WORD = r"(?:remainder|rem|r)"
# "\s*(?:,\s*)?" rather than "\s*,?\s*": two adjacent space runs would backtrack quadratically.
_AFTER_QUOTIENT = r"\s*(?:,\s*)?"
_AFTER_WORD = r"\s*(?:[.:]\s*)?"
_ANSWER = re.compile(
    rf"([0-9]+){_AFTER_QUOTIENT}(?:{_REMAINDER_WORD}{_AFTER_WORD}([0-9]+))?", re.IGNORECASE
)
_REMAINDER_WITHOUT_NUMBER = re.compile(
    rf"[0-9]+{_AFTER_QUOTIENT}{_REMAINDER_WORD}\s*[.:]?", re.IGNORECASE
)
_REMAINDER_WITHOUT_QUOTIENT = re.compile(rf"{_REMAINDER_WORD}{_AFTER_WORD}[0-9]+", re.IGNORECASE)
_NEGATIVE = re.compile(r"-\s*[0-9]")
_THOUSANDS = re.compile(r"[0-9]{1,3}(?:,[0-9]{3})+")
_DECIMAL = re.compile(r"[0-9]*[.,][0-9]+")
# The look-behind starts a search only at the first digit of a run (linear, not quadratic).
_FRACTION = re.compile(r"(?<![0-9])[0-9]+\s*/\s*[0-9]")

EXAMPLE = "for example 16 or 16 R 1"


class NotAnAnswer(ValueError):
    """Typed text that is not an answer; the message tells the child how to type one."""


@dataclass(frozen=True)
class ParsedAnswer:
    """A typed answer: the quotient and the remainder (0 when none was typed)."""

    quotient: int
    remainder: int = 0

    def __str__(self) -> str:
        return f"{self.quotient} R {self.remainder}" if self.remainder else str(self.quotient)


def parse_answer(text: str) -> ParsedAnswer:
    """The answer typed in ``text``; raises :class:`NotAnAnswer` when it is not one."""
    if not isinstance(text, str):
        raise NotAnAnswer(f"Type your answer as a number, {EXAMPLE}.")
    cleaned = text.strip()
    if len(cleaned) > MAX_ANSWER_CHARS:
        raise NotAnAnswer(f"That is too long for an answer. Type just the number, {EXAMPLE}.")
    match = _ANSWER.fullmatch(cleaned)
    if match is not None:
        return ParsedAnswer(int(match.group(1)), int(match.group(2) or 0))
    if not cleaned:
        raise NotAnAnswer(f"Type your answer first, {EXAMPLE}.")
    if _NEGATIVE.search(cleaned):
        raise NotAnAnswer(
            f"The answer here is never below zero. Type it without the minus sign, {EXAMPLE}."
        )
    if _FRACTION.search(cleaned):
        raise NotAnAnswer(
            "Write what is left over as a remainder instead of a fraction, for example 16 R 1."
        )
    if _THOUSANDS.fullmatch(cleaned):
        raise NotAnAnswer(
            f"Type the number without commas, for example {cleaned.replace(',', '')}."
        )
    if _DECIMAL.fullmatch(cleaned):
        raise NotAnAnswer(
            "Use whole numbers, with a remainder if something is left over, for example 16 R 1."
        )
    if _REMAINDER_WITHOUT_NUMBER.fullmatch(cleaned):
        raise NotAnAnswer("Put the remainder's number after the R, for example 16 R 1.")
    if _REMAINDER_WITHOUT_QUOTIENT.fullmatch(cleaned):
        raise NotAnAnswer("Put the answer before the remainder, for example 16 R 1.")
    raise NotAnAnswer(f"I could not read that as an answer. Type it with numbers, {EXAMPLE}.")


def check_answer(problem: DivisionProblem, text: str) -> bool:
    """Whether ``text`` is the right answer to ``problem``.

    Both the quotient and the remainder must be right, so a correct quotient without the
    remainder is wrong when the remainder is not zero. Raises :class:`NotAnAnswer` for text that
    is not an answer at all (the engine should ask again rather than count an attempt).
    """
    answer = parse_answer(text)
    return answer.quotient == problem.quotient and answer.remainder == problem.remainder


def is_close(answer: ParsedAnswer, problem: DivisionProblem) -> bool:
    """Whether a wrong answer is close: the quotient right and only the remainder wrong (or
    missing), or the remainder right and the quotient off in exactly one digit (as many digits
    as the right one, one of them different: 31 or 22 for 21, not 12 or 2; a one-digit
    quotient only one away: 6 or 8 for 7)."""
    if answer.quotient == problem.quotient and answer.remainder == problem.remainder:
        return False
    if answer.quotient == problem.quotient:
        return True
    if answer.remainder != problem.remainder:
        return False
    typed, right = str(answer.quotient), str(problem.quotient)
    if len(right) == 1:
        return abs(answer.quotient - problem.quotient) == 1
    return len(typed) == len(right) and sum(a != b for a, b in zip(typed, right, strict=True)) == 1
