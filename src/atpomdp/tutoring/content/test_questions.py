"""The pretest and posttest questions, kept apart from practice.

The same 8 questions are the pretest and the posttest (scored in
:mod:`atpomdp.tutoring.assessment`). A child must never practise them: a problem bank leaves
their numbers out of the practice sequence, worked examples and tutorials, whatever the
problem's id or word text (see :class:`~atpomdp.tutoring.content.bank.ProblemBank`).
"""

from __future__ import annotations

from atpomdp.tutoring.content.division import DivisionProblem

#: The test's questions: from small exact divisions to a four-digit dividend with remainder.
TEST_QUESTIONS: tuple[DivisionProblem, ...] = (
    DivisionProblem("T1", 56, 7, 1),
    DivisionProblem("T2", 84, 4, 2),
    DivisionProblem("T3", 96, 6, 3),
    DivisionProblem("T4", 75, 4, 4),
    DivisionProblem("T5", 372, 6, 3),
    DivisionProblem("T6", 529, 4, 4),
    DivisionProblem("T7", 4836, 6, 5),
    DivisionProblem("T8", 7153, 8, 5),
)

#: (dividend, divisor) of every test question: never a practice problem.
TEST_NUMBERS: frozenset[tuple[int, int]] = frozenset(q.numbers for q in TEST_QUESTIONS)
