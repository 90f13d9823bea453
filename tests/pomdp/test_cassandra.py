"""The Cassandra ``.pomdp`` reader and writer: every entry form, the errors, exact round trips."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.domain import build_model, load_params
from atpomdp.pomdp.cassandra import (
    RESERVED_WORDS,
    PomdpFormatError,
    PomdpPrecisionWarning,
    format_pomdp,
    parse_pomdp,
    read_pomdp,
    write_pomdp,
)
from atpomdp.pomdp.model import ModelValidationError, TabularPOMDP

# Three states a, b, c; two actions go, stay; two observations x, y.
HEADER = """\
discount: 0.9
values: reward
states: a b c
actions: go stay
observations: x y
"""
# Valid T and O for every action, so that a test only has to write what it is about.
DEFAULTS = "T: * identity\nO: * uniform\n"


def parse(body: str, header: str = HEADER, defaults: str = DEFAULTS) -> TabularPOMDP:
    return parse_pomdp(header + defaults + body, origin="test.pomdp")


def parse_error(text: str) -> PomdpFormatError:
    with pytest.raises(PomdpFormatError) as caught:
        parse_pomdp(text, origin="test.pomdp")
    return caught.value


def line_of(text: str, fragment: str) -> int:
    """1-based number of the first line of ``text`` that contains ``fragment``."""
    for number, line in enumerate(text.splitlines(), start=1):
        if fragment in line:
            return number
    raise AssertionError(f"{fragment!r} is not in the text")


def assert_same_model(left: TabularPOMDP, right: TabularPOMDP) -> None:
    for name in ("T", "O", "R", "b0"):
        assert np.array_equal(getattr(left, name), getattr(right, name)), name
    assert left.discount == right.discount
    assert left.states == right.states
    assert left.actions == right.actions
    assert left.observations == right.observations


# -- preamble ----------------------------------------------------------------------------


def test_preamble_gives_sizes_labels_and_discount() -> None:
    model = parse("")
    assert (model.n_states, model.n_actions, model.n_observations) == (3, 2, 2)
    assert model.states == ("a", "b", "c")
    assert model.actions == ("go", "stay")
    assert model.observations == ("x", "y")
    assert model.discount == 0.9


def test_counts_instead_of_names_give_default_labels_and_index_references() -> None:
    header = "discount: 0.5\nvalues: reward\nstates: 3\nactions: 2\nobservations: 2\n"
    model = parse("T: 1 : 2 : 0 1.0\nT: 1 : 2 : 2 0.0\n", header=header)
    assert model.states == ("s0", "s1", "s2")
    assert model.actions == ("a0", "a1")
    assert model.T[1, 2].tolist() == [1.0, 0.0, 0.0]


def test_preamble_lines_may_come_in_any_order() -> None:
    shuffled = "observations: x y\nstates: a b c\nvalues: reward\nactions: go stay\ndiscount: 0.9\n"
    assert_same_model(parse("", header=shuffled), parse(""))


def test_values_cost_negates_every_value_into_a_reward() -> None:
    reward = parse("R: go : a : * : * 3.0\nR: stay : * : * : y -2.5\n")
    cost = parse(
        "R: go : a : * : * 3.0\nR: stay : * : * : y -2.5\n", header=HEADER.replace("reward", "cost")
    )
    assert np.array_equal(cost.R, -reward.R)
    assert cost.R[0, 0, 0, 0] == -3.0
    assert cost.R[1, 2, 1, 1] == 2.5
    # negated zeros are plain zeros, not -0.0
    assert not np.signbit(cost.R[0, 1, 0, 0])


# -- start -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("start", "expected"),
    [
        ("", [1 / 3, 1 / 3, 1 / 3]),
        ("start: uniform", [1 / 3, 1 / 3, 1 / 3]),
        ("start: 0.25 0.0 0.75", [0.25, 0.0, 0.75]),
        ("start:\n0.25\n0.0 # wrapped\n0.75", [0.25, 0.0, 0.75]),
        ("start: b", [0.0, 1.0, 0.0]),
        ("start include: a c", [0.5, 0.0, 0.5]),
        ("start include: 0 2", [0.5, 0.0, 0.5]),
        ("start include: b", [0.0, 1.0, 0.0]),
        ("start exclude: b", [0.5, 0.0, 0.5]),
        ("start exclude: 0", [0.0, 0.5, 0.5]),
    ],
)
def test_every_start_form(start: str, expected: list[float]) -> None:
    model = parse_pomdp(HEADER + start + "\n" + DEFAULTS)
    assert model.b0.tolist() == expected


# -- T: ----------------------------------------------------------------------------------


def test_transition_single_entries_overwrite_the_default() -> None:
    model = parse("T: go : a : a 0.0\nT: go : a : b 1.0\n")
    expected = np.stack([np.eye(3), np.eye(3)])
    expected[0, 0] = [0.0, 1.0, 0.0]
    assert np.array_equal(model.T, expected)


def test_transition_row() -> None:
    model = parse("T: stay : c\n0.2 0.3 0.5\n")
    assert model.T[1, 2].tolist() == [0.2, 0.3, 0.5]
    assert np.array_equal(model.T[0], np.eye(3))


def test_transition_matrix() -> None:
    model = parse("T: go\n0.5 0.5 0.0\n0.0 0.5 0.5\n1.0 0.0 0.0\n")
    assert model.T[0].tolist() == [[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [1.0, 0.0, 0.0]]


def test_transition_keywords() -> None:
    model = parse(
        "T: go uniform\nT: stay identity\nT: stay : b uniform\n", defaults="O: * uniform\n"
    )
    assert np.array_equal(model.T[0], np.full((3, 3), 1 / 3))
    expected = np.eye(3)
    expected[1] = 1 / 3
    assert np.array_equal(model.T[1], expected)


def test_transition_reset_row_is_the_start_belief() -> None:
    model = parse_pomdp(HEADER + "start: 0.25 0.0 0.75\n" + DEFAULTS + "T: * : c reset\n")
    assert model.T[0, 2].tolist() == [0.25, 0.0, 0.75]
    assert model.T[1, 2].tolist() == [0.25, 0.0, 0.75]
    assert model.T[0, 0].tolist() == [1.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("entry", "cells"),
    [
        # (action, start, end) cells the entry moves to probability 1 from the identity
        ("T: * : a : a 0.0\nT: * : a : b 1.0", [(0, 0, 1), (1, 0, 1)]),
        ("T: go : * : * 0.0\nT: go : * : c 1.0", [(0, 0, 2), (0, 1, 2), (0, 2, 2)]),
        ("T: * : * : * 0.0\nT: * : * : a 1.0", [(a, s, 0) for a in range(2) for s in range(3)]),
        ("T: * : b\n1.0 0.0 0.0", [(0, 1, 0), (1, 1, 0)]),
        ("T: stay : *\n0.0 0.0 1.0", [(1, 0, 2), (1, 1, 2), (1, 2, 2)]),
        ("T: *\n0 1 0 0 1 0 0 1 0", [(a, s, 1) for a in range(2) for s in range(3)]),
    ],
)
def test_transition_wildcards_in_every_position(
    entry: str, cells: list[tuple[int, int, int]]
) -> None:
    model = parse(entry + "\n")
    expected = np.stack([np.eye(3), np.eye(3)])
    for a, s, s2 in cells:
        expected[a, s] = 0.0
        expected[a, s, s2] = 1.0
    assert np.array_equal(model.T, expected)


def test_names_and_indices_mean_the_same_thing() -> None:
    by_name = parse(
        "T: go : b\n0.1 0.2 0.7\n"
        "O: stay : c : y 0.75\nO: stay : c : x 0.25\n"
        "R: go : c : a : y 4.0\n"
    )
    by_index = parse(
        "T: 0 : 1\n0.1 0.2 0.7\nO: 1 : 2 : 1 0.75\nO: 1 : 2 : 0 0.25\nR: 0 : 2 : 0 : 1 4.0\n"
    )
    assert_same_model(by_name, by_index)
    assert by_name.R[0, 2, 0, 1] == 4.0


# -- O: ----------------------------------------------------------------------------------


def test_observation_every_form() -> None:
    model = parse(
        "O: go\n1.0 0.0\n0.0 1.0\n0.5 0.5\n"  # matrix
        "O: stay : b\n0.25 0.75\n"  # row
        "O: stay : c : x 0.0\nO: stay : c : y 1.0\n"  # single entries
        "O: stay : a uniform\n"
    )
    assert model.O[0].tolist() == [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]
    assert model.O[1].tolist() == [[0.5, 0.5], [0.25, 0.75], [0.0, 1.0]]


def test_observation_wildcards_in_every_position() -> None:
    model = parse("O: * : * : * 0.0\nO: * : * : x 1.0\nO: go : * \n0.0 1.0\nO: * : c\n0.5 0.5\n")
    assert model.O[0].tolist() == [[0.0, 1.0], [0.0, 1.0], [0.5, 0.5]]
    assert model.O[1].tolist() == [[1.0, 0.0], [1.0, 0.0], [0.5, 0.5]]


# -- R: ----------------------------------------------------------------------------------


def test_reward_every_form() -> None:
    model = parse(
        "R: go : a : b : y 1.5\n"  # single entry
        "R: go : b : c\n-1.0 2.0\n"  # row over observations
        "R: stay : c\n1 2\n3 4\n5 6\n"  # matrix over (end state, observation)
    )
    expected = np.zeros((2, 3, 3, 2))
    expected[0, 0, 1, 1] = 1.5
    expected[0, 1, 2] = [-1.0, 2.0]
    expected[1, 2] = [[1, 2], [3, 4], [5, 6]]
    assert np.array_equal(model.R, expected)


@pytest.mark.parametrize(
    ("entry", "index"),
    [
        ("R: * : a : b : x 2.0", np.s_[:, 0, 1, 0]),
        ("R: go : * : b : x 2.0", np.s_[0, :, 1, 0]),
        ("R: go : a : * : x 2.0", np.s_[0, 0, :, 0]),
        ("R: go : a : b : * 2.0", np.s_[0, 0, 1, :]),
        ("R: * : * : * : * 2.0", np.s_[...]),
        ("R: * : * : c\n2.0 2.0", np.s_[:, :, 2, :]),
        ("R: * : *\n2 2 2 2 2 2", np.s_[...]),
    ],
)
def test_reward_wildcards_in_every_position(entry: str, index: tuple) -> None:
    model = parse(entry + "\n")
    expected = np.zeros((2, 3, 3, 2))
    expected[index] = 2.0
    assert np.array_equal(model.R, expected)


def test_later_entries_overwrite_earlier_ones() -> None:
    model = parse("R: * : * : * : * -0.04\nR: * : c : * : * 1.0\nR: go : c : a : x 7.0\n")
    expected = np.full((2, 3, 3, 2), -0.04)
    expected[:, 2] = 1.0
    expected[0, 2, 0, 0] = 7.0
    assert np.array_equal(model.R, expected)


def test_signed_numbers_with_and_without_a_space() -> None:
    model = parse("R: go : a : a : x - 2.5\nR: go : a : a : y +3\nR: go : b : b : x -1e-3\n")
    assert model.R[0, 0, 0].tolist() == [-2.5, 3.0]
    assert model.R[0, 1, 1, 0] == -0.001


# -- layout ------------------------------------------------------------------------------


def test_comments_anywhere_and_free_line_layout() -> None:
    text = (
        "# a file with comments everywhere\n"
        "discount:0.9 values:reward # on the same line\n"
        "states: a b\tc\r\n"
        "actions: go\n  stay\n"
        "observations: x y\n"
        "T: * identity\n"
        "O:go # the matrix may wrap anywhere\n"
        "1.0 0.0 0.0\n1.0# no space before the comment\n"
        "0.5\n0.5\n"
        "O:stay:*:x 1.0\n"
        "T:go:a\n0.5 0.5\n# a comment inside the row\n0.0\n"
        "R:go:a:b:x 1.0"  # no final newline
    )
    model = parse_pomdp(text)
    assert model.O[0].tolist() == [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]
    assert model.O[1].tolist() == [[1.0, 0.0]] * 3
    assert model.T[0, 0].tolist() == [0.5, 0.5, 0.0]
    assert model.R[0, 0, 1, 0] == 1.0


def test_line_numbers_count_comment_and_blank_lines() -> None:
    text = HEADER + "# one\n\n# two\n" + DEFAULTS + "\n\nT: go : a : d 1.0\n"
    error = parse_error(text)
    assert error.line == line_of(text, ": d 1.0")


# -- errors ------------------------------------------------------------------------------


def assert_names_place(error: PomdpFormatError, text: str, fragment: str, token: str) -> None:
    line = line_of(text, fragment)
    assert error.origin == "test.pomdp"
    assert error.line == line
    assert error.token == token
    assert str(error).startswith(f"test.pomdp:{line}: ")
    assert repr(token) in str(error) or token == "end of file"


@pytest.mark.parametrize(
    ("body", "fragment", "token", "words"),
    [
        ("T: go : a : middle 1.0\n", "middle", "middle", "unknown state 'middle' in T: entry"),
        ("O: jump : a : x 1.0\n", "jump", "jump", "unknown action 'jump' in O: entry"),
        ("R: go : a : b : z 1.0\n", ": z", "z", "unknown observation 'z' in R: entry"),
        ("T: go : 3 : a 1.0\n", ": 3", "3", "state index '3' is out of range 0..2"),
    ],
)
def test_unknown_names_and_indices(body: str, fragment: str, token: str, words: str) -> None:
    text = HEADER + DEFAULTS + body
    error = parse_error(text)
    assert_names_place(error, text, fragment, token)
    assert words in str(error)


def test_row_with_too_few_numbers() -> None:
    text = HEADER + DEFAULTS + "T: go : a\n0.5 0.5\nO: go uniform\n"
    error = parse_error(text)
    assert_names_place(error, text, "O: go uniform", "O")
    assert "the T: row for action 'go', state 'a' needs 3 numbers; found 2 before 'O'" in str(error)


def test_row_with_too_many_numbers() -> None:
    text = HEADER + DEFAULTS + "O: go : a\n0.5 0.5 0.25\n"
    error = parse_error(text)
    assert_names_place(error, text, "0.5 0.5 0.25", "0.25")
    assert "too many numbers" in str(error) and "takes 2" in str(error)


def test_matrix_cut_short_by_the_end_of_the_file() -> None:
    text = HEADER + DEFAULTS + "R: go : a\n1 2 3\n"
    error = parse_error(text)
    assert error.token == "end of file"
    assert error.line == line_of(text, "1 2 3")
    assert "needs 6 numbers; found 3 before end of file" in str(error)


@pytest.mark.parametrize("bad", ["0.5.1", ".5", "1,0", "12abc", "1e"])
def test_bad_numbers(bad: str) -> None:
    text = HEADER + DEFAULTS + f"T: go : a\n{bad} 0.5 0.0\n"
    error = parse_error(text)
    assert_names_place(error, text, bad, bad)
    assert f"bad number '{bad}'" in str(error)


def test_bad_number_in_a_reward() -> None:
    text = HEADER + DEFAULTS + "R: go : a : b : x 1.0.0\n"
    error = parse_error(text)
    assert_names_place(error, text, "1.0.0", "1.0.0")


@pytest.mark.parametrize("missing", ["discount", "values", "states", "actions", "observations"])
def test_missing_header(missing: str) -> None:
    header = "".join(line + "\n" for line in HEADER.splitlines() if not line.startswith(missing))
    text = header + "T: 0 identity\n"
    error = parse_error(text)
    assert_names_place(error, text, "T: 0 identity", "T")
    assert f"no '{missing}:' line" in str(error)


def test_missing_header_at_the_end_of_the_file() -> None:
    error = parse_error("discount: 0.9\n")
    assert error.token == "end of file"
    assert "'values:'" in str(error) and "'observations:'" in str(error)


def test_probabilities_not_summing_to_one_name_the_last_entry_of_the_row() -> None:
    text = HEADER + DEFAULTS + "T: go : b\n0.2 0.3 0.4\n"
    error = parse_error(text)
    assert_names_place(error, text, "0.2 0.3 0.4", "0.4")
    assert "the T: row for action 'go', state 'b' sums to" in str(error)


def test_single_entries_that_break_a_row_are_named() -> None:
    text = HEADER + DEFAULTS + "O: stay : c : y 0.25\n"
    error = parse_error(text)
    assert_names_place(error, text, "0.25", "0.25")
    assert "the O: row for action 'stay', end state 'c' sums to 0.75" in str(error)


def test_start_probabilities_not_summing_to_one() -> None:
    text = HEADER + "start: 0.5 0.25 0.0\n" + DEFAULTS
    error = parse_error(text)
    assert_names_place(error, text, "start:", "0.0")
    assert "the start: belief sums to 0.75" in str(error)


def test_a_row_no_entry_sets_names_the_array_and_index_without_a_line() -> None:
    error = parse_error(HEADER + "T: go identity\nO: * uniform\n")
    assert error.line is None
    assert str(error).startswith("test.pomdp: ")
    assert "no entry sets the T: row for action 'stay', state 'a'" in str(error)


def test_a_file_with_only_a_preamble_has_no_valid_rows() -> None:
    error = parse_error(HEADER)
    assert error.line is None
    assert "no entry sets the T: row for action 'go', state 'a'" in str(error)


def test_a_model_validation_error_is_reported_with_the_file_name(monkeypatch) -> None:
    from atpomdp.pomdp import cassandra

    def reject(**_: object) -> TabularPOMDP:
        raise ModelValidationError("T[0, 1, :] sums to 0.5; a probability row must sum to 1.")

    monkeypatch.setattr(cassandra, "TabularPOMDP", reject)
    error = parse_error(HEADER + DEFAULTS)
    assert error.line is None and error.token is None
    assert str(error) == (
        "test.pomdp: the file does not describe a valid POMDP: "
        "T[0, 1, :] sums to 0.5; a probability row must sum to 1."
    )
    assert isinstance(error.__cause__, ModelValidationError)


def test_rows_within_the_format_tolerance_are_rescaled_with_a_warning() -> None:
    with pytest.warns(
        PomdpPrecisionWarning, match=r"rescaled 1 probability row.*action 'go', state 'a'"
    ):
        model = parse("T: go : a\n0.333333 0.333333 0.333333\n")
    assert model.T[0, 0, 0] == model.T[0, 0, 2]
    assert abs(model.T[0, 0].sum() - 1.0) < 1e-15
    assert model.T[0, 0, 0] == pytest.approx(1 / 3, abs=1e-15)


def test_exact_rows_raise_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse("T: go : a\n0.1 0.2 0.7\n")


@pytest.mark.parametrize(
    ("body", "token", "words"),
    [
        ("T: go : a : b 1.5\n", "1.5", "greater than 1"),
        ("T: go : a : b -0.5\n", "-0.5", "unsigned number"),
        ("O: go identity\n", "identity", "'identity' is only allowed for a whole T: matrix"),
        ("O: go : a reset\n", "reset", "'reset' is only allowed for a T: row"),
        ("T: go reset\n", "reset", "'reset' is only allowed for a T: row"),
        ("T: go : a identity\n", "identity", "'identity' is only allowed for a whole T: matrix"),
        ("R: go : a uniform\n", "uniform", "'uniform' is not allowed"),
        ("R: go 1 2 3\n", "1", "MDP form"),
        ("T go : a : b 1.0\n", "go", "expected ':' after 'T'"),
        ("T: go : a : b\n", "end of file", "expected a probability"),
        ("states: d e\n", "states", "must come before"),
        ("start: uniform\n", "start", "'start' must come right after the preamble"),
        ("junk\n", "junk", "unexpected 'junk'"),
        ("R: go : a : b : x 1e999\n", "1e999", "too large"),
        ("R: go : a : b : x -\n", "end of file", "expected a number after the sign in R: entry"),
        ("R: go : a : b : x y\n", "y", "expected a number in R: entry"),
        ("T: go : : a 1.0\n", ":", "expected state (a name, an index or '*') in T: entry"),
    ],
)
def test_misplaced_keywords_and_values(body: str, token: str, words: str) -> None:
    text = HEADER + DEFAULTS + body
    error = parse_error(text)
    assert error.token == token
    assert error.line == line_of(text, body.splitlines()[0])
    assert words in str(error)


@pytest.mark.parametrize(
    ("header", "token", "words"),
    [
        (HEADER.replace("states: a b c", "states: a b a"), "a", "listed twice"),
        (HEADER.replace("states: a b c", "states: a 1b c"), "1b", "bad state name '1b'"),
        (HEADER.replace("states: a b c", "states: 0"), "0", "at least one state"),
        (HEADER.replace("discount: 0.9", "discount: 1.0"), "1.0", "must be in [0, 1)"),
        (HEADER.replace("values: reward", "values: utility"), "utility", "'reward' or 'cost'"),
        (HEADER + "discount: 0.5\n", "discount", "given twice"),
        (HEADER.replace("states: a b c", "states:"), "actions", "needs a count or a list of names"),
    ],
)
def test_bad_preambles(header: str, token: str, words: str) -> None:
    error = parse_error(header + DEFAULTS)
    assert error.token == token
    assert words in str(error)


@pytest.mark.parametrize(
    ("start", "token", "words"),
    [
        ("start: d", "d", "unknown state 'd'"),
        ("start include: a d", "d", "unknown state 'd' in start include:"),
        ("start exclude: a b c", "exclude", "excludes every state"),
        ("start include: *", "*", "'*' cannot be used"),
        ("start: 0.5 0.5", "T", "needs 3 numbers; found 2 before 'T'"),
        ("start include:", "T", "needs at least one state"),
        ("start with: a", "with", "expected ':', 'include' or 'exclude' after 'start'"),
        ("start: *", "*", "'start:' needs S probabilities, 'uniform' or a state name"),
    ],
)
def test_bad_start_lines(start: str, token: str, words: str) -> None:
    error = parse_error(HEADER + start + "\n" + DEFAULTS)
    assert error.token == token
    assert words in str(error)


def test_read_pomdp_names_the_file(tmp_path) -> None:
    path = tmp_path / "broken.pomdp"
    path.write_text(HEADER + DEFAULTS + "T: go : a : middle 1.0\n")
    with pytest.raises(PomdpFormatError) as caught:
        read_pomdp(path)
    assert str(caught.value).startswith(
        f"{path}:{line_of(path.read_text(), 'middle')}: unknown state 'middle'"
    )


# -- writer ------------------------------------------------------------------------------


def test_writer_uses_names_keywords_and_wildcards() -> None:
    model = parse(
        "T: go uniform\n"
        "O: go\n1.0 0.0\n0.0 1.0\n0.5 0.5\n"
        "R: * : * : * : * -1.0\nR: go : c : * : * 10.0\n"
    )
    text = format_pomdp(model)
    lines = text.splitlines()
    assert "values: reward" in lines
    assert "states: a b c" in lines
    assert "T: go uniform" in lines and "T: stay identity" in lines
    assert "O: stay uniform" in lines
    assert "O: go" in lines
    # R depends on the action and the start state only; each action's most common value first
    rewards = [line for line in lines if line.startswith("R:")]
    assert rewards == [
        "R: go : * : * : * -1.0",
        "R: go : c : * : * 10.0",
        "R: stay : * : * : * -1.0",
    ]
    assert_same_model(parse_pomdp(text), model)


def test_writer_leaves_zero_rewards_out() -> None:
    model = parse("R: go : b : c : y 2.0\nR: stay : a : * : x -1.0\n")
    rewards = [line for line in format_pomdp(model).splitlines() if line.startswith("R:")]
    assert rewards == [
        "R: go : b : c : y 2.0",
        "R: stay : a : a : x -1.0",
        "R: stay : a : b : x -1.0",
        "R: stay : a : c : x -1.0",
    ]


def test_writer_uses_the_row_form_when_rewards_depend_on_the_observation_only() -> None:
    model = parse("R: * : * : * : x 1.0\nR: * : * : * : y 2.0\n")
    text = format_pomdp(model)
    assert [line for line in text.splitlines() if line.startswith("R:")] == ["R: * : * : *"]
    assert "R: * : * : *\n1.0 2.0\n" in text
    assert_same_model(parse_pomdp(text), model)


def test_writer_uses_the_matrix_form_for_dense_rewards() -> None:
    model = parse("R: go : a\n1 2\n3 4\n5 6\nR: stay : c : b : y 0.5\n")
    text = format_pomdp(model)
    assert "R: go : a\n1.0 2.0\n3.0 4.0\n5.0 6.0\n" in text
    assert [line for line in text.splitlines() if line.startswith("R:")] == [
        "R: go : a",
        "R: stay : c : b : y 0.5",
    ]
    assert_same_model(parse_pomdp(text), model)


def test_writer_start_forms() -> None:
    body = DEFAULTS
    for start, line in [
        ("start: uniform", "start: uniform"),
        ("start: c", "start: c"),
        ("start include: a b", "start exclude: c"),
        ("start: 0.25 0.0 0.75", "start:\n0.25 0.0 0.75"),
    ]:
        model = parse_pomdp(HEADER + start + "\n" + body)
        text = format_pomdp(model)
        assert f"\n{line}\n" in text
        assert np.array_equal(parse_pomdp(text).b0, model.b0)


def test_written_numbers_follow_the_format_grammar() -> None:
    model = TabularPOMDP(
        T=np.array([[[1 - 1e-300, 1e-300], [0.0, 1.0]]]),
        O=np.array([[[1.0], [1.0]]]),
        R=np.array([[1e-05, -3e20]]),
        b0=np.array([5e-324, 1 - 5e-324]),
        discount=0.0,
    )
    text = format_pomdp(model)
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    numbers = [word for word in re.split(r"[\s:]+", body) if word[:1].isdigit() or word[:1] == "-"]
    assert numbers, text
    for word in numbers:
        # at least one digit before and one after the decimal point, optional exponent
        assert re.fullmatch(r"-?\d+\.\d+(e[+-]\d+)?", word), word
    assert_same_model(parse_pomdp(text), model)


@pytest.mark.parametrize("label", ["1abc", "has space", "a:b", "x*", "reward", "T", ""])
def test_writer_refuses_labels_the_format_cannot_carry(label: str) -> None:
    model = TabularPOMDP(
        T=np.ones((1, 2, 2)) / 2,
        O=np.ones((1, 2, 1)),
        R=np.zeros((1, 2)),
        b0=np.ones(2) / 2,
        discount=0.5,
        states=("fine", label),
    )
    with pytest.raises(
        ValueError, match=f"The state label {re.escape(repr(label))} .*cannot be written"
    ):
        format_pomdp(model)


def test_write_and_read_a_file(tmp_path) -> None:
    model = parse("T: go : a\n0.1 0.2 0.7\nR: stay : * : b : x -4.25\n")
    path = tmp_path / "model.pomdp"
    write_pomdp(model, path)
    assert path.read_text().startswith("# A POMDP in Cassandra's .pomdp format.")
    assert_same_model(read_pomdp(path), model)


def test_the_at_pomdp_model_reads_back_exactly(tmp_path) -> None:
    model = build_model(load_params("paper"))
    path = tmp_path / "at-pomdp.pomdp"
    write_pomdp(model, path)
    text = path.read_text()
    assert "start include: K0-E0-A0r K0-E1-A0r" in text
    # the AT-POMDP reward does not depend on the observation
    assert all(
        line.endswith(tuple("0123456789")) and " : * " in line
        for line in text.splitlines()
        if line.startswith("R:")
    )
    assert_same_model(read_pomdp(path), model)


# -- round-trip property -----------------------------------------------------------------

_labels = st.from_regex(r"[A-Za-z][A-Za-z0-9_\-]{0,5}", fullmatch=True).filter(
    lambda w: w not in RESERVED_WORDS
)


def _stochastic(rng: np.random.Generator, kind: str, n_rows: int, n_cols: int) -> np.ndarray:
    """An (n_rows, n_cols) row-stochastic matrix of the given kind."""
    if kind == "identity" and n_rows == n_cols:
        return np.eye(n_cols)
    if kind == "uniform":
        return np.full((n_rows, n_cols), 1.0 / n_cols)
    if kind == "deterministic":
        return np.eye(n_cols)[rng.integers(n_cols, size=n_rows)]
    matrix = rng.random((n_rows, n_cols)) * (rng.random((n_rows, n_cols)) < 0.7)
    matrix[np.arange(n_rows), rng.integers(n_cols, size=n_rows)] += rng.random(n_rows) + 1e-3
    if kind == "same-rows":
        matrix[:] = matrix[0]
    return matrix / matrix.sum(axis=1, keepdims=True)


@st.composite
def models(draw) -> TabularPOMDP:
    n_s, n_a, n_o = (draw(st.integers(1, 5)) for _ in range(3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kinds = st.sampled_from(["random", "identity", "uniform", "deterministic", "same-rows"])
    same_for_all_actions = draw(st.booleans())
    T = np.stack([_stochastic(rng, draw(kinds), n_s, n_s) for _ in range(n_a)])
    O = np.stack([_stochastic(rng, draw(kinds), n_s, n_o) for _ in range(n_a)])
    if same_for_all_actions:
        T[:] = T[0]
        O[:] = O[0]
    # rewards from a small pool of arbitrary floats, constant along a random set of axes
    pool = draw(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=4))
    independent = draw(st.lists(st.booleans(), min_size=4, max_size=4))
    shape = tuple(1 if flat else n for flat, n in zip(independent, (n_a, n_s, n_s, n_o)))
    R = np.broadcast_to(rng.choice(np.array([0.0, *pool]), size=shape), (n_a, n_s, n_s, n_o))
    b0_kind = draw(st.sampled_from(["uniform", "one", "subset", "random"]))
    if b0_kind == "random":
        b0 = _stochastic(rng, "random", 1, n_s)[0]
    else:
        support = np.zeros(n_s, dtype=bool)
        size = {"uniform": n_s, "one": 1, "subset": int(rng.integers(1, n_s + 1))}[b0_kind]
        support[rng.choice(n_s, size=size, replace=False)] = True
        b0 = support / support.sum()
    named = draw(st.booleans())
    names = {
        kind: tuple(draw(st.lists(_labels, min_size=n, max_size=n, unique=True))) if named else ()
        for kind, n in (("states", n_s), ("actions", n_a), ("observations", n_o))
    }
    discount = draw(st.floats(0.0, 1.0, exclude_max=True))
    return TabularPOMDP(T=T, O=O, R=R, b0=b0, discount=discount, **names)


@settings(max_examples=300, deadline=None)
@given(models())
def test_format_then_parse_gives_back_the_same_model_exactly(model: TabularPOMDP) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing may be rescaled on the way back
        again = parse_pomdp(format_pomdp(model))
    assert_same_model(again, model)


@settings(max_examples=100, deadline=None)
@given(models())
def test_written_text_uses_only_standard_syntax(model: TabularPOMDP) -> None:
    text = format_pomdp(model)
    labels = set(model.states) | set(model.actions) | set(model.observations)
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        for word in re.split(r"[\s:]+", line):
            if not word or word == "*" or word in labels or word in RESERVED_WORDS:
                continue
            assert re.fullmatch(r"-?\d+\.\d+(e[+-]\d+)?", word), (word, line)


# -- sizes and huge numbers: the reader's own errors, before any allocation ------------------


def _preamble(states: str, actions: str = "2", observations: str = "2") -> str:
    return (
        f"discount: 0.9\nvalues: reward\nstates: {states}\nactions: {actions}\n"
        f"observations: {observations}\n"
    )


@pytest.mark.parametrize("field", ["states", "actions", "observations"])
def test_a_count_of_thousands_of_digits_is_the_readers_error(field: str) -> None:
    sizes = {"states": "2", "actions": "2", "observations": "2", field: "9" * 5000}
    text = _preamble(sizes["states"], sizes["actions"], sizes["observations"])
    with pytest.raises(PomdpFormatError, match="is too large") as info:
        parse_pomdp(text, origin="huge.pomdp")
    assert info.value.line == 3 + ["states", "actions", "observations"].index(field)
    assert len(str(info.value)) < 300  # the message does not repeat the 5000 digits


def test_an_index_of_thousands_of_digits_is_out_of_range() -> None:
    text = _preamble("3") + "T: 0 : " + "1" * 5000 + " : 0 1.0\n"
    with pytest.raises(PomdpFormatError, match="out of range 0..2") as info:
        parse_pomdp(text, origin="huge.pomdp")
    assert info.value.line == 6


@pytest.mark.parametrize("states, actions", [("100000", "2"), ("3000", "3")])
def test_declared_sizes_over_the_limit_are_refused_before_allocating(
    states: str, actions: str
) -> None:
    with pytest.raises(PomdpFormatError, match="more than the reader's limit") as info:
        parse_pomdp(_preamble(states, actions), origin="big.pomdp")
    assert info.value.line == 3 and "T array" in info.value.reason


def test_the_size_limit_can_be_raised_and_counts_the_reward_axes_the_file_uses() -> None:
    body = "T: * uniform\nO: * uniform\nR: * : * : * : * 1.0\n"
    text = _preamble("40", "2", "30") + body
    # T needs 2 x 40 x 40 = 3,200 entries; R is kept as (A, S) because it depends on neither
    model = parse_pomdp(text, max_entries=3_200)
    assert model.R_as.shape == (2, 40) and np.all(model.R == 1.0)
    # an entry that depends on the observation needs R over (A, S, S', O) = 96,000 entries
    with pytest.raises(PomdpFormatError, match="R array of 2 x 40 x 40 x 30") as info:
        parse_pomdp(text + "R: 0 : 1 : 2 : 3 5.0\n", max_entries=3_200)
    assert info.value.line == 9
    model = parse_pomdp(text + "R: 0 : 1 : 2 : 3 5.0\n", max_entries=96_000)
    assert model.R[0, 1, 2, 3] == 5.0 and model.R[0, 1, 2, 4] == 1.0
