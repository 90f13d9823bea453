"""The robot channel: subscribers hear every utterance in the documented format, and only hear."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from starlette.websockets import WebSocketDisconnect

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.script import GESTURES
from atpomdp.web.hub import capability_token
from atpomdp.web.robot import (
    CLOSE_UNKNOWN_KEY,
    AttachedMessage,
    BadRobotMessage,
    DecisionMessage,
    ErrorMessage,
    GestureDone,
    HelloMessage,
    PongMessage,
    RobotAttach,
    RobotUtterance,
    SayMessage,
    SpeechDone,
    SpeechStarted,
    StateMessage,
    parse_robot_input,
    robot_message_adapter,
)

Rig = Any  # tests/web/conftest.py's Rig
PROTOCOL_DOC = Path(__file__).resolve().parents[2] / "docs" / "robot-protocol.md"


@pytest.fixture
def rig(make_rig, sqlite_db_url: str) -> Rig:
    return make_rig(sqlite_db_url)


@pytest.fixture
def client(rig: Rig):
    with TestClient(rig.app) as test_client:
        yield test_client


def robot_key(rig: Rig, student_id: str) -> str:
    return capability_token(rig.settings.secret(), "robot", student_id)


def tablet_token(rig: Rig, student_id: str) -> str:
    return capability_token(rig.settings.secret(), "tablet", student_id)


def received(ws: Any) -> dict[str, Any]:
    """The next robot message, checked against the protocol's models."""
    message = ws.receive_json()
    robot_message_adapter.validate_python(message)
    return message


