"""The web server under load: N simulated tablets drive whole sessions over websockets.

``atpomdp serve`` runs as its own process on a loopback port with a fresh database (SQLite in a
temporary folder by default, or ``--db URL``) and a compressed session (``session_minutes`` of a
few seconds). Each simulated tablet joins, starts its session and answers as fast as the robot
replies (about half right), finishes any tutorial or tic-tac-toe break, until the server ends
the session at its time limit. Reported: attempts per second over the run, latency from sending
an answer to receiving the robot's reply (p50, p99), and whether every attempt the server
acknowledged is in the database (counted there after the server has stopped).

Run: ``python -m benchmarks web_load`` (saturated: a throughput figure) or ``python -m
benchmarks web_load --tablets 50 200``.

Paced (``--paced``): tablets behave as a class does, thinking 20-60 s before each answer and
2-6 s before each help input (tutorial steps, tic-tac-toe moves), for ``--run-seconds`` (120 s
by default), 200 and 1,000 tablets, on SQLite and on a PostgreSQL cluster of the benchmark's
own (``--backends``). ``--think-scale 0.1`` multiplies every think time by 0.1 (2-6 s) for a
shorter run with ten times the load per tablet; ``--quick`` uses 0.1, 20 s runs and 20 and
100 tablets. Reported: p50/p99 from an answer to the robot's reply, and acknowledged attempts
against those in the database once the server has stopped.

Bounded: at most 1,000 tablets, loopback only, each run stops a minute after its length.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from rich.console import Console
from rich.table import Table
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from atpomdp.domain import build_model, load_params
from atpomdp.domain.solved import solve_cached
from atpomdp.runtime import database_url
from atpomdp.storage import SqlStore, make_engine, upgrade
from atpomdp.storage.tables import EventRow
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.hub import capability_token
from benchmarks.serving import served

MAX_TABLETS = 1000
SECRET = "load-benchmark-secret-0123456789"
SOLVER_TIME_LIMIT = 5.0
RIGHT_PROBABILITY = 0.5


@dataclass
class TabletResult:
    """What one simulated tablet saw."""

    attempts_sent: int = 0
    attempts_answered: int = 0  # acknowledged by the robot's reply: committed by the server
    attempts_refused: int = 0  # sent as the session ended at its time limit: refused, not stored
    help_inputs: int = 0
    errors: list[str] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    ended: bool = False  # the session ended, or a paced tablet stopped after its last reply
    waits: int = 0  # "waiting" errors: the database could not take an input, sent again


@dataclass(frozen=True)
class RunResult:
    tablets: int
    seconds: float
    results: list[TabletResult]
    attempts_in_database: int
    server_cpu_s: float  # CPU time the server process used during the run (NaN if unknown)

    @property
    def latencies_ms(self) -> np.ndarray:
        return np.array([ms for r in self.results for ms in r.latencies_ms], dtype=float)

    @property
    def answered(self) -> int:
        return sum(r.attempts_answered for r in self.results)

    @property
    def sent(self) -> int:
        return sum(r.attempts_sent for r in self.results)

    @property
    def refused(self) -> int:
        return sum(r.attempts_refused for r in self.results)


def _answer_text(problem: dict[str, Any], right: bool) -> str:
    quotient, remainder = divmod(problem["dividend"], problem["divisor"])
    if not right:
        return str(quotient + 1)
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def _help_value(help_: dict[str, Any]) -> str:
    view = help_["view"]
    if help_["action"] == "break":
        return str(view["legal_moves"][0])
    example = view["example"]
    boxes = {
        b.box_id: b.value
        for b in long_division_layout(example["dividend"], example["divisor"]).boxes
    }
    return str(boxes[view["current_box"]])


@dataclass(frozen=True)
class Pacing:
    """How a paced tablet behaves, as in a classroom: it thinks ``answer_think_s`` (uniform
    between the two) before each answer and ``help_think_s`` before each help input, and sends
    nothing new after ``stop_after_s`` (it still waits for the reply to what it sent)."""

    answer_think_s: tuple[float, float] = (20.0, 60.0)
    help_think_s: tuple[float, float] = (2.0, 6.0)
    stop_after_s: float = 180.0

    def scaled(self, scale: float) -> Pacing:
        """Think times multiplied by ``scale`` (a bounded run with the same shape)."""
        return Pacing(
            (self.answer_think_s[0] * scale, self.answer_think_s[1] * scale),
            (self.help_think_s[0] * scale, self.help_think_s[1] * scale),
            self.stop_after_s,
        )


async def _tablet(
    url: str, seed: int, deadline: float, pacing: Pacing | None = None
) -> TabletResult:
    """One tablet's session: start, then answer and help, as fast as replies come or paced.

    An error ``waiting`` (the database cannot take it just now) means nothing was stored: the
    tablet waits ``retry_after_s`` and sends the same input again, as the tablet page does.
    """
    rng = np.random.default_rng(seed)
    result = TabletResult()
    stop_sending = time.monotonic() + pacing.stop_after_s if pacing else deadline
    async with websockets.connect(url, max_size=1 << 20, open_timeout=60) as ws:
        if pacing:  # the class does not press start at the same instant
            await asyncio.sleep(float(rng.uniform(0.0, pacing.help_think_s[1])))
        last_sent: dict[str, Any] | None = {"type": "start"}
        await ws.send(json.dumps(last_sent))
        shown_at = time.perf_counter()
        sent_at: float | None = None  # when the answer waiting for its reply was sent
        while time.monotonic() < deadline:
            message = json.loads(
                await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            )
            if (
                message["type"] == "error"
                and message["code"] == "waiting"
                and last_sent is not None
            ):
                result.waits += 1
                await asyncio.sleep(float(message["retry_after_s"]))
                await ws.send(json.dumps(last_sent))
                continue
            if message["type"] == "error":
                result.errors.append(message["code"])
                if sent_at is not None:
                    result.attempts_refused += 1
                sent_at = None
                if message["code"] == "stale":  # an update with the current state comes with it
                    continue
                return result  # counted as unfinished

            if message["type"] != "update" or message["event"] == "connected":
                continue
            now = time.perf_counter()
            if sent_at is not None:
                if message["kind"] in ("right", "wrong", "ended"):  # the reply to this answer
                    result.latencies_ms.append((now - sent_at) * 1000.0)
                    result.attempts_answered += 1
                else:  # the time limit came first (ended by the server's check)
                    result.attempts_refused += 1
            sent_at, last_sent = None, None
            if not message["session_active"]:
                result.ended = True
                return result
            if time.monotonic() >= stop_sending:
                result.ended = True
                return result
            view = message["view"]
            shown_at = now  # the question (or the help step) as it is now on screen
            if message["kind"] == "invalid" and view["phase"] != "help":
                continue
            help_phase = view["phase"] == "help"
            if pacing:
                low, high = pacing.help_think_s if help_phase else pacing.answer_think_s
                await asyncio.sleep(float(rng.uniform(low, high)))
            if help_phase:
                last_sent = {
                    "type": "help",
                    "value": _help_value(view["help"]),
                    "position": message["position"],
                }
                await ws.send(json.dumps(last_sent))
                result.help_inputs += 1
                continue
            text = _answer_text(view["problem"], bool(rng.random() < RIGHT_PROBABILITY))
            sent_at = time.perf_counter()
            seconds = max(0.0, sent_at - shown_at)
            last_sent = {
                "type": "answer",
                "text": text,
                "seconds": round(seconds, 4),
                "position": message["position"],
            }
            await ws.send(json.dumps(last_sent))
            result.attempts_sent += 1
    return result


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _count_attempts(db_url: str) -> int:
    engine = make_engine(db_url)
    try:
        with Session(engine) as session:
            kinds = [EventType.ATTEMPT_RIGHT.value, EventType.ATTEMPT_WRONG.value]
            return int(
                session.scalar(
                    select(func.count()).select_from(EventRow).where(EventRow.type.in_(kinds))
                )
                or 0
            )
    finally:
        engine.dispose()


def _server_limits() -> None:
    """In the server process: a write past a file-size limit fails (EFBIG) instead of killing
    the process (the disk-full fault sets that limit), and one socket per tablet is allowed."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(
        resource.RLIMIT_NOFILE, (hard if hard != resource.RLIM_INFINITY else max(soft, 65536), hard)
    )


