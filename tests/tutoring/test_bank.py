"""Problem banks: the fixed sequences, comparable problems and teachers' problem files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.tutoring.content.bank import (
    ProblemBank,
    ProblemFileError,
    TestOverlapWarning,
    _shape_tiers,
    comparable_problem,
    load_problems,
    step_shape,
)
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.content.levels import level_members, level_of
from atpomdp.tutoring.content.test_questions import TEST_NUMBERS, TEST_QUESTIONS
from atpomdp.tutoring.vocabulary import DIFFICULTY_GROUPS, DIFFICULTY_LEVELS

DEFAULT = ProblemBank.default()


# --- the default bank ------------------------------------------------------------------------


@pytest.mark.parametrize("group", sorted(DIFFICULTY_LEVELS))
def test_groups_cycle_through_their_levels(group: str) -> None:
    levels = DIFFICULTY_LEVELS[group]
    problems = [DEFAULT.problem_for(group, i) for i in range(30)]
    assert [p.level for p in problems] == [levels[i % 3] for i in range(30)]
    # Every problem meets its level's definition, not only its label.
    assert all(level_of(p.dividend, p.divisor) == p.level for p in problems)


def test_group_levels_are_the_deployed_ones() -> None:
    assert DIFFICULTY_LEVELS == {"easy": (1, 2, 3), "hard": (3, 4, 5)}


def test_default_bank_is_the_same_for_every_child() -> None:
    other = ProblemBank.default()
    for group in DIFFICULTY_LEVELS:
        assert [other.problem_for(group, i) for i in range(60)] == [
            DEFAULT.problem_for(group, i) for i in range(60)
        ]
    reseeded = ProblemBank.default(seed=1)
    assert [reseeded.problem_for("hard", i) for i in range(12)] != [
        DEFAULT.problem_for("hard", i) for i in range(12)
    ]


def test_no_problem_repeats_before_its_level_runs_out() -> None:
    # Level 1 has the fewest problems; the easy group meets them every third problem (all but
    # the test's question of that level).
    n_level_1 = len([m for m in level_members(1) if m not in TEST_NUMBERS])
    level_1 = [DEFAULT.problem_for("easy", 3 * k) for k in range(n_level_1)]
    assert len({p.numbers for p in level_1}) == n_level_1
    assert len({p.problem_id for p in level_1}) == n_level_1
    # ...and then the same sequence starts again.
    assert DEFAULT.problem_for("easy", 3 * n_level_1) == level_1[0]
    hard = [DEFAULT.problem_for("hard", i) for i in range(150)]
    assert (
        len({p.problem_id for p in hard}) == len({(p.problem_id, p.numbers) for p in hard}) == 150
    )


def test_some_problems_are_word_problems() -> None:
    problems = [DEFAULT.problem_for("easy", i) for i in range(18)] + [
        DEFAULT.problem_for("hard", i) for i in range(18)
    ]
    words = [p for p in problems if p.word_text is not None]
    assert 0 < len(words) < len(problems)
    for p in words:
        assert str(p.dividend) in p.word_text and p.word_text.endswith("?")
    # Within a session's length a child meets word problems in more than one story.
    assert len({re.sub(r"[0-9]+", "#", p.word_text) for p in words}) > 1


def test_easy_and_hard_groups_share_level_three() -> None:
    assert DEFAULT.problem_for("easy", 2) == DEFAULT.problem_for("hard", 0)


def test_get_by_id() -> None:
    for i in (0, 4, 11, 200):
        problem = DEFAULT.problem_for("hard", i)
        assert DEFAULT.get(problem.problem_id) == problem
    with pytest.raises(KeyError):
        DEFAULT.get("L1-9999")
    with pytest.raises(KeyError):
        DEFAULT.get("nonsense")


def test_problem_for_errors() -> None:
    with pytest.raises(ValueError, match="'group'.*'medium'"):
        DEFAULT.problem_for("medium", 0)
    with pytest.raises(ValueError, match="'index'"):
        DEFAULT.problem_for("easy", -1)


# --- comparable problems ------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(sorted(DIFFICULTY_LEVELS)), st.integers(0, 400), st.integers(0, 50))
def test_comparable_problem_same_level_same_shape_other_numbers(
    group: str, index: int, pick: int
) -> None:
    problem = DEFAULT.problem_for(group, index)
    other = comparable_problem(problem, (), pick)
    assert other.level == problem.level
    assert level_of(other.dividend, other.divisor) == problem.level
    assert step_shape(*other.numbers) == step_shape(*problem.numbers)
    assert other.numbers != problem.numbers and other.problem_id != problem.problem_id
    assert (other.word_text is None) == (problem.word_text is None)


def test_comparable_problem_is_deterministic_per_index() -> None:
    problem = DEFAULT.problem_for("hard", 1)
    assert comparable_problem(problem, (), 3) == comparable_problem(problem, (), 3)
    assert len({comparable_problem(problem, (), i).numbers for i in range(10)}) > 1
    via_rng = comparable_problem(problem, (), np.random.default_rng(5))
    assert via_rng == comparable_problem(problem, (), np.random.default_rng(5))
    assert DEFAULT.comparable_problem(problem, (), 3) == comparable_problem(problem, (), 3)


def test_comparable_problems_avoid_ids_until_the_level_runs_out() -> None:
    problem = DivisionProblem("mine", 56, 7, 1)
    avoid: list[str] = []
    found = set()
    for _ in range(len(level_members(1)) - 1):
        other = comparable_problem(problem, avoid, 0)
        assert other.problem_id not in avoid and other.numbers != problem.numbers
        assert other.level == 1
        found.add(other.numbers)
        avoid.append(other.problem_id)
    assert len(found) == len(level_members(1)) - 1
    with pytest.raises(ValueError, match="No comparable problem"):
        comparable_problem(problem, avoid, 0)


def test_comparable_problem_falls_back_to_a_looser_shape() -> None:
    # 8008 / 8 = 1001: the only other 4-digit divisions shaped like it are 2002/2, 4004/4,
    # 6006/6, 9009/9, 3003/3... avoid them all and the same number of steps still holds.
    problem = DivisionProblem("mine", 8008, 8, 5)
    target = step_shape(8008, 8)
    same_shape = [
        (d, v)
        for d in range(1000, 10000)
        for v in range(2, 10)
        if (d, v) != (8008, 8) and step_shape(d, v) == target
    ]
    avoid = [f"C5-{d}-{v}" for d, v in same_shape]
    other = comparable_problem(problem, avoid, 0)
    assert (other.dividend, other.divisor) not in same_shape
    assert step_shape(*other.numbers).n_steps == target.n_steps
    assert step_shape(*other.numbers).nonzero_differences == target.nonzero_differences


def test_comparable_problem_for_problems_outside_their_level() -> None:
    # A teacher may label 156 / 12 as level 3; the comparable keeps a two-digit divisor and the
    # shape.
    problem = DivisionProblem("t1", 156, 12, 3)
    other = comparable_problem(problem, (), 0)
    assert 10 <= other.divisor <= 12 and other.level == 3
    assert step_shape(*other.numbers) == step_shape(156, 12)
    small = comparable_problem(DivisionProblem("t2", 3, 5, 1), (), 0)
    assert small.dividend < small.divisor and small.numbers != (3, 5)
    big = comparable_problem(DivisionProblem("t3", 123456, 7, 5), (), 0)
    assert len(str(big.dividend)) == 6 and step_shape(*big.numbers) == step_shape(123456, 7)


@given(st.integers(1, 9), st.integers(2, 12), st.integers(0, 2**32 - 1))
def test_vectorised_shapes_agree_with_the_steps(n_digits: int, divisor: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    dividends = rng.integers(10 ** (n_digits - 1), 10**n_digits, size=40, dtype=np.int64)
    target = step_shape(int(dividends[0]), divisor)
    strict, same_differences, same_start = _shape_tiers(dividends, divisor, target)
    for k, dividend in enumerate(dividends):
        shape = step_shape(int(dividend), divisor)
        assert strict[k] == (shape == target)
        assert same_differences[k] == (
            shape.first_column == target.first_column
            and shape.nonzero_differences == target.nonzero_differences
        )
        assert same_start[k] == (shape.first_column == target.first_column)
    assert strict[0]


# --- teachers' files ----------------------------------------------------------------------


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_csv_file_loads(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "class.csv",
        "id,dividend,divisor,level,word_text\n"
        "a1, 63 ,7,1,\n"
        'a2,88,4,2,"Sam has 88 pens for 4 cups. How many pens in each cup?"\n'
        "a3,72,3,3,\n",
    )
    problems = load_problems(path)
    assert problems == [
        DivisionProblem("a1", 63, 7, 1),
        DivisionProblem("a2", 88, 4, 2, "Sam has 88 pens for 4 cups. How many pens in each cup?"),
        DivisionProblem("a3", 72, 3, 3),
    ]
    bank = ProblemBank.from_file(path)
    assert [bank.problem_for("easy", i).problem_id for i in range(6)] == ["a1", "a2", "a3"] * 2
    assert bank.get("a2").divisor == 4
    with pytest.raises(ValueError, match="no level-4 problems.*'hard'"):
        bank.problem_for("hard", 1)


def test_csv_without_word_text_column(tmp_path: Path) -> None:
    path = _write(tmp_path, "short.csv", "id,dividend,divisor,level\nx,73,3,4\ny,74,3,4\n")
    bank = ProblemBank.from_file(path)
    assert [bank.problem_for("hard", 1 + 3 * k).problem_id for k in range(3)] == ["x", "y", "x"]


def test_json_file_loads(tmp_path: Path) -> None:
    entries = [
        {"id": "j1", "dividend": 4821, "divisor": 7, "level": 5},
        {"id": "j2", "dividend": 73, "divisor": 3, "level": 4, "word_text": None},
    ]
    as_list = _write(tmp_path, "list.json", json.dumps(entries))
    as_object = _write(tmp_path, "object.json", json.dumps({"problems": entries}))
    expected = [DivisionProblem("j1", 4821, 7, 5), DivisionProblem("j2", 73, 3, 4)]
    assert load_problems(as_list) == load_problems(as_object) == expected


@pytest.mark.parametrize(
    ("name", "text", "where", "field"),
    [
        ("bad.csv", "id,dividend,divisor,level\na,56,7,1\nb,84,0,2\n", "line 3", "'divisor'"),
        ("bad.csv", "id,dividend,divisor,level\na,fifty,7,1\n", "line 2", "'dividend'"),
        ("bad.csv", "id,dividend,divisor,level\na,56,7,9\n", "line 2", "'level'"),
        ("bad.csv", "id,dividend,divisor,level\n,56,7,1\n", "line 2", "'id'"),
        ("bad.csv", "id,dividend,divisor,level\na,56,7,\n", "line 2", "'level'"),
        ("bad.csv", "id,dividend,divisor,level\na,56,7,1\na,57,3,4\n", "line 3", "'id'"),
        (
            "bad.json",
            '[{"id": "a", "dividend": 56, "divisor": 7, "level": 1}, {"id": "b", "dividend": -2, '
            '"divisor": 7, "level": 1}]',
            "problem 2",
            "'dividend'",
        ),
        ("bad.json", '[{"id": "a", "dividend": 56, "divisor": 7}]', "problem 1", "'level'"),
        (
            "bad.json",
            '[{"id": "a", "dividend": 56, "divisor": true, "level": 1}]',
            "problem 1",
            "'divisor'",
        ),
        (
            "bad.json",
            '[{"id": "a", "dividend": 56, "divisor": 7, "level": 1, "answer": 8}]',
            "problem 1",
            "'answer'",
        ),
    ],
)
def test_file_errors_name_file_place_and_field(
    tmp_path: Path, name: str, text: str, where: str, field: str
) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(ProblemFileError) as info:
        load_problems(path)
    message = str(info.value)
    assert name in message and where in message and field in message


@pytest.mark.parametrize(
    ("name", "text", "fragment"),
    [
        ("bad.csv", "id,dividend,level\na,56,1\n", "line 1"),
        ("bad.csv", "id,dividend,divisor,level,colour\na,56,7,1,red\n", "line 1"),
        ("bad.csv", "id,dividend,divisor,level\na,56,7,1,extra\n", "line 2"),
        ("bad.csv", "", "empty"),
        ("bad.csv", "id,dividend,divisor,level\n", "no problems"),
        ("bad.json", '[{"id": "a",\n "dividend": }]', "line 2"),
        ("bad.json", '{"id": "a"}', "list of problems"),
        ("bad.txt", "id,dividend,divisor,level\n", ".json or .csv"),
    ],
)
def test_file_structure_errors(tmp_path: Path, name: str, text: str, fragment: str) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(ProblemFileError, match=fragment) as info:
        load_problems(path)
    assert name in str(info.value)


def test_bank_rejects_duplicates_and_emptiness() -> None:
    with pytest.raises(ValueError, match="'a'.*twice"):
        ProblemBank([DivisionProblem("a", 56, 7, 1), DivisionProblem("a", 84, 4, 2)])
    with pytest.raises(ValueError, match="at least one"):
        ProblemBank([])


# --- the test's questions are never practice ------------------------------------------------


def test_the_shipped_bank_never_gives_a_test_question_as_practice() -> None:
    for group in DIFFICULTY_GROUPS:
        # Two full cycles of the listed levels, and 400 problems of the generated level 5.
        n = 2 * 3 * max(len(level_members(1)), len(level_members(2)), len(level_members(3)))
        practice = {DEFAULT.problem_for(group, i).numbers for i in range(min(n, 1200))}
        assert practice.isdisjoint(TEST_NUMBERS), sorted(practice & TEST_NUMBERS)
    # Pretest question 2 (84 ÷ 4) used to be the easy group's second problem.
    assert DEFAULT.problem_for("easy", 1).numbers != (84, 4)


def test_worked_examples_and_tutorials_never_use_a_test_question() -> None:
    for question in TEST_QUESTIONS:
        shape = step_shape(question.dividend, question.divisor)
        alike = [
            p
            for p in (DEFAULT.problem_for(g, i) for g in DIFFICULTY_GROUPS for i in range(90))
            if p.level == question.level and step_shape(p.dividend, p.divisor) == shape
        ] or [
            DivisionProblem(
                "near", question.dividend + question.divisor, question.divisor, question.level
            )
        ]
        for problem in alike[:3]:
            for index in range(25):
                example = DEFAULT.comparable_problem(
                    problem, avoid_ids=(problem.problem_id,), rng_or_index=index
                )
                assert example.numbers not in TEST_NUMBERS, (problem, index, example)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(TEST_QUESTIONS), st.integers(0, 10_000))
def test_a_comparable_problem_is_never_a_test_question(
    question: DivisionProblem, index: int
) -> None:
    problem = DivisionProblem("p", question.dividend, question.divisor, question.level)
    assert comparable_problem(problem, rng_or_index=index).numbers not in TEST_NUMBERS


def test_a_teachers_file_with_test_questions_warns_naming_the_rows_and_leaves_them_out(
    tmp_path: Path,
) -> None:
    path = tmp_path / "class.csv"
    path.write_text(
        "id,dividend,divisor,level\n"
        "warm-up,63,7,1\n"
        "same-as-pretest,84,4,2\n"
        "story,96,6,3\n"
        "fine,68,2,2\n"
        "tens,72,3,3\n"
    )
    with pytest.warns(TestOverlapWarning) as caught:
        bank = ProblemBank.from_file(path)
    (warning,) = caught
    message = str(warning.message)
    assert (
        str(path) in message
        and "'same-as-pretest' (84 ÷ 4)" in message
        and "'story' (96 ÷ 6)" in message
    )
    assert "warm-up" not in message and "fine" not in message and "tens" not in message
    served = {bank.problem_for("easy", i).numbers for i in range(12)}
    assert served == {(63, 7), (68, 2), (72, 3)}
    with pytest.raises(KeyError):
        bank.get("same-as-pretest")


def test_a_teachers_file_with_only_test_questions_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "copy.json"
    path.write_text(json.dumps([{"id": "a", "dividend": 56, "divisor": 7, "level": 1}]))
    with (
        pytest.warns(TestOverlapWarning),
        pytest.raises(ValueError, match="not a pretest/posttest question"),
    ):
        ProblemBank.from_file(path)


@pytest.mark.parametrize(
    ("name", "content", "fragment"),
    [
        (
            "big.json",
            b'[{"id": "a", "dividend": ' + b"9" * 4301 + b', "divisor": 3, "level": 5}]',
            "line 1: a number with 4301 digits",
        ),
        ("deep.json", b"[" * 100_000, "JSON nested too deeply"),
        (
            "latin1.json",
            b'[{"id": "\xe9l\xe8ve", "dividend": 84, "divisor": 4, "level": 2}]',
            "line 1: the problem file is not UTF-8",
        ),
        (
            "latin1.csv",
            b"id,dividend,divisor,level\n\xe9,84,4,2\n",
            "line 2: the problem file is not UTF-8",
        ),
        (
            "wide.csv",
            b"id,dividend,divisor,level,word_text\na,84,4,2," + b"x" * 140_000 + b"\n",
            "line 2: not valid CSV",
        ),
        (
            "twenty.csv",
            b"id,dividend,divisor,level\na,12345678901234567890,7,5\n",
            "line 2: the field 'dividend'",
        ),
        (
            "twenty.json",
            b'[{"id": "a", "dividend": 12345678901234567890, "divisor": 7, "level": 5}]',
            "problem 1: the field 'dividend'",
        ),
    ],
)
def test_hostile_files_are_the_banks_own_error(
    tmp_path: Path, name: str, content: bytes, fragment: str
) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ProblemFileError) as info:
        load_problems(path)
    assert str(info.value).startswith(str(path)) and fragment in str(info.value)
    assert len(str(info.value)) < 400  # the input is quoted shortened, never whole


def test_the_longest_dividend_a_file_may_hold_gets_its_worked_example(tmp_path: Path) -> None:
    path = tmp_path / "long.csv"
    path.write_text("id,dividend,divisor,level\na,999999999999999,7,5\n")
    (problem,) = load_problems(path)
    assert comparable_problem(problem).level == 5