def test_a_subscriber_hears_every_utterance_the_tablet_gets_in_order(
    rig: Rig, client: TestClient
) -> None:
    rig.add_student("s1", difficulty_group="hard")
    with (
        client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot,
        client.websocket_connect(f"/ws/tablet/{tablet_token(rig, 's1')}") as tablet,
    ):
        hello = received(robot)
        assert hello["type"] == "hello" and hello["session_active"] is False
        assert set(hello["gestures"]) == set(GESTURES)
        tablet.receive_json()

        tablet.send_json({"type": "start"})
        started = tablet.receive_json()
        say, state = received(robot), received(robot)
        assert say["type"] == "say" and say["event"] == "started" and say["seq"] == 1
        assert [(u["text"], u["gesture"]) for u in say["utterances"]] == [
            (u["text"], u["gesture"]) for u in started["utterances"]
        ]
        assert state == {
            "type": "state",
            "seq": 1,
            "phase": "answer",
            "session_number": 1,
            "attempt": 1,
            "help_action": None,
            "time_left_s": state["time_left_s"],
        }

        rig.policy.force(HelpAction.WORKED_EXAMPLE)
        problem = started["view"]["problem"]
        tablet.send_json(
            {
                "type": "answer",
                "text": str(problem["dividend"] // problem["divisor"] + 1),
                "seconds": 0.2,
                "position": started["position"],
            }
        )
        reply = tablet.receive_json()
        decision, say, state = received(robot), received(robot), received(robot)
    assert decision["type"] == "decision" and decision["seq"] == 2
    assert decision["action"] == "worked-example" and decision["value"] == max(
        decision["action_values"].values()
    )
    assert (
        abs(sum(decision["belief"]["knowledge"]) - 1.0) < 1e-9
        and 0 <= decision["belief"]["engaged"] <= 1
    )
    assert say["seq"] == state["seq"] == 2
    assert (say["event"], say["kind"], say["help_action"]) == ("reply", "wrong", "worked-example")
    assert [u["text"] for u in say["utterances"]] == [u["text"] for u in reply["utterances"]]
    assert [u["fills"] for u in say["utterances"]] == [u.get("fills") for u in reply["utterances"]]
    assert any(u["fills"] for u in say["utterances"])
    assert (state["attempt"], state["help_action"]) == (2, "worked-example")
    assert all(u["gesture"] in GESTURES | {None} for u in say["utterances"])


def test_the_robot_key_cannot_act_for_the_child(rig: Rig, client: TestClient) -> None:
    rig.add_student("s1")
    with client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot:
        received(robot)
        for frame, code in [
            ('{"type": "start"}', "read_only"),
            ('{"type": "answer", "text": "3", "seconds": 1, "position": "p"}', "read_only"),
            ('{"type": "help", "value": "3", "position": "p"}', "read_only"),
            ("hello", "bad_message"),
            ('{"type": "speech_done"}', "bad_message"),
            ('{"type": "speech_done", "utterance_id": "1.0", "extra": 1}', "bad_message"),
            ('{"type": "attach", "robot": ""}', "bad_message"),
            ('{"type": "dance"}', "bad_message"),
            ('{"type": "speech_done", "utterance_id": "1.0"}', "not_attached"),
            ("x" * 600, "too_large"),
        ]:
            robot.send_text(frame)
            error = received(robot)
            assert (error["type"], error["code"]) == ("error", code), frame
        robot.send_json({"type": "ping"})
        assert received(robot) == {"type": "pong"}
    assert rig.store.load_state("s1") is None
    assert rig.store.events("s1") == []


@pytest.mark.parametrize("key", ["bogus", "A" * 32])
def test_an_unknown_key_gets_an_error_and_close_4404(
    rig: Rig, client: TestClient, key: str
) -> None:
    with client.websocket_connect(f"/robot/{key}") as robot:
        assert received(robot)["code"] == "unknown_session"
        with pytest.raises(WebSocketDisconnect) as closed:
            robot.receive_json()
    assert closed.value.code == CLOSE_UNKNOWN_KEY


def test_a_tablet_token_is_not_a_robot_key(rig: Rig, client: TestClient) -> None:
    rig.add_student("s1")
    with client.websocket_connect(f"/robot/{tablet_token(rig, 's1')}") as robot:
        assert received(robot)["code"] == "unknown_session"


def test_the_robot_page_asks_for_a_join_code_and_opens_the_robot_for_it(
    rig: Rig, client: TestClient
) -> None:
    rig.add_student("s1", join_code="ROBOT7")
    form = client.get("/robot")
    assert form.status_code == 200 and 'action="/robot"' in form.text
    redirect = client.post("/robot", data={"code": "robot7"}, follow_redirects=False)
    assert redirect.status_code == 303
    assert redirect.headers["location"] == f"/robot?session={robot_key(rig, 's1')}"
    page = client.get(redirect.headers["location"])
    assert page.status_code == 200
    assert (
        f'data-robot-key="{robot_key(rig, "s1")}"' in page.text and "/static/robot.js" in page.text
    )
    assert client.post("/robot", data={"code": "NOPE"}).status_code == 404
    assert client.get("/robot", params={"session": "A" * 32}).status_code == 404


def test_the_protocol_document_describes_every_message_and_field() -> None:
    text = PROTOCOL_DOC.read_text()
    for model in (
        HelloMessage,
        SayMessage,
        StateMessage,
        DecisionMessage,
        AttachedMessage,
        ErrorMessage,
        PongMessage,
        RobotAttach,
        SpeechStarted,
        SpeechDone,
        GestureDone,
    ):
        type_field = model.model_fields["type"]
        kind = (
            type_field.default
            if isinstance(type_field.default, str)
            else type_field.annotation.__args__[0]
        )
        assert f"`{kind}`" in text or f'"type": "{kind}"' in text, kind
        for name in model.model_fields:
            assert re.search(rf"`({name}|utterances\[\]\.{name})`", text) or f'"{name}"' in text, (
                f"{kind}.{name}"
            )
    for name in RobotUtterance.model_fields:
        assert f"`utterances[].{name}`" in text, name
    for gesture in GESTURES:
        assert f'"{gesture}"' in text, gesture
    for action in HelpAction:
        assert f'"{action.label}"' in text, action.label
    assert str(CLOSE_UNKNOWN_KEY) in text
    for reason in ("spoken", "timeout", "detached", "superseded"):
        assert f'"{reason}"' in text, reason
    for code in (
        "unknown_session",
        "read_only",
        "bad_message",
        "too_large",
        "not_attached",
        "unknown_utterance",
    ):
        assert f'"{code}"' in text, code


# --- a physical robot: attach, speech reports, timeouts, detaching --------------------------


def tablet_next(ws: Any, *types: str) -> dict[str, Any]:
    """The next tablet message of one of ``types`` (pongs and others in between are skipped)."""
    while True:
        message = ws.receive_json()
        if message["type"] in types:
            return message


def robot_next(ws: Any, type_: str) -> dict[str, Any]:
    while True:
        message = received(ws)
        if message["type"] == type_:
            return message


def robot_events(
    rig: Rig, student_id: str, count: int = 0
) -> list[tuple[EventType, dict[str, Any]]]:
    """The robot events logged for the student, waiting (up to 5 s) until there are ``count``:
    a detach is logged by the server after the socket has closed."""
    deadline = time.monotonic() + 5.0
    while True:
        events = [
            (e.type, e.data)
            for e in rig.store.events(student_id)
            if e.type.name.startswith("ROBOT_")
        ]
        if len(events) >= count or time.monotonic() > deadline:
            return events
        time.sleep(0.02)


def wrong_answer(update: dict[str, Any]) -> str:
    problem = update["view"]["problem"]
    return str(problem["dividend"] // problem["divisor"] + 1)


def test_the_tablet_waits_for_an_attached_robot_to_say_everything(
    rig: Rig, client: TestClient
) -> None:
    rig.add_student("s1")
    with (
        client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot,
        client.websocket_connect(f"/ws/tablet/{tablet_token(rig, 's1')}") as tablet,
    ):
        received(robot)
        tablet_next(tablet, "update")
        robot.send_json({"type": "attach", "robot": "nao-1"})
        assert robot_next(robot, "attached") == {
            "type": "attached",
            "robot": "nao-1",
            "timeout_s": rig.settings.robot_speech_timeout_s,
        }

        tablet.send_json({"type": "start"})
        started = tablet_next(tablet, "update")
        say = robot_next(robot, "say")
        ids = [u["id"] for u in say["utterances"]]
        assert started["robot_speaks"] is True and say["awaited"] is True
        assert (
            ids == [u["id"] for u in started["utterances"]] == [f"1.{i}" for i in range(len(ids))]
        )

        answer = {
            "type": "answer",
            "text": wrong_answer(started),
            "seconds": 0.1,
            "position": started["position"],
        }
        tablet.send_json(answer)
        assert tablet_next(tablet, "error")["code"] == "robot_speaking"
        robot.send_json({"type": "speech_done", "utterance_id": "99.0"})
        assert robot_next(robot, "error")["code"] == "unknown_utterance"
        for utterance_id in ids[:-1]:
            robot.send_json({"type": "speech_started", "utterance_id": utterance_id})
            robot.send_json({"type": "speech_done", "utterance_id": utterance_id})
        tablet.send_json(answer)  # the last utterance is not said yet
        assert tablet_next(tablet, "error")["code"] == "robot_speaking"
        robot.send_json({"type": "speech_done", "utterance_id": ids[-1]})
        assert tablet_next(tablet, "robot_done") == {
            "type": "robot_done",
            "seq": 1,
            "reason": "spoken",
        }
        robot.send_json(
            {"type": "gesture_done", "utterance_id": ids[-1]}
        )  # late reports change nothing
        tablet.send_json(answer)
        reply = tablet_next(tablet, "update")
    assert reply["kind"] == "wrong" and reply["robot_speaks"] is True
    assert robot_events(rig, "s1", count=2) == [
        (EventType.ROBOT_ATTACHED, {"robot": "nao-1"}),
        (EventType.ROBOT_DETACHED, {"robot": "nao-1"}),
    ]


def test_a_silent_robot_times_out_and_the_session_goes_on_until_it_speaks_again(
    make_rig, sqlite_db_url: str
) -> None:
    rig = make_rig(sqlite_db_url, robot_speech_timeout_s=0.3)
    rig.add_student("s1")
    rig.policy.force(HelpAction.HINT, HelpAction.HINT)  # help that keeps the child answering
    with (
        TestClient(rig.app) as client,
        client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot,
        client.websocket_connect(f"/ws/tablet/{tablet_token(rig, 's1')}") as tablet,
    ):
        received(robot)
        tablet_next(tablet, "update")
        robot.send_json({"type": "attach", "robot": "nao-1"})
        robot_next(robot, "attached")
        tablet.send_json({"type": "start"})
        started = tablet_next(tablet, "update")
        assert started["robot_speaks"] is True
        assert tablet_next(tablet, "robot_done") == {
            "type": "robot_done",
            "seq": 1,
            "reason": "timeout",
        }
        hub = rig.app.state.hub
        assert [info.robot for info in hub.live_sessions()] == ["silent"]

        tablet.send_json(
            {
                "type": "answer",
                "text": wrong_answer(started),
                "seconds": 0.1,
                "position": started["position"],
            }
        )
        reply = tablet_next(tablet, "update")
        assert (
            reply["robot_speaks"] is False
        )  # the on-screen robot speaks while the robot is silent
        late = robot_next(robot, "say")
        while late["seq"] != reply["seq"]:
            late = robot_next(robot, "say")
        assert late["awaited"] is False
        robot.send_json(
            {"type": "speech_done", "utterance_id": late["utterances"][-1]["id"]}
        )  # it is back
        robot.send_json({"type": "ping"})
        robot_next(robot, "pong")
        assert [info.robot for info in hub.live_sessions()] == ["attached"]
        tablet.send_json(
            {
                "type": "answer",
                "text": wrong_answer(reply),
                "seconds": 0.1,
                "position": reply["position"],
            }
        )
        assert tablet_next(tablet, "update")["robot_speaks"] is True
    events = robot_events(rig, "s1")
    assert [kind for kind, _ in events][:2] == [EventType.ROBOT_ATTACHED, EventType.ROBOT_TIMEOUT]
    assert events[1][1] == {"robot": "nao-1", "utterance_id": "1.0", "timeout_s": 0.3}


def test_a_robot_that_disconnects_mid_sentence_releases_the_tablet_and_can_attach_again(
    rig: Rig, client: TestClient
) -> None:
    rig.add_student("s1")
    rig.policy.force(HelpAction.HINT, HelpAction.HINT)
    with client.websocket_connect(f"/ws/tablet/{tablet_token(rig, 's1')}") as tablet:
        tablet_next(tablet, "update")
        with client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot:
            received(robot)
            robot.send_json({"type": "attach", "robot": "nao-1"})
            robot_next(robot, "attached")
            tablet.send_json({"type": "start"})
            started = tablet_next(tablet, "update")
            robot_next(robot, "say")
        assert tablet_next(tablet, "robot_done") == {
            "type": "robot_done",
            "seq": 1,
            "reason": "detached",
        }
        assert [info.robot for info in rig.app.state.hub.live_sessions()] == ["none"]
        tablet.send_json(
            {
                "type": "answer",
                "text": wrong_answer(started),
                "seconds": 0.1,
                "position": started["position"],
            }
        )
        reply = tablet_next(tablet, "update")
        assert reply["robot_speaks"] is False
        with client.websocket_connect(f"/robot/{robot_key(rig, 's1')}") as robot:
            received(robot)
            robot.send_json({"type": "attach", "robot": "nao-1"})
            robot_next(robot, "attached")
            tablet.send_json(
                {
                    "type": "answer",
                    "text": wrong_answer(reply),
                    "seconds": 0.1,
                    "position": reply["position"],
                }
            )
            again = tablet_next(tablet, "update")
            say = robot_next(robot, "say")
            assert (
                again["robot_speaks"] is True
                and say["awaited"] is True
                and say["seq"] == again["seq"]
            )
    assert [kind for kind, _ in robot_events(rig, "s1", count=4)] == [
        EventType.ROBOT_ATTACHED,
        EventType.ROBOT_DETACHED,
        EventType.ROBOT_ATTACHED,
        EventType.ROBOT_DETACHED,
    ]


_robot_frames = st.one_of(
    st.text(max_size=80),
    st.builds(
        json.dumps,
        st.fixed_dictionaries(
            {
                "type": st.sampled_from(
                    [
                        "ping",
                        "attach",
                        "speech_started",
                        "speech_done",
                        "gesture_done",
                        "answer",
                        "say",
                        "",
                    ]
                )
            },
            optional={
                "robot": st.one_of(st.text(max_size=70), st.integers()),
                "utterance_id": st.one_of(
                    st.from_regex(r"[0-9]{1,3}\.[0-9]{1,2}", fullmatch=True),
                    st.text(max_size=12),
                    st.none(),
                ),
                "extra": st.integers(),
            },
        ),
    ),
)


@given(frame=_robot_frames)
def test_any_robot_frame_is_either_a_valid_message_or_a_named_error(frame: str) -> None:
    try:
        message = parse_robot_input(frame)
    except BadRobotMessage as exc:
        assert exc.code in ("bad_message", "read_only", "too_large") and str(exc)
        return
    data = json.loads(frame)
    assert message.type == data["type"] and set(data) == set(message.model_dump())
