"""The command line, run as a real process: model export, solve, demo and the terminal tutor."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from atpomdp.pomdp.cassandra import read_pomdp
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.script import GESTURES


def run(*args: str, stdin: str = "", cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    return subprocess.run(
        [sys.executable, "-m", "atpomdp.cli.main", *args],
        input=stdin,
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, paper_policy) -> Path:
    path = tmp_path_factory.mktemp("cli") / "paper.json"
    paper_policy.save(path)
    return path


def test_help_lists_every_command() -> None:
    out = run("--help")
    assert out.returncode == 0
    for command in ("solve", "demo", "tutor", "model"):
        assert command in out.stdout


def test_export_pomdp_and_npz_match_the_model(tmp_path: Path, paper_model) -> None:
    pomdp = tmp_path / "paper.pomdp"
    assert run("model", "export", "--params", "paper", "--out", str(pomdp)).returncode == 0
    assert read_pomdp(pomdp).allclose(paper_model, atol=0.0)
    npz = tmp_path / "paper.npz"
    assert (
        run("model", "export", "--params", "paper", "--format", "npz", "--out", str(npz)).returncode
        == 0
    )
    data = np.load(npz)
    assert (
        data["T"].shape == (6, 32, 32)
        and data["O"].shape == (6, 32, 6)
        and data["R"].shape == (6, 32, 32)
    )
    np.testing.assert_array_equal(data["T"], paper_model.T)
    np.testing.assert_allclose(data["R"], paper_model.R[..., 0])
    assert float(data["discount"]) == 0.85
    assert list(data["states"])[:2] == ["K0-E0-A0r", "K0-E0-A0w"]
    assert list(data["actions"]) == list(paper_model.actions)


def test_bad_params_file_names_the_field(tmp_path: Path) -> None:
    bad = json.loads(
        Path(__file__).parents[2].joinpath("src/atpomdp/domain/presets/paper.json").read_text()
    )
    bad["discount"] = 1.5
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    out = run("model", "export", "--params", str(path), "--out", str(tmp_path / "x.pomdp"))
    assert out.returncode == 2
    assert "bad.json" in out.stderr and "discount" in out.stderr


def test_solve_reports_bounds_and_writes_a_policy(tmp_path: Path) -> None:
    out_file = tmp_path / "tiger.alpha"
    from atpomdp.pomdp.problems import problem_path

    out = run(
        "solve",
        "--pomdp",
        str(problem_path("tiger")),
        "--time-limit",
        "120",
        "--gap",
        "0.01",
        "--out",
        str(out_file),
    )
    # the time limit only bounds a stuck solve: Tiger reaches the gap in well under a second
    assert out.returncode == 0, out.stderr
    assert "lower at b0" in out.stdout and "upper at b0" in out.stdout
    policy = AlphaVectorPolicy.load(out_file)
    assert policy.alphas.shape[1] == 2
    lower, upper = (float(x) for x in out.stdout.split("\n")[-3].split("│")[1:3])
    assert lower <= upper and upper - lower <= 0.01 + 1e-9


def test_demo_is_scriptable(policy_file: Path) -> None:
    out = run("demo", "--policy", str(policy_file), stdin="R-med\nnonsense\nW-fast\nW-slow\ndone\n")
    assert out.returncode == 0, out.stderr
    assert "'nonsense' is not an observation" in out.stdout
    assert "problem 2, attempt 2" in out.stdout and "problem 2, attempt 3" in out.stdout
    assert out.stdout.count("belief") >= 4


def test_scripted_terminal_session(tmp_path: Path, policy_file: Path) -> None:
    db = tmp_path / "tutor.db"
    script = "1 @ 20\nabc @ 3\n2 @ 25\n" + "\n".join(["4", "0", "8"] * 6) + "\nquit\n"
    out = run(
        "tutor",
        "--student",
        "p1",
        "--db",
        str(db),
        "--policy",
        str(policy_file),
        "--simulated-time",
        "--minutes",
        "2",
        stdin=script,
    )
    assert out.returncode == 0, out.stderr
    assert "new student 'p1'" in out.stdout and "robot:" in out.stdout
    assert "could not read that as an answer" in out.stdout
    store = SqlStore(make_engine(default_sqlite_url(db)))
    types = [e.type for e in store.events("p1")]
    assert types[0] is EventType.SESSION_START
    attempts = [
        e
        for e in store.events("p1")
        if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
    ]
    assert [a.data["seconds"] for a in attempts[:2]] == [20.0, 25.0]
    assert EventType.INVALID_INPUT in types
    # the session was left open: running again resumes it rather than starting session 2
    again = run(
        "tutor",
        "--student",
        "p1",
        "--db",
        str(db),
        "--policy",
        str(policy_file),
        "--simulated-time",
        "--minutes",
        "2",
        stdin="end\n",
    )
    assert again.returncode == 0, again.stderr
    assert "Session 1" in again.stdout and "Welcome back" in again.stdout
    assert store.events("p1")[-1].type is EventType.SESSION_END
    # the log comes out in the deployed tutor's columns and as JSON lines, event for event
    log = tmp_path / "log.csv"
    assert run("export", "--db", str(db), "--out", str(log)).returncode == 0
    from atpomdp.tutoring.events import read_events

    assert read_events(log) == store.events()
    assert (
        log.read_text().splitlines()[0]
        == "participant_id,condition,session,timestamp,question_id,type,other_info"
    )
    lines = tmp_path / "log.jsonl"
    assert (
        run(
            "export", "--db", str(db), "--format", "jsonl", "--student", "p1", "--out", str(lines)
        ).returncode
        == 0
    )
    assert read_events(lines) == store.events("p1")
    # ... and as Parquet (the full engine log: beliefs, action values, help views), read back
    # by the export itself and converted to CSV again, event for event
    columns = tmp_path / "log.parquet"
    assert (
        run("export", "--db", str(db), "--format", "parquet", "--out", str(columns)).returncode == 0
    )
    from atpomdp.tutoring.event_table import read_parquet, table_to_events

    assert list(table_to_events(read_parquet(columns))) == store.events()
    again_csv = tmp_path / "again.csv"
    assert (
        run("export", "--log", str(columns), "--student", "p1", "--out", str(again_csv)).returncode
        == 0
    )
    assert again_csv.read_text() == log.read_text()
    missing = run("export", "--db", str(tmp_path / "nope.db"), "--out", str(log))
    assert missing.returncode == 2 and "no such database file" in missing.stderr


def test_a_level_1_hint_in_the_fixed_condition_does_not_crash_and_speaks_to_a_child(
    tmp_path: Path, policy_file: Path
) -> None:
    """Two wrong answers in the fixed condition: think-aloud, then the level-1 hint (a spoken
    rule without boxes), which used to crash the terminal tutor."""
    db = tmp_path / "t.db"
    out = run(
        "tutor",
        "--student",
        "x",
        "--condition",
        "fixed",
        "--db",
        str(db),
        "--policy",
        str(policy_file),
        stdin="1\n2\n",
    )
    assert out.returncode == 0, out.stderr
    assert "Hint" in out.stdout and "times" in out.stdout
    for programmer_text in ("Got ", "L1-", "observed", "tutor chose", "0..8", "(level", "q0"):
        assert programmer_text not in out.stdout
    # What the robot does is said in plain words, never by the script's gesture names.
    for gesture in GESTURES:
        assert f"({gesture})" not in out.stdout
    assert "(waves)" in out.stdout or "(points)" in out.stdout
    assert "Here is our first problem." in out.stdout or "first problem" in out.stdout


def test_a_resumed_terminal_session_redraws_the_game_that_was_open(
    tmp_path: Path, policy_file: Path
) -> None:
    """The child leaves mid tic-tac-toe (the fixed condition's break, given at the first wrong
    answer past half the session); the next run on the same database draws that board again,
    with the child's move on it, before asking for a square."""
    db = tmp_path / "t.db"
    common = (
        "tutor",
        "--student",
        "b1",
        "--condition",
        "fixed",
        "--db",
        str(db),
        "--policy",
        str(policy_file),
        "--simulated-time",
        "--minutes",
        "10",
    )
    first = run(*common, stdin="1 @ 400\n5\n")
    assert first.returncode == 0, first.stderr
    assert "Tic-tac-toe break" in first.stdout and "stays open" in first.stdout
    again = run(*common, stdin="")
    assert again.returncode == 0, again.stderr
    assert "Welcome back" in again.stdout and "Tic-tac-toe break" in again.stdout
    redrawn = again.stdout[again.stdout.index("Tic-tac-toe break") :]
    board = redrawn.splitlines()[1:6]
    assert [cell.strip() for cell in board[2].split("|")][1] == "X", (
        redrawn
    )  # the middle square the child took
    assert sum(line.count("O") for line in board) == 1  # and the robot's one reply
    assert "square> " in redrawn
