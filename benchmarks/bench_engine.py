"""The tutoring engine's time per attempt, in process, POMDP step included.

Children answer attempts as fast as the engine replies (in-memory store, manual clock), each
for :data:`ATTEMPTS_PER_CHILD` attempts (about a five-session study's worth), so the figure is
the engine's own cost: answer parsing, speed classification, belief update, decision (one-step
lookahead), help activity set-up, event logging and the state snapshot. A run with the SQLite
store shows the cost of a durable commit beside it.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from atpomdp.domain import build_model, load_params
from atpomdp.domain.solved import solve_cached
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.session import ManualClock, SessionSettings, TutorEngine
from atpomdp.tutoring.store import InMemoryStore, StudentRecord

ATTEMPTS_PER_CHILD = 150


def attempts(engine: TutorEngine, student: str, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    times: list[int] = []
    session = None
    while len(times) < n:
        if len(times) % ATTEMPTS_PER_CHILD == 0 and (session is None or session.phase == "answer"):
            child = f"{student}-{len(times) // ATTEMPTS_PER_CHILD}"
            engine.store.add_student(StudentRecord(child, pretest_level=int(rng.integers(0, 4))))
            session = engine.open_session(child)
        if session.phase == "ended":
            session = engine.open_session(session.student.student_id)
        if session.phase == "help":
            view = session.view()["help"]["view"]
            session.submit_help_input(str(view["legal_moves"][0]) if "legal_moves" in view else "0")
            continue
        text = session.problem.answer_text if rng.random() < 0.45 else "1"
        engine.clock.advance(20.0)  # type: ignore[attr-defined]
        t0 = time.perf_counter_ns()
        session.submit_answer(text, float(rng.uniform(10, 60)))
        times.append(time.perf_counter_ns() - t0)
    return np.array(times) / 1e6


def main(quick: bool = False, console: Console | None = None) -> None:
    console = console or Console()
    params = load_params("paper")
    model = build_model(params)
    policy, _ = solve_cached(model, time_limit=5.0)
    n = 300 if quick else 3000
    table = Table(title="engine: milliseconds per attempt (POMDP step included)")
    for column in ("store", "attempts", "median ms", "p90 ms", "p99 ms"):
        table.add_column(column, justify="right")
    settings = SessionSettings(session_minutes=15)
    memory = TutorEngine(
        params=params,
        model=model,
        policy=policy,
        store=InMemoryStore(),
        settings=settings,
        clock=ManualClock(0),
    )
    rows = [("in memory", attempts(memory, "bench", n))]
    with tempfile.TemporaryDirectory() as tmp:
        sql = make_engine(default_sqlite_url(Path(tmp) / "bench.db"))
        upgrade(sql)
        durable = TutorEngine(
            params=params,
            model=model,
            policy=policy,
            store=SqlStore(sql),
            settings=settings,
            clock=ManualClock(0),
        )
        rows.append(
            ("SQLite (WAL, synchronous=FULL)", attempts(durable, "bench", max(100, n // 10)))
        )
        sql.dispose()
    for name, ms in rows:
        table.add_row(
            name,
            str(len(ms)),
            f"{np.median(ms):.3f}",
            f"{np.percentile(ms, 90):.3f}",
            f"{np.percentile(ms, 99):.3f}",
        )
    console.print(table)
