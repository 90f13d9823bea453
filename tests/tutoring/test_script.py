import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.tutoring import script
from atpomdp.tutoring.actions import Utterance
from atpomdp.tutoring.content.division import DivisionProblem

# (function producing the lines for a variant, how many variants it has)
LINE_MAKERS = {
    "first greeting": (lambda v: script.greeting(1, v), len(script.FIRST_GREETING_LINES)),
    "greeting": (lambda v: script.greeting(4, v), len(script.GREETING_LINES)),
    "question": (lambda v: script.introduce_question(84, 4, None, v), len(script.QUESTION_LINES)),
    "word problem": (
        lambda v: script.introduce_question(
            84, 4, "Sam shares 84 stickers among 4 friends. How many each?", v
        ),
        len(script.WORD_PROBLEM_LINES),
    ),
    "right": (script.right_answer, len(script.RIGHT_ANSWER_LINES)),
    "wrong 1": (lambda v: script.wrong_answer(1, v), len(script.WRONG_FIRST_LINES)),
    "wrong 2": (lambda v: script.wrong_answer(2, v), len(script.WRONG_SECOND_LINES)),
    "close": (lambda v: script.wrong_answer(1, v, close=True), len(script.CLOSE_LINES)),
    "first question": (
        lambda v: script.introduce_question(84, 4, None, v, first=True),
        len(script.FIRST_QUESTION_LINES),
    ),
    "out of tries": (
        lambda v: script.out_of_tries(DivisionProblem("p", 75, 4, 4), v),
        len(script.WRONG_THIRD_LINES),
    ),
    "goodbye": (lambda v: script.goodbye(2, v), len(script.GOODBYE_LINES)),
    "back from break": (script.back_from_break, len(script.BACK_FROM_BREAK_LINES)),
}


def texts(utterances: list[Utterance]) -> tuple[str, ...]:
    return tuple(u.text for u in utterances)


@pytest.mark.parametrize("name", LINE_MAKERS)
def test_every_line_has_text_and_known_gestures(name):
    make, n = LINE_MAKERS[name]
    assert n >= 2
    for variant in range(n):
        lines = make(variant)
        assert lines and all(isinstance(u, Utterance) for u in lines)
        assert all(u.text.strip() for u in lines)
        assert all(
            "{" not in u.text and "}" not in u.text for u in lines
        )  # every placeholder filled
        assert all(u.gesture is None or u.gesture in script.GESTURES for u in lines)


@pytest.mark.parametrize("name", LINE_MAKERS)
def test_variants_differ_and_wrap_around(name):
    make, n = LINE_MAKERS[name]
    assert len({texts(make(v)) for v in range(n)}) == n
    assert make(n) == make(0) and make(-1) == make(n - 1)


@given(name=st.sampled_from(sorted(LINE_MAKERS)), variant=st.integers(-1000, 1000))
def test_lines_are_deterministic(name, variant):
    make, _ = LINE_MAKERS[name]
    assert make(variant) == make(variant)


def test_greeting_names_the_session():
    assert all("first session" in " ".join(texts(script.greeting(1, v))) for v in range(3))
    for session in (2, 5, 12):
        for v in range(len(script.GREETING_LINES)):
            assert f"session {session}" in " ".join(texts(script.greeting(session, v)))
    assert script.greeting(1)[0].gesture == script.WAVE


def test_question_reads_the_word_text_or_the_division():
    word = "A baker puts 96 muffins into boxes of 8. How many boxes?"
    assert word in texts(script.introduce_question(96, 8, word))
    assert "What is 96 divided by 8?" in texts(script.introduce_question(96, 8))
    # Blank word text is treated as no word text.
    assert "What is 96 divided by 8?" in texts(script.introduce_question(96, 8, "   "))


def test_only_the_third_wrong_answer_shows_the_answer_and_moves_on():
    move_on = "Let's move on to the next one."
    exact, leftover = DivisionProblem("p", 84, 3, 3), DivisionProblem("q", 75, 4, 4)
    for v in range(3):
        assert move_on not in texts(script.wrong_answer(1, v))
        assert move_on not in texts(script.wrong_answer(2, v))
        said = texts(script.out_of_tries(exact, v))
        assert said[1:] == (
            "The answer is 28.",
            "3 goes into 84 28 times, because 28 times 3 is 84.",
            move_on,
        )
        assert texts(script.out_of_tries(leftover, v))[1:3] == (
            "The answer is 18 remainder 3.",
            "4 goes into 75 18 times: 18 times 4 is 72, and 75 minus 72 leaves 3.",
        )
        assert move_on not in texts(
            script.out_of_tries(exact, v, moving_on=False)
        )  # the session ends instead
    # The two attempts with tries left say different things.
    assert len({texts(script.wrong_answer(a)) for a in (1, 2)}) == 2


def test_close_but_not_quite_only_when_close():
    said = [u.text for a in (1, 2) for v in range(6) for u in script.wrong_answer(a, v)]
    assert not any("close" in line.lower() for line in said)
    assert all(
        "close" in script.wrong_answer(a, v, close=True)[0].text.lower()
        for a in (1, 2)
        for v in range(4)
    )


def test_the_first_problem_is_never_the_next_one():
    firsts = [
        u.text for v in range(6) for u in script.introduce_question(84, 4, None, v, first=True)
    ]
    assert not any("next" in line.lower() or "new" in line.lower() for line in firsts)


def test_back_to_the_same_problem_is_never_a_new_one():
    for v in range(len(script.BACK_FROM_BREAK_LINES)):
        said = texts(script.back_from_break(v) + script.same_question(84, 4))
        assert "again" in said[1] and not any("new" in line or "next" in line for line in said)
    assert texts(script.same_question(84, 4, "Sam has 84 pens."))[-1] == "Sam has 84 pens."


def test_right_answer_praise_celebrates_or_nods():
    gestures = {script.right_answer(v)[0].gesture for v in range(len(script.RIGHT_ANSWER_LINES))}
    assert gestures <= {script.CELEBRATE, script.NOD} and script.CELEBRATE in gestures


def test_goodbye_waves():
    assert all(script.goodbye(3, v)[-1].gesture == script.WAVE for v in range(3))


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: script.greeting(0), "session_number"),
        (lambda: script.goodbye(True), "session_number"),
        (lambda: script.wrong_answer(3), "attempt"),
        (lambda: script.wrong_answer(0), "attempt"),
        (lambda: script.right_answer(1.5), "variant"),
        (lambda: script.introduce_question(84, 0), "divisor"),
        (lambda: script.introduce_question(-3, 4), "dividend"),
    ],
)
def test_bad_arguments_name_the_field(call, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        call()
