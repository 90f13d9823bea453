"""``atpomdp solve``: solve a model with the point-based solver and save the policy."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer
from rich.table import Table

from atpomdp.cli.common import (
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    err_console,
    fail,
    load_model,
    positive,
    writable_file,
)
from atpomdp.pomdp.solvers import ExactValueIteration, FIBSolver, PointBasedSolver, QMDPSolver


class SolverName(StrEnum):
    point_based = "point-based"
    qmdp = "qmdp"
    fib = "fib"
    exact = "exact"


def solve(
    out: Path = typer.Option(
        ..., "--out", help="Policy file: .json (with labels) or .alpha (pomdp-solve)."
    ),
    params: str = typer.Option(
        None, "--params", help="Parameter preset (paper, variant) or JSON file."
    ),
    pomdp: Path = typer.Option(
        None, "--pomdp", help="A Cassandra .pomdp file instead of parameters."
    ),
    gap: float = typer.Option(
        1e-3, "--gap", help="Stop when upper - lower at b0 is at most this.", callback=positive()
    ),
    time_limit: float = typer.Option(
        60.0,
        "--time-limit",
        help="Stop after this many seconds.",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
    solver: SolverName = typer.Option(
        SolverName.point_based,
        "--solver",
        help="point-based (certified bounds), qmdp / fib (upper bounds and their greedy policies), "
        "exact (incremental pruning; tiny problems only).",
    ),
) -> None:
    """Solve a model with the point-based solver and save the policy.

    Prints the proven lower and upper bounds at b0, the gap, the number of alpha vectors and
    the seconds taken. When the time limit comes before the point-based or exact solver reaches
    --gap, the policy is still saved, the missed target is said, and the exit code is 1.
    """
    if out.suffix not in (".json", ".alpha"):
        raise fail(f"--out must end in .json or .alpha; got {out.name!r}")
    writable_file(out)
    model = load_model(params, pomdp)
    with SolveProgress(time_limit) as progress:
        if solver is SolverName.point_based:
            policy = PointBasedSolver(
                target_gap=gap, time_limit=time_limit, progress=progress
            ).solve(model)
        elif solver is SolverName.exact:
            policy = ExactValueIteration(epsilon=gap, time_limit=time_limit).solve(model)
        else:
            policy = (QMDPSolver() if solver is SolverName.qmdp else FIBSolver()).solve(model)
    policy.save(out)
    meta = dict(policy.metadata)
    # QMDP and FIB prove an upper bound only; their policy's own value is not a proven lower bound
    meta.setdefault("lower_bound", float("nan"))
    meta.setdefault("gap", meta["upper_bound"] - meta["lower_bound"])
    table = Table(title=f"solved -> {out}")
    for column in ("lower at b0", "upper at b0", "gap", "alpha vectors", "seconds"):
        table.add_column(column, justify="right")
    table.add_row(
        _fmt(meta["lower_bound"]),
        _fmt(meta["upper_bound"]),
        _fmt(meta["gap"]),
        str(len(policy.alphas)),
        f"{meta['seconds']:.2f}",
    )
    console.print(table)
    proves_gap = solver in (SolverName.point_based, SolverName.exact)
    if proves_gap and not meta["gap"] <= gap:
        err_console.print(
            f"[bold yellow]target missed:[/] the gap at b0 is {_fmt(meta['gap'])}, above --gap "
            f"{gap:g}, "
            f"when the --time-limit of {time_limit:g} s ran out (the policy is saved)",
            highlight=False,
        )
        raise typer.Exit(code=1)


def _fmt(value: float) -> str:
    return "not proven" if value != value else f"{value:.6f}"
