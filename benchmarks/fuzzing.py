"""Mutation fuzzing of every parser that reads a user's input.

Each :class:`Target` is one parser with its own error class, a few valid seed inputs and a
dictionary of tokens worth inserting. A campaign mutates the seeds (bit flips, splices, deleted
and repeated ranges, digit runs thousands long, deep nesting, bytes that are not UTF-8, huge
runs of one character...) and runs the parser on each input under a time and memory budget.
Every input must end in one of two ways: a valid result (which the parser's users can then
use: a bank's problems get their worked examples, a parameter file builds the model) or the
parser's own error. Anything else is counted: another exception, or an input over the budget
(its time measured, its memory traced with :mod:`tracemalloc`; an input still running at twice
the time budget is interrupted).

The suite runs a bounded campaign per target (``tests/test_fuzz.py``); ``python -m benchmarks
fuzz`` runs a longer one and prints the table.
"""

from __future__ import annotations

import json
import random
import signal
import tempfile
import time
import tracemalloc
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from atpomdp.domain import ParamsError, build_model, load_params
from atpomdp.pomdp.cassandra import PomdpFormatError, read_pomdp
from atpomdp.pomdp.policy import AlphaVectorPolicy, PolicyFileError
from atpomdp.pomdp.pomdpx import PomdpxFormatError, read_pomdpx
from atpomdp.pomdp.solvers import QMDPSolver
from atpomdp.study.sweep import GridError, load_grid
from atpomdp.tutoring.content.answers import NotAnAnswer, parse_answer
from atpomdp.tutoring.content.bank import (
    ProblemBank,
    ProblemFileError,
    TestOverlapWarning,
    comparable_problem,
    load_problems,
)
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.event_table import read_log, table_to_events, write_parquet
from atpomdp.tutoring.events import Event, EventLogError, EventType, to_csv_text, write_jsonl
from atpomdp.tutoring.params_fit import check_tutor_params
from atpomdp.web.hub import BadMessage, parse_tablet_message

#: Default budget of one input: seconds and traced bytes.
TIME_BUDGET_S = 2.0
MEMORY_BUDGET_BYTES = 256 * 1024 * 1024
#: The time allowance per byte of formats with large valid files (under tracemalloc).
PER_BYTE_S = 20e-6


@dataclass(frozen=True)
class Target:
    """One parser: ``run(data)`` returns for a valid input and raises ``own_errors`` otherwise."""

    name: str
    run: Callable[[bytes], object]
    own_errors: tuple[type[BaseException], ...]
    seeds: tuple[bytes, ...]
    tokens: tuple[bytes, ...] = ()
    time_budget_s: float = TIME_BUDGET_S
    memory_budget_bytes: int = MEMORY_BUDGET_BYTES
    #: Extra seconds per input byte, for formats whose valid files may be large (a .pomdp file
    #: may hold millions of numbers, so no fixed time suits every valid size).
    time_per_byte_s: float = 0.0

    def budget_s(self, data: bytes) -> float:
        return self.time_budget_s + self.time_per_byte_s * len(data)


@dataclass
class CampaignResult:
    """Counts of one campaign; ``failures`` keeps a few failing inputs (shortened) with what
    happened."""

    target: str
    inputs: int = 0
    valid: int = 0
    own_error: int = 0
    other_exception: int = 0
    over_budget: int = 0
    slowest_s: float = 0.0
    largest_bytes: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)

    def add_failure(self, data: bytes, what: str) -> None:
        if len(self.failures) < 5:
            shown = data[:80] + (f"... ({len(data)} bytes)".encode() if len(data) > 80 else b"")
            self.failures.append((repr(shown), what))


# --- mutation ----------------------------------------------------------------------------

_GENERIC_TOKENS = (
    b"0",
    b"-1",
    b"1e999",
    b"nan",
    b"Infinity",
    b"-0",
    b"null",
    b"true",
    b"[]",
    b"{}",
    b'""',
    b"\xff\xfe",
    b"\x00",
    b"\n",
    b"\r\n",
    b",",
    b'"',
    b"\\",
    b"\xe2\x80\xae",
)


def _digits(rng: random.Random) -> bytes:
    return b"9" * rng.choice((19, 20, 310, 4301, 5000, 20_000))


