"""Design sweeps: the grid file, the same results on a real Dask cluster as locally (a worker
killed mid-sweep loses and duplicates nothing), and a sweep interrupted or killed resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from atpomdp.domain.solved import model_digest
from atpomdp.study.design import build_context
from atpomdp.study.population import load_population
from atpomdp.study.sweep import (
    DaskExecutor,
    Executor,
    GridError,
    finished_results,
    parse_grid,
    run_sweep,
    study_config,
    summarize_cells,
    tasks_of,
    write_sweep_report,
)

GRID = """\
seeds: [1, 2, 3]
base: {per_arm: 12, sessions: 1, minutes: 2, variation: 0.3}
axes:
  learning_rate: [1.0, 0.5]
"""


def _prepare(out: Path, paper_model, paper_policy) -> None:
    """The planner's policy kept in the sweep folder, as a first run leaves it (no solving here)."""
    (out / "policies").mkdir(parents=True, exist_ok=True)
    paper_policy.save(out / "policies" / f"{model_digest(paper_model)}.json")


@pytest.fixture(scope="module")
def local_results(tmp_path_factory, paper_model, paper_policy) -> list[dict]:
    out = tmp_path_factory.mktemp("sweep-local")
    _prepare(out, paper_model, paper_policy)
    return run_sweep(parse_grid(GRID), out, Executor())


def test_the_grid_is_validated_with_file_line_and_field() -> None:
    grid = parse_grid(GRID, "grid.yaml")
    assert len(grid.cells) == 2 and grid.factors == ("learning_rate",) and grid.seeds == (1, 2, 3)
    assert [c["learning_rate"] for c in grid.cells] == [1.0, 0.5] and grid.cells[0]["per_arm"] == 12
    assert len({t.key for t in tasks_of(grid)}) == 6
    with pytest.raises(
        GridError, match=r"grid.yaml, line 3, field 'axes': unknown setting 'speed'"
    ):
        parse_grid("seeds: 2\nbase: {}\naxes: {speed: [1]}\n", "grid.yaml")
    with pytest.raises(
        GridError, match=r"line 2, field 'base': 'per_arm' must be a int. Got 'many'"
    ):
        parse_grid("seeds: 2\nbase: {per_arm: many}\n", "grid.yaml")
    with pytest.raises(
        GridError, match=r"field 'seeds': must be a count or a list of distinct integers"
    ):
        parse_grid("seeds: [1, 1]\n", "grid.yaml")
    with pytest.raises(GridError, match=r"'students'.*nosuch: no such parameter file"):
        parse_grid("axes: {students: [paper, nosuch]}\n", "grid.yaml")


def test_a_cell_without_a_variation_keeps_its_populations_own(paper_policy) -> None:
    grid = parse_grid(
        "seeds: 1\nbase: {students: paper-calibrated, per_arm: 4}\naxes: {variation: [0.05]}\n",
        "grid.yaml",
    )
    spread = {
        task.cell["variation"]: build_context(study_config(task), paper_policy).population.variation
        for task in tasks_of(grid)
    }
    assert spread == {0.05: 0.05}
    own = parse_grid("seeds: 1\nbase: {students: paper-calibrated, per_arm: 4}\n", "grid.yaml")
    (task,) = tasks_of(own)
    assert task.cell["variation"] is None
    calibrated = load_population("paper-calibrated").variation
    assert calibrated != 0.15
    assert build_context(study_config(task), paper_policy).population.variation == calibrated


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ("a: &x [1, 1]\nb: &y [*x, *x]\nseeds: 1\n", r"grid.yaml, line 2: YAML aliases"),
        (
            "axes: {per_arm: " + "[" * 40 + "]" * 40 + "}\n",
            r"grid.yaml, line 1: nested more than 16",
        ),
        ("seeds: " + "9" * 5000 + "\n", r"grid.yaml: not a usable YAML value"),
        (
            f"axes: {{per_arm: {list(range(2, 202))}, sessions: {list(range(1, 101))}}}\n",
            r"field 'axes': the axes make more than 10000 cells",
        ),
        (
            "solver_time_limit: " + "9" * 50 + "\n",
            r"field 'solver_time_limit': must be a positive number",
        ),
    ],
)
def test_hostile_grids_are_a_grid_error(text: str, error: str) -> None:
    with pytest.raises(GridError, match=error):
        parse_grid(text, "grid.yaml")


def test_a_cell_records_nlg_effect_size_and_power(local_results) -> None:
    assert len(local_results) == 6 and len({r["task"] for r in local_results}) == 6
    for row in local_results:
        assert (
            row["n_pomdp"] + row["n_fixed"] <= 24 and row["d_ci_low"] < row["d"] < row["d_ci_high"]
        )
        assert 0.0 < row["power_at_14"] < 1.0
    cells = summarize_cells(parse_grid(GRID), local_results)
    assert [c["seeds"] for c in cells] == [3, 3]
    assert cells[1]["d"] == pytest.approx(sum(r["d"] for r in local_results if r["cell"] == 1) / 3)


