"""Reading typed answers: the forms children use, and friendly refusals of everything else."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.tutoring.content.answers import (
    NotAnAnswer,
    ParsedAnswer,
    check_answer,
    is_close,
    parse_answer,
)
from atpomdp.tutoring.content.division import DivisionProblem


@pytest.mark.parametrize(
    ("text", "quotient", "remainder"),
    [
        ("16", 16, 0),
        ("16 R 1", 16, 1),
        ("16r1", 16, 1),
        ("16R1", 16, 1),
        ("16 remainder 1", 16, 1),
        ("16 Remainder 1", 16, 1),
        ("16 rem 1", 16, 1),
        ("16 r. 1", 16, 1),
        ("16, remainder 1", 16, 1),
        ("  16   r   1  ", 16, 1),
        ("016", 16, 0),
        ("0016 R 01", 16, 1),
        ("16 R 0", 16, 0),
        ("0", 0, 0),
        ("0 R 3", 0, 3),
    ],
)
def test_accepted_forms(text: str, quotient: int, remainder: int) -> None:
    assert parse_answer(text) == ParsedAnswer(quotient, remainder)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "Type your answer first"),
        ("   ", "Type your answer first"),
        ("sixteen", "could not read"),
        ("abc", "could not read"),
        ("16 apples", "could not read"),
        ("16 5", "could not read"),
        ("-16", "minus"),
        ("16 R -1", "minus"),
        ("16.5", "whole numbers"),
        (".5", "whole numbers"),
        ("16,5", "whole numbers"),
        ("16 1/2", "fraction"),
        ("16 R", "after the R"),
        ("16 remainder", "after the R"),
        ("R 1", "before the remainder"),
        ("1,000", "without commas"),
    ],
)
def test_refused_forms_say_how_to_answer(text: str, fragment: str) -> None:
    with pytest.raises(NotAnAnswer, match=fragment) as info:
        parse_answer(text)
    assert isinstance(info.value, ValueError)
    assert "16" in str(info.value) or "1000" in str(info.value)  # every message shows an example


@given(
    st.integers(0, 10**6),
    st.integers(0, 11),
    st.sampled_from(
        [
            "{q}",
            "{q} R {r}",
            "{q}r{r}",
            "{q} remainder {r}",
            "{q} rem {r}",
            " {q} R{r} ",
            "0{q} R 0{r}",
        ]
    ),
)
def test_written_answers_read_back(quotient: int, remainder: int, form: str) -> None:
    text = form.format(q=quotient, r=remainder)
    expected_remainder = remainder if "{r}" in form else 0
    assert parse_answer(text) == ParsedAnswer(quotient, expected_remainder)


def test_parsed_answer_prints_like_a_child_writes() -> None:
    assert str(ParsedAnswer(16, 1)) == "16 R 1"
    assert str(ParsedAnswer(16)) == "16"


@given(st.integers(1, 10**5), st.integers(1, 12))
def test_check_answer_needs_quotient_and_remainder(dividend: int, divisor: int) -> None:
    problem = DivisionProblem("p", dividend, divisor, 4)
    quotient, remainder = divmod(dividend, divisor)
    assert check_answer(problem, f"{quotient} R {remainder}")
    assert check_answer(problem, f"{quotient}r{remainder}")
    assert check_answer(problem, str(quotient)) == (remainder == 0)
    assert not check_answer(problem, f"{quotient + 1} R {remainder}")
    assert not check_answer(problem, f"{quotient} R {remainder + divisor}")


def test_check_answer_examples() -> None:
    problem = DivisionProblem("p", 97, 6, 4)  # 6 x 16 = 96, so 16 R 1
    assert check_answer(problem, "16 R 1")
    assert not check_answer(problem, "16")
    assert not check_answer(problem, "15 R 7")
    exact = DivisionProblem("q", 84, 4, 2)
    assert check_answer(exact, "21") and check_answer(exact, "21 R 0")
    with pytest.raises(NotAnAnswer):
        check_answer(exact, "twenty-one")


@pytest.mark.parametrize(
    ("typed", "right", "close"),
    [
        ("21 R 1", (85, 4), False),  # right
        ("21", (85, 4), True),  # right quotient, remainder missing
        ("21 R 3", (85, 4), True),  # right quotient, wrong remainder
        ("22 R 1", (85, 4), True),  # one digit off, remainder right
        ("31 R 1", (85, 4), True),
        ("12 R 1", (85, 4), False),  # two digits off
        ("2 R 1", (85, 4), False),  # a digit missing
        ("22 R 2", (85, 4), False),  # quotient and remainder wrong
        ("39", (84, 4), False),
        ("20", (84, 4), True),
        ("5", (42, 6), False),  # a one-digit quotient counts as close only one away
        ("8", (42, 6), True),
    ],
)
def test_a_wrong_answer_is_close_when_only_the_remainder_or_one_digit_is_off(
    typed, right, close
) -> None:
    problem = DivisionProblem("p", *right, 3)
    assert is_close(parse_answer(typed), problem) is close


@pytest.mark.parametrize(
    "text",
    ["9" * 4301, "9" * 20_000 + "x", "1" + " " * 20_000 + "x", "16 R " + "1" * 5000, "3/" * 10_000],
    ids=["4301 digits", "20000 digits and x", "spaces", "long remainder", "many fractions"],
)
def test_huge_inputs_are_refused_in_words(text: str) -> None:
    with pytest.raises(NotAnAnswer, match="too long for an answer"):
        parse_answer(text)


@given(st.text(max_size=60))
def test_any_text_is_an_answer_or_not_an_answer(text: str) -> None:
    try:
        answer = parse_answer(text)
    except NotAnAnswer as refusal:
        assert str(refusal)  # always says how to type one
    else:
        assert parse_answer(str(answer)) == answer