def mutate(
    data: bytes, rng: random.Random, tokens: tuple[bytes, ...], seeds: tuple[bytes, ...]
) -> bytes:
    """One to four random edits of ``data``."""
    out = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        at = rng.randint(0, len(out))
        kind = rng.randrange(11)
        if kind == 0 and out:  # flip bits of a byte
            i = rng.randrange(len(out))
            out[i] ^= 1 << rng.randrange(8)
        elif kind == 1:
            out[at:at] = rng.choice(tokens + _GENERIC_TOKENS)
        elif kind == 2 and out:  # delete a range
            end = min(len(out), at + rng.randint(1, 64))
            del out[at:end]
        elif kind == 3 and out:  # repeat a range
            start = rng.randrange(len(out))
            chunk = out[start : start + rng.randint(1, 16)]
            out[start:start] = chunk * rng.choice((2, 10, 1000))
        elif kind == 4:  # a digit run replaced by a long one
            digits = [i for i, b in enumerate(out) if 48 <= b <= 57]
            i = rng.choice(digits) if digits else at
            out[i : i + 1] = _digits(rng)
        elif kind == 5:
            out[at:at] = rng.choice((b"[", b'{"a":', b"(")) * rng.choice((100, 1000, 100_000))
        elif kind == 6:  # one character many times
            out[at:at] = bytes([rng.randrange(256)]) * rng.choice((1000, 150_000))
        elif kind == 7:  # splice another seed
            other = rng.choice(seeds)
            cut = rng.randint(0, len(other))
            out[at:] = other[cut:]
        elif kind == 8:
            del out[at:]
        elif kind == 9 and out:  # swap two bytes
            i, j = rng.randrange(len(out)), rng.randrange(len(out))
            out[i], out[j] = out[j], out[i]
        else:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    return bytes(out)


# --- running one input under a budget ------------------------------------------------------


class _OverTime(BaseException):
    """Raised by the interval timer into an input that runs far past its budget."""


@contextmanager
def _interrupt_after(seconds: float) -> Iterator[None]:
    def stop(signum: int, frame: object) -> None:
        raise _OverTime

    previous = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_one(target: Target, data: bytes, result: CampaignResult, time_scale: float = 1.0) -> None:
    """Run ``target`` on ``data`` and count the outcome in ``result``; ``time_scale`` multiplies
    the time budget (the suite, on a shared machine, looks only for runaway inputs)."""
    result.inputs += 1
    tracemalloc.start()
    started = time.perf_counter()
    outcome, what = "valid", ""
    budget_s = target.budget_s(data) * time_scale
    try:
        with _interrupt_after(2 * budget_s):
            target.run(data)
    except _OverTime:
        outcome, what = "over", f"still running after {2 * budget_s:g} s"
    except MemoryError:
        outcome, what = "over", "MemoryError"
    except target.own_errors:
        outcome = "own"
    except Exception as exc:  # noqa: BLE001  (any other exception is what the campaign counts)
        outcome, what = "other", f"{type(exc).__name__}: {str(exc)[:160]}"
    seconds = time.perf_counter() - started
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    result.slowest_s = max(result.slowest_s, seconds)
    result.largest_bytes = max(result.largest_bytes, peak)
    if outcome in ("valid", "own") and seconds > budget_s:
        outcome, what = "over", f"{seconds:.2f} s"
    if outcome in ("valid", "own") and peak > target.memory_budget_bytes:
        outcome, what = "over", f"{peak / 2**20:.0f} MB traced"
    if outcome == "valid":
        result.valid += 1
    elif outcome == "own":
        result.own_error += 1
    elif outcome == "other":
        result.other_exception += 1
        result.add_failure(data, what)
    else:
        result.over_budget += 1
        result.add_failure(data, what)


def campaign(target: Target, n_inputs: int, seed: int = 0) -> CampaignResult:
    """Every seed, then ``n_inputs - len(seeds)`` mutants, each run under the target's budget."""
    rng = random.Random(f"{target.name}-{seed}")
    result = CampaignResult(target.name)
    for data in target.seeds[:n_inputs]:
        run_one(target, data, result)
    while result.inputs < n_inputs:
        run_one(target, mutate(rng.choice(target.seeds), rng, target.tokens, target.seeds), result)
    return result


# --- the targets -------------------------------------------------------------------------


def _text(data: bytes) -> str:
    return data.decode("utf-8", errors="replace")


@contextmanager
def _as_file(data: bytes, suffix: str) -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="atpomdp-fuzz-") as folder:
        path = Path(folder) / f"input{suffix}"
        path.write_bytes(data)
        yield path


def _answer(data: bytes) -> object:
    return parse_answer(_text(data))


def _terminal_line(data: bytes) -> object:
    from atpomdp.cli.tutor import parse_answer_line

    text, _seconds = parse_answer_line(_text(data))
    return parse_answer(text)


def _tablet_message(data: bytes) -> object:
    return parse_tablet_message(_text(data), None, 4096)


def _params(data: bytes) -> object:
    with _as_file(data, ".json") as path:
        params = load_params(path)
    check_tutor_params(params, "fuzzed file")
    return build_model(params)  # a valid file must build the model