def test_the_report_has_a_table_and_a_plot_per_swept_factor(local_results, tmp_path: Path) -> None:
    path = write_sweep_report(parse_grid(GRID), local_results, tmp_path)
    text = path.read_text()
    assert "| learning_rate | seeds | per_arm |" in text and "sweep_learning_rate.png" in text
    assert (tmp_path / "sweep_learning_rate.png").stat().st_size > 10_000
    assert len((tmp_path / "sweep.csv").read_text().splitlines()) == 3


def _gone(pid: int, timeout: float = 30.0) -> bool:
    """Whether a killed process has ended: exited, or a zombie its parent has yet to reap."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def test_a_dask_cluster_gives_the_local_results_even_when_a_worker_is_killed(
    local_results, tmp_path: Path, paper_model, paper_policy
) -> None:
    from distributed import Client, LocalCluster

    out = tmp_path / "dask"
    _prepare(out, paper_model, paper_policy)
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            scheduler_port=0,
            dashboard_address=None,
        ) as cluster,
        Client(cluster.scheduler_address, set_as_default=False) as client,
    ):  # the sweep's own client only
        pids = list(client.run(os.getpid).values())
        killed: list[int] = []

        def kill_one(row: dict) -> None:
            if not killed:  # the other worker is on its next task: lose it mid-way
                killed.append(pids[0])
                os.kill(pids[0], signal.SIGKILL)

        executor = DaskExecutor(cluster.scheduler_address)
        try:
            results = run_sweep(parse_grid(GRID), out, executor, on_result=kill_one)
        finally:
            executor.close()
        assert killed and _gone(pids[0])
    assert results == local_results
    assert sorted(p.stem for p in (out / "results").glob("*.json")) == sorted(
        r["task"] for r in local_results
    )


def _run_sweep_process(grid: Path, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "atpomdp.cli.main",
            "study",
            "sweep",
            "--grid",
            str(grid),
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, COLUMNS="200"),
    )


def _wait_for_results(
    out: Path, n: int, process: subprocess.Popen[str], timeout: float = 240.0
) -> None:
    deadline = time.monotonic() + timeout
    while len(list((out / "results").glob("*.json"))) < n:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the sweep made no progress"
        time.sleep(0.05)


def test_a_sweep_stopped_with_ctrl_c_or_killed_resumes_without_recomputing(
    local_results, tmp_path: Path, paper_model, paper_policy
) -> None:
    grid, out = tmp_path / "grid.yaml", tmp_path / "sweep"
    grid.write_text(GRID)
    _prepare(out, paper_model, paper_policy)
    first = _run_sweep_process(grid, out)
    _wait_for_results(out, 1, first)
    first.send_signal(signal.SIGINT)
    _, stderr = first.communicate(timeout=120)
    assert first.returncode == 130 and "run the same command to resume" in stderr
    kept = {p.name: (p.stat().st_mtime_ns, p.read_text()) for p in (out / "results").glob("*.json")}
    assert 1 <= len(kept) < 6

    second = _run_sweep_process(grid, out)
    _wait_for_results(out, len(kept) + 1, second)
    second.kill()
    second.wait(timeout=60)
    after_kill = {p.name for p in (out / "results").glob("*.json")}

    third = _run_sweep_process(grid, out)
    stdout, stderr = third.communicate(timeout=300)
    assert third.returncode == 0, stderr
    assert f"resuming: {len(after_kill)} of 6 task(s) already done" in stderr
    for name, (mtime, text) in kept.items():  # finished cells are not computed again
        path = out / "results" / name
        assert (path.stat().st_mtime_ns, path.read_text()) == (mtime, text)
    assert sorted(finished_results(out).values(), key=lambda r: r["task"]) == sorted(
        local_results, key=lambda r: r["task"]
    )
    assert "report:" in stdout and json.loads((out / "results" / next(iter(kept))).read_text())[
        "seed"
    ] in (1, 2, 3)


def test_interrupting_between_results_leaves_only_whole_files(tmp_path: Path) -> None:
    # A result is written to a temporary name and renamed: a reader never sees half a file.
    from atpomdp.study.sweep import _write_json

    path = tmp_path / "results" / "abc.json"
    stop = threading.Event()
    seen: list[str] = []

    def read() -> None:
        while not stop.is_set():
            if path.is_file():
                seen.append(path.read_text())

    reader = threading.Thread(target=read)
    reader.start()
    for i in range(200):
        _write_json(path, {"i": i, "padding": "x" * 5000})
    stop.set()
    reader.join()
    assert all(json.loads(text)["padding"] == "x" * 5000 for text in seen)


def test_a_ray_executor_is_refused_naming_dask_and_why(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from atpomdp.cli.main import app

    grid = tmp_path / "grid.yaml"
    grid.write_text(GRID)
    result = CliRunner().invoke(
        app,
        [
            "study",
            "sweep",
            "--grid",
            str(grid),
            "--out",
            str(tmp_path / "out"),
            "--executor",
            "ray://127.0.0.1:10001",
        ],
    )
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert "Ray is not supported" in text and "dask://HOST:8786" in text
    assert not (tmp_path / "out").exists()  # refused before any work
    help_text = " ".join(CliRunner().invoke(app, ["study", "sweep", "--help"]).output.split())
    assert "dask://HOST:PORT" in help_text and "ray:// is refused" in help_text
