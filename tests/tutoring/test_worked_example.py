"""The worked example: a comparable problem narrated while its boxes fill in."""

from __future__ import annotations

import json

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.help.base import InvalidHelpInput
from atpomdp.tutoring.help.worked_example import WorkedExample, narrate

CURRENT = DivisionProblem("L3-0000", 448, 7, 3)

problems = st.builds(
    DivisionProblem,
    problem_id=st.sampled_from(["a", "b"]),
    dividend=st.integers(1, 99999),
    divisor=st.integers(1, 12),
    level=st.integers(1, 5),
    word_text=st.sampled_from([None, "Share 10 sweets between 2 friends. How many each?"]),
)


def test_narration_of_612_by_6() -> None:
    example = DivisionProblem("C3-612-6", 612, 6, 3)
    narration = narrate(example, variant=0)
    fills = [step.fills for step in narration]
    assert fills == [
        (),
        ("q0",),
        ("p0",),
        ("d0",),
        ("b0",),
        ("q1",),
        ("p1",),
        ("d1",),
        ("b1",),
        ("q2",),
        ("p2",),
        ("d2",),
        (),
    ]
    texts = [step.utterance.text for step in narration]
    assert texts[0] == "Let's look at a problem like yours: 612 divided by 6."
    assert texts[1] == "How many times does 6 go into 6? 1 time, so I write 1 on top."
    assert texts[5] == "6 doesn't go into 1, so I write 0 on top."
    assert (
        texts[-1]
        == "So 612 divided by 6 is 102. Now use the same steps for your problem, and type your "
        "answer!"
    )
    # The closing line says what the child does next: answer their own problem.
    mine = DivisionProblem("mine", 834, 6, 3)
    closing = narrate(example, variant=1, problem=mine)[-1].utterance.text
    assert "834 divided by 6" in closing and "type your answer" in closing


def test_narration_explains_where_the_division_starts_and_the_remainder() -> None:
    texts = [s.utterance.text for s in narrate(DivisionProblem("e", 157, 12, 4))]
    assert texts[1].startswith("12 doesn't go into 1, so I start with 15.")
    assert "13 remainder 1" in texts[-1]


@given(problems, problems, st.integers(0, 20))
def test_every_box_is_filled_once_in_order_after_saying_its_number(
    current: DivisionProblem, example: DivisionProblem, variant: int
) -> None:
    assume(current.numbers != example.numbers)
    activity = WorkedExample(current, example, variant)
    layout = example.layout()
    filled = [box_id for step in activity.narration for box_id in step.fills]
    assert filled == [box.box_id for box in layout.boxes]
    for step in activity.narration:
        for box_id in step.fills:
            assert str(layout.box(box_id).value) in step.utterance.text
    assert activity.opening() == [step.utterance for step in activity.narration]
    assert activity.finished


@given(problems, problems, st.integers(0, 20))
def test_view_and_state_are_json_and_round_trip(
    current: DivisionProblem, example: DivisionProblem, variant: int
) -> None:
    assume(current.numbers != example.numbers)
    activity = WorkedExample(current, example, variant)
    view = json.loads(json.dumps(activity.view()))
    assert view["action"] == "worked-example" == HelpAction.WORKED_EXAMPLE.label
    assert view["problem"] == current.to_dict() and view["example"] == example.to_dict()
    assert [b["value"] for b in view["layout"]["boxes"]] == [
        b.value for b in example.layout().boxes
    ]
    assert [n["fills"] for n in view["narration"]] == [list(s.fills) for s in activity.narration]
    restored = WorkedExample.from_state(json.loads(json.dumps(activity.to_state())))
    assert restored.to_state() == activity.to_state()
    assert restored.narration == activity.narration and restored.view() == activity.view()


def test_word_problem_example_is_read_out() -> None:
    example = DivisionProblem("e", 84, 4, 2, "A baker packs 84 buns in boxes of 4. How many boxes?")
    first = WorkedExample(CURRENT, example).opening()[0].text
    assert (
        "A baker packs 84 buns in boxes of 4. How many boxes?" in first
        and "84 divided by 4" in first
    )


def test_variants_change_the_phrasing() -> None:
    example = DivisionProblem("e", 156, 6, 3)
    a, b = WorkedExample(CURRENT, example, 0), WorkedExample(CURRENT, example, 1)
    assert [s.fills for s in a.narration] == [s.fills for s in b.narration]
    assert [s.utterance for s in a.narration] != [s.utterance for s in b.narration]
    assert WorkedExample(CURRENT, example, 1).narration == b.narration


def test_passive_and_summary() -> None:
    activity = WorkedExample(CURRENT, DivisionProblem("C3-156-6", 156, 6, 3), 2)
    with pytest.raises(InvalidHelpInput):
        activity.submit("1")
    assert activity.summary() == {
        "problem_id": "L3-0000",
        "example_id": "C3-156-6",
        "example": "156 ÷ 6",
        "narration_steps": 2 + 7,
        "variant": 2,
    }


def test_example_must_differ_from_the_current_problem() -> None:
    with pytest.raises(ValueError, match="'example'.*448 ÷ 7"):
        WorkedExample(CURRENT, DivisionProblem("other-id", 448, 7, 3))


@pytest.mark.parametrize("change", [{"action": "hint"}, {"example": None}, {"variant": -3}])
def test_from_state_rejects_bad_states(change: dict) -> None:
    state = {**WorkedExample(CURRENT, DivisionProblem("e", 156, 6, 3)).to_state(), **change}
    with pytest.raises(ValueError):
        WorkedExample.from_state(state)
