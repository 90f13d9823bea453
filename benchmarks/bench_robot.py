"""A physical robot's cost: latency from the tutor's decision to a ROS 2 subscriber, and the
round trip of an input whose reply the tablet must wait for the robot to say.

``atpomdp serve`` runs as its own process on a loopback port (SQLite, the paper's model). One
tablet drives a session over its websocket; after each reply it waits for ``robot_done`` (the
robot reported every line said) before the next input. Two robots, one after the other, in
the same run:

- **direct** (the baseline): a websocket client of the robot channel in this process that
  reports each utterance said as soon as it hears it;
- **ROS 2**: ``atpomdp robot ros2`` as its own process, and a ROS 2 node in this process
  subscribed to ``NS/utterance`` that publishes ``NS/speech_done`` at once.

Latency is from the ``say``'s ``timestamp_ms`` (the server's clock when it sent the reply,
right after the engine's decision was committed) to the robot hearing the utterance (the
bridge hands a ``say``'s utterances over one at a time, so a later one also waits for the
earlier ones' ``speech_done``); the round
trip is from the tablet's input to its ``robot_done``. Both robots "speak" in zero time, so
the difference is what the robot path costs.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from rich.console import Console
from rich.table import Table

from atpomdp.domain import build_model, load_params
from atpomdp.domain.solved import solve_cached
from atpomdp.runtime import database_url
from atpomdp.storage import SqlStore, make_engine, upgrade
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.hub import capability_token
from benchmarks.bench_web_load import _answer_text, _help_value
from benchmarks.serving import served

SECRET = "robot-benchmark-secret-0123456789"
SOLVER_TIME_LIMIT = 3.0

Robot = Callable[
    [str, list[float]], Awaitable[Callable[[], None]]
]  # (robot key, latencies) -> stop


async def drive_tablet(url: str, inputs: int) -> list[float]:
    """A session's first ``inputs`` inputs; the seconds from each input to its robot_done."""
    trips: list[float] = []
    rng = random.Random(7)
    async with websockets.connect(url) as tablet:

        async def next_of(*types: str) -> dict[str, Any]:
            while True:
                message = json.loads(await asyncio.wait_for(tablet.recv(), 30))
                if message["type"] in types:
                    return message

        await next_of("update")
        sent = time.perf_counter()
        await tablet.send(json.dumps({"type": "start"}))
        update = await next_of("update")
        while len(trips) < inputs:
            if update["utterances"]:
                if not update.get("robot_speaks"):
                    raise RuntimeError("the robot is not attached: the tablet did not wait for it")
                done = await next_of("robot_done")
                if done["reason"] != "spoken":
                    raise RuntimeError(f"the robot did not report speaking: {done}")
                trips.append(time.perf_counter() - sent)
            view = update["view"]
            if view is None or view["phase"] == "ended":
                break
            sent = time.perf_counter()
            if view["phase"] == "help":
                await tablet.send(
                    json.dumps(
                        {
                            "type": "help",
                            "value": _help_value(view["help"]),
                            "position": update["position"],
                        }
                    )
                )
            else:
                text = _answer_text(view["problem"], right=rng.random() < 0.5)
                await tablet.send(
                    json.dumps(
                        {
                            "type": "answer",
                            "text": text,
                            "seconds": 0.0,
                            "position": update["position"],
                        }
                    )
                )
            update = await next_of("update")
    return trips


async def direct_robot(url: str, latencies: list[float]) -> Callable[[], None]:
    """The baseline robot: the channel itself, reporting each utterance said when heard."""
    ready = asyncio.Event()

    async def follow() -> None:
        async with websockets.connect(url) as socket:
            await socket.send(json.dumps({"type": "attach", "robot": "direct"}))
            async for frame in socket:
                message = json.loads(frame)
                if message["type"] == "attached":
                    ready.set()
                if message["type"] == "say":
                    for utterance in message["utterances"]:
                        latencies.append(time.time() - message["timestamp_ms"] / 1000.0)
                        await socket.send(
                            json.dumps({"type": "speech_done", "utterance_id": utterance["id"]})
                        )

    task = asyncio.ensure_future(follow())
    await asyncio.wait_for(ready.wait(), 30)
    return task.cancel


