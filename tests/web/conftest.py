"""Fixtures for the web tests: apps on SQLite or PostgreSQL, a policy tests can steer, and
live servers (in a thread, or as a real ``atpomdp serve`` process that a test may kill).

PostgreSQL is found at $ATPOMDP_TEST_POSTGRES_URL (default: the local server's ``test``
database, used only to create and drop this run's own database, as the storage tests do). If
it cannot be reached the PostgreSQL tests fail; they are never skipped.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from sqlalchemy import Engine

from atpomdp.domain.params import ATPOMDPParams
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy, Policy
from atpomdp.runtime import Runtime, database_url
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.session import Clock, SessionSettings, SystemClock, TutorEngine
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.app import create_app
from atpomdp.web.hub import capability_token
from atpomdp.web.serving import WebSocketProtocol
from atpomdp.web.settings import Settings

BACKENDS = ["sqlite", "postgresql"]
SECRET = "web-tests-secret-key-0123456789abcdef"
#: The solver time limit of the run's shared policy (tests/conftest.py solves it with this).
SOLVER_TIME_LIMIT = 3.0
REPO_ROOT = Path(__file__).resolve().parents[2]
SCREENSHOTS = REPO_ROOT / "artifacts" / "screenshots"


# --- databases ----------------------------------------------------------------------------


@pytest.fixture
def postgresql_db_url(postgresql_url: str) -> str:
    """An empty PostgreSQL schema of this test's own (see the top-level conftest)."""
    return postgresql_url


@pytest.fixture
def sqlite_db_url(tmp_path: Path) -> str:
    return default_sqlite_url(tmp_path / "tutor.db")


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest) -> str:
    """An empty database, once per backend."""
    return request.getfixturevalue(f"{request.param}_db_url")


# --- a policy a test can steer ------------------------------------------------------------


class ScriptedPolicy:
    """The solved policy, except that a test may queue the help actions of the next decisions.

    Test-only: the app is built with this policy through ``create_app(runtime=...)``; nothing
    in the server lets a client choose actions.
    """

    def __init__(self, policy: Policy) -> None:
        self._policy = policy
        self.queued: deque[HelpAction] = deque()
        self.lock = threading.Lock()

    def force(self, *actions: HelpAction) -> None:
        with self.lock:
            self.queued.extend(actions)

    def action(self, belief: np.ndarray) -> int:
        return int(np.argmax(self.action_values(belief)))

    def value(self, belief: np.ndarray) -> float:
        return self._policy.value(belief)

    def action_values(self, belief: np.ndarray) -> np.ndarray:
        values = np.array(self._policy.action_values(belief), dtype=float)
        with self.lock:
            forced = self.queued.popleft() if self.queued else None
        if forced is not None:
            values[int(forced)] = values.max() + 1.0
        return values


# --- apps -----------------------------------------------------------------------------------


@dataclass
class Rig:
    """An app with the objects a test reaches into."""

    app: FastAPI
    runtime: Runtime
    settings: Settings
    policy: ScriptedPolicy
    db_url: str

    @property
    def store(self) -> SqlStore:
        return self.runtime.store

    def add_student(self, student_id: str, join_code: str | None = None, **fields: Any) -> str:
        """Register a student; returns their tablet token."""
        self.store.add_student(StudentRecord(student_id=student_id, join_code=join_code, **fields))
        return capability_token(SECRET, "tablet", student_id)


def make_settings(db_url: str, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "db": db_url,
        "secret_key": SECRET,
        "solver_time_limit": SOLVER_TIME_LIMIT,
        "time_check_seconds": 0.05,
        "caption_ms_per_char": 0.0,
        "caption_min_ms": 0,
    }
    values.update(overrides)
    return Settings(**values)


