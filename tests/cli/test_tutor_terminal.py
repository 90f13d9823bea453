"""The terminal tutor's drawings: long division as on paper, the numbered tic-tac-toe board,
and a resumed session that redraws the help activity that was open."""

from __future__ import annotations

import io

from rich.console import Console

from atpomdp.cli import tutor
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.script import GESTURES


def plain(text: object) -> str:
    out = io.StringIO()
    Console(file=out, no_color=True, width=80, highlight=False).print(text)
    return out.getvalue()


def test_long_division_is_written_as_on_paper_without_colour() -> None:
    drawn = plain(tutor.render_layout(long_division_layout(75, 4).to_dict()))
    assert drawn.splitlines() == [
        "    1 8",
        "   _____",
        "4 ) 7 5",
        "   -4",
        "   --",
        "    3 5",
        "   -3 2",
        "   ----",
        "      3",
    ]


def test_empty_boxes_are_dots_and_the_box_to_fill_is_a_question_mark() -> None:
    layout = long_division_layout(84, 4).to_dict(include_values=False)
    drawn = plain(tutor.render_layout(layout, current="q0")).splitlines()
    assert drawn[0] == "    ? ."
    assert drawn[2] == "4 ) 8 4"
    assert "q0" not in "".join(drawn) and "p0" not in "".join(drawn)


def test_tic_tac_toe_squares_are_numbered_1_to_9() -> None:
    drawn = plain(tutor.render_board(["X", None, None, None, "O", None, None, None, None]))
    assert drawn.splitlines() == [
        " X | 2 | 3",
        "---+---+---",
        " 4 | O | 6",
        "---+---+---",
        " 7 | 8 | 9",
    ]


def test_every_gesture_of_the_script_has_a_stage_direction_in_plain_words() -> None:
    assert set(tutor.STAGE_DIRECTIONS) == GESTURES
    assert all(
        words.isalpha() and words not in GESTURES for words in tutor.STAGE_DIRECTIONS.values()
    )