def ros2_robot(server: str, key: str, workdir: Path) -> Robot:
    async def start(_: str, latencies: list[float]) -> Callable[[], None]:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        namespace = f"/bench_{random.Random().randrange(1 << 30)}"
        context = rclpy.Context()
        rclpy.init(context=context)
        node = rclpy.create_node("bench_robot", context=context)
        done = node.create_publisher(String, f"{namespace}/speech_done", 50)

        def heard(message: String) -> None:
            utterance = json.loads(message.data)
            latencies.append(time.time() - utterance["timestamp_ms"] / 1000.0)
            done.publish(String(data=utterance["id"]))

        node.create_subscription(String, f"{namespace}/utterance", heard, 50)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.05)

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        bridge = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "atpomdp.cli.main",
                "robot",
                "ros2",
                "--server",
                server,
                "--key",
                key,
                "--namespace",
                namespace,
            ],
            env=os.environ,
            stdout=subprocess.DEVNULL,
            stderr=(workdir / "bridge.log").open("w"),
        )
        deadline = time.monotonic() + 60
        while not (
            node.count_publishers(f"{namespace}/utterance") and done.get_subscription_count()
        ):
            if time.monotonic() > deadline or bridge.poll() is not None:
                raise RuntimeError("the ROS 2 bridge did not come up; see bridge.log")
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)  # the bridge attaches and its side of the match completes

        def close() -> None:
            bridge.kill()
            bridge.wait(timeout=10)
            stop.set()
            spinner.join(timeout=5)
            executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
            rclpy.shutdown(context=context)

        return close

    return start


def run_arm(
    server: str, port: int, student: str, robot: Robot, inputs: int
) -> tuple[list[float], list[float]]:
    latencies: list[float] = []
    key = capability_token(SECRET, "robot", student)

    async def arm() -> list[float]:
        stop = await robot(f"ws://127.0.0.1:{port}/robot/{key}", latencies)
        try:
            return await drive_tablet(
                f"ws://127.0.0.1:{port}/ws/tablet/{capability_token(SECRET, 'tablet', student)}",
                inputs,
            )
        finally:
            stop()

    return latencies, asyncio.run(arm())


def main(quick: bool = False, console: Console | None = None) -> None:
    console = console or Console()
    inputs = 10 if quick else 60
    solve_cached(build_model(load_params("paper")), time_limit=SOLVER_TIME_LIMIT)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random().randint(1, 100)))
    with tempfile.TemporaryDirectory(prefix="atpomdp-bench-robot-") as tmp:
        workdir = Path(tmp)
        db_url = database_url(str(workdir / "robot.db"))
        sql = make_engine(db_url)
        upgrade(sql)
        store = SqlStore(sql)
        for student in ("direct", "ros2"):
            store.add_student(StudentRecord(student, pretest_level=1, difficulty_group="easy"))
        sql.dispose()
        with served(
            db_url, workdir / "serve.log", secret=SECRET, solver_time_limit=SOLVER_TIME_LIMIT
        ) as app:
            results = {
                "direct websocket robot (baseline)": run_arm(
                    app.url, app.port, "direct", direct_robot, inputs
                ),
                "ROS 2 bridge + subscriber": run_arm(
                    app.url,
                    app.port,
                    "ros2",
                    ros2_robot(app.url, capability_token(SECRET, "robot", "ros2"), workdir),
                    inputs,
                ),
            }
    table = Table(title=f"robot path: {inputs} inputs of one session, zero speaking time, loopback")
    for column in (
        "robot",
        "utterances",
        "decision -> robot p50 (ms)",
        "p99 (ms)",
        "inputs",
        "input -> robot_done p50 (ms)",
        "p99 (ms)",
        "round trip vs baseline",
    ):
        table.add_column(column, justify="right" if column != "robot" else "left")
    baseline = float(np.median(next(iter(results.values()))[1]))
    for name, (latencies, trips) in results.items():
        lat, trip = 1000 * np.asarray(latencies), 1000 * np.asarray(trips)
        table.add_row(
            name,
            str(len(lat)),
            f"{np.percentile(lat, 50):.1f}",
            f"{np.percentile(lat, 99):.1f}",
            str(len(trip)),
            f"{np.percentile(trip, 50):.1f}",
            f"{np.percentile(trip, 99):.1f}",
            f"{np.median(trips) / baseline:.2f}x",
        )
    console.print(table)
