"""Difficulty levels: hand-checked examples, an independent restatement, generators, word
problems."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.tutoring.content.levels import (
    LEVELS,
    LISTABLE_LEVELS,
    generate,
    get_level,
    level_members,
    level_of,
    matches,
)
from atpomdp.tutoring.content.word_problems import TEMPLATES, render_word_problem, templates_for


def _oracle(level: int, dividend: int, divisor: int) -> bool:
    """The levels' written definitions, computed from prefix remainders rather than from steps."""
    quotient, remainder = divmod(dividend, divisor)
    digits = str(dividend)
    prefixes = [int(digits[: i + 1]) for i in range(len(digits))]
    first = next((i for i, p in enumerate(prefixes) if p >= divisor), len(digits) - 1)
    step_remainders = [p % divisor for p in prefixes[first:]]  # the difference left by each step
    small = 10 <= dividend <= 999 and quotient >= 10
    if level == 1:
        return 10 <= dividend <= 99 and 2 <= divisor <= 9 and remainder == 0 and quotient <= 9
    if level == 2:
        return small and 2 <= divisor <= 4 and all(r == 0 for r in step_remainders)
    if level == 3:
        return small and 3 <= divisor <= 8 and remainder == 0 and any(step_remainders[:-1])
    if level == 4:
        return small and 2 <= divisor <= 9 and remainder > 0
    return 1000 <= dividend <= 99999 and 2 <= divisor <= 9


@pytest.mark.parametrize(
    ("dividend", "divisor", "level"),
    [
        (56, 7, 1),
        (28, 4, 1),
        (84, 4, 2),  # 8/4, 4/4: every step exact
        (369, 3, 2),
        (408, 4, 2),  # a zero quotient digit, still no regrouping
        (128, 4, 2),  # 12/4 then 8/4
        (72, 3, 3),  # 7/3 = 2 r 1, regroup into 12
        (156, 6, 3),
        (73, 3, 4),
        (239, 5, 4),
        (4821, 7, 5),
        (99999, 9, 5),
        (1000, 2, 5),
    ],
)
def test_hand_checked_examples(dividend: int, divisor: int, level: int) -> None:
    assert level_of(dividend, divisor) == level
    assert matches(level, dividend, divisor)


@pytest.mark.parametrize(
    ("dividend", "divisor"),
    [
        (17, 5),  # a remainder with a one-digit quotient
        (72, 2),  # regrouping by 2: level 3 is by 3-8
        (55, 5),  # no regrouping by 5: level 2 is by 2-4
        (999, 10),
        (100000, 3),  # six digits
        (4821, 11),
        (8, 2),
    ],
)
def test_divisions_outside_every_level(dividend: int, divisor: int) -> None:
    assert level_of(dividend, divisor) is None


@given(st.integers(1, 120_000), st.integers(1, 12))
def test_levels_match_their_written_definitions_and_never_overlap(
    dividend: int, divisor: int
) -> None:
    found = [level for level in LEVELS if matches(level, dividend, divisor)]
    assert found == [level for level in LEVELS if _oracle(level, dividend, divisor)]
    assert len(found) <= 1


@pytest.mark.parametrize("level", LISTABLE_LEVELS)
def test_listed_members_are_exactly_the_level(level: int) -> None:
    members = level_members(level)
    brute = [(d, v) for d in range(1, 1000) for v in range(1, 13) if _oracle(level, d, v)]
    assert sorted(members) == brute
    assert len(members) > 20  # enough for a varied sequence


def test_levels_are_disjoint_over_all_listed_problems() -> None:
    sets = [set(level_members(level)) for level in LISTABLE_LEVELS]
    for i, a in enumerate(sets):
        for b in sets[i + 1 :]:
            assert not a & b


@given(st.sampled_from(sorted(LEVELS)), st.integers(0, 2**32 - 1))
def test_generate_gives_problems_of_the_level(level: int, seed: int) -> None:
    dividend, divisor = generate(level, np.random.default_rng(seed))
    assert matches(level, dividend, divisor)
    assert level_of(dividend, divisor) == level


@pytest.mark.parametrize("level", sorted(LEVELS))
def test_generate_is_deterministic_and_varied(level: int) -> None:
    first = [generate(level, np.random.default_rng(7)) for _ in range(3)]
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    assert [generate(level, rng_a) for _ in range(20)] == [
        generate(level, rng_b) for _ in range(20)
    ]
    assert len(set(first)) == 1
    rng = np.random.default_rng(3)
    assert len({generate(level, rng) for _ in range(30)}) > 10


def test_level_errors() -> None:
    with pytest.raises(ValueError, match="'level'.*Got 6"):
        get_level(6)
    with pytest.raises(ValueError, match="too many"):
        level_members(5)
    with pytest.raises(TypeError, match="Generator"):
        generate(1, 42)  # type: ignore[arg-type]


def test_level_five_covers_four_and_five_digit_dividends() -> None:
    rng = np.random.default_rng(0)
    lengths = {len(str(generate(5, rng)[0])) for _ in range(200)}
    assert lengths == {4, 5}


# --- word problems ---------------------------------------------------------------------------


@given(st.integers(10, 99999), st.integers(2, 12), st.integers(0, 1000))
def test_word_problem_tells_the_numbers_and_asks(dividend: int, divisor: int, variant: int) -> None:
    text = render_word_problem(dividend, divisor, variant)
    assert f" {dividend} " in f" {text} "
    assert f" {divisor} " in f" {text} " or f" {divisor}." in text
    assert text.endswith("?")
    assert ("left over" in text) == (dividend % divisor != 0)
    assert "{" not in text and "}" not in text


def test_every_template_renders_both_questions() -> None:
    for template in TEMPLATES:
        exact = template.render(84, 4, "Maya")
        leftover = template.render(85, 4, "Maya")
        assert exact != leftover
        assert "84" in exact and "85" in leftover


def test_templates_suit_the_size_of_the_dividend() -> None:
    large = templates_for(48_000)
    assert 0 < len(large) < len(TEMPLATES)
    assert all(t.max_dividend is None for t in large)
    assert "sweets" not in " ".join(render_word_problem(48_000, 6, v) for v in range(len(large)))


def test_variants_pick_different_stories() -> None:
    texts = {render_word_problem(84, 4, v) for v in range(len(TEMPLATES))}
    assert len(texts) == len(TEMPLATES)
    assert render_word_problem(84, 4, 5) == render_word_problem(84, 4, 5)


def test_word_problem_errors() -> None:
    with pytest.raises(ValueError, match="'divisor'"):
        render_word_problem(10, 1)
    with pytest.raises(ValueError, match="'variant'"):
        render_word_problem(10, 2, -1)