def run(
    tablets: int,
    *,
    session_seconds: float,
    db_url: str,
    workdir: Path,
    console: Console,
    pacing: Pacing | None = None,
    during: Callable[[subprocess.Popen[bytes]], Awaitable[None]] | None = None,
    solver_time_limit: float = SOLVER_TIME_LIMIT,
) -> RunResult:
    """Serve a fresh database, drive ``tablets`` sessions at once, count what was stored.

    ``during``, if given, runs alongside the tablets with the server process (a fault to inject).
    """
    if not 1 <= tablets <= MAX_TABLETS:
        raise ValueError(
            f"The number of tablets must be in 1..{MAX_TABLETS}. Got {tablets} instead."
        )
    sql = make_engine(db_url)
    upgrade(sql)
    store = SqlStore(sql)
    ids = [f"load-{tablets}-{i:04d}" for i in range(tablets)]
    for i, student_id in enumerate(ids):
        store.add_student(
            StudentRecord(
                student_id, pretest_level=i % 4, difficulty_group="easy" if i % 2 else "hard"
            )
        )
    sql.dispose()
    attempts_before = _count_attempts(db_url)

    env = {
        "ATPOMDP_SESSION_MINUTES": str(session_seconds / 60.0),
        "ATPOMDP_TIME_CHECK_SECONDS": "0.2",
    }
    with served(
        db_url,
        workdir / f"serve-{tablets}.log",
        secret=SECRET,
        solver_time_limit=solver_time_limit,
        env=env,
        preexec_fn=_server_limits,
    ) as app:
        server = app.process

        async def drive() -> tuple[list[TabletResult], float]:
            length = pacing.stop_after_s if pacing else session_seconds
            deadline = time.monotonic() + length + 60.0
            urls = [f"{app.ws_url}/ws/tablet/{capability_token(SECRET, 'tablet', s)}" for s in ids]
            t0 = time.perf_counter()
            fault = asyncio.ensure_future(during(server)) if during else None
            results = await asyncio.gather(
                *(_tablet(url, seed, deadline, pacing) for seed, url in enumerate(urls))
            )
            if fault is not None:
                await fault
            return list(results), time.perf_counter() - t0

        cpu_before = _cpu_seconds(server.pid)
        results, seconds = asyncio.run(drive())
        server_cpu = _cpu_seconds(server.pid) - cpu_before
    return RunResult(
        tablets, seconds, results, _count_attempts(db_url) - attempts_before, server_cpu
    )