def _bank(suffix: str) -> Callable[[bytes], object]:
    def run(data: bytes) -> object:
        with _as_file(data, suffix) as path, warnings.catch_warnings():
            warnings.simplefilter(
                "ignore", TestOverlapWarning
            )  # test questions are left out, and said so
            bank = ProblemBank.from_file(path)
            problems = load_problems(path)
        for problem in problems[:1]:  # a valid problem must get its help activities
            long_division_layout(problem.dividend, problem.divisor)
            comparable_problem(problem)
        return bank

    return run


def _pomdp(data: bytes) -> object:
    with _as_file(data, ".pomdp") as path:
        return read_pomdp(path)


def _pomdpx(data: bytes) -> object:
    with _as_file(data, ".pomdpx") as path:
        return read_pomdpx(path)


def _policy(suffix: str) -> Callable[[bytes], object]:
    def run(data: bytes) -> object:
        with _as_file(data, suffix) as path:
            return AlphaVectorPolicy.load(path)

    return run


def _event_log(suffix: str) -> Callable[[bytes], object]:
    def run(data: bytes) -> object:
        with _as_file(data, suffix) as path:
            table = read_log(path)
            return list(table_to_events(table, str(path)))  # a valid log gives back its events

    return run


def _grid(data: bytes) -> object:
    with _as_file(data, ".yaml") as path:
        return load_grid(path)


_EVENTS = [
    Event("p1", "pomdp", 1, 1_700_000_000_000, EventType.SESSION_START),
    Event(
        "p1",
        "pomdp",
        1,
        1_700_000_001_000,
        EventType.PROBLEM_SHOWN,
        "q3",
        {"dividend": 84, "divisor": 4, "level": 2},
    ),
    Event(
        "p1",
        "pomdp",
        1,
        1_700_000_013_500,
        EventType.ATTEMPT_WRONG,
        "q3",
        {"answer": "16 R 1", "seconds": 12.5, "attempt": 1},
    ),
    Event(
        "p1",
        "pomdp",
        1,
        1_700_000_013_600,
        EventType.DECISION,
        "q3",
        {
            "action": "hint",
            "action_values": [1.5, -0.25],
            "belief": [0.5, 0.25, 0.25],
            "alternative_action": "none",
            "robot": {"name": "nao", "tags": [1, 2]},
        },
    ),
    Event(
        "p2", "control", 2, 5, EventType.SESSION_END, None, {"reason": "time", "mid_problem": False}
    ),
]


def _event_logs() -> tuple[bytes, bytes, bytes]:
    """A small log as CSV, JSON lines and Parquet."""
    with tempfile.TemporaryDirectory() as folder:
        lines = Path(folder) / "events.jsonl"
        with lines.open("w") as out:
            write_jsonl(_EVENTS, out)
        write_parquet(_EVENTS, Path(folder) / "events.parquet")
        return (
            to_csv_text(_EVENTS).encode(),
            lines.read_bytes(),
            (Path(folder) / "events.parquet").read_bytes(),
        )


_GRIDS = (
    b"seeds: 2\nbase:\n  per_arm: 20\n  sessions: 2\naxes:\n  learning_rate: [0.5, 1.0, 2]\n  "
    b"variation: [0.0, 0.15]\n",
    b"seeds: [0, 3, 7]\nbase: {planner: paper, students: variant, minutes: 10}\naxes: "
    b"{difficulty: [by-pretest]}\n"
    b"solver_time_limit: 30\n",
    b"# the paper's design\nseeds: 1\naxes:\n  per_arm: [14, 50]\n",
)


def _preset_text(name: str) -> bytes:
    return resources.files("atpomdp.domain").joinpath("presets", f"{name}.json").read_bytes()


def _problem_file(name: str) -> bytes:
    return resources.files("atpomdp.pomdp").joinpath("problems", f"{name}.pomdp").read_bytes()


_BANK_ROWS = [
    {
        "id": "a1",
        "dividend": 84,
        "divisor": 4,
        "level": 2,
        "word_text": "84 stickers shared by 4 friends",
    },
    {"id": "a2", "dividend": 97, "divisor": 5, "level": 4},
    {"id": "a3", "dividend": 12345, "divisor": 7, "level": 5, "word_text": ""},
]


def _tiger_policy() -> tuple[bytes, bytes]:
    """A small real policy as JSON and as pomdp-solve's .alpha text."""
    policy = QMDPSolver().solve(
        read_pomdp(resources.files("atpomdp.pomdp").joinpath("problems", "tiger.pomdp"))
    )
    with tempfile.TemporaryDirectory() as folder:
        policy.save(Path(folder) / "p.json")
        policy.save(Path(folder) / "p.alpha")
        return (Path(folder) / "p.json").read_bytes(), (Path(folder) / "p.alpha").read_bytes()


