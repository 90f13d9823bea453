"""The original ROS 1 graph on the real middleware: a rosmaster started by the test (Debian's
python3-rosmaster), ``atpomdp robot ros1`` as its own process, and a ROS 1 node playing the
original robot controller (tests/web/ros/ros1_controller.py, with its own genpy classes and the
DONE handshakes). A whole session is driven over the tablet websocket: problems, each help
action, a tic-tac-toe break, and the session's end."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.web.hub import capability_token
from tests.web.conftest import free_port
from tests.web.ros.conftest import LineReader, Tablet, wait_until

Rig = Any
CONTROLLER = Path(__file__).with_name("ros1_controller.py")
SYSTEM_PYTHON = "/usr/bin/python3"
# The original definitions, field by field (type, name), in order.
TABLET_FIELDS = [
    ("string", "msgType"),
    ("int64", "questionNumOrPart"),
    ("string", "questionType"),
    ("string", "robotSpeech"),
    ("string", "otherInfo"),
]
CONTROL_FIELDS = [
    ("string", "nextStep"),
    ("int64", "questionNum"),
    ("int64", "questionLevel"),
    ("string", "questionType"),
    ("string", "robotSpeech"),
    ("string", "otherInfo"),
]


def ros1_md5(fields: list[tuple[str, str]]) -> str:
    """ROS 1's MD5 of a message of primitive fields: of its "type name" lines, joined by
    newlines."""
    return hashlib.md5("\n".join(f"{kind} {name}" for kind, name in fields).encode()).hexdigest()


class ManualClock:
    """The server's clock, moved on by the test to end the session."""

    def __init__(self) -> None:
        self.offset_ms = 0

    def now_ms(self) -> int:
        return time.time_ns() // 1_000_000 + self.offset_ms


def test_the_adapters_messages_have_the_original_md5_sums() -> None:
    script = (
        "import genpy.dynamic, json, sys; sys.path.insert(0, sys.argv[1]); import ros1_node; "
        "print(json.dumps({n: c._md5sum for n, c in ros1_node.message_classes().items()}))"
    )
    import atpomdp.robot

    here = Path(atpomdp.robot.__file__).parent
    out = subprocess.run(
        [SYSTEM_PYTHON, "-c", script, str(here)], capture_output=True, text=True, check=True
    )
    md5 = json.loads(out.stdout)
    assert md5 == {"TabletMsg": ros1_md5(TABLET_FIELDS), "ControlMsg": ros1_md5(CONTROL_FIELDS)}
    assert [
        line.split()
        for line in (here / "nao_tutoring_behaviors/msg/TabletMsg.msg").read_text().splitlines()
    ] == [list(f) for f in TABLET_FIELDS]


