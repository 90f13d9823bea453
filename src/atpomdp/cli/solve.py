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
    dense_model,
    err_console,
    fail,
    load_model,
    positive,
    writable_file,
)
from atpomdp.pomdp.cassandra import DEFAULT_MAX_ENTRIES
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.solvers import ExactValueIteration, FIBSolver, PointBasedSolver, QMDPSolver
from atpomdp.pomdp.solvers.point_based import MAX_POLICY_ENTRIES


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
        None,
        "--pomdp",
        help="A model file instead of parameters: a Cassandra .pomdp text, or a .pomdpx file "
        "(the factored XML format, with table CPTs), read sparsely.",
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
    max_entries: int = typer.Option(
        DEFAULT_MAX_ENTRIES,
        "--max-entries",
        min=1,
        help="Largest table or matrix, in entries, the --pomdp file may make the reader build "
        "(and, for the exact solver, which needs dense arrays, the most entries of the dense "
        "T); a file over it is refused, naming the table and its size.",
    ),
    max_policy_entries: int = typer.Option(
        MAX_POLICY_ENTRIES,
        "--max-policy-entries",
        min=1,
        help="Largest point-based policy written, in entries (alpha vectors x states); over it "
        "the bounds are still printed, the policy is not saved, and the exit code is 2.",
    ),
) -> None:
    """Solve a model with the point-based solver and save the policy.

    The model is an AT-POMDP parameter set (--params) or a model file (--pomdp: .pomdp or
    .pomdpx). Prints the proven lower and upper bounds at b0, the gap, the number of alpha
    vectors and the seconds taken. When the time limit comes before the point-based or exact
    solver reaches --gap, the policy is still saved, the missed target is said, and the exit
    code is 1. A bad model file is refused (exit code 2) with its file, line and field.
    """
    if out.suffix not in (".json", ".alpha"):
        raise fail(f"--out must end in .json or .alpha; got {out.name!r}")
    writable_file(out)
    model = load_model(params, pomdp, max_entries)
    policy: AlphaVectorPolicy | None = None
    with SolveProgress(time_limit) as progress:
        if solver is SolverName.point_based:
            outcome = PointBasedSolver(
                target_gap=gap, time_limit=time_limit, progress=progress
            ).run(model)
            meta, vectors = dict(outcome.metadata), outcome.search.n_vectors
            if vectors * model.n_states <= max_policy_entries:
                policy = outcome.policy(max_policy_entries)
        else:
            if solver is SolverName.exact:
                dense = dense_model(model, pomdp, max_entries)
                policy = ExactValueIteration(epsilon=gap, time_limit=time_limit).solve(dense)
            else:
                policy = (QMDPSolver() if solver is SolverName.qmdp else FIBSolver()).solve(model)
            meta, vectors = dict(policy.metadata), len(policy.alphas)
    if policy is not None:
        policy.save(out)
    # QMDP and FIB prove an upper bound only; their policy's own value is not a proven lower bound
    meta.setdefault("lower_bound", float("nan"))
    meta.setdefault("gap", meta["upper_bound"] - meta["lower_bound"])
    table = Table(title=f"solved -> {out}" if policy is not None else "solved (not saved)")
    for column in ("lower at b0", "upper at b0", "gap", "alpha vectors", "seconds"):
        table.add_column(column, justify="right")
    table.add_row(
        _fmt(meta["lower_bound"]),
        _fmt(meta["upper_bound"]),
        _fmt(meta["gap"]),
        str(vectors),
        f"{meta['seconds']:.2f}",
    )
    console.print(table)
    if policy is None:
        raise fail(
            f"the policy has {vectors:,} alpha vectors over {model.n_states:,} states "
            f"({vectors * model.n_states:,} entries), more than --max-policy-entries "
            f"{max_policy_entries:,}: not saved to {out}"
        )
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
