"""Problem banks: the fixed sequence of problems every child meets, and comparable problems.

A bank holds problems by level. A difficulty group cycles through its levels one problem at a
time (``easy``: 1, 2, 3, 1, 2, 3...; ``hard``: 3, 4, 5...), taking each level's problems in the
bank's order. The default bank is generated from a fixed seed, so every child meets the same
sequence; a teacher's bank is read from a JSON or CSV file and cycles through its problems.

No bank ever gives a pretest/posttest question (:data:`TEST_NUMBERS`, by its numbers, whatever
its id or word text) as a practice problem or as the problem of a worked example or tutorial:
the generated bank skips them, and a teacher's file that has them loses those rows with a
:class:`TestOverlapWarning` naming them.
"""

from __future__ import annotations

import csv
import io
import re
import warnings
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from atpomdp.readers import parse_json, read_text, shown
from atpomdp.tutoring.content.division import DivisionProblem, long_division_steps
from atpomdp.tutoring.content.levels import (
    LEVELS,
    LISTABLE_LEVELS,
    generate,
    get_level,
    level_members,
)
from atpomdp.tutoring.content.test_questions import TEST_NUMBERS
from atpomdp.tutoring.content.word_problems import render_word_problem
from atpomdp.tutoring.vocabulary import DIFFICULTY_GROUPS, DIFFICULTY_LEVELS

#: The levels each difficulty group cycles through, one problem of each in turn.


#: The seed of the default bank; changing it changes every child's sequence.
DEFAULT_SEED = 2019

#: Fields of a teacher's problem file (``word_text`` may be left out or empty).
FILE_FIELDS = ("id", "dividend", "divisor", "level", "word_text")
REQUIRED_FILE_FIELDS = ("id", "dividend", "divisor", "level")

_GENERATED_ID = re.compile(r"L([1-5])-(\d+)")


class ProblemFileError(ValueError):
    """A teacher's problem file cannot be used; the message names the file, the line and the
    field."""


class TestOverlapWarning(UserWarning):
    """A teacher's problem file has pretest/posttest questions; those rows are left out of
    practice."""

    __test__ = False  # not a pytest test class, whatever its name


def _require_group_index(group: str, index: int) -> tuple[int, ...]:
    levels = next((DIFFICULTY_LEVELS[g] for g in DIFFICULTY_GROUPS if g == group), None)
    if levels is None:
        raise ValueError(
            f"The 'group' must be one of {', '.join(map(repr, DIFFICULTY_GROUPS))}. Got {group!r} "
            "instead."
        )
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(
            f"The 'index' of a problem in a group must be a non-negative integer. Got {index!r} "
            "instead."
        )
    return levels


class _Pool(Protocol):
    """The problems of one level, numbered 0, 1, 2... (cycling when there are finitely many)."""

    def problem(self, position: int) -> DivisionProblem: ...

    def find(self, problem_id: str) -> DivisionProblem | None: ...


class _ListedPool:
    """Problems given one by one (a teacher's file), cycled in their order."""

    def __init__(self, problems: Sequence[DivisionProblem]) -> None:
        self.problems = tuple(problems)
        self._by_id = {p.problem_id: p for p in self.problems}

    def problem(self, position: int) -> DivisionProblem:
        return self.problems[position % len(self.problems)]

    def find(self, problem_id: str) -> DivisionProblem | None:
        return self._by_id.get(problem_id)


