"""The simulated study as a user runs it: ``study simulate`` + ``study analyze``, end to end.

Each command runs as its own process under ``/usr/bin/time -v`` (Debian's ``time``): the
table gives the wall time of the whole command and its peak memory (the largest process,
from ``time``, and the whole process tree, sampled), against the targets: under 60 s for both
commands together and under 1 GB, at 10,000 children per arm x 5 sessions x 15 minutes with
the full event log kept. The split (simulating, writing the log, analysing) comes from the
study's ``study.json`` and the commands' times. The same two commands of a baseline revision
(``--baseline``, extracted from git; by default the one before the columnar log, which wrote
CSV and JSON lines and analysed events one by one) run in the same session at
``--baseline-per-arm`` (1,000: the baseline needs minutes and gigabytes at 10,000), beside
ours at that size, for the ratio. A last table compares the two simulation engines in one
process (children per second).

``python -m benchmarks study [--per-arm N] [--baseline REV|none] [--baseline-per-arm N]``
(``--quick``: 1,000 per arm, no baseline).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import psutil
from rich.console import Console
from rich.table import Table

from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.study.design import StudyConfig, build_context
from atpomdp.study.simulate import run_study

ROOT = Path(__file__).resolve().parent.parent
#: The revision before the columnar event log (CSV and JSON lines, the per-event analysis).
DEFAULT_BASELINE = "56cee95"
TARGET_SECONDS = 60.0
TARGET_MB = 1024.0
TIME = "/usr/bin/time"


@dataclass(frozen=True)
class Measured:
    """One command: wall seconds, the largest process's peak RSS and the tree's (MB), and the
    CPU seconds (user + system) of the command and its worker processes, which, unlike the
    wall time, other work on a shared machine does not stretch."""

    wall: float
    peak_mb: float
    tree_peak_mb: float
    cpu: float


def _tree_rss(root: psutil.Process) -> float:
    total = 0
    try:
        children = root.children(recursive=True)
    except psutil.Error:  # a process of the tree ended while it was listed
        children = []
    for process in [root, *children]:
        try:
            total += process.memory_info().rss
        except psutil.Error:
            pass
    return total / 2**20


def extract_baseline(revision: str, into: Path) -> Path:
    """The package's ``src`` folder at ``revision``, extracted under ``into``."""
    archive = subprocess.run(
        ["git", "archive", revision, "src"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def measure(command: list[str], env: dict[str, str] | None = None) -> Measured:
    """Run ``command`` under ``/usr/bin/time -v``; also sample the process tree's memory."""
    if not Path(TIME).is_file():
        raise SystemExit(f"{TIME} is missing: install Debian's 'time' package (make system-deps)")
    with tempfile.NamedTemporaryFile("r", suffix=".time") as report:
        process = subprocess.Popen(
            [TIME, "-v", "-o", report.name, *command],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        root = psutil.Process(process.pid)
        peak = 0.0
        done = threading.Event()

        def sample() -> None:
            nonlocal peak
            while not done.is_set():
                peak = max(peak, _tree_rss(root))
                done.wait(0.1)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        _, stderr = process.communicate()
        done.set()
        sampler.join()
        if process.returncode != 0:
            raise SystemExit(
                f"{' '.join(command)} failed ({process.returncode}):\n{stderr[-2000:]}"
            )
        text = Path(report.name).read_text()
    wall = re.search(
        r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (?:(\d+):)?(\d+):([\d.]+)", text
    )
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    user = re.search(r"User time \(seconds\): ([\d.]+)", text)
    system = re.search(r"System time \(seconds\): ([\d.]+)", text)
    if wall is None or rss is None or user is None or system is None:
        raise SystemExit(f"could not read {TIME}'s report:\n{text}")
    seconds = int(wall.group(1) or 0) * 3600 + int(wall.group(2)) * 60 + float(wall.group(3))
    cpu = float(user.group(1)) + float(system.group(1))
    return Measured(seconds, int(rss.group(1)) / 1024, peak, cpu)


def both_commands(
    per_arm: int, *, seed: int, src: Path | None = None
) -> tuple[Measured, Measured, dict, str]:
    """``study simulate`` then ``study analyze`` of the package (or of ``src``, a baseline);
    returns both measurements, the study's ``study.json`` and a description of its log."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    atpomdp = [sys.executable, "-m", "atpomdp.cli.main"]
    folder = Path(tempfile.mkdtemp(prefix="bench-study-"))
    try:
        simulate = measure(
            [
                *atpomdp,
                "study",
                "simulate",
                "--per-arm",
                str(per_arm),
                "--seed",
                str(seed),
                "--out",
                str(folder),
                "--no-report",
            ],
            env,
        )
        meta = json.loads((folder / "study.json").read_text())
        logs = sorted(folder.glob("events.*"))
        described = ", ".join(f"{p.name} {p.stat().st_size / 2**20:,.0f} MB" for p in logs)
        analyze = measure(
            [*atpomdp, "study", "analyze", str(folder), "--out", str(folder / "report")], env
        )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return simulate, analyze, meta, described


def end_to_end(
    per_arm: int, *, baseline: str, baseline_per_arm: int, seed: int = 2019, console: Console
) -> None:
    """Both commands at ``per_arm`` against the targets, and beside the baseline at its size."""
    build_context(StudyConfig(per_arm=1))  # the planner's policy: solved once, then from the cache
    simulate, analyze, meta, log = both_commands(per_arm, seed=seed)
    simulating = meta["seconds"] - meta["log_seconds"]
    table = Table(
        title=f"study simulate + study analyze, {per_arm:,} per arm x 5 sessions x 15 min "
        f"({log}, {meta['events']:,} events)"
    )
    for column in (
        "part",
        "seconds",
        "CPU s",
        "target s",
        "ratio to target",
        "peak MB (largest process)",
        "peak MB (process tree)",
        "target MB",
    ):
        table.add_column(column, justify="left" if column == "part" else "right")
    table.add_row("  simulating (in simulate)", f"{simulating:.1f}", "", "", "", "", "", "")
    table.add_row(
        "  writing the log (in simulate)", f"{meta['log_seconds']:.1f}", "", "", "", "", "", ""
    )
    table.add_row(
        "  start-up, policy, students.csv (in simulate)",
        f"{simulate.wall - meta['seconds']:.1f}",
        "",
        "",
        "",
        "",
        "",
        "",
    )
    for name, m in (
        ("study simulate", simulate),
        ("study analyze (reading, analysing, report)", analyze),
    ):
        table.add_row(
            name,
            f"{m.wall:.1f}",
            f"{m.cpu:.1f}",
            "",
            "",
            f"{m.peak_mb:,.0f}",
            f"{m.tree_peak_mb:,.0f}",
            f"{TARGET_MB:,.0f}",
        )
    total = simulate.wall + analyze.wall
    peak = max(simulate.peak_mb, analyze.peak_mb)
    tree = max(simulate.tree_peak_mb, analyze.tree_peak_mb)
    table.add_row(
        "[bold]both commands",
        f"[bold]{total:.1f}",
        f"{simulate.cpu + analyze.cpu:.1f}",
        f"{TARGET_SECONDS:.0f}",
        f"{total / TARGET_SECONDS:.2f}",
        f"{peak:,.0f}",
        f"{tree:,.0f}",
        f"{TARGET_MB:,.0f}",
    )
    console.print(table)
    console.print(
        f"wall times from {TIME} -v; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} "
        "cores "
        "while measuring (other work on the machine slows every part)"
    )
    if baseline == "none":
        return
    with tempfile.TemporaryDirectory(prefix="study-baseline-") as tmp:
        src = extract_baseline(baseline, Path(tmp))
        rows = [
            ("this revision", both_commands(baseline_per_arm, seed=seed)),
            (f"baseline {baseline}", both_commands(baseline_per_arm, seed=seed, src=src)),
        ]
    table = Table(
        title=f"the same commands at {baseline_per_arm:,} per arm: this revision and the baseline"
    )
    for column in (
        "revision",
        "log",
        "simulate s",
        "analyze s",
        "both s",
        "both CPU s",
        "peak MB (largest process)",
    ):
        table.add_column(column, justify="left" if column in ("revision", "log") else "right")
    for name, (sim, ana, _, files) in rows:
        table.add_row(
            name,
            files,
            f"{sim.wall:.1f}",
            f"{ana.wall:.1f}",
            f"{sim.wall + ana.wall:.1f}",
            f"{sim.cpu + ana.cpu:.1f}",
            f"{max(sim.peak_mb, ana.peak_mb):,.0f}",
        )
    console.print(table)
    ours, theirs = rows[0][1], rows[1][1]
    console.print(
        "baseline / this revision, both commands: "
        f"{(theirs[0].wall + theirs[1].wall) / (ours[0].wall + ours[1].wall):.1f}x "
        "the time, "
        f"{(theirs[0].cpu + theirs[1].cpu) / (ours[0].cpu + ours[1].cpu):.1f}x the CPU time, "
        f"{max(theirs[0].peak_mb, theirs[1].peak_mb) / max(ours[0].peak_mb, ours[1].peak_mb):.1f}x "
        "the memory"
    )


def engines(
    *,
    per_arm: int,
    reference_per_arm: int,
    console: Console,
    seed: int = 2019,
    time_limit: float = DEFAULT_TIME_LIMIT,
) -> None:
    """Children per second on each engine, in one process, with the same policy."""
    common = {"sessions": 5, "minutes": 15.0, "seed": seed, "solver_time_limit": time_limit}
    policy = build_context(StudyConfig(per_arm=1, **common)).policy
    rows = []
    for engine, n in (("reference", reference_per_arm), ("vectorized", per_arm)):
        config = StudyConfig(per_arm=n, engine=engine, **common)
        started = time.perf_counter()
        run_study(config, policy=policy, on_events=lambda table: None)
        seconds = time.perf_counter() - started
        rows.append((engine, config.n_students, seconds, config.n_students / seconds))
    table = Table(
        title="simulation engines, 5 sessions x 15 min, 2 arms (event log built, not written)"
    )
    for column in ("engine", "students", "seconds", "students/s"):
        table.add_column(column, justify="right")
    for engine, n, seconds, rate in rows:
        table.add_row(engine, f"{n:,}", f"{seconds:.2f}", f"{rate:,.1f}")
    console.print(table)
    console.print(f"vectorised / reference throughput: {rows[1][3] / rows[0][3]:,.0f}x")


def main(
    quick: bool = False, console: Console | None = None, argv: list[str] | None = None
) -> None:
    """Entry point for ``python -m benchmarks``: 10,000 per arm end to end (1,000 with --quick)."""
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks study",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--per-arm",
        type=int,
        default=1_000 if quick else 10_000,
        help="children per arm, end to end",
    )
    parser.add_argument("--seed", type=int, default=2019)
    parser.add_argument(
        "--baseline",
        default="none" if quick else DEFAULT_BASELINE,
        help="git revision to compare with ('none' to skip)",
    )
    parser.add_argument(
        "--baseline-per-arm", type=int, default=1_000, help="children per arm for the comparison"
    )
    args = parser.parse_args(argv or [])
    console = console or Console()
    end_to_end(
        args.per_arm,
        baseline=args.baseline,
        baseline_per_arm=args.baseline_per_arm,
        seed=args.seed,
        console=console,
    )
    engines(per_arm=1_000, reference_per_arm=3 if quick else 10, console=console)


if __name__ == "__main__":
    main(argv=sys.argv[1:])
