"""The interactive tutorial: the child fills a comparable problem's boxes, one at a time.

A state machine over the boxes of the example's long-division structure, in filling order. At
box ``position`` with ``tries`` wrong entries so far (0 or 1):

- a right entry fills the box (by the child) and moves to the next box;
- a first wrong entry gives feedback about that step and stays (tries becomes 1);
- a second wrong entry makes the robot fill the box, explaining it, and moves on;
- input that is not a whole number raises :class:`InvalidHelpInput` and changes nothing.

The tutorial is finished when every box is filled, so it takes at most ``2 * n_boxes`` entries.
"""

from __future__ import annotations

import re
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from atpomdp.tutoring.actions import HelpAction, Utterance
from atpomdp.tutoring.content.division import Box, DivisionProblem, LongDivisionLayout
from atpomdp.tutoring.content.talk import (
    PRAISE,
    box_explanation,
    box_prompt,
    pick,
    spoken_answer,
    wrong_entry_feedback,
)
from atpomdp.tutoring.help.base import (
    Feedback,
    HelpActivity,
    InvalidHelpInput,
    check_example_arguments,
)

#: Wrong entries at one box after which the robot fills it in.
MAX_WRONG_TRIES = 2

_WHOLE_NUMBER = re.compile(r"[0-9]+")


def _possible_wrong_tries(index: int, position: int) -> range:
    """Wrong tries box ``index`` can have at ``position``: a done box took 0-1 (the child filled it)
    or exactly 2 (the robot did); the current box has 0-1; later boxes have none yet."""
    if index < position:
        return range(MAX_WRONG_TRIES + 1)
    if index == position:
        return range(MAX_WRONG_TRIES)
    return range(1)


