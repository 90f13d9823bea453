"""The robot's everyday lines, kept as data so they can be reviewed, translated or replaced.

Each function returns what the robot says at one moment of a session as a list of
:class:`~atpomdp.tutoring.actions.Utterance`. Where there are several ways to say it, the
``variant`` argument picks one deterministically: ``variant % len(lines)``, so a session can
rotate through them (for instance by problem number) and still replay identically.

Gestures are named by the constants below; a robot maps each name to a motion and a screen
may ignore them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

from atpomdp.tutoring.actions import Utterance
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.content.talk import spoken_answer

T = TypeVar("T")

WAVE = "wave"
NOD = "nod"
POINT = "point"
THINK = "think"
CELEBRATE = "celebrate"
#: Every gesture name the script uses.
GESTURES = frozenset({WAVE, NOD, POINT, THINK, CELEBRATE})

#: The robot introduces itself in the first session.
FIRST_GREETING_LINES: tuple[tuple[str, str], ...] = (
    (
        "Hi! I'm your robot tutor. This is our first session: we're going to practise division.",
        "Let's get started!",
    ),
    (
        "Hello! I'm a robot, and I love division problems. Welcome to our first session.",
        "Ready? Let's begin!",
    ),
    (
        "Hi there! I'm your math buddy. In our first session we'll solve division problems.",
        "Let's start!",
    ),
)
#: Later sessions; ``{session}`` is the session number.
GREETING_LINES: tuple[tuple[str, str], ...] = (
    ("Hi! Welcome back. This is session {session}.", "Let's do some more division!"),
    (
        "Hello again! It's good to see you. Welcome to session {session}.",
        "Are you ready for some new problems?",
    ),
    ("Hey, you're back! Ready for session {session}?", "Let's get started!"),
)
#: The first problem of a session (never "the next problem").
FIRST_QUESTION_LINES: tuple[str, ...] = (
    "Here is our first problem.",
    "Let's start with this one.",
    "Here's the first problem for you.",
)
#: Every later problem of a session.
QUESTION_LINES: tuple[str, ...] = (
    "Here is the next problem.",
    "Let's try this one.",
    "Here's a new problem for you.",
    "Okay, on to the next problem.",
)
WORD_PROBLEM_LINES: tuple[str, ...] = (
    "Here is a story problem. Let me read it to you.",
    "Let's try a word problem. Listen carefully.",
    "This one is a story. I'll read it out.",
)
#: Read after the introduction of a problem without word text.
EXPRESSION_LINE = "What is {dividend} divided by {divisor}?"
#: Back to the same problem after help (a game, a tutorial): never "a new problem".
SAME_QUESTION_LINE = "Here is your problem again."
RIGHT_ANSWER_LINES: tuple[tuple[str, str], ...] = (
    ("That's right!", CELEBRATE),
    ("Great job, you got it!", CELEBRATE),
    ("Correct! Nice work.", NOD),
    ("Yes, that's the answer. Well done!", CELEBRATE),
    ("Exactly right!", NOD),
)
#: Said after a wrong first attempt (the child has two more tries).
WRONG_FIRST_LINES: tuple[str, ...] = (
    "Not quite. Let's try again.",
    "That's not it, but that's okay. Have another try.",
    "Hmm, not this time. Let's give it another go.",
)
#: Said after a wrong second attempt (one try left).
WRONG_SECOND_LINES: tuple[str, ...] = (
    "That's still not right. You have one more try.",
    "Not yet, but you're working hard. Try one more time.",
    "Let's look at it again. You have one more try.",
)
#: Said instead after a wrong first or second attempt that was close (see
#: :func:`atpomdp.tutoring.content.answers.is_close`).
CLOSE_LINES: tuple[str, ...] = (
    "Close, but not quite. Let's try again.",
    "So close! Just one part is off. Have another go.",
)
#: Said after a wrong third attempt, before the robot shows the answer.
WRONG_THIRD_LINES: tuple[str, ...] = (
    "That wasn't it either. That was a tricky one.",
    "Not quite. Don't worry, this one was hard.",
    "That's okay, everyone finds some problems tricky.",
)
#: The answer, shown and said after the last wrong attempt.
ANSWER_LINE = "The answer is {answer}."
#: How to get it: exact, and with a remainder.
EXACT_WAY_LINE = (
    "{divisor} goes into {dividend} {quotient} times, because {quotient} times {divisor} is "
    "{dividend}."
)
REMAINDER_WAY_LINE = (
    "{divisor} goes into {dividend} {quotient} times: {quotient} times {divisor} is {product},"
    " and {dividend} minus {product} leaves {remainder}."
)
MOVE_ON_LINE = "Let's move on to the next one."
GOODBYE_LINES: tuple[tuple[str, str], ...] = (
    ("That's all for today. You worked really hard!", "Goodbye, see you next time!"),
    ("We're done with session {session}. Great work today!", "Bye for now!"),
    ("Time to stop for today. I had fun doing division with you.", "See you soon!"),
)
BACK_FROM_BREAK_LINES: tuple[str, ...] = (
    "That was fun! Now let's get back to the problem.",
    "Good game! Let's go back to the problem we were working on.",
    "Okay, break's over. Let's try that problem again.",
)


def _pick(lines: Sequence[T], variant: int) -> T:
    if isinstance(variant, bool) or not isinstance(variant, int):
        raise ValueError(
            f"The 'variant' of a script line must be an integer. Got {variant!r} instead."
        )
    return lines[variant % len(lines)]


def _count_checked(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"The '{name}' must be an integer >= {minimum}. Got {value!r} instead.")
    return value


def _session_checked(session_number: int) -> int:
    return _count_checked("session_number", session_number, minimum=1)


def greeting(session_number: int, variant: int = 0) -> list[Utterance]:
    """What the robot says when a session starts; it introduces itself in session 1."""
    session = _session_checked(session_number)
    lines = FIRST_GREETING_LINES if session == 1 else GREETING_LINES
    hello, start = _pick(lines, variant)
    return [
        Utterance(hello.format(session=session), WAVE),
        Utterance(start.format(session=session), NOD),
    ]


def introduce_question(
    dividend: int, divisor: int, word_text: str | None = None, variant: int = 0, first: bool = False
) -> list[Utterance]:
    """Introduce a problem: read its word text when it has one, else read out the division.

    ``first`` is the session's first problem, which is never called "the next problem".
    """
    _count_checked("dividend", dividend, minimum=0)
    _count_checked("divisor", divisor, minimum=1)
    if word_text is not None and word_text.strip():
        return [
            Utterance(_pick(WORD_PROBLEM_LINES, variant), POINT),
            Utterance(word_text.strip(), None),
        ]
    return [
        Utterance(_pick(FIRST_QUESTION_LINES if first else QUESTION_LINES, variant), POINT),
        Utterance(EXPRESSION_LINE.format(dividend=dividend, divisor=divisor), None),
    ]


def same_question(dividend: int, divisor: int, word_text: str | None = None) -> list[Utterance]:
    """Back to the problem the child was on (after a game or a tutorial): the same one again."""
    _count_checked("dividend", dividend, minimum=0)
    _count_checked("divisor", divisor, minimum=1)
    if word_text is not None and word_text.strip():
        return [Utterance(SAME_QUESTION_LINE, POINT), Utterance(word_text.strip(), None)]
    return [
        Utterance(SAME_QUESTION_LINE, POINT),
        Utterance(EXPRESSION_LINE.format(dividend=dividend, divisor=divisor), None),
    ]


def right_answer(variant: int = 0) -> list[Utterance]:
    """Praise for a right answer."""
    text, gesture = _pick(RIGHT_ANSWER_LINES, variant)
    return [Utterance(text, gesture)]


def wrong_answer(attempt: int, variant: int = 0, close: bool = False) -> list[Utterance]:
    """What the robot says after wrong attempt number ``attempt`` (1 or 2) on a problem;
    ``close`` when the answer was close (then, and only then, "close, but not quite").

    After the third, :func:`out_of_tries` says it.
    """
    if isinstance(attempt, bool) or not isinstance(attempt, int) or not 1 <= attempt <= 2:
        raise ValueError(
            f"The 'attempt' of a wrong answer with tries left must be 1 or 2. Got {attempt!r} "
            "instead."
        )
    if close:
        return [Utterance(_pick(CLOSE_LINES, variant), THINK)]
    lines = WRONG_FIRST_LINES if attempt == 1 else WRONG_SECOND_LINES
    return [Utterance(_pick(lines, variant), THINK)]


def out_of_tries(
    problem: DivisionProblem, variant: int = 0, moving_on: bool = True
) -> list[Utterance]:
    """After the third wrong attempt: comfort, the right answer and how to get it, then (when
    another problem follows, ``moving_on``) that the tutor moves on."""
    quotient, remainder = problem.quotient, problem.remainder
    numbers = {
        "dividend": problem.dividend,
        "divisor": problem.divisor,
        "quotient": quotient,
        "remainder": remainder,
    }
    way = REMAINDER_WAY_LINE if remainder else EXACT_WAY_LINE
    lines = [
        Utterance(_pick(WRONG_THIRD_LINES, variant), NOD),
        Utterance(ANSWER_LINE.format(answer=spoken_answer(problem)), POINT),
        Utterance(way.format(product=quotient * problem.divisor, **numbers), None),
    ]
    return lines + [Utterance(MOVE_ON_LINE, POINT)] if moving_on else lines


def goodbye(session_number: int, variant: int = 0) -> list[Utterance]:
    """What the robot says when a session ends."""
    session = _session_checked(session_number)
    done, bye = _pick(GOODBYE_LINES, variant)
    return [
        Utterance(done.format(session=session), NOD),
        Utterance(bye.format(session=session), WAVE),
    ]


def back_from_break(variant: int = 0) -> list[Utterance]:
    """What the robot says after the tic-tac-toe break, going back to the same problem."""
    return [Utterance(_pick(BACK_FROM_BREAK_LINES, variant), POINT)]
