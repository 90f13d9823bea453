"""The pretest and posttest: the same 8 long-division questions, each scored for accuracy
(the answer is right) and for strategy (the long-division steps are right), one point each.

score = points / possible points. A child's pretest score also gives the knowledge level the
first session's belief starts from (:func:`knowledge_level_for_score`).

A test is entered by a researcher as points, or taken by the child on the tablet: a
:class:`TestRun` goes through the questions, takes the child's long-division boxes and answer
for each (or a skip), never says whether they are right, and gives the :class:`TestScore` at
the end. The robot's lines for a test are at the end of this module.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import Utterance
from atpomdp.tutoring.content.answers import NotAnAnswer, parse_answer
from atpomdp.tutoring.content.division import DivisionProblem, LongDivisionLayout
from atpomdp.tutoring.content.test_questions import TEST_QUESTIONS
from atpomdp.tutoring.script import NOD, POINT, WAVE


@dataclass(frozen=True)
class TestScore:
    """Per-question points (0/1) for accuracy and strategy, and the overall score in [0, 1]."""

    __test__ = False  # not a pytest test class, whatever its name

    accuracy: tuple[int, ...]
    strategy: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.accuracy) != len(self.strategy) or not self.accuracy:
            raise ValueError("accuracy and strategy need one point per question")
        for name, points in (("accuracy", self.accuracy), ("strategy", self.strategy)):
            if any(p not in (0, 1) for p in points):
                raise ValueError(
                    f"The '{name}' points must each be 0 or 1. Got {list(points)} instead."
                )

    @property
    def points(self) -> int:
        return sum(self.accuracy) + sum(self.strategy)

    @property
    def possible(self) -> int:
        return 2 * len(self.accuracy)

    @property
    def score(self) -> float:
        """:func:`~atpomdp.tutoring.rules.scores_from_points` for this one test."""
        return float(
            rules.scores_from_points(np.array([self.accuracy]), np.array([self.strategy]))[0]
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "accuracy": list(self.accuracy),
            "strategy": list(self.strategy),
            "score": self.score,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TestScore:
        return cls(tuple(int(x) for x in data["accuracy"]), tuple(int(x) for x in data["strategy"]))


def score_test(accuracy: Sequence[bool | int], strategy: Sequence[bool | int]) -> TestScore:
    return TestScore(tuple(int(bool(a)) for a in accuracy), tuple(int(bool(s)) for s in strategy))


def knowledge_level_for_score(score: float) -> int:
    """The knowledge level (0-3) a pretest score puts a child at
    (:func:`~atpomdp.tutoring.rules.knowledge_levels`)."""
    if not 0.0 <= score <= 1.0:
        raise ValueError(f"A test score must be in [0, 1]. Got {score} instead.")
    return int(rules.knowledge_levels(np.array([score]))[0])


def normalized_learning_gain(pre: float, post: float) -> float | None:
    """(post - pre) / (1 - pre) (:func:`~atpomdp.tutoring.rules.learning_gains`); ``None`` for
    a perfect pretest, where it is undefined."""
    gain = float(rules.learning_gains(np.array([pre]), np.array([post]))[0])
    return None if math.isnan(gain) else gain


# --- taking the test on the tablet --------------------------------------------------------

TestKind = Literal["pretest", "posttest"]
TEST_KINDS: tuple[TestKind, ...] = ("pretest", "posttest")
#: The format of :meth:`TestRun.to_state`; a saved run in another format is refused.
RUN_FORMAT = 1
#: Longest entry a box takes (more than any box of a test question needs, so the limit says
#: nothing about the number that belongs there).
MAX_BOX_DIGITS = 6
#: Longest answer text a question takes.
MAX_ANSWER_CHARS = 64


class InvalidTestInput(ValueError):
    """An input a :class:`TestRun` cannot take; the run is left as it was. The message says
    what was wrong in words a child (or the programmer) can act on."""


class TestNotFinishedError(RuntimeError):
    """The run was asked for its score before every question had been answered or skipped."""

    __test__ = False  # not a pytest test class, whatever its name


@dataclass(frozen=True)
class QuestionResponse:
    """What the child gave for one question: the entry of each box they filled (by box id,
    digits as typed) and the answer typed (``None`` when the question was skipped)."""

    boxes: dict[str, str]
    answer: str | None

    @property
    def skipped(self) -> bool:
        return self.answer is None


def score_question(problem: DivisionProblem, response: QuestionResponse) -> tuple[int, int]:
    """(accuracy, strategy) points of one response: accuracy when the answer is right (the
    remainder too), strategy when every box of the long-division structure (quotient digits,
    products, differences, digits brought down) holds its number. A skipped question earns
    neither."""
    if response.answer is None:
        return 0, 0
    try:
        given = parse_answer(response.answer)
    except NotAnAnswer:
        accuracy = 0
    else:
        accuracy = int((given.quotient, given.remainder) == (problem.quotient, problem.remainder))
    boxes = problem.layout().boxes
    strategy = int(
        all(
            box.box_id in response.boxes and int(response.boxes[box.box_id]) == box.value
            for box in boxes
        )
    )
    return accuracy, strategy


class TestRun:
    """A child taking the pretest or the posttest, one question at a time.

    For the current question the child fills boxes of its long-division structure
    (:meth:`fill_box`, in any order, changing them as often as they like), then gives the
    answer (:meth:`answer`) or skips the question (:meth:`skip`); either moves on to the next
    question. Nothing the run returns says whether an entry is right: it is a test. Once every
    question is done, :meth:`score` gives the :class:`TestScore`.

    :meth:`to_state` and :meth:`from_state` save and restore the run exactly (JSON data), so a
    reload or a restart continues at the same question with the same boxes filled.

    Examples
    --------
    >>> run = TestRun("pretest", questions=TEST_QUESTIONS[:1])  # 56 ÷ 7
    >>> for box_id, text in [("q0", "8"), ("p0", "56"), ("d0", "0")]:
    ...     run.fill_box(box_id, text)
    >>> run.answer("8")
    >>> run.finished, run.score().to_dict()
    (True, {'accuracy': [1], 'strategy': [1], 'score': 1.0})
    """

    __test__ = False  # not a pytest test class, whatever its name

    def __init__(
        self, kind: TestKind = "pretest", questions: Sequence[DivisionProblem] = TEST_QUESTIONS
    ) -> None:
        if kind not in TEST_KINDS:
            raise ValueError(
                f"The 'kind' of a test run must be 'pretest' or 'posttest'. Got {kind!r} instead."
            )
        if not questions or not all(isinstance(q, DivisionProblem) for q in questions):
            raise ValueError(
                "The 'questions' of a test run must be a non-empty sequence of DivisionProblem. "
                f"Got {questions!r} instead."
            )
        self.kind: TestKind = kind
        self.questions: tuple[DivisionProblem, ...] = tuple(questions)
        self._layouts = [q.layout() for q in self.questions]
        self._responses: list[QuestionResponse] = []
        self._boxes: dict[str, str] = {}

    # --- where the run stands ---------------------------------------------------------------

    @property
    def question_index(self) -> int:
        """The current question, counted from 0 (``len(questions)`` once finished)."""
        return len(self._responses)

    @property
    def finished(self) -> bool:
        return len(self._responses) == len(self.questions)

    @property
    def question(self) -> DivisionProblem | None:
        """The question being answered (``None`` once finished)."""
        return None if self.finished else self.questions[self.question_index]

    @property
    def responses(self) -> tuple[QuestionResponse, ...]:
        """The responses to the questions done so far, in order."""
        return tuple(self._responses)

    @property
    def boxes(self) -> dict[str, str]:
        """The boxes of the current question filled so far (box id to digits)."""
        return dict(self._boxes)

    # --- inputs -------------------------------------------------------------------------------

    def fill_box(self, box_id: str, text: str) -> None:
        """Enter ``text`` (digits) in a box of the current question; empty text clears it."""
        layout = self._current_layout()
        if not isinstance(box_id, str) or box_id not in {box.box_id for box in layout.boxes}:
            known = ", ".join(box.box_id for box in layout.boxes)
            raise InvalidTestInput(
                f"The 'box' must be one of this question's boxes ({known}). Got {box_id!r} instead."
            )
        if not isinstance(text, str):
            raise InvalidTestInput(f"A box takes digits as text. Got {text!r} instead.")
        digits = text.strip()
        if not digits:
            self._boxes.pop(box_id, None)
            return
        if not (digits.isascii() and digits.isdigit()) or len(digits) > MAX_BOX_DIGITS:
            raise InvalidTestInput(
                f"Type only numbers in a box, at most {MAX_BOX_DIGITS} digits. Got {text!r} "
                "instead."
            )
        self._boxes[box_id] = digits

    def answer(self, text: str) -> None:
        """Give the answer to the current question (for example ``16`` or ``16 R 1``) and move on.

        Text that is not an answer at all is refused with a message saying how to type one;
        whether the answer is right is not told.
        """
        self._current_layout()
        if not isinstance(text, str) or len(text) > MAX_ANSWER_CHARS:
            raise InvalidTestInput(
                f"An answer must be text of at most {MAX_ANSWER_CHARS} characters. Got {text!r} "
                "instead."
            )
        try:
            parse_answer(text)
        except NotAnAnswer as exc:
            raise InvalidTestInput(str(exc)) from None
        self._move_on(text.strip())

    def skip(self) -> None:
        """Leave the current question unanswered (no points) and move on."""
        self._current_layout()
        self._move_on(None)

    def _move_on(self, answer: str | None) -> None:
        self._responses.append(QuestionResponse(self._boxes, answer))
        self._boxes = {}

    def _current_layout(self) -> LongDivisionLayout:
        if self.finished:
            raise InvalidTestInput(
                "The test is finished: every question has been answered or skipped."
            )
        return self._layouts[self.question_index]

    # --- the result -----------------------------------------------------------------------

    def score(self) -> TestScore:
        """The points of every question; only once the run is finished."""
        if not self.finished:
            raise TestNotFinishedError(
                f"The test is at question {self.question_index + 1} of {len(self.questions)}; "
                "it has a score once every question has been answered or skipped."
            )
        points = [
            score_question(q, r) for q, r in zip(self.questions, self._responses, strict=True)
        ]
        return TestScore(tuple(a for a, _ in points), tuple(s for _, s in points))

    # --- for screens ------------------------------------------------------------------------

    def view(self) -> dict[str, Any]:
        """What the tablet shows: the question, its empty box structure with the child's
        entries, and how far the test has got. It holds no right values and no marks."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "n_questions": len(self.questions),
            "question_number": min(self.question_index + 1, len(self.questions)),
            "finished": self.finished,
            "question": None,
            "layout": None,
            "entries": {},
        }
        problem = self.question
        if problem is not None:
            out["question"] = {
                "id": problem.problem_id,
                "dividend": problem.dividend,
                "divisor": problem.divisor,
                "expression": problem.expression,
                "word_text": problem.word_text,
            }
            out["layout"] = self._layouts[self.question_index].to_dict(include_values=False)
            out["entries"] = dict(self._boxes)
        return out

    # --- what the robot says ------------------------------------------------------------------

    def question_lines(self) -> list[Utterance]:
        """The robot reads out the current question (nothing once the run is finished)."""
        problem = self.question
        if problem is None:
            return []
        number, total = self.question_index + 1, len(self.questions)
        if problem.word_text:
            heading = TEST_WORD_QUESTION_LINE.format(number=number, total=total)
            return [Utterance(heading, POINT), Utterance(problem.word_text, POINT)]
        line = TEST_QUESTION_LINE.format(
            number=number, total=total, dividend=problem.dividend, divisor=problem.divisor
        )
        return [Utterance(line, POINT)]

    def opening(self) -> list[Utterance]:
        """What the robot says as the test starts: what it is, that there is no help this
        time, how to skip; then the first question."""
        intro = [
            Utterance(TEST_INTRO_LINES[self.kind], WAVE),
            Utterance(TEST_NO_HELP_LINE, NOD),
            Utterance(TEST_HOW_LINE, POINT),
        ]
        return intro + self.question_lines()

    def resume_lines(self) -> list[Utterance]:
        """What the robot says to a tablet that (re)connects in the middle of the test."""
        return [Utterance(TEST_RESUME_LINE, WAVE), *self.question_lines()]

    def closing(self) -> list[Utterance]:
        """What the robot says when the test is over (no marks: it is a test)."""
        lines = TEST_DONE_LINES[self.kind]
        return [
            Utterance(text, WAVE if i == len(lines) - 1 else NOD) for i, text in enumerate(lines)
        ]

    # --- saving -----------------------------------------------------------------------------

    def to_state(self) -> dict[str, Any]:
        """The whole run as JSON-compatible data; :meth:`from_state` restores it exactly."""
        return {
            "format": RUN_FORMAT,
            "kind": self.kind,
            "questions": [q.to_dict() for q in self.questions],
            "responses": [{"boxes": dict(r.boxes), "answer": r.answer} for r in self._responses],
            "boxes": dict(self._boxes),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> TestRun:
        """Restore a run saved by :meth:`to_state`. The saved inputs are taken again through
        the same checks as the child's, so a state no run could reach is refused
        (``ValueError`` naming the place)."""
        if not isinstance(state, dict):
            raise ValueError(f"A saved test run must be a JSON object. Got {state!r} instead.")
        expected = {"format", "kind", "questions", "responses", "boxes"}
        if set(state) != expected:
            raise ValueError(
                f"A saved test run must have exactly the fields {sorted(expected)}. Got "
                f"{sorted(state)} instead."
            )
        if state["format"] != RUN_FORMAT:
            raise ValueError(
                f"The 'format' of a saved test run must be {RUN_FORMAT}. Got {state['format']!r} "
                "instead."
            )
        if not isinstance(state["questions"], list):
            raise ValueError(
                f"The 'questions' of a saved test run must be a list. Got {state['questions']!r} "
                "instead."
            )
        run = cls(state["kind"], [DivisionProblem.from_dict(q) for q in state["questions"]])
        responses = state["responses"]
        if not isinstance(responses, list) or len(responses) > len(run.questions):
            raise ValueError(
                "The 'responses' of a saved test run must be a list of at most "
                f"{len(run.questions)} responses. Got {responses!r} instead."
            )
        for number, response in enumerate(responses, start=1):
            where = f"response {number} of the saved test run"
            if not isinstance(response, dict) or set(response) != {"boxes", "answer"}:
                raise ValueError(
                    f"The {where} must be an object with 'boxes' and 'answer'. Got {response!r} "
                    "instead."
                )
            run._replay_boxes(response["boxes"], where)
            try:
                if response["answer"] is None:
                    run.skip()
                else:
                    run.answer(response["answer"])
            except InvalidTestInput as exc:
                raise ValueError(f"The 'answer' of the {where} is not valid: {exc}") from None
        run._replay_boxes(state["boxes"], "current question of the saved test run")
        return run

    def _replay_boxes(self, boxes: object, where: str) -> None:
        if not isinstance(boxes, dict):
            raise ValueError(
                f"The 'boxes' of the {where} must be an object. Got {boxes!r} instead."
            )
        if boxes and self.finished:
            raise ValueError(f"The {where} has boxes but the test is finished. Got {boxes!r}.")
        for box_id, text in boxes.items():
            if not isinstance(text, str) or not text or text != text.strip():
                raise ValueError(
                    f"The box {box_id!r} of the {where} must hold digits. Got {text!r} instead."
                )
            try:
                self.fill_box(box_id, text)
            except InvalidTestInput as exc:
                raise ValueError(f"The box {box_id!r} of the {where} is not valid: {exc}") from None


# --- what the robot says during a test ------------------------------------------------------

#: The robot's introduction: what the test is, that it gives no help, how to skip.
TEST_INTRO_LINES: dict[str, str] = {
    "pretest": "Before we start, let's see what you know about division.",
    "posttest": "Let's see what you know about division now.",
}
TEST_NO_HELP_LINE = "This is a little test, so I won't help this time. Just try your best!"
TEST_HOW_LINE = (
    "Fill in the boxes to show your working, then type your answer. If you are stuck, you can "
    "skip a question."
)
TEST_QUESTION_LINE = "Question {number} of {total}: what is {dividend} divided by {divisor}?"
TEST_WORD_QUESTION_LINE = "Question {number} of {total}."
TEST_RESUME_LINE = "Welcome back! Let's carry on with the test."
TEST_DONE_LINES: dict[str, tuple[str, ...]] = {
    "pretest": ("All done with the test. Thank you for trying so hard!",),
    "posttest": (
        "All done with the test. Thank you for trying so hard!",
        "Goodbye, and well done for all your work!",
    ),
}
