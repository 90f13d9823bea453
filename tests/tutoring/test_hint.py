"""The hint: the current problem's empty long-division boxes, or a spoken rule at level 1."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.help.base import InvalidHelpInput
from atpomdp.tutoring.help.hint import Hint

problems = st.builds(
    DivisionProblem,
    problem_id=st.just("p"),
    dividend=st.integers(1, 99999),
    divisor=st.integers(1, 12),
    level=st.integers(1, 5),
)


def test_structure_hint_shows_the_current_problem_empty() -> None:
    problem = DivisionProblem("L3-0001", 156, 12, 3)
    hint = Hint(problem, variant=0)
    view = json.loads(json.dumps(hint.view()))
    assert hint.action is HelpAction.HINT and view["action"] == "hint"
    assert view["mode"] == "structure"
    assert view["problem"] == problem.to_dict()
    assert (view["layout"]["dividend"], view["layout"]["divisor"]) == (156, 12)
    assert [b["id"] for b in view["layout"]["boxes"]] == ["q0", "p0", "d0", "b0", "q1", "p1", "d1"]
    assert all("value" not in b for b in view["layout"]["boxes"])
    # The suggestion starts where the division starts: 12 goes into 15, not into 1.
    assert (
        hint.text
        == "Look at the long-division boxes: they show where each step goes. Start on the left: "
        "how many times does 12 go into 15?"
    )
    assert [u.text for u in hint.opening()] == [hint.text]


def test_level_one_hint_is_a_spoken_rule_from_the_numbers() -> None:
    hint = Hint(DivisionProblem("L1-0000", 28, 4, 1), variant=0)
    assert hint.mode == "rule"
    assert (
        hint.opening()[0].text
        == "Division is the opposite of multiplication: what times 4 makes 28?"
    )
    view = hint.view()
    assert view["layout"] is None and view["mode"] == "rule"
    # With a remainder the rule asks for the closest multiple instead.
    leftover = Hint(DivisionProblem("t", 29, 4, 1)).text
    assert "without going over" in leftover and "29" in leftover and "4" in leftover


@pytest.mark.parametrize("level", [1, 3])
def test_variants_change_the_phrasing_deterministically(level: int) -> None:
    problem = DivisionProblem("p", 84, 4, level)
    texts = [Hint(problem, v).text for v in range(3)]
    assert len(set(texts)) == 3
    assert Hint(problem, 7).text == Hint(problem, 7).text == texts[7 % 3]


@given(problems, st.integers(0, 50))
def test_hint_is_passive_serialisable_and_round_trips(
    problem: DivisionProblem, variant: int
) -> None:
    hint = Hint(problem, variant)
    assert hint.finished
    with pytest.raises(InvalidHelpInput):
        hint.submit("3")
    view = json.loads(json.dumps(hint.view()))
    if view["layout"] is not None:
        assert all("value" not in b for b in view["layout"]["boxes"])
    state = json.loads(json.dumps(hint.to_state()))
    restored = Hint.from_state(state)
    assert restored.to_state() == hint.to_state()
    assert restored.view() == hint.view() and restored.opening() == hint.opening()
    assert hint.summary() == {
        "problem_id": "p",
        "mode": "rule" if problem.level == 1 else "structure",
        "variant": variant,
    }
    assert str(problem.divisor) in hint.text


@pytest.mark.parametrize(
    "change",
    [
        {"action": "worked-example"},
        {"variant": -1},
        {"variant": "2"},
        {
            "problem": {
                "problem_id": "p",
                "dividend": 84,
                "divisor": 0,
                "level": 2,
                "word_text": None,
            }
        },
        {"extra": 1},
    ],
)
def test_from_state_rejects_bad_states(change: dict) -> None:
    state = {**Hint(DivisionProblem("p", 84, 4, 2)).to_state(), **change}
    with pytest.raises(ValueError):
        Hint.from_state(state)


def test_constructor_validates() -> None:
    with pytest.raises(TypeError, match="'problem'"):
        Hint((84, 4))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'variant'"):
        Hint(DivisionProblem("p", 84, 4, 2), variant=-1)


@given(problems.filter(lambda p: p.level > 1), st.integers(0, 50))
def test_the_structure_hint_never_asks_the_child_to_fill_boxes_it_only_shows(
    problem: DivisionProblem, variant: int
) -> None:
    """The hint's boxes are shown, not filled in (the screen and the terminal draw them as a
    picture), so its words ask the child to look at them, never to write in them."""
    text = Hint(problem, variant).text.lower()
    for invitation in ("use the", "in the boxes", "fill", "write", "type in the"):
        assert invitation not in text, text
    assert "boxes" in text