class _GeneratedPool:
    """One level's problems drawn from a seed: a fixed shuffle of all of them (levels 1-4, which
    then cycle) or an endless seeded sequence (level 5). Every third problem is a word problem.
    Ids are ``L{level}-{position:04d}``. The test's questions are never drawn."""

    def __init__(self, level: int, seed: int) -> None:
        self.level, self.seed = level, seed
        self._order: np.ndarray | None = None  # (n_practice,) positions into level_members(level)
        if level in LISTABLE_LEVELS:
            members = level_members(level)
            order = np.random.default_rng([seed, level]).permutation(len(members))
            self._order = np.array(
                [i for i in order if members[int(i)] not in TEST_NUMBERS], dtype=np.int64
            )

    def _numbers(self, position: int) -> tuple[int, int]:
        if self._order is not None:
            return level_members(self.level)[int(self._order[position])]
        rng = np.random.default_rng([self.seed, self.level, position])
        numbers = generate(self.level, rng)
        while numbers in TEST_NUMBERS:  # the same seed always redraws the same way
            numbers = generate(self.level, rng)
        return numbers

    def _size(self) -> int | None:
        return None if self._order is None else len(self._order)

    def problem(self, position: int) -> DivisionProblem:
        size = self._size()
        if size is not None:
            position %= size
        dividend, divisor = self._numbers(position)
        word_text = None
        if position % 3 == 1:
            word_text = render_word_problem(
                dividend, divisor, self.level - 1 + len(LEVELS) * (position // 3)
            )
        return DivisionProblem(
            f"L{self.level}-{position:04d}", dividend, divisor, self.level, word_text
        )

    def find(self, problem_id: str) -> DivisionProblem | None:
        match = _GENERATED_ID.fullmatch(problem_id)
        if match is None or int(match.group(1)) != self.level:
            return None
        position, size = int(match.group(2)), self._size()
        if size is not None and position >= size:
            return None
        problem = self.problem(position)
        return problem if problem.problem_id == problem_id else None


class ProblemBank:
    """Division problems by level, served to the difficulty groups in a fixed order."""

    def __init__(
        self, problems: Iterable[DivisionProblem], source: str = "the problem bank"
    ) -> None:
        """``source`` names where the problems come from in the warning about test questions."""
        by_level: dict[int, list[DivisionProblem]] = {}
        seen: set[str] = set()
        on_test: list[DivisionProblem] = []
        for problem in problems:
            if not isinstance(problem, DivisionProblem):
                raise TypeError(
                    f"A ProblemBank holds DivisionProblem objects. Got {type(problem).__name__} "
                    "instead."
                )
            if problem.problem_id in seen:
                raise ValueError(
                    f"The problem id {problem.problem_id!r} appears twice in the bank."
                )
            seen.add(problem.problem_id)
            if problem.numbers in TEST_NUMBERS:
                on_test.append(problem)
                continue
            by_level.setdefault(problem.level, []).append(problem)
        if on_test:
            rows = ", ".join(f"{p.problem_id!r} ({p.dividend} ÷ {p.divisor})" for p in on_test)
            warnings.warn(
                f"{source}: the problems {rows} are pretest/posttest questions; they are left out "
                "of practice.",
                TestOverlapWarning,
                stacklevel=2,
            )
        if not by_level:
            raise ValueError(
                f"{source} needs at least one problem that is not a pretest/posttest question."
            )
        self._pools: dict[int, _Pool] = {
            level: _ListedPool(ps) for level, ps in sorted(by_level.items())
        }

    @classmethod
    def default(cls, seed: int = DEFAULT_SEED) -> ProblemBank:
        """The generated bank: the same endless sequence for every child with this seed."""
        bank = cls.__new__(cls)
        bank._pools = {level: _GeneratedPool(level, seed) for level in LEVELS}
        return bank

    @classmethod
    def from_file(cls, path: str | Path) -> ProblemBank:
        """A teacher's bank from a ``.json`` or ``.csv`` file (see :func:`load_problems`)."""
        problems = load_problems(path)
        try:
            return cls(problems, source=str(path))
        except ValueError as exc:  # a file the bank cannot serve from (say, only test questions)
            raise ProblemFileError(str(exc)) from None

    @property
    def levels(self) -> tuple[int, ...]:
        """The levels this bank has problems for."""
        return tuple(self._pools)

    def problem_for(self, group: str, index: int) -> DivisionProblem:
        """The ``index``-th problem (0, 1, 2...) of a difficulty group."""
        levels = _require_group_index(group, index)
        level = levels[index % len(levels)]
        pool = self._pools.get(level)
        if pool is None:
            raise ValueError(
                f"This bank has no level-{level} problems, which the {group!r} group needs "
                f"(it has levels {', '.join(map(str, self.levels))})."
            )
        return pool.problem(index // len(levels))

    def get(self, problem_id: str) -> DivisionProblem:
        """The bank's problem with this id."""
        for pool in self._pools.values():
            found = pool.find(problem_id)
            if found is not None:
                return found
        raise KeyError(f"no problem with id {problem_id!r} in this bank")

    def comparable_problem(
        self,
        problem: DivisionProblem,
        avoid_ids: Iterable[str] = (),
        rng_or_index: np.random.Generator | int = 0,
    ) -> DivisionProblem:
        """See :func:`comparable_problem`."""
        return comparable_problem(problem, avoid_ids, rng_or_index)


# --- comparable problems -------------------------------------------------------------------


@dataclass(frozen=True)
class StepShape:
    """The shape of a long division: what a child writes, ignoring which digits.

    ``first_column`` is where the first step ends (so the number of steps is
    ``n_digits - first_column``); per step, whether the difference is non-zero (a remainder is
    carried) and whether the quotient digit is 0.
    """

    n_digits: int
    first_column: int
    nonzero_differences: tuple[bool, ...]
    zero_quotient_digits: tuple[bool, ...]

    @property
    def n_steps(self) -> int:
        return self.n_digits - self.first_column


def step_shape(dividend: int, divisor: int) -> StepShape:
    steps = long_division_steps(dividend, divisor)
    return StepShape(
        n_digits=len(str(dividend)),
        first_column=steps[0].column,
        nonzero_differences=tuple(s.difference != 0 for s in steps),
        zero_quotient_digits=tuple(s.quotient_digit == 0 for s in steps),
    )


#: Dividend counts above this are sampled rather than listed when searching comparable problems.
_MAX_LISTED_DIVIDENDS = 200_000
#: The longest dividend comparable problems are searched for (int64 arithmetic).
_MAX_DIVIDEND_DIGITS = 15
#: How many candidates of one tier are checked before falling back to a looser tier.
_MAX_CHECKS_PER_TIER = 5_000


def _shape_tiers(dividends: np.ndarray, divisor: int, target: StepShape) -> list[np.ndarray]:
    """Masks over ``dividends`` (shape (m,), all with ``target.n_digits`` digits), strictest first:
    same shape; same first column and non-zero differences; same number of steps."""
    n = target.n_digits
    powers = 10 ** np.arange(n - 1, -1, -1, dtype=np.int64)  # (n,)
    prefixes = dividends[None, :] // powers[:, None]  # (n, m): prefixes[i] = first i+1 digits
    reaches = prefixes >= divisor  # (n, m)
    first = np.where(reaches.any(axis=0), reaches.argmax(axis=0), n - 1)  # (m,)
    same_start = first == target.first_column
    tail = slice(target.first_column, n)
    nonzero = (prefixes[tail] % divisor) != 0  # (n_steps, m): the difference of each step
    zero_q = (prefixes[tail] // divisor) % 10 == 0  # (n_steps, m): the quotient digit of each step
    same_nonzero = same_start & np.all(
        nonzero == np.array(target.nonzero_differences)[:, None], axis=0
    )
    same_shape = same_nonzero & np.all(
        zero_q == np.array(target.zero_quotient_digits)[:, None], axis=0
    )
    return [same_shape, same_nonzero, same_start]


def comparable_id(level: int, dividend: int, divisor: int) -> str:
    """The id of a comparable problem: fixed by its numbers, so it can be avoided later."""
    return f"C{level}-{dividend}-{divisor}"


def _resolve_rng(
    problem: DivisionProblem, rng_or_index: np.random.Generator | int
) -> np.random.Generator:
    if isinstance(rng_or_index, np.random.Generator):
        return rng_or_index
    if isinstance(rng_or_index, bool) or not isinstance(rng_or_index, int) or rng_or_index < 0:
        raise ValueError(
            "The 'rng_or_index' of comparable_problem must be a numpy.random.Generator or a "
            "non-negative "
            f"integer. Got {rng_or_index!r} instead."
        )
    return np.random.default_rng([rng_or_index, problem.dividend, problem.divisor, problem.level])


def comparable_problem(
    problem: DivisionProblem,
    avoid_ids: Iterable[str] = (),
    rng_or_index: np.random.Generator | int = 0,
    avoid_numbers: Collection[tuple[int, int]] = TEST_NUMBERS,
) -> DivisionProblem:
    """A different problem of the same level and, where possible, the same step shape.

    Tries, in order: the same :class:`StepShape`; the same first column and pattern of non-zero
    differences; the same number of steps; finally any problem of the level. Never returns the
    same numbers as ``problem``, an id in ``avoid_ids`` nor numbers in ``avoid_numbers`` (the
    test's questions). When ``problem`` does not meet its
    own level's definition (a teacher's file may say otherwise), its level's rule is not
    imposed and any divisor with as many digits as its divisor may be used. ``rng_or_index``
    is a generator, or an index (0, 1, 2...) that picks deterministically for this problem.
    A word problem gets a word problem. The id is :func:`comparable_id` of the numbers.
    """
    rng = _resolve_rng(problem, rng_or_index)
    avoid = set(avoid_ids)
    spec = get_level(problem.level)
    keeps_level = spec.matches(problem.dividend, problem.divisor)
    if keeps_level:
        divisors = spec.divisors
    else:  # divisors with as many digits as the problem's (but not 1 unless it is the problem's)
        width = len(str(problem.divisor))
        divisors = tuple(
            d for d in range(1, 13) if len(str(d)) == width and (d > 1 or d == problem.divisor)
        )
    target = step_shape(problem.dividend, problem.divisor)
    if target.n_digits > _MAX_DIVIDEND_DIGITS:
        raise ValueError(
            f"comparable_problem handles dividends of up to {_MAX_DIVIDEND_DIGITS} digits. "
            f"Got {problem.dividend} instead."
        )

    low, high = 10 ** (target.n_digits - 1), 10**target.n_digits  # dividends with n_digits digits
    if high - low > _MAX_LISTED_DIVIDENDS:
        dividends = np.unique(rng.integers(low, high, size=_MAX_LISTED_DIVIDENDS, dtype=np.int64))
    else:
        dividends = np.arange(low, high, dtype=np.int64)

    # Each tier is a pair of arrays (dividends, divisors), both of shape (n_candidates,).
    found: list[list[tuple[np.ndarray, np.ndarray]]] = [[], [], []]
    for divisor in divisors:
        for parts, mask in zip(found, _shape_tiers(dividends, divisor, target), strict=True):
            parts.append((dividends[mask], np.full(int(mask.sum()), divisor, dtype=np.int64)))
    tiers = [
        (np.concatenate([d for d, _ in parts]), np.concatenate([v for _, v in parts]))
        for parts in found
    ]
    if keeps_level and problem.level in LISTABLE_LEVELS:
        members = np.array(level_members(problem.level), dtype=np.int64)  # (n_members, 2)
        tiers.append((members[:, 0], members[:, 1]))

    def acceptable(dividend: int, divisor: int) -> bool:
        if (dividend, divisor) == problem.numbers or (dividend, divisor) in avoid_numbers:
            return False
        if comparable_id(problem.level, dividend, divisor) in avoid:
            return False
        return not keeps_level or spec.matches(dividend, divisor)

    chosen: tuple[int, int] | None = None
    for tier_dividends, tier_divisors in tiers:
        for position in rng.permutation(len(tier_dividends))[:_MAX_CHECKS_PER_TIER]:
            candidate = (int(tier_dividends[position]), int(tier_divisors[position]))
            if acceptable(*candidate):
                chosen = candidate
                break
        if chosen is not None:
            break
    if chosen is None and not (keeps_level and problem.level in LISTABLE_LEVELS):
        for _ in range(_MAX_CHECKS_PER_TIER):
            candidate = generate(problem.level, rng)
            if acceptable(*candidate):
                chosen = candidate
                break
    if chosen is None:
        raise ValueError(
            f"No comparable problem found for {problem.expression} (level {problem.level}) "
            f"outside {sorted(avoid)}."
        )

    dividend, divisor = chosen
    word_text = None
    if problem.word_text is not None and divisor >= 2:
        word_text = render_word_problem(dividend, divisor, int(rng.integers(1_000_000)))
    return DivisionProblem(
        comparable_id(problem.level, dividend, divisor), dividend, divisor, problem.level, word_text
    )


# --- teachers' problem files -------------------------------------------------------------


#: The longest problem id and word problem text a teacher's file may hold.
MAX_ID_CHARS = 64
MAX_WORD_TEXT_CHARS = 2000


class ProblemRecord(BaseModel):
    """One problem as a teacher writes it in a JSON or CSV file."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)

    id: str = Field(min_length=1, max_length=MAX_ID_CHARS)
    # The help activities build comparable problems, which need int64 arithmetic.
    dividend: int = Field(gt=0, lt=10**_MAX_DIVIDEND_DIGITS)
    divisor: int = Field(ge=1, le=12)
    level: int = Field(ge=1, le=5)
    word_text: str | None = Field(None, max_length=MAX_WORD_TEXT_CHARS)

    @field_validator("dividend", "divisor", "level", mode="before")
    @classmethod
    def _no_booleans(cls, value: Any) -> Any:
        if isinstance(value, bool):
            raise ValueError("must be a whole number, not true/false")
        if isinstance(value, str) and len(value.strip()) > _MAX_DIVIDEND_DIGITS:
            raise ValueError(f"must be a whole number of at most {_MAX_DIVIDEND_DIGITS} digits")
        return value

    @field_validator("word_text", mode="before")
    @classmethod
    def _empty_is_none(cls, value: Any) -> Any:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    def to_problem(self) -> DivisionProblem:
        return DivisionProblem(self.id, self.dividend, self.divisor, self.level, self.word_text)


def _record_error(path: Path, where: str, error: ValidationError) -> ProblemFileError:
    first = error.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or "(row)"
    got = "nothing" if first["type"] == "missing" else shown(first.get("input"))
    return ProblemFileError(
        f"{path}, {where}: the field '{field}' is not valid: {first['msg']}. Got {got} instead."
    )


def _read_csv_rows(path: Path) -> list[tuple[str, dict[str, Any]]]:
    reader = csv.DictReader(
        io.StringIO(read_text(path, ProblemFileError, "problem file"), newline="")
    )
    try:
        header = [name.strip() for name in (reader.fieldnames or [])]
        if not header:
            raise ProblemFileError(
                f"{path}: the file is empty; it needs a header line {','.join(FILE_FIELDS)}."
            )
        unknown = [name for name in header if name not in FILE_FIELDS]
        missing = [name for name in REQUIRED_FILE_FIELDS if name not in header]
        if unknown or missing:
            raise ProblemFileError(
                f"{path}, line 1: the header must name the columns "
                f"{', '.join(REQUIRED_FILE_FIELDS)} "
                f"(and optionally word_text). Got {shown(header)} instead."
            )
        reader.fieldnames = header
        rows = []
        for row in reader:
            if None in row:
                raise ProblemFileError(
                    f"{path}, line {reader.line_num}: the row has more values than the header has "
                    "columns."
                )
            rows.append(
                (f"line {reader.line_num}", {k: v for k, v in row.items() if v is not None})
            )
        return rows
    except csv.Error as exc:  # a field over csv.field_size_limit(), a stray NUL...
        raise ProblemFileError(
            f"{path}, line {reader.line_num + 1}: not valid CSV ({exc})."
        ) from None


def _read_json_rows(path: Path) -> list[tuple[str, dict[str, Any]]]:
    data = parse_json(
        read_text(path, ProblemFileError, "problem file"), str(path), ProblemFileError
    )
    if isinstance(data, dict) and set(data) == {"problems"}:
        data = data["problems"]
    if not isinstance(data, list):
        raise ProblemFileError(
            f'{path}: expected a list of problems (or {{"problems": [...]}}). Got '
            f"{type(data).__name__} instead."
        )
    rows = []
    for number, entry in enumerate(data, start=1):
        if not isinstance(entry, dict):
            raise ProblemFileError(
                f"{path}, problem {number}: each problem must be a JSON object. Got "
                f"{shown(entry)} instead."
            )
        rows.append((f"problem {number}", entry))
    return rows


def load_problems(path: str | Path) -> list[DivisionProblem]:
    """The problems of a teacher's ``.json`` or ``.csv`` file, validated.

    CSV: a header line with the columns ``id,dividend,divisor,level`` and optionally
    ``word_text``, then one problem per line. JSON: a list of objects with those fields (or an
    object ``{"problems": [...]}``). Problem ids must be unique. Errors name the file, the line
    (CSV) or problem number (JSON, counting from 1) and the field.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        rows = _read_csv_rows(path)
    elif suffix == ".json":
        rows = _read_json_rows(path)
    else:
        raise ProblemFileError(
            f"{path}: a problem file must end in .json or .csv. Got "
            f"{path.suffix or 'no extension'!r} instead."
        )
    if not rows:
        raise ProblemFileError(f"{path}: the file has no problems.")
    problems: list[DivisionProblem] = []
    first_seen: dict[str, str] = {}
    for where, row in rows:
        try:
            record = ProblemRecord.model_validate(row)
        except ValidationError as exc:
            raise _record_error(path, where, exc) from None
        if record.id in first_seen:
            raise ProblemFileError(
                f"{path}, {where}: the field 'id' repeats {record.id!r}, already used at "
                f"{first_seen[record.id]}."
            )
        first_seen[record.id] = where
        problems.append(record.to_problem())
    return problems
