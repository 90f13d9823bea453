"""Golden event logs: the tutor's whole behaviour, frozen, so any change of it fails here.

With fixed seeds and the committed policy, four paths run a small study and their event logs
are compared line by line with the files in ``tests/golden/``:

- ``reference``: simulated children of both conditions through the real ``TutorSession``;
- ``vectorized``: the same kind of study on the vectorised simulator;
- ``terminal``: a scripted ``atpomdp tutor`` over two sessions on SQLite (both conditions);
- ``demo``: what ``atpomdp demo`` prints for a scripted run of observations.

A golden line is the event's canonical JSON (sorted keys, floats to 12 significant digits) with
each bulky value (a belief, the action values, a help view) replaced by the SHA-256 of its
canonical JSON: small files, exact to 12 digits. Not to the bit: the last bits of a float move
with the numpy build (its vectorised transcendental functions), behaviour does not. A change in
behaviour that is meant must regenerate them: ``ATPOMDP_UPDATE_GOLDEN=1 python -m pytest
tests/test_golden_event_logs.py`` (and the diff of the files goes with the change).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

import pytest
from typer.testing import CliRunner

import atpomdp.cli.tutor as tutor_cli
from atpomdp.cli.main import app
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine
from atpomdp.study.design import StudyConfig
from atpomdp.study.simulate import run_study
from atpomdp.tutoring.events import Event, EventType

GOLDEN = Path(__file__).parent / "golden"
POLICY_FILE = Path(__file__).parent / "data" / "paper-policy.json"
UPDATE = os.environ.get("ATPOMDP_UPDATE_GOLDEN") == "1"
#: A value whose canonical JSON is longer than this is kept as its hash.
BULKY_CHARS = 80
#: Significant digits a float is compared to.
FLOAT_DIGITS = 12


def _rounded(value: object) -> object:
    """``value`` with every float rounded to ``FLOAT_DIGITS`` significant digits."""
    if isinstance(value, float):
        return float(f"{value:.{FLOAT_DIGITS}g}")
    if isinstance(value, list | tuple):
        return [_rounded(item) for item in value]
    if isinstance(value, dict):
        return {key: _rounded(item) for key, item in value.items()}
    return value


def _canonical(value: object) -> str:
    return json.dumps(_rounded(value), sort_keys=True, separators=(",", ":"))


def golden_line(event: Event, timestamp_ms: int | None = None) -> str:
    row = event.to_dict()
    if timestamp_ms is not None:
        row["timestamp_ms"] = timestamp_ms
    data = {}
    for key, value in row["data"].items():
        text = _canonical(value)
        if isinstance(value, list | dict) and len(text) > BULKY_CHARS:
            value = "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]
        data[key] = value
    row["data"] = data
    return _canonical(row)


def check_golden(name: str, lines: Iterable[str]) -> None:
    """Compare ``lines`` with ``tests/golden/NAME``; write the file instead when updating."""
    path = GOLDEN / name
    text = "".join(line + "\n" for line in lines)
    if UPDATE:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert path.is_file(), f"{path} is missing; ATPOMDP_UPDATE_GOLDEN=1 writes it"
    expected = path.read_text().splitlines()
    actual = text.splitlines()
    for i, (want, got) in enumerate(zip(expected, actual, strict=False), start=1):
        assert got == want, f"{path.name}: line {i} differs"
    assert len(actual) == len(expected), (
        f"{path.name}: {len(actual)} lines, golden has {len(expected)}"
    )


STUDY = dict(per_arm=2, sessions=3, minutes=6.0, seed=2019, solver_time_limit=3.0, workers=1)


def test_reference_study_log_is_golden(paper_policy) -> None:
    result = run_study(StudyConfig(engine="reference", **STUDY), policy=paper_policy)
    events = result.events
    types = {e.type for e in events}
    # the log covers every rule: both arms, help of each kind, breaks, tests, session ends
    assert {
        EventType.DECISION,
        EventType.HELP_INPUT,
        EventType.BREAK_RESULT,
        EventType.PRETEST,
        EventType.POSTTEST,
        EventType.SESSION_END,
    } <= types
    assert {e.condition for e in events} == {"pomdp", "fixed"}
    check_golden("reference.jsonl", (golden_line(e) for e in events))


def test_vectorized_study_log_is_golden(paper_policy) -> None:
    config = StudyConfig(engine="vectorized", **{**STUDY, "per_arm": 4})
    result = run_study(config, policy=paper_policy)
    events = result.events
    assert {e.condition for e in events} == {"pomdp", "fixed"}
    assert {e.data["action"] for e in events if e.type is EventType.DECISION} >= {"break", "hint"}
    outcomes = [_canonical(s.__dict__) for s in result.students]
    check_golden("vectorized.jsonl", [*outcomes, *(golden_line(e) for e in events)])


#: One line per input: timed answers, and bare numbers for tutorial boxes and tic-tac-toe
#: cells (an untimed answer takes 0 seconds here, see below).
TERMINAL_SCRIPT = [
    "1 @ 20",
    "abc @ 3",
    "2 @ 25",
    "0",
    "4",
    "8",
    "12 @ 14",
    "3 @ 40",
    "1",
    "2",
    "5",
    "6",
    "7 @ 9",
    "0",
    "0",
    "0",
    "0",
    "0",
    "0",
    "9 @ 31",
    "3",
    "7",
    "24 @ 18",
    "5 @ 12",
    "8",
] * 16


def _terminal_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, student: str, condition: str
) -> list[str]:
    db = tmp_path / f"{student}.db"
    # Untimed answers take the wall-clock time since the question; frozen here.
    monkeypatch.setattr(tutor_cli.time, "monotonic", lambda: 0.0)
    runner = CliRunner()
    for _ in range(2):  # two sessions: the first ends on the time limit, the second resumes
        args = [
            "tutor",
            "--student",
            student,
            "--condition",
            condition,
            "--db",
            str(db),
            "--policy",
            str(POLICY_FILE),
            "--simulated-time",
            "--minutes",
            "1.5",
            "--pretest-level",
            "2",
            "--group",
            "hard",
        ]
        result = runner.invoke(app, args, input="\n".join(TERMINAL_SCRIPT) + "\nquit\n")
        assert result.exit_code == 0, result.output
    events = SqlStore(make_engine(default_sqlite_url(db))).events(student)
    # The terminal's clock starts at the wall-clock time: timestamps relative to the session's
    # start.
    starts = {e.session_number: e.timestamp_ms for e in events if e.type is EventType.SESSION_START}
    assert sorted(starts) == [1, 2]
    return [golden_line(e, e.timestamp_ms - starts[e.session_number]) for e in events]


def test_terminal_tutor_log_is_golden(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lines = _terminal_session(tmp_path, monkeypatch, "t-pomdp", "pomdp")
    lines += _terminal_session(tmp_path, monkeypatch, "t-fixed", "fixed")
    assert any('"type":"decision"' in line for line in lines)
    check_golden("terminal.jsonl", lines)


def test_demo_output_is_golden() -> None:
    observations = ["R-med", "W-fast", "W-slow", "W-med", "W-med", "W-med", "R-slow", "W-fast"]
    result = CliRunner().invoke(
        app, ["demo", "--policy", str(POLICY_FILE)], input="\n".join(observations) + "\ndone\n"
    )
    assert result.exit_code == 0, result.output
    assert "problem 4, attempt 2" in result.output
    check_golden("demo.txt", result.output.splitlines())
