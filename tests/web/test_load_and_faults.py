"""Paced tablets against a real server process, and the database failing under them.

Each test drives ``atpomdp serve`` with simulated tablets (``benchmarks.bench_web_load``) that
think before every answer, as a class does (think times scaled down so a run takes seconds),
and checks the one rule: every attempt the server acknowledged is in the database, and no
tablet is left stuck. The faults are real: a PostgreSQL cluster of the test's own (never the
shared one) stopped for 10 s, and SQLite's disk full, made by giving the server process a file
size limit (RLIMIT_FSIZE, so every write past 1 kB fails with EFBIG) for 10 s.
"""

from __future__ import annotations

import asyncio
import resource
import subprocess
from pathlib import Path

from rich.console import Console

from atpomdp.runtime import database_url
from benchmarks.bench_web_load import Pacing, RunResult, run
from benchmarks.pg_cluster import ThrowawayPostgres
from tests.conftest import TEST_SOLVER_TIME_LIMIT

#: A classroom's 20-60 s think time scaled by 0.05 (1-3 s), help steps 0.1-0.3 s.
THINK_SCALE = 0.05
OUTAGE_AT_S, OUTAGE_S = 4.0, 10.0


def _drive(tablets: int, db_url: str, tmp_path: Path, seconds: float, during=None) -> RunResult:
    return run(
        tablets,
        session_seconds=600.0,
        db_url=db_url,
        workdir=tmp_path,
        console=Console(quiet=True),
        pacing=Pacing(stop_after_s=seconds).scaled(THINK_SCALE),
        during=during,
        solver_time_limit=TEST_SOLVER_TIME_LIMIT,
    )


def _assert_nothing_lost(result: RunResult) -> None:
    assert result.answered > 0
    assert result.answered == result.attempts_in_database  # acknowledged = stored
    assert result.sent == result.answered  # every answer sent got its reply in the end
    assert [r.errors for r in result.results] == [[] for _ in result.results]
    assert all(r.ended for r in result.results)  # no tablet stuck


def test_paced_tablets_lose_nothing(tmp_path: Path, paper_policy) -> None:
    result = _drive(30, database_url(str(tmp_path / "paced.db")), tmp_path, seconds=10.0)
    _assert_nothing_lost(result)
    assert sum(r.waits for r in result.results) == 0
    assert len(result.latencies_ms) == result.answered


def test_postgresql_down_for_10_s_tablets_wait_then_resume(tmp_path: Path, paper_policy) -> None:
    with ThrowawayPostgres() as pg:

        async def outage(server: subprocess.Popen[bytes]) -> None:
            await asyncio.sleep(OUTAGE_AT_S)
            await asyncio.to_thread(pg.stop)
            await asyncio.sleep(OUTAGE_S)
            await asyncio.to_thread(pg.start)

        result = _drive(8, pg.url, tmp_path, seconds=OUTAGE_AT_S + OUTAGE_S + 4.0, during=outage)
    _assert_nothing_lost(result)
    assert sum(r.waits > 0 for r in result.results) >= 4  # most tablets were told to wait


def test_sqlite_disk_full_for_10_s_tablets_wait_then_resume(tmp_path: Path, paper_policy) -> None:
    async def disk_full(server: subprocess.Popen[bytes]) -> None:
        await asyncio.sleep(OUTAGE_AT_S)
        _, hard = resource.prlimit(server.pid, resource.RLIMIT_FSIZE)
        resource.prlimit(server.pid, resource.RLIMIT_FSIZE, (1024, hard))
        await asyncio.sleep(OUTAGE_S)
        resource.prlimit(server.pid, resource.RLIMIT_FSIZE, (hard, hard))

    result = _drive(
        8,
        database_url(str(tmp_path / "full.db")),
        tmp_path,
        seconds=OUTAGE_AT_S + OUTAGE_S + 4.0,
        during=disk_full,
    )
    _assert_nothing_lost(result)
    assert sum(r.waits > 0 for r in result.results) >= 4
