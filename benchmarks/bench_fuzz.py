"""Mutation fuzzing of every parser of user input: how each input ended.

For each parser (see :mod:`benchmarks.fuzzing`): inputs run, valid results, the parser's own
error, any other exception, and inputs over the time or memory budget. The target is zero in
the last two columns; a few failing inputs are printed under the table when there are any.

Run: ``python -m benchmarks fuzz`` (5,000 inputs per parser; ``--quick``: 300; ``--inputs N``,
``--seed S``).
"""

from __future__ import annotations

import argparse
import sys
import time

from rich.console import Console
from rich.table import Table

from benchmarks.fuzzing import MEMORY_BUDGET_BYTES, PER_BYTE_S, TIME_BUDGET_S, campaign, targets

INPUTS = 5_000
QUICK_INPUTS = 300


def main(
    quick: bool = False, console: Console | None = None, argv: list[str] | None = None
) -> None:
    """``python -m benchmarks fuzz [--inputs N] [--seed S]``"""
    options = parse_options(argv or [])
    console = console or Console()
    seed = options["seed"]
    n = options["inputs"] or (QUICK_INPUTS if quick else INPUTS)
    table = Table(title=f"mutation fuzzing: {n} inputs per parser (seed {seed})")
    for column in (
        "parser",
        "inputs",
        "valid",
        "own error",
        "other exception",
        "over time/memory",
        "slowest s",
        "peak MB",
        "run s",
    ):
        table.add_column(column, justify="left" if column == "parser" else "right")
    failures: list[tuple[str, str, str]] = []
    every = targets()
    for target in every:
        started = time.perf_counter()
        result = campaign(target, n, seed=seed)
        table.add_row(
            target.name,
            str(result.inputs),
            str(result.valid),
            str(result.own_error),
            str(result.other_exception),
            str(result.over_budget),
            f"{result.slowest_s:.2f}",
            f"{result.largest_bytes / 2**20:.1f}",
            f"{time.perf_counter() - started:.1f}",
        )
        failures += [(target.name, what, shown) for shown, what in result.failures]
    console.print(table)
    per_byte = ", ".join(t.name for t in every if t.time_per_byte_s)
    console.print(
        f"budget per input: {TIME_BUDGET_S:g} s (plus {PER_BYTE_S * 1e6:g} µs per byte for: "
        f"{per_byte}) "
        f"and {MEMORY_BUDGET_BYTES // 2**20} MB traced by tracemalloc"
    )
    for name, what, shown in failures:
        console.print(f"[red]{name}[/]: {what}\n    input {shown}", highlight=False)


def parse_options(argv: list[str]) -> dict[str, int | None]:
    """Options after ``python -m benchmarks fuzz``: ``--inputs N`` per parser, ``--seed S``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks fuzz")
    parser.add_argument(
        "--inputs",
        type=int,
        default=None,
        help=f"inputs per parser (default {INPUTS}; --quick {QUICK_INPUTS})",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    return {"inputs": args.inputs, "seed": args.seed}


if __name__ == "__main__":
    main(argv=sys.argv[1:])
