"""The tablet websocket: a whole session through the protocol, each help action, bad input.

Runs the real app in the test client; the policy is the run's solved one, except where a test
queues the next help actions (``rig.policy.force``) to reach each kind of help.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from starlette.websockets import WebSocketDisconnect

from atpomdp.tutoring import script
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.help.tictactoe import ROBOT_TURN_LINE
from atpomdp.tutoring.session import ManualClock
from atpomdp.web.hub import CLOSE_UNKNOWN_TOKEN, capability_token

START_MS = 1_800_000_000_000
Rig = Any  # tests/web/conftest.py's Rig: the app with its runtime, settings and steerable policy


def correct_answer(problem: dict[str, Any]) -> str:
    quotient, remainder = divmod(problem["dividend"], problem["divisor"])
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def wrong_answer(problem: dict[str, Any]) -> str:
    return str(problem["dividend"] // problem["divisor"] + 1)


def tutorial_values(view: dict[str, Any]) -> dict[str, int]:
    """The right number for each box of the tutorial's example, by box id."""
    example = view["example"]
    return {
        box.box_id: box.value
        for box in long_division_layout(example["dividend"], example["divisor"]).boxes
    }


@pytest.fixture
def rig(make_rig, sqlite_db_url: str) -> Rig:
    return make_rig(sqlite_db_url)


@pytest.fixture
def client(rig: Rig) -> Iterator[TestClient]:
    with TestClient(rig.app) as test_client:
        yield test_client


def receive_update(ws: Any) -> dict[str, Any]:
    """The next update, skipping errors that come with one (``stale``)."""
    while True:
        message = ws.receive_json()
        if message["type"] == "update":
            return message


def start(ws: Any) -> dict[str, Any]:
    connected = ws.receive_json()
    assert connected["type"] == "update"
    ws.send_json({"type": "start"})
    return receive_update(ws)


def answer(ws: Any, update: dict[str, Any], text: str, seconds: float = 0.5) -> dict[str, Any]:
    ws.send_json(
        {"type": "answer", "text": text, "seconds": seconds, "position": update["position"]}
    )
    return ws.receive_json()


def help_input(ws: Any, update: dict[str, Any], value: str) -> dict[str, Any]:
    ws.send_json({"type": "help", "value": value, "position": update["position"]})
    return ws.receive_json()


def attempts(rig: Rig, student_id: str) -> list[Any]:
    kinds = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
    return [e for e in rig.store.events(student_id) if e.type in kinds]


# --- a session through the protocol -----------------------------------------------------------


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_session_starts_takes_right_and_wrong_answers_and_logs_them(
    make_rig, request, backend: str
) -> None:
    rig = make_rig(request.getfixturevalue(f"{backend}_db_url"))
    token = rig.add_student("s1", difficulty_group="easy")
    first = ProblemBank.default().problem_for("easy", 0)
    with TestClient(rig.app) as client, client.websocket_connect(f"/ws/tablet/{token}") as ws:
        connected = ws.receive_json()
        assert connected["event"] == "connected" and connected["session_active"] is False
        assert connected["sessions_completed"] == 0

        ws.send_json({"type": "start"})
        started = ws.receive_json()
        assert started["event"] == "started" and started["session_active"] is True
        texts = [u["text"] for u in started["utterances"]]
        assert texts[: len(script.greeting(1, variant=1))] == [
            u.text for u in script.greeting(1, variant=1)
        ]
        assert f"What is {first.dividend} divided by {first.divisor}?" in texts
        problem = started["view"]["problem"]
        assert (problem["dividend"], problem["divisor"]) == (first.dividend, first.divisor)
        assert "student_id" not in started["view"] and "condition" not in started["view"]

        rig.policy.force(HelpAction.HINT)
        wrong = answer(ws, started, wrong_answer(problem), seconds=0.25)
        assert wrong["kind"] == "wrong" and wrong["view"]["attempt"] == 2
        assert wrong["view"]["help"]["action"] == "hint"
        assert wrong["position"] != started["position"]

        right = answer(ws, wrong, correct_answer(problem), seconds=0.5)
        assert right["kind"] == "right"
        assert right["view"]["attempt"] == 1 and right["view"]["problem"]["id"] != problem["id"]

    logged = attempts(rig, "s1")
    assert [e.type for e in logged] == [EventType.ATTEMPT_WRONG, EventType.ATTEMPT_RIGHT]
    assert [e.data["seconds"] for e in logged] == [0.25, 0.5]
    assert [e.data["attempt"] for e in logged] == [1, 2]


