"""The ROS 2 bridge on the real middleware: the tutor's server (uvicorn on a loopback port),
``atpomdp robot ros2`` as its own process, and a separate ROS 2 process playing the robot
(tests/web/ros/ros2_robot.py). A child's session is driven over the tablet websocket.

DDS traffic stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in a ROS domain and
topic namespace of the test's own, so parallel runs do not hear each other.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import EventType
from atpomdp.web.hub import capability_token
from tests.web.ros.conftest import LineReader, Tablet, wait_until

Rig = Any
ROBOT_SCRIPT = Path(__file__).with_name("ros2_robot.py")
SPEAK_S = 0.15


def ros_env() -> dict[str, str]:
    return {
        **os.environ,
        "ROS_DOMAIN_ID": str(random.Random().randint(1, 100)),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOCALHOST_ONLY": "1",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
    }


@pytest.fixture
def rig(make_rig, sqlite_db_url: str) -> Rig:
    return make_rig(sqlite_db_url, robot_speech_timeout_s=10.0)


def test_a_ros2_robot_says_every_utterance_in_order_and_the_tablet_waits_for_it(
    rig: Rig, thread_server: Any, processes: list[subprocess.Popen[str]], tmp_path: Path
) -> None:
    rig.add_student("kid")
    key = capability_token(rig.settings.secret(), "robot", "kid")
    namespace = f"/tutor_{random.Random().randrange(1 << 30)}"
    env = ros_env()
    with thread_server(rig.app) as server:
        hub = rig.app.state.hub

        def robot_status() -> str:
            return next(
                (info.robot for info in hub.live_sessions() if info.student_id == "kid"), "none"
            )

        def start_bridge() -> subprocess.Popen[str]:
            bridge = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "atpomdp.cli.main",
                    "robot",
                    "ros2",
                    "--server",
                    server.url,
                    "--key",
                    key,
                    "--namespace",
                    namespace,
                    "--robot-name",
                    "test-nao",
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=(tmp_path / "bridge.log").open("a"),
                text=True,
            )
            processes.append(bridge)
            return bridge

        robot = subprocess.Popen(
            [sys.executable, str(ROBOT_SCRIPT), namespace, str(SPEAK_S)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=(tmp_path / "robot.log").open("a"),
            text=True,
        )
        processes.append(robot)
        heard = LineReader(robot)
        tablet = Tablet(
            f"{server.ws_url}/ws/tablet/{capability_token(rig.settings.secret(), 'tablet', 'kid')}"
        )
        tablet.next("update")
        bridge = start_bridge()
        wait_until(lambda: robot_status() == "attached", 30, "the bridge attached")
        heard.wait_for(
            lambda lines: lines.count("READY") == 1, 30, "the robot matched the bridge's topics"
        )

        awaited: list[dict[str, Any]] = []  # the tablet's updates said by the physical robot

        def say_and_wait(update: dict[str, Any]) -> None:
            """The tablet may not answer until the robot has said the whole update."""
            assert update["robot_speaks"] is True
            awaited.append(update)
            tablet.answer_wrong(update)
            assert tablet.next("error")["code"] == "robot_speaking"
            sent = time.monotonic()
            done = tablet.next("robot_done")
            assert done == {"type": "robot_done", "seq": update["seq"], "reason": "spoken"}
            assert time.monotonic() - sent >= (len(update["utterances"]) - 1) * SPEAK_S

        rig.policy.force(HelpAction.HINT, HelpAction.THINK_ALOUD)
        tablet.send({"type": "start"})
        update = tablet.next("update")
        say_and_wait(update)
        tablet.answer_wrong(update)
        update = tablet.next("update")
        say_and_wait(update)
        assert update["kind"] == "wrong"

        bridge.kill()  # mid-session: the session goes on with the on-screen robot
        bridge.wait(timeout=10)
        wait_until(lambda: robot_status() == "none", 10, "the server noticed the bridge went")
        tablet.answer_wrong(update)
        update = tablet.next("update")
        assert update["robot_speaks"] is False
        heard_before_restart = len(heard.utterances())

        start_bridge()
        wait_until(lambda: robot_status() == "attached", 30, "the restarted bridge attached")
        heard.wait_for(
            lambda lines: lines.count("READY") == 2, 30, "the robot matched the new bridge"
        )
        rig.policy.force(HelpAction.WORKED_EXAMPLE)
        tablet.answer_wrong(update)  # the problem's last attempt: the next problem comes
        update = tablet.next("update")
        if update["robot_speaks"]:
            say_and_wait(update)
        tablet.answer_wrong(update)
        update = tablet.next("update")
        say_and_wait(update)
        tablet.socket.close()

    said = [u["id"] for u in heard.utterances()]
    expected = [u["id"] for update in awaited for u in update["utterances"]]
    assert said == expected  # every utterance, in order, none of those said on screen
    assert heard_before_restart == sum(len(u["utterances"]) for u in awaited[:2])
    texts = {u["id"]: u["text"] for update in awaited for u in update["utterances"]}
    assert all(u["text"] == texts[u["id"]] and u["kind"] for u in heard.utterances())
    kinds = [
        event.type for event in rig.store.events("kid") if event.type.name.startswith("ROBOT_")
    ]
    assert kinds[:3] == [
        EventType.ROBOT_ATTACHED,
        EventType.ROBOT_DETACHED,
        EventType.ROBOT_ATTACHED,
    ]