class _TutorialState(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    action: Literal["interactive-tutorial"]
    problem: dict[str, Any]
    example: dict[str, Any]
    variant: int = Field(ge=0)
    position: int = Field(ge=0)
    wrong_tries: list[int]
    robot_filled: list[str]


class InteractiveTutorial(HelpActivity):
    """A step-by-step tutorial for ``problem`` (the child's current one), worked on ``example``."""

    action: ClassVar[HelpAction] = HelpAction.INTERACTIVE_TUTORIAL

    def __init__(
        self, problem: DivisionProblem, example: DivisionProblem, variant: int = 0
    ) -> None:
        check_example_arguments("an InteractiveTutorial", problem, example, variant)
        self.problem = problem
        self.example = example
        self.variant = variant
        self.layout: LongDivisionLayout = example.layout()
        self.position = 0  # index into layout.boxes of the box being filled; n_boxes when finished
        self.wrong_tries = [0] * len(self.layout.boxes)  # (n_boxes,) wrong entries per box
        self.robot_filled: list[str] = []  # ids of the boxes the robot filled, in order

    # --- reading the state ---------------------------------------------------------------

    @property
    def n_boxes(self) -> int:
        return len(self.layout.boxes)

    @property
    def finished(self) -> bool:
        return self.position >= self.n_boxes

    @property
    def current_box(self) -> Box | None:
        """The box the child is asked to fill now (``None`` when finished)."""
        return None if self.finished else self.layout.boxes[self.position]

    def filled_by(self, box_id: str) -> Literal["child", "robot"] | None:
        index = next(i for i, box in enumerate(self.layout.boxes) if box.box_id == box_id)
        if index >= self.position:
            return None
        return "robot" if box_id in self.robot_filled else "child"

    # --- talking -------------------------------------------------------------------------

    def _prompt(self) -> Utterance:
        box = self.current_box
        if box is None:
            answer = spoken_answer(self.example)
            text = pick(
                (
                    f"We did it! {self.example.dividend} divided by {self.example.divisor} is "
                    f"{answer}. Now try yours the same way.",
                    f"All done: {self.example.dividend} divided by {self.example.divisor} is "
                    f"{answer}. Let's go back to your problem.",
                ),
                self.variant,
            )
            return Utterance(text, "wave")
        return Utterance(box_prompt(self.layout, box, self.variant + self.position), None)

    def opening(self) -> list[Utterance]:
        introduction = pick(
            (
                f"Let's solve one together, one box at a time: {self.example.dividend} divided by "
                f"{self.example.divisor}.",
                f"Here is a problem like yours: {self.example.dividend} divided by "
                f"{self.example.divisor}. We'll fill in the boxes together.",
            ),
            self.variant,
        )
        return [Utterance(introduction, "wave"), self._prompt()]

    def view(self) -> dict[str, Any]:
        boxes = []
        for index, box in enumerate(self.layout.boxes):
            entry = box.to_dict(include_value=False)
            entry["value"] = box.value if index < self.position else None
            entry["filled_by"] = self.filled_by(box.box_id)
            boxes.append(entry)
        current = self.current_box
        return {
            "action": self.action.label,
            "problem": self.problem.to_dict(),
            "example": self.example.to_dict(),
            "layout": {**self.layout.to_dict(include_values=False), "boxes": boxes},
            "current_box": None if current is None else current.box_id,
            "wrong_tries_here": 0 if current is None else self.wrong_tries[self.position],
            "finished": self.finished,
        }

    # --- the transitions -----------------------------------------------------------------

    def submit(self, value: str) -> Feedback:
        """Check the child's number for the current box and move the tutorial on."""
        box = self.current_box
        if box is None:
            raise InvalidHelpInput("We've finished this one together.")
        text = value.strip() if isinstance(value, str) else ""
        if not _WHOLE_NUMBER.fullmatch(text):
            raise InvalidHelpInput("Type a number in the box, like 3 or 12.")
        entered = int(text)
        data: dict[str, Any] = {
            "box": box.box_id,
            "kind": str(box.kind),
            "entered": entered,
            "expected": box.value,
        }

        if entered == box.value:
            self.position += 1
            praise = Utterance(pick(PRAISE, self.variant, self.position), "nod")
            return Feedback(
                (praise, self._prompt()),
                accepted=True,
                finished=self.finished,
                data={**data, "filled_by": "child"},
            )

        self.wrong_tries[self.position] += 1
        if self.wrong_tries[self.position] < MAX_WRONG_TRIES:
            hint = Utterance(
                wrong_entry_feedback(self.layout, box, entered, self.variant + self.position), None
            )
            return Feedback(
                (hint,), accepted=False, finished=False, data={**data, "filled_by": None}
            )

        self.robot_filled.append(box.box_id)
        self.position += 1
        explanation = Utterance(
            f"Let me fill this one in. {box_explanation(self.layout, box)}", "point"
        )
        return Feedback(
            (explanation, self._prompt()),
            accepted=False,
            finished=self.finished,
            data={**data, "filled_by": "robot"},
        )

    # --- log and persistence -------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        steps = [
            {
                "box": box.box_id,
                "kind": str(box.kind),
                "wrong_tries": self.wrong_tries[i],
                "filled_by": self.filled_by(box.box_id),
            }
            for i, box in enumerate(self.layout.boxes)
        ]
        return {
            "problem_id": self.problem.problem_id,
            "example_id": self.example.problem_id,
            "example": self.example.expression,
            "n_boxes": self.n_boxes,
            "boxes_done": self.position,
            "finished": self.finished,
            "steps": steps,
            "total_wrong_tries": sum(self.wrong_tries),
            "robot_filled": list(self.robot_filled),
        }

    def to_state(self) -> dict[str, Any]:
        return {
            "action": self.action.label,
            "problem": self.problem.to_dict(),
            "example": self.example.to_dict(),
            "variant": self.variant,
            "position": self.position,
            "wrong_tries": list(self.wrong_tries),
            "robot_filled": list(self.robot_filled),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> InteractiveTutorial:
        try:
            saved = _TutorialState.model_validate(state)
        except ValidationError as exc:
            raise ValueError(f"A saved interactive-tutorial state is not valid: {exc}") from None
        tutorial = cls(
            DivisionProblem.from_dict(saved.problem),
            DivisionProblem.from_dict(saved.example),
            saved.variant,
        )
        n = tutorial.n_boxes
        if saved.position > n:
            raise ValueError(
                f"The 'position' of a saved tutorial must be in 0..{n}. Got {saved.position} "
                "instead."
            )
        if len(saved.wrong_tries) != n:
            raise ValueError(
                f"The 'wrong_tries' of a saved tutorial must have {n} entries (one per box). Got "
                f"{saved.wrong_tries}."
            )
        expected_robot = []
        for index, (box, tries) in enumerate(
            zip(tutorial.layout.boxes, saved.wrong_tries, strict=True)
        ):
            if tries not in _possible_wrong_tries(index, saved.position):
                raise ValueError(
                    f"The 'wrong_tries' of box {box.box_id!r} in a saved tutorial cannot be "
                    f"{tries} at position {saved.position}."
                )
            if index < saved.position and tries == MAX_WRONG_TRIES:
                expected_robot.append(box.box_id)
        if saved.robot_filled != expected_robot:
            raise ValueError(
                "The 'robot_filled' of a saved tutorial must list the done boxes with "
                f"{MAX_WRONG_TRIES} wrong tries, "
                f"{expected_robot}. Got {saved.robot_filled} instead."
            )
        tutorial.position = saved.position
        tutorial.wrong_tries = list(saved.wrong_tries)
        tutorial.robot_filled = list(saved.robot_filled)
        return tutorial
