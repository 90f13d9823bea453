"""Which help is proven best after the first attempt, and the AT-POMDP's bounds at b0.

``python -m benchmarks decision [--preset paper] [--time-limit 60] [--depth 8]
[--tolerance 1e-4]``

Solves the preset with the point-based solver for ``--time-limit`` seconds, then at b0 and at
each belief after the first attempt (no-action at b0, then each observation class) expands the
belief tree ``--depth`` levels over the solve's bounds (:mod:`atpomdp.pomdp.solvers.tree_bounds`)
and prints the proven interval on every action's Q-value, the action proven best (its lower
bound at least every other action's upper bound) or "not proven", and the seconds each took.
"""

from __future__ import annotations

import argparse
import os
import time

from rich.console import Console
from rich.table import Table

from atpomdp.domain import build_model, load_params
from atpomdp.pomdp.solvers import PointBasedSolver
from atpomdp.pomdp.solvers.tree_bounds import TreeBounds


def main(
    quick: bool = False, console: Console | None = None, argv: list[str] | None = None
) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks decision")
    parser.add_argument("--preset", default="paper", help="AT-POMDP parameter preset")
    parser.add_argument(
        "--time-limit", type=float, default=5.0 if quick else 60.0, help="solve's seconds"
    )
    parser.add_argument("--depth", type=int, default=4 if quick else 8, help="tree levels")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=1e-4,
        help="a node whose discounted, probability-weighted gap is below this is a leaf",
    )
    args = parser.parse_args(argv or [])
    console = console or Console()
    model = build_model(load_params(args.preset))
    outcome = PointBasedSolver(target_gap=1e-9, time_limit=args.time_limit).run(model)
    search = outcome.search
    tree = TreeBounds(search, depth=args.depth, tolerance=args.tolerance)
    load = os.getloadavg()[0]

    start = time.perf_counter()
    low, up = tree.value(model.b0)
    seconds = time.perf_counter() - start
    table = Table(
        title=f"{args.preset}: bounds at b0 after a {args.time_limit:g} s solve (load {load:.1f})"
    )
    for column in ("bounds", "lower", "upper", "gap", "nodes", "seconds"):
        table.add_column(column, justify="left" if column == "bounds" else "right")
    solved = search.bounds(model.b0)
    table.add_row(
        "the solve's", f"{solved[0]:.4f}", f"{solved[1]:.4f}", f"{solved[1] - solved[0]:.4f}"
    )
    table.add_row(
        f"tree, depth {args.depth}",
        f"{low:.4f}",
        f"{up:.4f}",
        f"{up - low:.4f}",
        str(tree.nodes),
        f"{seconds:.1f}",
    )
    console.print(table)

    first = model.actions.index("no-action")
    predicted = model.b0 @ model.T[first]
    table = Table(
        title=f"{args.preset}: Q-value bounds after the first attempt (tree depth {args.depth})"
    )
    table.add_column("observed", justify="left")
    table.add_column("P", justify="right")
    for name in model.actions:
        table.add_column(name, justify="right")
    table.add_column("proven best", justify="left")
    table.add_column("seconds", justify="right")
    for group in search.blocks.classes[first]:
        joint = predicted * model.O[first][:, group].sum(axis=1)
        if joint.sum() <= 0:
            continue
        start = time.perf_counter()
        bounds = tree.actions(joint / joint.sum())
        best = bounds.proven_best
        table.add_row(
            " / ".join(model.observations[o] for o in group),
            f"{joint.sum():.3f}",
            *(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in zip(bounds.lower, bounds.upper)),
            "not proven" if best is None else model.actions[best],
            f"{time.perf_counter() - start:.1f}",
        )
    console.print(table)
    console.print(
        "Each interval holds Q*(b, a): lower from the solve's vectors backed up through the "
        "tree (a policy's value), upper from Bellman backups of its upper bound. An action is "
        f"proven best when its lower bound reaches every other upper bound. Solve: "
        f"{outcome.metadata['trials']} trials, {search.n_points} upper-bound points.",
        style="dim",
    )
