"""Solver bounds at several time limits, each solve in its own process, beside a baseline.

``python -m benchmarks solver [--suite shipped|classic] [--models DIR] [--limits 1,10,60]
[--episodes 20000] [--baseline REV] [--baseline-limits 1,10]``

For every model and time limit one solve runs in a fresh process (:mod:`benchmarks.solve_one`):
the proven lower and upper bounds at b0, the wall time from process start to the end of the
solve (so start-up, reading and compiling count), the peak memory, and a Monte-Carlo estimate
(± standard error) of the value of the returned policy, which a sound lower bound never
exceeds by more than noise. The same solves run with the package as it was at git revision
``--baseline`` (extracted to a temporary folder) give the ratios. The classic suite reads the
field's benchmark files from ``--models`` and prints the reference values of that folder's
README (SARSOP after 60 s) beside ours.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
CLASSIC_FILES = (
    "Tiger.pomdp",
    "Hallway.pomdp",
    "Hallway2.pomdp",
    "TagAvoid.pomdp",
    "RockSample_7_8.pomdpx",
)
PRESETS = ("paper", "variant")
#: SARSOP on the AT-POMDP's paper preset after 60 s, measured beside our solver on this
#: machine kind when the solver issue was filed (lower, upper).
SARSOP_PAPER_60S = (24.5014, 24.7399)
#: The code before the solver's sparse rewrite; the default baseline.
DEFAULT_BASELINE = "5650019"


def reference_values(models: Path) -> dict[str, tuple[float, float | None]]:
    """(lower, upper) per file from the folder's README table, where it gives them."""
    readme = models / "README.md"
    out: dict[str, tuple[float, float | None]] = {}
    if not readme.exists():
        return out
    for line in readme.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 4 or not cells[0].endswith((".pomdp", ".pomdpx")):
            continue
        lower = re.match(r"(-?\d+(?:\.\d+)?)", cells[-1])
        upper = re.search(r"upper (-?\d+(?:\.\d+)?)", cells[-1])
        if lower:
            out[cells[0]] = (float(lower.group(1)), float(upper.group(1)) if upper else None)
    return out


def run_one(
    spec: str, limit: float, episodes: int, pythonpath: Path, timeout: float
) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(pythonpath), str(ROOT)]))
    start = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, "-m", "benchmarks.solve_one", spec, str(limit), str(episodes)],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
            timeout=timeout,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"over {timeout:.0f} s"}
    wall = time.perf_counter() - start
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"exit {done.returncode}: {tail[:80]}"}
    result: dict[str, Any] = json.loads(lines[-1])
    result["process_wall_seconds"] = wall
    return result