def targets() -> list[Target]:
    """Every parser of user input, with its seeds."""
    csv_bank = (
        "id,dividend,divisor,level,word_text\n"
        + "".join(
            f"{r['id']},{r['dividend']},{r['divisor']},{r['level']},{r.get('word_text', '')}\n"
            for r in _BANK_ROWS
        )
    ).encode()
    policy_json, policy_alpha = _tiger_policy()
    log_csv, log_jsonl, log_parquet = _event_logs()
    return [
        Target(
            "answer (tablet, terminal)",
            _answer,
            (NotAnAnswer,),
            (
                b"16",
                b"16 R 1",
                b"16r1",
                b"16 remainder 1",
                b"016, rem. 03",
                b"3/4",
                b"12,000",
                b"1.5",
                b"-3",
            ),
            (b"R", b"rem", b"remainder", b" ", b"/", b".", b":"),
        ),
        Target(
            "terminal tutor line",
            _terminal_line,
            (NotAnAnswer, ValueError),
            (b"16 @ 20", b"16 R 1 @ 12.5", b"abc @ 3", b"4"),
            (b"@", b" @ ", b"3600", b".5"),
        ),
        Target(
            "tablet websocket message",
            _tablet_message,
            (BadMessage,),
            (
                b'{"type": "answer", "text": "16 R 1", "seconds": 12.5, "position": "abc"}',
                b'{"type": "help", "value": "4", "position": "abc"}',
                b'{"type": "start"}',
                b'{"type": "ping"}',
                b'{"type": "test_answer", "question": 2, "text": "3", "version": 1}',
            ),
            (b'"seconds": ', b'"type": ', b"1e309"),
        ),
        Target(
            "parameter file (JSON)",
            _params,
            (ParamsError,),
            (_preset_text("paper"), _preset_text("variant")),
            (b'"K 0"', b'"no-action"', b'"dance", ', b"0.85", b"1.0, "),
        ),
        Target(
            "problem bank (JSON)",
            _bank(".json"),
            (ProblemFileError,),
            (json.dumps(_BANK_ROWS).encode(), json.dumps({"problems": _BANK_ROWS}).encode()),
            (b'"dividend": ', b"12", b"true"),
        ),
        Target(
            "problem bank (CSV)",
            _bank(".csv"),
            (ProblemFileError,),
            (csv_bank,),
            (b",", b'"', b"\n", b"12"),
        ),
        Target(
            ".pomdp model",
            _pomdp,
            (PomdpFormatError,),
            (_problem_file("tiger"), _problem_file("cheese"), _problem_file("onedim")),
            (
                b"states: ",
                b"actions: ",
                b"T: * : * : * ",
                b"uniform",
                b"identity",
                b"discount: ",
                b"R: * : * : * : * ",
            ),
            time_per_byte_s=PER_BYTE_S,
        ),
        Target(
            ".pomdpx model",
            _pomdpx,
            (PomdpxFormatError,),
            (resources.files("atpomdp.pomdp").joinpath("problems", "tiger.pomdpx").read_bytes(),),
            (
                b"<Entry>",
                b"</Entry>",
                b"<Instance>",
                b"<ProbTable>",
                b"identity",
                b"uniform",
                b"<!DOCTYPE a [",
                b"&#",
            ),
            time_per_byte_s=PER_BYTE_S,
        ),
        Target(
            "policy file (JSON)",
            _policy(".json"),
            (PolicyFileError,),
            (policy_json,),
            (b'"alphas": ', b"1e308"),
        ),
        Target(
            "policy file (.alpha)",
            _policy(".alpha"),
            (PolicyFileError,),
            (policy_alpha,),
            (b"1e308", b"\n\n"),
            time_per_byte_s=PER_BYTE_S,
        ),
        Target(
            "event log (CSV)",
            _event_log(".csv"),
            (EventLogError,),
            (log_csv,),
            (b",", b'"', b"\n", b'{"a":', b"attempt_right", b"99999999999"),
            time_per_byte_s=PER_BYTE_S,
        ),
        Target(
            "event log (JSON lines)",
            _event_log(".jsonl"),
            (EventLogError,),
            (log_jsonl,),
            (b'"data": ', b'"session_number": ', b'"type": "observation"', b"\n"),
            time_per_byte_s=PER_BYTE_S,
        ),
        Target(
            "event log (Parquet)",
            _event_log(".parquet"),
            (EventLogError,),
            (log_parquet,),
            (b"PAR1", b"\x00" * 8),
        ),
        Target(
            "sweep grid (YAML)",
            _grid,
            (GridError,),
            _GRIDS,
            (
                b"seeds: ",
                b"axes:",
                b"base:",
                b"  learning_rate: ",
                b"&a [",
                b"*a",
                b"!!python/object",
                b": [",
                b"- ",
            ),
        ),
    ]
