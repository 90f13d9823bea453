"""``atpomdp serve`` as its own process on a free loopback port, for the benchmarks that drive
the web app from outside (tablets, robots): started, waited for until ``/healthz`` answers,
and stopped however the benchmark ends."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

#: How long the server may take to answer ``/healthz`` (it loads or solves the paper's policy).
START_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass(frozen=True)
class ServedApp:
    """A running server: its process and where it listens."""

    process: subprocess.Popen[bytes]
    port: int

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@contextmanager
def served(
    db_url: str,
    log_path: Path,
    *,
    secret: str,
    solver_time_limit: float,
    env: dict[str, str] | None = None,
    preexec_fn: Callable[[], None] | None = None,
) -> Iterator[ServedApp]:
    """Serve ``db_url`` until the block ends; the server's output goes to ``log_path``, whose
    tail is in the error if the server exits before it answers."""
    port = free_port()
    command = [
        sys.executable,
        "-m",
        "atpomdp.cli.main",
        "serve",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--db",
        db_url,
        "--time-limit",
        str(solver_time_limit),
    ]
    with log_path.open("wb") as log:
        process = subprocess.Popen(  # noqa: PLW1509 (preexec_fn only sets limits)
            command,
            env={**os.environ, "ATPOMDP_SECRET_KEY": secret, **(env or {})},
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=preexec_fn,
        )
        try:
            _wait_until_healthy(process, port, log_path)
            yield ServedApp(process, port)
        finally:
            process.terminate()
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _wait_until_healthy(process: subprocess.Popen[bytes], port: int, log_path: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        if process.poll() is not None:
            tail = log_path.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"The server exited before it answered:\n{tail}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"The server did not answer within {START_TIMEOUT_S:.0f} s.")
        time.sleep(0.1)