@pytest.mark.parametrize(
    "action",
    [HelpAction.NO_ACTION, HelpAction.THINK_ALOUD, HelpAction.HINT, HelpAction.WORKED_EXAMPLE],
)
def test_each_passive_help_reaches_the_help_panel(
    rig: Rig, client: TestClient, action: HelpAction
) -> None:
    token = rig.add_student("s1", difficulty_group="hard")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(action)
        reply = answer(ws, started, wrong_answer(started["view"]["problem"]))
    assert reply["view"]["phase"] == "answer"
    assert reply["view"]["help"]["action"] == action.label
    decisions = [e for e in rig.store.events("s1") if e.type is EventType.DECISION]
    assert decisions[-1].data["action"] == action.label


def test_a_worked_example_fills_each_box_once_in_order_as_it_is_narrated(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("s1", difficulty_group="hard")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(HelpAction.WORKED_EXAMPLE)
        reply = answer(ws, started, wrong_answer(started["view"]["problem"]))
    view = reply["view"]["help"]["view"]
    filled = [box for u in reply["utterances"] for box in u.get("fills") or []]
    assert filled == [box["id"] for box in view["layout"]["boxes"]]
    narrated = [u["text"] for u in reply["utterances"] if "fills" in u]
    assert narrated == [step["text"] for step in view["narration"] if step["fills"]]


def test_an_interactive_tutorial_is_finished_box_by_box(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1", difficulty_group="hard")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL)
        update = answer(ws, started, wrong_answer(started["view"]["problem"]))
        assert update["view"]["phase"] == "help"
        values = tutorial_values(update["view"]["help"]["view"])

        # An answer is the wrong kind of input while the tutorial runs: refused, nothing changes.
        refused = answer(ws, update, "12")
        assert refused["type"] == "error" and refused["code"] == "wrong_phase"

        first_box = update["view"]["help"]["view"]["current_box"]
        update = help_input(ws, update, str(values[first_box] + 1))
        assert update["feedback"]["accepted"] is False
        assert update["view"]["help"]["view"]["current_box"] == first_box
        entries = 1
        while update["view"]["phase"] == "help":
            box = update["view"]["help"]["view"]["current_box"]
            update = help_input(ws, update, str(values[box]))
            assert update["feedback"]["accepted"] is True
            entries += 1
        assert update["view"]["help"] is None and update["view"]["attempt"] == 2
    assert entries == len(values) + 1
    finished = [e for e in rig.store.events("s1") if e.type is EventType.HELP_FINISHED]
    assert finished[-1].data["finished"] is True and finished[-1].data["robot_filled"] == []


def test_tic_tac_toe_is_played_to_the_end_and_the_robot_move_is_revealed_when_said(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(HelpAction.BREAK)
        update = answer(ws, started, wrong_answer(started["view"]["problem"]))
        board = update["view"]["help"]["view"]
        assert board["kind"] == "tictactoe" and board["cells"] == [None] * 9
        moves = 0
        while update["view"]["phase"] == "help":
            board = update["view"]["help"]["view"]
            update = help_input(ws, update, str(board["legal_moves"][0]))
            moves += 1
            robot_move = update["feedback"]["data"]["robot_move"]
            revealed = [
                u.get("reveal_cell")
                for u in update["utterances"]
                if u["text"] == ROBOT_TURN_LINE.text
            ]
            assert revealed == ([] if robot_move is None else [robot_move])
        assert update["feedback"]["data"]["result"] in ("child", "robot", "draw")
        # After the break the child returns to the same problem, still on attempt 2.
        assert update["view"]["problem"]["id"] == started["view"]["problem"]["id"]
        assert update["view"]["attempt"] == 2
    assert 3 <= moves <= 5


# --- time, resuming --------------------------------------------------------------------------


def test_a_closed_tab_still_ends_at_its_time_limit_recorded_then_and_reopening_says_goodbye(
    make_rig, sqlite_db_url: str
) -> None:
    clock = ManualClock(START_MS)
    rig = make_rig(sqlite_db_url, clock=clock, session_minutes=1.0)
    token = rig.add_student("s1")
    with TestClient(rig.app) as client:
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            started = start(ws)
            answer(ws, started, "99999")  # a wrong answer: the child is mid-problem, maybe in help
        clock.advance(5 * 3600)  # the tab was closed; nobody opens it for five hours
        hub = rig.app.state.hub
        assert client.portal.call(hub.end_abandoned_sessions) == ["s1"]
        (session,) = rig.store.sessions("s1")
        assert session.ended_ms == session.started_ms + 60_000  # when the time ran out, not now
        assert not hub.active_student_ids()
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            connected = ws.receive_json()
            assert connected["event"] == "connected" and connected["session_active"] is False
            assert connected["just_ended"] is False  # five hours later is another day's lesson
    ends = [e for e in rig.store.events("s1") if e.type is EventType.SESSION_END]
    assert [e.data["reason"] for e in ends] == ["time limit"]


def test_reopening_soon_after_the_end_shows_the_goodbye(make_rig, sqlite_db_url: str) -> None:
    clock = ManualClock(START_MS)
    rig = make_rig(sqlite_db_url, clock=clock, session_minutes=1.0)
    token = rig.add_student("s1")
    with TestClient(rig.app) as client:
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            start(ws)
        clock.advance(120)
        assert client.portal.call(rig.app.state.hub.end_abandoned_sessions) == ["s1"]
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            connected = ws.receive_json()
            assert connected["just_ended"] is True and connected["sessions_completed"] == 1
            assert connected["utterances"] == []


def test_the_session_ends_at_its_time_limit_with_a_goodbye_and_the_next_one_can_start(
    make_rig, sqlite_db_url: str
) -> None:
    clock = ManualClock(START_MS)
    rig = make_rig(sqlite_db_url, clock=clock, session_minutes=1.0)
    token = rig.add_student("s1")
    with TestClient(rig.app) as client:
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            start(ws)
            clock.advance(61)
            ended = ws.receive_json()  # sent by the server's periodic check, not asked for
            assert ended["event"] == "ended" and ended["session_active"] is False
            assert [u["text"] for u in ended["utterances"]] == [
                u.text for u in script.goodbye(1, variant=1)
            ]
        ends = [e for e in rig.store.events("s1") if e.type is EventType.SESSION_END]
        assert [e.data["reason"] for e in ends] == ["time limit"]

        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            connected = ws.receive_json()
            assert connected["event"] == "connected" and connected["sessions_completed"] == 1
            ws.send_json({"type": "start"})
            second = ws.receive_json()
            assert second["view"]["session_number"] == 2
            assert "session 2" in " ".join(u["text"] for u in second["utterances"])


def test_a_new_connection_resumes_at_the_same_point(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1", difficulty_group="hard")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL)
        update = answer(ws, started, wrong_answer(started["view"]["problem"]))
        values = tutorial_values(update["view"]["help"]["view"])
        update = help_input(ws, update, str(values[update["view"]["help"]["view"]["current_box"]]))
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        resumed = ws.receive_json()
    assert resumed["event"] == "resumed" and resumed["position"] == update["position"]
    for key in ("phase", "attempt", "problem", "help", "session_number"):
        assert resumed["view"][key] == update["view"][key]
    assert resumed["utterances"][0]["text"].startswith("Welcome back")


# --- what a tablet may not do ------------------------------------------------------------------


def test_an_unknown_token_or_a_robot_key_cannot_open_a_tablet(rig: Rig, client: TestClient) -> None:
    rig.add_student("s1")
    secret = rig.settings.secret()
    for token in (
        "x" * 32,
        "not-a-token",
        capability_token(secret, "robot", "s1"),
        capability_token("other-secret-0123456789", "tablet", "s1"),
    ):
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            message = ws.receive_json()
            assert message == {
                "type": "error",
                "code": "unknown_token",
                "message": "This tablet link is not valid.",
            }
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
            assert closed.value.code == CLOSE_UNKNOWN_TOKEN
    assert rig.store.load_state("s1") is None


def test_a_tablet_acts_only_in_its_own_students_session(rig: Rig, client: TestClient) -> None:
    mine, theirs = rig.add_student("mine"), rig.add_student("theirs")
    with client.websocket_connect(f"/ws/tablet/{theirs}") as other:
        their_start = start(other)
    with client.websocket_connect(f"/ws/tablet/{mine}") as ws:
        assert ws.receive_json()["event"] == "connected"
        # An input with the other child's position acts on this child's session only: refused.
        reply = answer(ws, their_start, "3")
        assert reply["type"] == "error" and reply["code"] == "no_session"
    assert rig.store.load_state("mine") is None
    assert attempts(rig, "theirs") == []


def test_a_stale_position_is_refused_and_changes_nothing(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        rig.policy.force(HelpAction.HINT)
        moved = answer(ws, started, wrong_answer(started["view"]["problem"]))
        state = rig.store.load_state("s1")
        ws.send_json(
            {"type": "answer", "text": "1", "seconds": 0.1, "position": started["position"]}
        )
        resent = ws.receive_json()
        error = ws.receive_json()
    assert resent["type"] == "update" and resent["position"] == moved["position"]
    assert error["code"] == "stale"
    assert rig.store.load_state("s1") == state
    assert len(attempts(rig, "s1")) == 1


@pytest.mark.parametrize("seconds", [-0.5, 3601.0, 500.0])
def test_implausible_seconds_are_refused_and_change_nothing(
    rig: Rig, client: TestClient, seconds: float
) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        events = len(rig.store.events("s1"))
        reply = answer(ws, started, correct_answer(started["view"]["problem"]), seconds=seconds)
    assert reply["type"] == "error" and reply["code"] == "implausible_seconds"
    assert "'seconds'" in reply["message"] and repr(seconds) in reply["message"]
    assert len(rig.store.events("s1")) == events


def test_an_invalid_answer_is_explained_and_counts_no_attempt(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = start(ws)
        reply = answer(ws, started, "twelve")
    assert reply["kind"] == "invalid" and reply["position"] == started["position"]
    assert reply["utterances"] and "16 R 1" in reply["utterances"][0]["text"]
    assert attempts(rig, "s1") == []


# A message is JSON text naming one of four types with exactly its fields; anything else is
# bad. Hypothesis draws both JSON that breaks the schema and text that is not JSON at all.
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=6,
)
bad_objects = st.one_of(
    st.dictionaries(
        st.sampled_from(["type", "text", "seconds", "position", "value", "extra"]),
        json_values,
        max_size=5,
    ),
    st.fixed_dictionaries(
        {"type": st.sampled_from(["answer", "help"]), "text": json_values, "seconds": json_values}
    ),
    st.fixed_dictionaries(
        {
            "type": st.just("answer"),
            "text": st.just("3"),
            "seconds": st.just(1),
            "position": st.just("p"),
            "more": json_values,
        }
    ),
)
bad_frames = st.one_of(
    bad_objects.map(json.dumps).filter(lambda text: len(text) < 4000),
    st.text(max_size=40).filter(lambda text: not text.strip().startswith(("{", "[", '"')) or True),
    st.just("x" * 5000),
    st.just('{"type": "answer", "text": "3", "seconds": NaN, "position": "p"}'),
    st.just('{"type": "answer", "text": "3", "seconds": true, "position": "p"}'),
)


def _is_valid_message(frame: str) -> bool:
    try:
        data = json.loads(frame)
    except ValueError:
        return False
    return data in ({"type": "start"}, {"type": "ping"})


def test_bad_messages_get_a_clear_error_and_change_nothing(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        start(ws)
        state, events = rig.store.load_state("s1"), len(rig.store.events("s1"))

        @settings(
            max_examples=60,
            deadline=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture],
        )
        @given(frame=bad_frames)
        def check(frame: str) -> None:
            if _is_valid_message(frame):
                return
            ws.send_text(frame)
            reply = ws.receive_json()
            if reply["type"] == "update":  # a well-formed answer at a stale position
                reply = ws.receive_json()
            assert reply["type"] == "error"
            assert reply["code"] in ("bad_message", "too_large", "stale")
            assert reply["message"]

        check()
        ws.send_bytes(b'{"type": "start"}')
        binary = ws.receive_json()
        assert binary["code"] == "bad_message" and "binary" in binary["message"]
    assert rig.store.load_state("s1") == state
    assert len(rig.store.events("s1")) == events


def test_error_messages_name_the_field_and_the_value(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        ws.receive_json()
        ws.send_json({"type": "answer", "text": "3", "seconds": "soon", "position": "p"})
        wrong_type = ws.receive_json()
        ws.send_json({"type": "dance"})
        unknown = ws.receive_json()
        ws.send_json({"type": "help", "position": "p"})
        missing = ws.receive_json()
        ws.send_text("x" * 5000)
        too_large = ws.receive_json()
    assert (
        wrong_type["message"]
        == "The 'seconds' of an 'answer' message is not valid: Input should be a valid number. "
        "Got 'soon' instead."
    )
    assert (
        unknown["message"].startswith("The 'type' of a message must be one of")
        and "'dance'" in unknown["message"]
    )
    assert missing["message"] == "The 'value' of a 'help' message is missing."
    assert (
        too_large["code"] == "too_large"
        and "4096" in too_large["message"]
        and "5000" in too_large["message"]
    )


def test_ping_is_answered(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        ws.receive_json()
        ws.send_json({"type": "ping"})
        assert ws.receive_json() == {"type": "pong"}


def test_live_sessions_list_connected_children_for_the_dashboard(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("s1")
    hub = rig.app.state.hub
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        start(ws)
        deadline = time.monotonic() + 5
        while not hub.live_sessions() and time.monotonic() < deadline:
            time.sleep(0.01)
        (info,) = hub.live_sessions()
        assert (info.student_id, info.tablets, info.session_active, info.phase) == (
            "s1",
            1,
            True,
            "answer",
        )
        assert hub.active_student_ids() == ["s1"]
    deadline = time.monotonic() + 5
    while hub.live_sessions() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert hub.live_sessions() == []
