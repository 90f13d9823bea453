"""The interactive tutorial as a state machine: every transition, bounds and exact restoring."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.help.base import InvalidHelpInput
from atpomdp.tutoring.help.tutorial import MAX_WRONG_TRIES, InteractiveTutorial

CURRENT = DivisionProblem("L4-0000", 97, 6, 4)
# 13 / 4: one step. 4 goes into 13 3 times, 3 x 4 = 12, 13 - 12 = 1.
SMALL = DivisionProblem("C4-13-4", 13, 4, 4)
# 612 / 6 = 102, boxes q0 p0 d0 b0 q1 p1 d1 b1 q2 p2 d2.
ZERO_DIGIT = DivisionProblem("C3-612-6", 612, 6, 3)

INVALID = ["", "  ", "abc", "-3", "2.5", "3 R 1", "three", "1e3"]

problems = st.builds(
    DivisionProblem,
    problem_id=st.just("e"),
    dividend=st.integers(1, 99999),
    divisor=st.integers(2, 12),
    level=st.integers(1, 5),
)


def _round_trip(tutorial: InteractiveTutorial) -> InteractiveTutorial:
    state = json.loads(json.dumps(tutorial.to_state()))
    restored = InteractiveTutorial.from_state(state)
    assert restored.to_state() == tutorial.to_state()
    assert restored.view() == tutorial.view()
    assert restored.summary() == tutorial.summary()
    return restored


def test_opening_asks_for_the_first_box() -> None:
    tutorial = InteractiveTutorial(CURRENT, ZERO_DIGIT, variant=0)
    assert tutorial.action is HelpAction.INTERACTIVE_TUTORIAL
    texts = [u.text for u in tutorial.opening()]
    assert "612 divided by 6" in texts[0]
    assert texts[1] == "How many times does 6 go into 6?"
    view = json.loads(json.dumps(tutorial.view()))
    assert view["current_box"] == "q0" and view["wrong_tries_here"] == 0 and not view["finished"]
    assert all(b["value"] is None and b["filled_by"] is None for b in view["layout"]["boxes"])
    assert not tutorial.finished


def test_right_entry_fills_the_box_and_moves_on() -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    feedback = tutorial.submit("3")
    assert feedback.accepted and not feedback.finished
    assert feedback.data["box"] == "q0" and feedback.data["filled_by"] == "child"
    assert feedback.utterances[0].gesture == "nod"
    assert feedback.utterances[-1].text == "Multiply 3 by 4. What do you get?"
    assert tutorial.current_box.box_id == "p0"
    first_box = tutorial.view()["layout"]["boxes"][0]
    assert (first_box["id"], first_box["value"], first_box["filled_by"]) == ("q0", 3, "child")
    assert tutorial.view()["layout"]["boxes"][1]["value"] is None


def test_first_wrong_entry_gives_step_feedback_and_stays() -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    tutorial.submit("3")
    feedback = tutorial.submit("16")
    assert not feedback.accepted and not feedback.finished
    assert feedback.data["filled_by"] is None and feedback.data["entered"] == 16
    assert "Check your multiplication: 3 times 4 is...?" in feedback.utterances[0].text
    assert tutorial.current_box.box_id == "p0" and tutorial.view()["wrong_tries_here"] == 1
    # A right entry after one wrong one still counts as the child's.
    assert tutorial.submit("12").accepted
    assert tutorial.filled_by("p0") == "child" and tutorial.wrong_tries[1] == 1


def test_second_wrong_entry_makes_the_robot_fill_the_box() -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    tutorial.submit("2")
    feedback = tutorial.submit("1")
    assert not feedback.accepted and feedback.data["filled_by"] == "robot"
    assert feedback.utterances[0].text == (
        "Let me fill this one in. 4 doesn't go into 1, so we start with 13. 4 goes into 13 3 "
        "times, so the digit on top is 3."
    )
    assert tutorial.current_box.box_id == "p0" and tutorial.robot_filled == ["q0"]
    assert tutorial.view()["layout"]["boxes"][0]["value"] == 3
    assert tutorial.view()["layout"]["boxes"][0]["filled_by"] == "robot"
    assert MAX_WRONG_TRIES == 2


@pytest.mark.parametrize(
    ("entry", "fragment"),
    [("4", "more than 13. Try a smaller"), ("2", "another 4 still fits. Try a bigger")],
)
def test_quotient_feedback_says_which_way_to_go(entry: str, fragment: str) -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    assert fragment in tutorial.submit(entry).utterances[0].text


def test_subtraction_and_bring_down_feedback() -> None:
    tutorial = InteractiveTutorial(CURRENT, ZERO_DIGIT)
    tutorial.submit("1")
    tutorial.submit("6")
    subtraction = tutorial.submit("7").utterances[0].text
    assert (
        "Check your subtraction: 6 take away 6 is...?" in subtraction
        and "smaller than 6" in subtraction
    )
    tutorial.submit("0")
    bring_down = tutorial.submit("2").utterances[0].text
    assert "Look at 612 again" in bring_down


@pytest.mark.parametrize("entry", INVALID)
def test_invalid_input_changes_nothing(entry: str) -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    tutorial.submit("2")  # one wrong try, so a miscount would show
    before = tutorial.to_state()
    with pytest.raises(InvalidHelpInput, match="Type a number in the box"):
        tutorial.submit(entry)
    assert tutorial.to_state() == before


def test_finishing_and_after() -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    tutorial.submit("3")
    tutorial.submit("12")
    feedback = tutorial.submit("1")
    assert feedback.accepted and feedback.finished and tutorial.finished
    assert "13 divided by 4 is 3 remainder 1" in feedback.utterances[-1].text
    view = tutorial.view()
    assert view["current_box"] is None and view["finished"]
    assert [b["value"] for b in view["layout"]["boxes"]] == [3, 12, 1]
    with pytest.raises(InvalidHelpInput, match="finished"):
        tutorial.submit("1")


def test_summary_counts_tries_and_robot_fills() -> None:
    tutorial = InteractiveTutorial(CURRENT, SMALL)
    for entry in ["3", "11", "10", "5", "1"]:
        tutorial.submit(entry)
    summary = json.loads(json.dumps(tutorial.summary()))
    assert summary["steps"] == [
        {"box": "q0", "kind": "quotient", "wrong_tries": 0, "filled_by": "child"},
        {"box": "p0", "kind": "product", "wrong_tries": 2, "filled_by": "robot"},
        {"box": "d0", "kind": "difference", "wrong_tries": 1, "filled_by": "child"},
    ]
    assert summary["robot_filled"] == ["p0"] and summary["total_wrong_tries"] == 3
    assert summary["finished"] and summary["n_boxes"] == 3 and summary["example_id"] == "C4-13-4"


def test_constructor_validates() -> None:
    with pytest.raises(ValueError, match="'example'"):
        InteractiveTutorial(CURRENT, DivisionProblem("x", 97, 6, 4))
    with pytest.raises(TypeError, match="'problem'"):
        InteractiveTutorial("97/6", SMALL)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'variant'"):
        InteractiveTutorial(CURRENT, SMALL, -1)


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"position": 4}, "'position'"),
        ({"wrong_tries": [0, 0]}, "'wrong_tries'"),
        ({"position": 1, "wrong_tries": [2, 0, 0], "robot_filled": []}, "'robot_filled'"),
        ({"position": 0, "wrong_tries": [2, 0, 0]}, "'wrong_tries' of box 'q0'"),
        ({"position": 0, "wrong_tries": [0, 1, 0]}, "'wrong_tries' of box 'p0'"),
        ({"action": "hint"}, "not valid"),
        ({"position": "1"}, "not valid"),
    ],
)
def test_from_state_rejects_impossible_states(change: dict, fragment: str) -> None:
    state = {**InteractiveTutorial(CURRENT, SMALL).to_state(), **change}
    with pytest.raises(ValueError, match=fragment):
        InteractiveTutorial.from_state(state)


@settings(max_examples=60, deadline=None)
@given(
    problems,
    st.integers(0, 10),
    st.lists(
        st.one_of(st.just("right"), st.integers(0, 120).map(str), st.sampled_from(INVALID)),
        max_size=80,
    ),
)
def test_any_inputs_finish_within_the_bound_and_restore_at_every_point(
    example: DivisionProblem, variant: int, inputs: list[str]
) -> None:
    tutorial = InteractiveTutorial(
        CURRENT if example.numbers != CURRENT.numbers else SMALL, example, variant
    )
    n_boxes = tutorial.n_boxes
    valid = 0
    # The given inputs, then wrong numbers until the tutorial is done.
    stream = iter(inputs)
    while not tutorial.finished:
        entry = next(stream, None)
        box = tutorial.current_box
        if entry is None:
            entry = str(box.value + 1)
        elif entry == "right":
            entry = str(box.value)
        tutorial = _round_trip(tutorial)
        try:
            tutorial.submit(entry)
        except InvalidHelpInput:
            continue
        valid += 1
        assert valid <= 2 * n_boxes <= 3 * n_boxes
    _round_trip(tutorial)
    for i, box in enumerate(tutorial.layout.boxes):
        assert tutorial.filled_by(box.box_id) == (
            "robot" if tutorial.wrong_tries[i] == 2 else "child"
        )
    assert [b["value"] for b in tutorial.view()["layout"]["boxes"]] == [
        b.value for b in tutorial.layout.boxes
    ]


class TutorialMachine(RuleBasedStateMachine):
    """Drives a tutorial and a two-number model of it (box, wrong tries) side by side."""

    @initialize(example=problems, variant=st.integers(0, 5))
    def start(self, example: DivisionProblem, variant: int) -> None:
        current = CURRENT if example.numbers != CURRENT.numbers else SMALL
        self.tutorial = InteractiveTutorial(current, example, variant)
        self.values = [box.value for box in self.tutorial.layout.boxes]
        self.position, self.tries, self.robot = 0, 0, []

    @precondition(lambda self: self.position < len(self.values))
    @rule()
    def right(self) -> None:
        feedback = self.tutorial.submit(str(self.values[self.position]))
        assert feedback.accepted and feedback.data["filled_by"] == "child"
        self.position, self.tries = self.position + 1, 0
        assert feedback.finished == (self.position == len(self.values))

    @precondition(lambda self: self.position < len(self.values))
    @rule(offset=st.integers(1, 50))
    def wrong(self, offset: int) -> None:
        feedback = self.tutorial.submit(str(self.values[self.position] + offset))
        assert not feedback.accepted
        if self.tries == 0:
            self.tries = 1
            assert feedback.data["filled_by"] is None and not feedback.finished
        else:
            self.robot.append(self.tutorial.layout.boxes[self.position].box_id)
            self.position, self.tries = self.position + 1, 0
            assert feedback.data["filled_by"] == "robot"

    @rule(entry=st.sampled_from(INVALID))
    def invalid(self, entry: str) -> None:
        before = self.tutorial.to_state()
        with pytest.raises(InvalidHelpInput):
            self.tutorial.submit(entry)
        assert self.tutorial.to_state() == before

    @precondition(lambda self: self.position == len(self.values))
    @rule()
    def after_finish(self) -> None:
        with pytest.raises(InvalidHelpInput):
            self.tutorial.submit("0")

    @rule()
    def restore(self) -> None:
        self.tutorial = _round_trip(self.tutorial)

    @invariant()
    def matches_model(self) -> None:
        done = self.position == len(self.values)
        assert self.tutorial.finished == done
        assert self.tutorial.position == self.position
        assert self.tutorial.robot_filled == self.robot
        view = self.tutorial.view()
        assert view["wrong_tries_here"] == (0 if done else self.tries)
        shown = [b["value"] for b in view["layout"]["boxes"]]
        assert shown == self.values[: self.position] + [None] * (len(self.values) - self.position)


TutorialMachine.TestCase.settings = settings(max_examples=40, stateful_step_count=30, deadline=None)
test_tutorial_state_machine = TutorialMachine.TestCase
