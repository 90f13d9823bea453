"""Run every benchmark and print its table: ``python -m benchmarks [NAME ...] [--quick]``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import platform
import sys

import numpy as np
from rich.console import Console
from rich.table import Table

import atpomdp


def version_table() -> Table:
    table = Table(title="versions")
    table.add_column("component")
    table.add_column("version")
    rows = [
        ("atpomdp", atpomdp.__version__),
        ("python", platform.python_version()),
        ("numpy", np.__version__),
    ]
    for name in ("scipy", "numba", "sqlalchemy", "fastapi"):
        try:
            rows.append((name, importlib.import_module(name).__version__))
        except ImportError:
            rows.append((name, "not installed"))
    rows.append(("machine", f"{platform.machine()}, {platform.processor() or 'cpu'}"))
    for row in rows:
        table.add_row(*row)
    return table


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument(
        "names", nargs="*", help="benchmarks to run (default: all): " + ", ".join(_names())
    )
    parser.add_argument(
        "--quick", action="store_true", help="shorter runs (a smoke test, not for quoting)"
    )
    args, extra = parser.parse_known_args()  # options after a benchmark's name are its own
    console = Console(width=max(Console().width, 200))
    console.print(version_table())
    for name in args.names or _names():
        module = importlib.import_module(f"benchmarks.bench_{name}")
        console.rule(name)
        if extra:
            module.main(quick=args.quick, console=console, argv=extra)
        else:
            module.main(quick=args.quick, console=console)


def _names() -> list[str]:
    import benchmarks

    return sorted(
        m.name[len("bench_") :]
        for m in pkgutil.iter_modules(benchmarks.__path__)
        if m.name.startswith("bench_")
    )


if __name__ == "__main__":
    sys.exit(main())