def test_a_whole_session_over_the_original_ros1_graph(
    make_rig,
    sqlite_db_url: str,
    thread_server: Any,
    processes: list[subprocess.Popen[str]],
    tmp_path: Path,
) -> None:
    clock = ManualClock()
    rig = make_rig(sqlite_db_url, clock=clock, robot_speech_timeout_s=20.0)
    rig.add_student("kid", difficulty_group="easy")
    port = free_port()
    env = {
        **os.environ,
        "ROS_MASTER_URI": f"http://127.0.0.1:{port}",
        "ROS_HOSTNAME": "127.0.0.1",
        "ROS_LOG_DIR": str(tmp_path / "roslog"),
        "ROS_HOME": str(tmp_path / "roshome"),
    }
    master = subprocess.Popen(
        ["rosmaster", "--core", "-p", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=(tmp_path / "master.log").open("w"),
        text=True,
    )
    processes.append(master)
    controller = subprocess.Popen(
        [SYSTEM_PYTHON, str(CONTROLLER), "0.02"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=(tmp_path / "controller.log").open("w"),
        text=True,
    )
    processes.append(controller)
    heard = LineReader(controller)
    with thread_server(rig.app) as server:
        hub = rig.app.state.hub
        key = capability_token(rig.settings.secret(), "robot", "kid")
        adapter = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "atpomdp.cli.main",
                "robot",
                "ros1",
                "--server",
                server.url,
                "--key",
                key,
                "--system-python",
                SYSTEM_PYTHON,
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=(tmp_path / "adapter.log").open("w"),
            text=True,
        )
        processes.append(adapter)
        heard.wait_for(
            lambda lines: "READY" in lines, 40, "the controller connected to the adapter's topics"
        )
        wait_until(
            lambda: any(i.robot == "attached" for i in hub.live_sessions()),
            30,
            "the adapter attached",
        )
        tablet = Tablet(
            f"{server.ws_url}/ws/tablet/{capability_token(rig.settings.secret(), 'tablet', 'kid')}"
        )
        tablet.next("update")

        def step(message: dict[str, Any]) -> dict[str, Any]:
            """Send an input; the reply is said by the robot (through the DONE handshakes)."""
            tablet.send(
                {**message, "position": update["position"]}
                if "type" in message and message["type"] != "start"
                else message
            )
            reply = tablet.next("update", "error")
            assert reply["type"] == "update", reply
            if reply["utterances"]:
                assert reply["robot_speaks"] is True
                assert tablet.next("robot_done", timeout_s=30) == {
                    "type": "robot_done",
                    "seq": reply["seq"],
                    "reason": "spoken",
                }
            return reply

        def answer(right: bool) -> dict[str, Any]:
            problem = update["view"]["problem"]
            quotient, remainder = divmod(problem["dividend"], problem["divisor"])
            text = (
                (f"{quotient} R {remainder}" if remainder else str(quotient))
                if right
                else str(quotient + 1)
            )
            return step({"type": "answer", "text": text, "seconds": 0.1})

        update = step({"type": "start"})
        rig.policy.force(HelpAction.HINT, HelpAction.THINK_ALOUD)
        update = answer(right=False)
        update = answer(right=False)
        update = answer(right=False)  # the third attempt: on to the next problem
        rig.policy.force(HelpAction.WORKED_EXAMPLE)
        update = answer(right=False)
        update = answer(right=True)
        rig.policy.force(HelpAction.NO_ACTION)
        update = answer(right=False)
        update = answer(right=True)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL)
        update = answer(right=False)
        example = update["view"]["help"]["view"]["example"]
        values = {
            box.box_id: box.value
            for box in long_division_layout(example["dividend"], example["divisor"]).boxes
        }
        while update["view"]["phase"] == "help":
            update = step(
                {
                    "type": "help",
                    "value": str(values[update["view"]["help"]["view"]["current_box"]]),
                }
            )
        update = answer(right=True)
        rig.policy.force(HelpAction.BREAK)
        update = answer(right=False)
        while update["view"]["phase"] == "help":
            update = step(
                {"type": "help", "value": str(update["view"]["help"]["view"]["legal_moves"][0])}
            )
        clock.offset_ms = 60 * 60 * 1000  # the session's time is up: it ends with a goodbye
        ended = tablet.next("update", timeout_s=20)
        assert ended["event"] == "ended" and ended["robot_speaks"] is True
        heard.wait_for(
            lambda lines: any('"END"' in line for line in lines),
            20,
            "the goodbye reached the controller",
        )
        tablet.socket.close()

    messages = [json.loads(line) for line in heard.lines if line.startswith("{")]
    assert messages[0] == {
        "md5": {"TabletMsg": ros1_md5(TABLET_FIELDS), "ControlMsg": ros1_md5(CONTROL_FIELDS)}
    }
    steps = [
        (m["topic"], m["fields"].get("msgType") or m["fields"].get("nextStep"))
        for m in messages[1:]
    ]
    names = [name for _, name in steps]
    assert steps[:2] == [("tablet_msg", "START"), ("model_decision_msg", "QUESTION-FIRST")]
    assert names[2:6] == ["IA", "SHOWHINT", "IA", "THINKALOUD"]
    for expected in [
        "QUESTION-NEXT",
        "SHOWING-QUESTION",
        "SHOWEXAMPLE",
        "EXAMPLE",
        "CA",
        "QUESTION-REPEAT",
        "SHOWSTRUCTURE",
        "TUTORIAL",
        "TUTORIAL-DONE",
        "TICTACTOE",
    ]:
        assert expected in names, expected
    assert ("tablet_inactivity_msg", "TICTACTOE") in steps
    assert any(re.fullmatch(r"TICTACTOE-(WIN|LOSS|DRAW)", name) for name in names)
    assert steps[-1] == ("tablet_msg", "END")
    assert (
        names.index("SHOWEXAMPLE")
        < names.index("EXAMPLE")
        < names.index("SHOWSTRUCTURE")
        < names.index("TUTORIAL-DONE")
        < names.index("TICTACTOE")
    )
    start = messages[1]["fields"]
    assert start["questionType"] == "1" and start["robotSpeech"]
    ids = [
        i
        for m in messages[1:]
        for i in json.loads(m["fields"]["otherInfo"] or "{}").get("utterance_ids", [])
    ]
    assert len(ids) == len(set(ids))  # every utterance went out once
