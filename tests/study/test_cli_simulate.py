"""``atpomdp study simulate``: one real run as a process, and errors that name the option."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from atpomdp.cli.main import app
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.tutoring.events import EventType, read_events


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, paper_policy) -> Path:
    path = tmp_path_factory.mktemp("study-cli") / "paper.json"
    paper_policy.save(path)
    return path


def run(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    return subprocess.run(
        [sys.executable, "-m", "atpomdp.cli.main", "study", "simulate", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def test_simulate_writes_the_logs_and_prints_a_summary_per_arm(
    tmp_path: Path, policy_file: Path
) -> None:
    out = tmp_path / "study"
    args = (
        "--per-arm",
        "2",
        "--sessions",
        "1",
        "--minutes",
        "3",
        "--seed",
        "8",
        "--policy",
        str(policy_file),
        "--workers",
        "1",
        "--out",
        str(out),
    )
    done = run(*args)
    assert done.returncode == 0, done.stderr
    for name in ("events.csv", "students.csv", "study.json"):
        assert (out / name).is_file()
    assert not (out / "events.jsonl").exists() and not (out / "events.parquet").exists()  # one log
    events = read_events(out / "events.csv")
    assert sum(e.type is EventType.PRETEST for e in events) == 4
    with (out / "students.csv").open() as f:
        students = list(csv.DictReader(f))
    lines = {
        line.split("│")[1].strip(): line for line in done.stdout.splitlines() if line.count("│") > 3
    }
    for arm in ("pomdp", "fixed"):
        arm_rows = [
            s for s in students if s["condition"] == arm and float(s["pretest_score"]) < 1.0
        ]
        mean_pre = sum(float(s["pretest_score"]) for s in arm_rows) / len(arm_rows)
        cells = [c.strip() for c in lines[arm].split("│")[1:-1]]
        assert cells[1] == str(len(arm_rows)) and cells[2] == f"{mean_pre:.3f}"
    report = next(line for line in done.stdout.splitlines() if line.startswith("report: "))
    assert Path(report.removeprefix("report: ").strip()).is_file()
    # the same seed gives the same log
    again = run(*args[:-1], str(tmp_path / "again"), "--no-report")
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "again" / "events.csv").read_text() == (out / "events.csv").read_text()


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--per-arm", "0"], "--per-arm"),
        (["--sessions", "0"], "--sessions"),
        (["--minutes", "0"], "--minutes"),
        (["--conditions", "pomdp,random"], "--conditions"),
        (["--variation", "1.5"], "--variation"),
        (["--engine", "turbo"], "--engine"),
        (["--workers", "0"], "--workers"),
        (["--difficulty", "medium"], "--difficulty"),
        (["--student-params", "nosuch"], "--students"),
        (["--planner-params", "nosuch"], "--planner-params"),
        (["--engine", "vectorized", "--db", "x.db"], "--db"),
    ],
)
def test_bad_values_name_the_option(
    tmp_path: Path, policy_file: Path, args: list[str], option: str
) -> None:
    base = {
        "--per-arm": "1",
        "--seed": "1",
        "--out": str(tmp_path / "o"),
        "--policy": str(policy_file),
    }
    for name, value in zip(args[::2], args[1::2], strict=True):
        base[name] = value
    argv = ["study", "simulate", *[x for pair in base.items() for x in pair]]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 2
    assert option in result.output
    assert not (tmp_path / "o").exists()


def test_a_missing_policy_file_names_the_option(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        [
            "study",
            "simulate",
            "--per-arm",
            "1",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--policy",
            str(tmp_path / "none.json"),
        ],
    )
    assert result.exit_code == 2 and "--policy" in result.output


def test_a_policy_for_another_model_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "other.json"
    AlphaVectorPolicy(np.zeros((1, 16)), np.zeros(1, dtype=int), actions=tuple("abcdef")).save(
        other
    )
    result = CliRunner().invoke(
        app,
        [
            "study",
            "simulate",
            "--per-arm",
            "1",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--policy",
            str(other),
        ],
    )
    assert result.exit_code == 2 and "--policy" in result.output and "16 states" in result.output


def test_one_log_in_the_chosen_format_and_the_summary_is_the_reports_sample(
    tmp_path: Path, policy_file: Path
) -> None:
    import duckdb

    from atpomdp.study.analysis import analyze_log
    from atpomdp.tutoring.event_table import read_parquet, table_to_events

    common = (
        "--per-arm",
        "6",
        "--sessions",
        "1",
        "--minutes",
        "3",
        "--seed",
        "8",
        "--variation",
        "0.5",
        "--policy",
        str(policy_file),
        "--workers",
        "1",
        "--engine",
        "vectorized",
    )
    logs = {}
    for log_format in ("parquet", "jsonl"):
        out = tmp_path / log_format
        done = run(*common, "--out", str(out), "--log-format", log_format, "--no-report")
        assert done.returncode == 0, done.stderr
        assert sorted(p.name for p in out.iterdir()) == sorted(
            [f"events.{log_format}", "students.csv", "study.json"]
        )
        logs[log_format] = out / f"events.{log_format}"
    # the same events whatever the format; the Parquet log opens in DuckDB by itself
    assert list(table_to_events(read_parquet(logs["parquet"]))) == read_events(logs["jsonl"])
    attempts = duckdb.sql(
        f"SELECT count(*), min(other_info.seconds) FROM '{logs['parquet']}' WHERE type LIKE "
        "'attempt_%'"
    ).fetchall()[0]
    assert attempts[0] == sum(
        e.type.value.startswith("attempt_") for e in read_events(logs["jsonl"])
    )
    assert attempts[1] > 0
    # the summary table's n and mean nlg are the report's
    done = run(
        *common, "--out", str(tmp_path / "summary"), "--log-format", "parquet", "--no-report"
    )
    analysis = analyze_log(tmp_path / "summary")
    rows = {
        line.split("│")[1].strip(): [c.strip() for c in line.split("│")[1:-1]]
        for line in done.stdout.splitlines()
        if line.count("│") > 3
    }
    for summary in (s for s in analysis.score_summaries if s.measure == "nlg"):
        assert rows[summary.condition][1] == str(summary.n)
        assert rows[summary.condition][4] == f"{summary.mean:.3f}"
    bad = run(*common, "--out", str(tmp_path / "bad"), "--log-format", "xml")
    assert bad.returncode != 0 and "--log-format" in bad.stderr