@pytest.fixture
def make_rig(
    paper_params: ATPOMDPParams, paper_model: TabularPOMDP, paper_policy: AlphaVectorPolicy
) -> Iterator[Callable[..., Rig]]:
    """Builds apps on a database URL; ``clock`` and ``session_minutes`` shape the engine."""
    engines: list[Engine] = []

    def build(
        db_url: str, *, clock: Clock | None = None, session_minutes: float = 15.0, **settings: Any
    ) -> Rig:
        sql = make_engine(database_url(db_url))
        engines.append(sql)
        upgrade(sql)
        store = SqlStore(sql)
        policy = ScriptedPolicy(LookaheadPolicy(paper_model, paper_policy))
        engine = TutorEngine(
            params=paper_params,
            model=paper_model,
            policy=policy,
            store=store,
            settings=SessionSettings(session_minutes=session_minutes),
            clock=clock or SystemClock(),
        )
        runtime = Runtime(paper_params, paper_model, paper_policy, store, engine)
        chosen = make_settings(db_url, session_minutes=session_minutes, **settings)
        return Rig(create_app(chosen, runtime), runtime, chosen, policy, db_url)

    yield build
    for sql in engines:
        sql.dispose()


# --- live servers ---------------------------------------------------------------------------


class ThreadServer:
    """Uvicorn serving an app on a loopback port (a free one by default), in a background thread.

    ``send_buffer_bytes`` sets the kernel's send buffer of the connections it accepts (they
    inherit the listening socket's): a small one makes replies back up after a few kilobytes
    instead of megabytes, so a test of a client that stops reading needs not flood for long.
    ``ws_ping_interval_s`` is the keepalive's interval and timeout; ``None`` turns it off, so
    that only the app closes a socket. It runs the server's own websocket protocol.
    """

    def __init__(
        self,
        app: FastAPI,
        port: int = 0,
        send_buffer_bytes: int | None = None,
        ws_ping_interval_s: float | None = 20.0,
    ) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if send_buffer_bytes is not None:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, send_buffer_bytes)
        self.socket.bind(("127.0.0.1", port))
        self.port = self.socket.getsockname()[1]
        config = uvicorn.Config(
            app,
            log_level="warning",
            ws=WebSocketProtocol,
            ws_max_size=1 << 16,
            ws_ping_interval=ws_ping_interval_s,
            ws_ping_timeout=ws_ping_interval_s,
            lifespan="on",
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.socket]}, daemon=True
        )

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def __enter__(self) -> Self:
        self.thread.start()
        deadline = time.monotonic() + 15
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start within 15 s")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=15)
        self.socket.close()


@pytest.fixture
def thread_server() -> type[ThreadServer]:
    """``with thread_server(app) as server:`` serves ``app`` on ``server.url``/``server.ws_url``."""
    return ThreadServer


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class ServeProcess:
    """``atpomdp serve`` as a separate process on a free loopback port (a test may SIGKILL it)."""

    def __init__(self, db_url: str, log_path: Path, *, port: int | None = None, **env: str) -> None:
        self.db_url = db_url
        self.port = port or free_port()
        self.log_path = log_path
        self.env = {
            **os.environ,
            "ATPOMDP_SECRET_KEY": SECRET,
            "ATPOMDP_TIME_CHECK_SECONDS": "0.05",
            **env,
        }
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 60.0) -> ServeProcess:
        command = [
            sys.executable,
            "-m",
            "atpomdp.cli.main",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--db",
            self.db_url,
            "--time-limit",
            str(SOLVER_TIME_LIMIT),
        ]
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(command, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(
                    "atpomdp serve exited with "
                    f"{self.process.returncode}:\n{self.log_path.read_text()}"
                )
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.kill()
        raise RuntimeError(
            f"atpomdp serve did not answer within {timeout_s} s:\n{self.log_path.read_text()}"
        )

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs, as in a crash or a power cut."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture
def serve_process(
    tmp_path: Path, paper_policy: AlphaVectorPolicy
) -> Iterator[Callable[..., ServeProcess]]:
    """Makes ``atpomdp serve`` processes (the run's policy is in the cache, so they start fast)."""
    made: list[ServeProcess] = []

    def make(db_url: str, **env: str) -> ServeProcess:
        process = ServeProcess(db_url, tmp_path / f"serve-{len(made)}.log", **env)
        made.append(process)
        return process

    yield make
    for process in made:
        process.stop()