def _row(result: RunResult) -> list[str]:
    ms = result.latencies_ms
    errors = sum(len(r.errors) for r in result.results)
    unfinished = sum(not r.ended for r in result.results)
    lost = result.answered - result.attempts_in_database
    unaccounted = result.sent - result.answered - result.refused
    return [
        str(result.tablets),
        f"{result.seconds:.1f}",
        str(result.answered),
        f"{1000 * result.server_cpu_s / max(1, result.answered):.1f}",
        f"{result.answered / result.seconds:.0f}",
        f"{np.percentile(ms, 50):.1f}" if ms.size else "-",
        f"{np.percentile(ms, 99):.1f}" if ms.size else "-",
        str(result.attempts_in_database),
        "none" if lost == 0 and unaccounted == 0 else f"{lost} lost, {unaccounted} unanswered",
        f"{result.refused} refused at the time limit, {errors} errors, {unfinished} unfinished",
    ]


def _paced_row(backend: str, result: RunResult) -> list[str]:
    row = _row(result)
    waits = sum(r.waits for r in result.results)
    return [
        backend,
        row[0],
        row[1],
        row[2],
        f"{result.answered / result.seconds:.1f}",
        row[5],
        row[6],
        row[7],
        row[8],
        f"{row[9]}, {waits} waits",
    ]


def paced(
    console: Console, tablet_counts: tuple[int, ...], pacing: Pacing, backends: tuple[str, ...]
) -> None:
    """Classroom pacing on each backend: p50/p99 from answer to reply, and acknowledged = stored."""
    from benchmarks.pg_cluster import ThrowawayPostgres

    table = Table(
        title=(
            f"paced tablets: think {pacing.answer_think_s[0]:g}-{pacing.answer_think_s[1]:g} s "
            "before each answer, "
            f"{pacing.help_think_s[0]:g}-{pacing.help_think_s[1]:g} s before each help input, "
            f"{pacing.stop_after_s:g} s per run"
        )
    )
    for column in (
        "database",
        "tablets",
        "run s",
        "attempts",
        "attempts/s",
        "p50 ms",
        "p99 ms",
        "in database",
        "lost",
        "other",
    ):
        table.add_column(column, justify="right")
    session_seconds = pacing.stop_after_s + 600.0  # no session ends during the run
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        for backend in backends:
            for n in tablet_counts:
                if backend == "sqlite":
                    result = run(
                        n,
                        session_seconds=session_seconds,
                        db_url=database_url(str(workdir / f"paced-{n}.db")),
                        workdir=workdir,
                        console=console,
                        pacing=pacing,
                    )
                    row = _paced_row("SQLite (WAL, synchronous=FULL)", result)
                else:
                    with ThrowawayPostgres() as pg:
                        result = run(
                            n,
                            session_seconds=session_seconds,
                            db_url=pg.url,
                            workdir=workdir,
                            console=console,
                            pacing=pacing,
                        )
                    row = _paced_row("PostgreSQL (own cluster)", result)
                table.add_row(*row)
                # each row as soon as it is measured, so a later failure keeps it
                console.print(
                    " | ".join(
                        f"{column.header} {cell}"
                        for column, cell in zip(table.columns, row, strict=True)
                    ),
                    highlight=False,
                )
    console.print(table)
    console.print(
        "one server process; latency is answer sent -> robot's reply received, on loopback; "
        "lost = acknowledged attempts missing from the database after the server stopped"
    )


