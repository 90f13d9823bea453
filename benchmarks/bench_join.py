"""What a wrong join code costs the server, per code given out.

A wrong code is looked up (as typed, in upper and in lower case: the baseline, what every try
costs), then the study's join codes are read and scanned for the codes it misses by one typo
(:func:`atpomdp.web.joining.near_codes`), which the per-code limit counts. Times are per wrong
code on a SQLite file, for a school's few hundred codes and for ten times as many.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from rich.console import Console
from rich.table import Table

from atpomdp.runtime import database_url
from atpomdp.service.study import random_code
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.joining import join_code_forms, near_codes

SIZES = (300, 3000)
REPEATS, QUICK_REPEATS = 300, 30
WRONG = "NOPE22"  # '0' and 'O' are not in the code alphabet: never a code given out


def per_call_ms(repeats: int, call: Callable[[], object]) -> float:
    started = time.perf_counter()
    for _ in range(repeats):
        call()
    return (time.perf_counter() - started) / repeats * 1e3


def main(quick: bool = False, console: Console | None = None) -> None:
    """``python -m benchmarks join``"""
    console = console or Console()
    repeats = QUICK_REPEATS if quick else REPEATS
    table = Table(title=f"a wrong join code, ms per try (mean of {repeats})")
    for column in ("codes", "lookup (baseline)", "read codes", "scan", "near-miss cost / lookup"):
        table.add_column(column, justify="right")
    for size in SIZES:
        with tempfile.TemporaryDirectory() as folder:
            sql = make_engine(database_url(default_sqlite_url(Path(folder) / "join.db")))
            upgrade(sql)
            store = SqlStore(sql)
            for n, code in enumerate({random_code() for _ in range(size)}):
                store.add_student(StudentRecord(f"s{n}", join_code=code))

            def lookup() -> None:
                for form in join_code_forms(WRONG):
                    store.student_by_join_code(form)

            known = store.join_codes()
            look = per_call_ms(repeats, lookup)
            read = per_call_ms(repeats, store.join_codes)
            scan = per_call_ms(repeats, lambda: near_codes(WRONG, known))
            sql.dispose()
        ratio = f"{(read + scan) / look:.1f}x"
        table.add_row(str(len(known)), f"{look:.2f}", f"{read:.2f}", f"{scan:.2f}", ratio)
    console.print(table)