def extract_baseline(revision: str, into: Path) -> Path:
    """The package's ``src`` folder at ``revision``, extracted under ``into``."""
    archive = subprocess.run(
        ["git", "archive", revision, "src"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def _startup(result: dict[str, Any]) -> float:
    return float(result["to_solved_seconds"] - result["solver_seconds"])


def _f(value: Any, digits: int = 4) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def main(
    quick: bool = False, console: Console | None = None, argv: list[str] | None = None
) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks solver")
    parser.add_argument(
        "--suite",
        choices=("shipped", "classic"),
        default="shipped",
        help="shipped: the package's problems and the AT-POMDP presets; classic: the field's "
        "files in --models",
    )
    parser.add_argument(
        "--models", type=Path, help="folder with the classic benchmark files and their README"
    )
    parser.add_argument(
        "--limits", default="0.5,2" if quick else "1,10,60", help="time limits in seconds"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=2000 if quick else 20000,
        help="Monte-Carlo episodes per solve",
    )
    parser.add_argument(
        "--baseline", default=DEFAULT_BASELINE, help="git revision to compare with ('none' to skip)"
    )
    parser.add_argument(
        "--baseline-limits",
        default="0.5" if quick else "1,10",
        help="time limits the baseline runs at",
    )
    args = parser.parse_args(argv or [])
    console = console or Console()
    limits = [float(x) for x in args.limits.split(",")]
    baseline_limits = (
        [float(x) for x in args.baseline_limits.split(",")] if args.baseline != "none" else []
    )
    if args.suite == "classic":
        if args.models is None:
            parser.error("--suite classic needs --models DIR (the folder with the classic files)")
        models = [(name.split(".")[0], str(args.models / name)) for name in CLASSIC_FILES]
        references = reference_values(args.models)
    else:
        from atpomdp.pomdp.problems import PROBLEMS, problem_path

        models = [(name, str(problem_path(name))) for name in PROBLEMS]
        references = {}
    models += [(f"AT-POMDP {p}", f"preset:{p}") for p in PRESETS]
    references["preset:paper"] = SARSOP_PAPER_60S

    with tempfile.TemporaryDirectory(prefix="solver-baseline-") as tmp:
        baseline_src = extract_baseline(args.baseline, Path(tmp)) if baseline_limits else None
        # shortest limits first, baseline beside ours, so an interrupted run has every model
        jobs = []
        for limit in sorted(set(limits) | set(baseline_limits)):
            for name, spec in models:
                jobs += [(name, spec, limit, "ours")] if limit in limits else []
                jobs += [(name, spec, limit, "baseline")] if limit in baseline_limits else []
        results: dict[tuple[str, float, str], dict[str, Any]] = {}
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("solves", total=len(jobs))
            for name, spec, limit, which in jobs:
                progress.update(task, description=f"{which}: {name} @ {limit:g} s")
                if which == "ours":
                    results[(spec, limit, which)] = run_one(
                        spec, limit, args.episodes, ROOT / "src", 4 * limit + 600
                    )
                else:
                    assert baseline_src is not None
                    results[(spec, limit, which)] = run_one(
                        spec, limit, 0, baseline_src, 4 * limit + 900
                    )
                progress.console.print(
                    f"{which} {name} @ {limit:g} s: {json.dumps(results[(spec, limit, which)])}",
                    style="dim",
                    soft_wrap=True,
                )
                progress.advance(task)

    table = Table(
        title=f"point-based solver: proven bounds at b0, Monte Carlo ({args.episodes:,} episodes) "
        f"of each policy, baseline {args.baseline}"
    )
    for column in (
        "model",
        "S",
        "limit s",
        "lower",
        "upper",
        "gap",
        "simulated ± SE",
        "solve s",
        "start-up s",
        "peak MB",
        "base lower",
        "base upper",
        "base solve s",
        "base start-up s",
        "base MB",
        "wall ratio",
        "memory ratio",
        "ref lower/upper (60 s)",
    ):
        table.add_column(column, justify="left" if column == "model" else "right")
    for name, spec in models:
        reference = references.get(Path(spec).name) or references.get(spec)
        for limit in limits:
            ours = results[(spec, limit, "ours")]
            base = results.get((spec, limit, "baseline"), {})
            if "error" in ours:
                table.add_row(name, "", f"{limit:g}", ours["error"])
                continue
            mc = f"{ours['mc_mean']:.4f} ± {ours['mc_se']:.4f}" if "mc_mean" in ours else "n/a"
            if "mc_mean" in ours and ours["mc_mean"] < ours["lower"] - 4 * ours["mc_se"]:
                mc += " (below!)"
            base_ok = bool(base) and "error" not in base and not base.get("unsupported")
            base_note = base.get("error") or ("cannot read" if base.get("unsupported") else None)
            table.add_row(
                name,
                str(ours["n_states"]),
                f"{limit:g}",
                _f(ours["lower"]),
                _f(ours["upper"]),
                _f(ours["upper"] - ours["lower"]),
                mc,
                _f(ours["solver_seconds"], 2),
                _f(_startup(ours), 2),
                _f(ours["peak_mb"], 0),
                _f(base["lower"]) if base_ok else (base_note or ""),
                _f(base["upper"]) if base_ok else "",
                _f(base["solver_seconds"], 2) if base_ok else "",
                _f(_startup(base), 2) if base_ok else "",
                _f(base["peak_mb"], 0) if base_ok else "",
                f"{base['to_solved_seconds'] / ours['to_solved_seconds']:.1f}x" if base_ok else "",
                f"{base['peak_mb'] / ours['peak_mb']:.1f}x" if base_ok else "",
                f"{reference[0]:g} / {_f(reference[1], 3)}"
                if reference and limit == max(limits)
                else "",
            )
    console.print(table)
    console.print(
        "solve s: the solver's own clock, which the limit applies to (structure, initial bounds, "
        "search, final pruning). start-up s: the rest of the wall time from the process's start "
        "to the end of the solve (Python, imports, reading the model, loading or compiling the "
        "kernels). wall ratio: baseline / ours over both. Simulated: discounted return of the "
        "returned policy, each episode cut where the rest is below 0.01.",
        style="dim",
    )