def parse_options(argv: list[str]) -> dict[str, Any]:
    """Options after ``python -m benchmarks web_load`` (see ``--help``)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks web_load")
    parser.add_argument(
        "--paced", action="store_true", help="classroom pacing (think time) instead of saturation"
    )
    parser.add_argument("--tablets", type=int, nargs="+", default=None)
    parser.add_argument(
        "--think-scale",
        type=float,
        default=1.0,
        help="multiply the think times (20-60 s, help 2-6 s) by this for a shorter run, e.g. 0.1",
    )
    parser.add_argument(
        "--run-seconds",
        type=float,
        default=None,
        help="how long paced tablets keep answering (default 120)",
    )
    parser.add_argument(
        "--backends", nargs="+", default=["sqlite", "postgresql"], choices=["sqlite", "postgresql"]
    )
    parser.add_argument(
        "--session-seconds", type=float, default=None, help="saturated runs: session length"
    )
    parser.add_argument(
        "--db",
        default=None,
        help="saturated runs: database URL (default: a SQLite file in a temporary folder)",
    )
    args = parser.parse_args(argv)
    return {
        "session_seconds": args.session_seconds,
        "db": args.db,
        "paced_run": args.paced,
        "tablets": tuple(args.tablets) if args.tablets else None,
        "think_scale": args.think_scale,
        "run_seconds": args.run_seconds,
        "backends": tuple(args.backends),
    }


def main(
    quick: bool = False, console: Console | None = None, argv: list[str] | None = None
) -> None:
    """``python -m benchmarks web_load [--paced] [--tablets N ...] [--think-scale S] ...``"""
    benchmark(quick=quick, console=console or Console(), **parse_options(argv or []))


def benchmark(
    *,
    quick: bool,
    console: Console,
    tablet_counts: tuple[int, ...] = (50, 200),
    session_seconds: float | None = None,
    db: str | None = None,
    paced_run: bool = False,
    tablets: tuple[int, ...] | None = None,
    think_scale: float = 1.0,
    run_seconds: float | None = None,
    backends: tuple[str, ...] = ("sqlite", "postgresql"),
) -> None:
    model = build_model(load_params("paper"))
    solve_cached(model, time_limit=SOLVER_TIME_LIMIT)  # the server then loads it from the cache
    if paced_run:
        scale = think_scale if not quick else min(think_scale, 0.1)
        length = run_seconds or (20.0 if quick else 120.0)
        pacing = Pacing(stop_after_s=length).scaled(scale)
        paced(console, tablets or ((20, 100) if quick else (200, 1000)), pacing, backends)
        return
    tablet_counts = tablets or tablet_counts
    seconds = session_seconds if session_seconds is not None else (5.0 if quick else 20.0)
    table = Table(
        title=f"web server under load: whole sessions of {seconds:g} s, answers as fast as "
        "replies come"
    )
    for column in (
        "tablets",
        "run s",
        "attempts",
        "server CPU ms/attempt",
        "attempts/s",
        "p50 ms",
        "p99 ms",
        "in database",
        "lost",
        "other",
    ):
        table.add_column(column, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        for n in tablet_counts:
            url = database_url(db) if db else database_url(str(workdir / f"load-{n}.db"))
            result = run(n, session_seconds=seconds, db_url=url, workdir=workdir, console=console)
            table.add_row(*_row(result))
    backend = (
        "PostgreSQL" if db and db.startswith("postgresql") else "SQLite (WAL, synchronous=FULL)"
    )
    console.print(table)
    console.print(
        f"database: {backend}; one server process; latency is answer sent -> robot's reply "
        "received, on loopback"
    )


if __name__ == "__main__":
    main(argv=sys.argv[1:])
