"""Tests taken on the tablet, through the dashboard and the tablet websocket: a researcher
sets the pretest or posttest, the child takes it box by box, the result is recorded like an
entered score, and the first session starts from it.

Runs the real app in the test client with the run's solved policy and a manual clock.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from atpomdp.service import accounts
from atpomdp.tutoring.assessment import TEST_QUESTIONS, TestRun
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.script import RIGHT_ANSWER_LINES, WRONG_FIRST_LINES, WRONG_SECOND_LINES
from atpomdp.tutoring.session import ManualClock, TutorSession
from atpomdp.web.app import create_app
from atpomdp.web.robot import robot_message_adapter

START_MS = 1_800_000_000_000
USERNAME, PASSWORD = "rita", "a long enough password"
Rig = Any  # tests/web/conftest.py's Rig
PRAISE_OR_BLAME = (
    {text for text, _ in RIGHT_ANSWER_LINES} | set(WRONG_FIRST_LINES) | set(WRONG_SECOND_LINES)
)


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(accounts, "SCRYPT_N", 2**10)


@pytest.fixture
def rig(make_rig, sqlite_db_url: str) -> Rig:
    return make_rig(sqlite_db_url, clock=ManualClock(START_MS))


@pytest.fixture
def client(rig: Rig) -> Iterator[TestClient]:
    with TestClient(rig.app) as test_client:
        yield test_client


def log_in(client: TestClient, rig: Rig) -> str:
    """Create a researcher, log ``client`` in; returns the session's CSRF token."""
    accounts.create_researcher(rig.store, USERNAME, PASSWORD)
    token = re.search(r'name="csrf_token" value="([^"]+)"', client.get("/dashboard/login").text)
    assert token is not None
    reply = client.post(
        "/dashboard/login",
        data={"csrf_token": token.group(1), "username": USERNAME, "password": PASSWORD},
        follow_redirects=False,
    )
    assert reply.status_code == 303
    page = client.get("/dashboard")
    return re.search(
        r'name="csrf_token" '
        r'value="([^"]+)"',
        page.text,
    ).group(1)  # type: ignore[union-attr]


def set_test(client: TestClient, csrf: str, student_id: str, test: str, **extra: str) -> Any:
    data = {"csrf_token": csrf, "test": test, **extra}
    return client.post(
        f"/dashboard/students/{student_id}/tablet-test", data=data, follow_redirects=False
    )


def box_values(question: dict[str, Any]) -> dict[str, int]:
    """The right number of every box of the question, from the long-division layout."""
    return {
        b.box_id: b.value
        for b in long_division_layout(question["dividend"], question["divisor"]).boxes
    }


def right_answer(question: dict[str, Any]) -> str:
    quotient, remainder = divmod(question["dividend"], question["divisor"])
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def send(ws: Any, update: dict[str, Any], kind: str, **fields: Any) -> dict[str, Any]:
    """Send a test input made on ``update``'s question; the next message back."""
    message = {
        "type": kind,
        "question": update["test"]["question_number"],
        "position": update["position"],
        **fields,
    }
    ws.send_json(message)
    return ws.receive_json()


def fill(ws: Any, update: dict[str, Any], boxes: dict[str, int | str]) -> dict[str, Any]:
    for box_id, value in boxes.items():
        update = send(ws, update, "test_box", box=box_id, value=str(value))
        assert update["type"] == "update" and update["kind"] == "test_input", update
    return update


def start_test(ws: Any) -> dict[str, Any]:
    pending = ws.receive_json()
    assert (pending["event"], pending["kind"]) == ("test", "test_pending")
    ws.send_json({"type": "start"})
    started = ws.receive_json()
    assert (started["event"], started["kind"]) == ("test", "test_started")
    return started


def no_values(data: Any) -> bool:
    if isinstance(data, dict):
        return "value" not in data and all(no_values(v) for v in data.values())
    if isinstance(data, list):
        return all(no_values(v) for v in data)
    return True


# --- the whole pretest ------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_pretest_set_on_the_dashboard_is_taken_on_the_tablet_and_the_first_session_starts_from_it(
    make_rig, request: pytest.FixtureRequest, backend: str
) -> None:
    rig = make_rig(request.getfixturevalue(f"{backend}_db_url"), clock=ManualClock(START_MS))
    token = rig.add_student("p1", join_code="PRETST", difficulty_group="easy")
    with TestClient(rig.app) as client:
        csrf = log_in(client, rig)
        page = client.get("/dashboard/students/p1")
        assert (
            "Take the pretest on the tablet" in page.text and "Take the posttest" not in page.text
        )
        assert set_test(client, csrf, "p1", "pretest").status_code == 303
        assert "The pretest is waiting on the child" in client.get("/dashboard/students/p1").text

        # The plan, question by question (points worked out by hand from it):
        #   1 all right (1, 1)      2 boxes right, answer wrong (0, 1)   3 skipped (0, 0)
        #   4 answer right, box p1 wrong (1, 0)   5 all right (1, 1)
        #   6 (529 ÷ 4 = 132 R 1) boxes right, the remainder left out (0, 1)   7, 8 all right.
        accuracy, strategy = [1, 0, 0, 1, 1, 0, 1, 1], [1, 1, 0, 0, 1, 1, 1, 1]
        with client.websocket_connect(f"/ws/tablet/{token}") as ws:
            update = start_test(ws)
            texts = [u["text"] for u in update["utterances"]]
            assert "what you know" in texts[0] and "won't help" in texts[1]
            assert texts[-1] == "Question 1 of 8: what is 56 divided by 7?"
            for number, question in enumerate(TEST_QUESTIONS, start=1):
                shown = update["test"]
                assert (
                    shown["question_number"] == number
                    and shown["question"]["id"] == question.problem_id
                )
                assert no_values(shown) and shown["entries"] == {}
                values = box_values(shown["question"])
                if number == 3:
                    update = send(ws, update, "test_skip")
                    continue
                boxes: dict[str, int | str] = dict(values)
                if number == 4:
                    boxes["p1"] = values["p1"] + 1
                update = fill(ws, update, boxes)
                assert update["test"]["entries"] == {k: str(v) for k, v in boxes.items()}
                saved = rig.store.get_pending_test("p1")  # committed before the reply
                assert saved is not None and saved.state["boxes"] == update["test"]["entries"]
                answer = {2: str(question.quotient + 1), 6: "132"}.get(
                    number, right_answer(shown["question"])
                )
                update = send(ws, update, "test_answer", text=answer)
                if number < 8:
                    assert (
                        update["kind"] == "test_input"
                        and update["test"]["question_number"] == number + 1
                    )
                    said = [u["text"] for u in update["utterances"]]
                    assert said == [
                        f"Question {number + 1} of 8: what is {TEST_QUESTIONS[number].dividend} "
                        f"divided by {TEST_QUESTIONS[number].divisor}?"
                    ]
            # The last answer ends the test; the first session starts at once.
            assert update["event"] == "started" and update["session_active"] is True
            texts = [u["text"] for u in update["utterances"]]
            assert texts[0].startswith("All done with the test")
            assert update["view"]["session_number"] == 1 and update["view"]["phase"] == "answer"

        expected_score = (sum(accuracy) + sum(strategy)) / 16
        assert expected_score == 11 / 16
        (pretest,) = [e for e in rig.store.events("p1") if e.type is EventType.PRETEST]
        assert (pretest.session_number, pretest.condition) == (0, "pomdp")
        assert pretest.data == {"accuracy": accuracy, "strategy": strategy, "score": expected_score}
        student = rig.store.get_student("p1")
        # Bands (assessment): K2 from 0.5 up to 0.75.
        assert (
            student is not None
            and student.pretest_score == expected_score
            and student.pretest_level == 2
        )
        assert rig.store.get_pending_test("p1") is None
        start = next(e for e in rig.store.events("p1") if e.type is EventType.SESSION_START)
        knowledge = [sum(start.data["belief"][k * 8 : (k + 1) * 8]) for k in range(4)]
        assert knowledge[2] == pytest.approx(
            0.7
        )  # the deployed initial belief on the pretest level
        page = client.get("/dashboard/students/p1").text
        assert "Take the pretest on the tablet" not in page and "69%, starting level K2" in page


def test_no_reply_during_the_test_says_whether_an_entry_is_right(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("p1")
    rig.app.state.study.set_tablet_test("p1", "pretest")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        update = start_test(ws)
        right = send(ws, update, "test_box", box="q0", value="8")
        wrong = send(ws, right, "test_box", box="q0", value="9")
        assert {**right, "seq": 0, "position": "", "test": None} == {
            **wrong,
            "seq": 0,
            "position": "",
            "test": None,
        }
        assert right["utterances"] == [] and right["feedback"] is None
        assert {**right["test"], "entries": {}} == {**wrong["test"], "entries": {}}
        after_right = send(ws, wrong, "test_answer", text="8")
    # Replayed with a wrong answer instead: the robot says exactly the same.
    other = TestRun()
    other.fill_box("q0", "9")
    other.answer("9")
    assert after_right["test"] == other.view()
    assert not PRAISE_OR_BLAME & {u["text"] for u in after_right["utterances"]}


# --- resuming ---------------------------------------------------------------------------------


def test_a_reload_or_a_restarted_server_resumes_the_test_at_the_same_question(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("p1")
    rig.app.state.study.set_tablet_test("p1", "pretest")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        update = start_test(ws)
        update = send(ws, update, "test_answer", text="8")
        update = fill(ws, update, {"q0": 2, "p0": 8})
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        resumed = ws.receive_json()
    assert (resumed["event"], resumed["kind"]) == ("test", "test_resumed")
    assert resumed["position"] == update["position"] and resumed["test"] == update["test"]
    assert resumed["test"]["question_number"] == 2 and resumed["test"]["entries"] == {
        "q0": "2",
        "p0": "8",
    }
    assert resumed["utterances"][0]["text"].startswith("Welcome back")
    assert resumed["utterances"][-1]["text"] == "Question 2 of 8: what is 84 divided by 4?"

    # A new server process on the same database (the old one's memory is gone) resumes it too.
    again = create_app(rig.settings, rig.runtime)
    with TestClient(again) as other, other.websocket_connect(f"/ws/tablet/{token}") as ws:
        restarted = ws.receive_json()
        assert restarted["test"] == update["test"] and restarted["position"] == update["position"]
        carried_on = send(ws, restarted, "test_box", box="d0", value="0")
    assert carried_on["test"]["entries"] == {"q0": "2", "p0": "8", "d0": "0"}


def test_a_test_saved_finished_but_not_recorded_is_recorded_once_when_the_tablet_connects(
    rig: Rig, client: TestClient
) -> None:
    # As after a crash between saving the last answer and recording the result.
    token = rig.add_student("p1")
    rig.app.state.study.set_tablet_test("p1", "pretest")
    run = TestRun()
    for _ in TEST_QUESTIONS:
        run.skip()
    rig.store.put_pending_test("p1", kind="pretest", state=run.to_state())
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        started = ws.receive_json()
    assert started["event"] == "started" and started["view"]["session_number"] == 1
    rig.app.state.study.record_tablet_result("p1", "pretest", run.score())  # again: no-op
    pretests = [e for e in rig.store.events("p1") if e.type is EventType.PRETEST]
    assert [e.data["score"] for e in pretests] == [0.0]
    assert rig.store.get_student("p1").pretest_score == 0.0  # type: ignore[union-attr]


# --- what a tablet may not do -------------------------------------------------------------------


def test_bad_test_inputs_get_a_clear_error_and_change_nothing(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("p1")
    rig.app.state.study.set_tablet_test("p1", "pretest")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        update = start_test(ws)
        update = fill(ws, update, {"q0": 8})
        saved, events = rig.store.get_pending_test("p1"), rig.store.events("p1")

        def refused(message: dict[str, Any]) -> dict[str, Any]:
            ws.send_json(message)
            reply = ws.receive_json()
            if reply["type"] == "update":  # a stale input is answered with the current state first
                assert reply["test"] == update["test"]
                reply = ws.receive_json()
            assert reply["type"] == "error" and reply["message"]
            return reply

        at = {"question": 1, "position": update["position"]}
        assert (
            "one of this question's boxes (q0, p0, d0)"
            in refused({"type": "test_box", "box": "b0", "value": "1", **at})["message"]
        )
        assert (
            refused({"type": "test_box", "box": "p0", "value": "5x", **at})["code"]
            == "invalid_test_input"
        )
        assert "16 R 1" in refused({"type": "test_answer", "text": "eight", **at})["message"]
        assert refused({"type": "test_answer", "text": "", **at})["code"] == "invalid_test_input"
        assert (
            refused(
                {
                    "type": "test_box",
                    "box": "p0",
                    "value": "5",
                    "question": 2,
                    "position": update["position"],
                }
            )["code"]
            == "stale"
        )
        assert (
            refused({"type": "test_skip", "question": 1, "position": "somewhere-else"})["code"]
            == "stale"
        )
        too_long = refused({"type": "test_box", "box": "p0", "value": "1" * 17, **at})
        assert (
            too_long["code"] == "bad_message"
            and "'value' of a 'test_box' message" in too_long["message"]
        )
        assert (
            refused({"type": "test_skip", "question": 0, "position": "p"})["code"] == "bad_message"
        )
        assert refused({"type": "test_skip", **at, "box": "q0"})["code"] == "bad_message"
        assert (
            refused(
                {"type": "answer", "text": "8", "seconds": 1.0, "position": update["position"]}
            )["code"]
            == "no_session"
        )
        still = send(ws, update, "test_box", box="p0", value="56")  # a good input still works
        assert still["test"]["entries"] == {"q0": "8", "p0": "56"}
    assert saved is not None and saved.version + 1 == rig.store.get_pending_test("p1").version  # type: ignore[union-attr]
    assert rig.store.events("p1") == events


def test_test_inputs_without_a_test_set_are_refused(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("p1")
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        assert ws.receive_json()["event"] == "connected"
        ws.send_json({"type": "test_skip", "question": 1, "position": "p"})
        reply = ws.receive_json()
    assert reply["code"] == "no_test" and rig.store.get_pending_test("p1") is None
    assert rig.store.load_state("p1") is None


def test_another_students_tablet_cannot_act_in_a_childs_test(rig: Rig, client: TestClient) -> None:
    mine, theirs = rig.add_student("mine"), rig.add_student("theirs")
    for student_id in ("mine", "theirs"):
        rig.app.state.study.set_tablet_test(student_id, "pretest")
    with client.websocket_connect(f"/ws/tablet/{theirs}") as other:
        their_update = fill(other, start_test(other), {"q0": 8})
    their_saved = rig.store.get_pending_test("theirs")
    with client.websocket_connect(f"/ws/tablet/{mine}") as ws:
        assert ws.receive_json()["test"]["entries"] == {}  # my own test, not theirs
        # Their position and question, sent on my tablet: it can only act on my test, and is stale
        # there.
        reply = send(ws, their_update, "test_box", box="p0", value="56")
        assert reply["type"] == "update" and reply["test"]["entries"] == {}
        assert ws.receive_json()["code"] == "stale"
    assert rig.store.get_pending_test("theirs") == their_saved
    assert rig.store.get_pending_test("mine").version == 1  # type: ignore[union-attr]


# --- the posttest, the dashboard's rules ----------------------------------------------------------


def drive_one_session(rig: Rig, student_id: str) -> TutorSession:
    session = rig.runtime.engine.open_session(student_id)
    session.submit_answer(session.problem.answer_text, 3.0)  # type: ignore[union-attr]
    return session


def test_a_posttest_is_taken_after_the_sessions_and_ends_with_a_goodbye(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("p1")
    csrf = log_in(client, rig)
    assert set_test(client, csrf, "p1", "posttest").status_code == 409  # no session yet
    session = drive_one_session(rig, "p1")
    refused = set_test(client, csrf, "p1", "posttest")
    assert refused.status_code == 409 and "none is in progress" in refused.text
    session.end("test over")
    assert "Take the posttest on the tablet" in client.get("/dashboard/students/p1").text
    assert set_test(client, csrf, "p1", "posttest").status_code == 303
    robot_key = rig.app.state.hub.tokens.robot_key("p1")
    with (
        client.websocket_connect(f"/robot/{robot_key}") as robot_ws,
        client.websocket_connect(f"/ws/tablet/{token}") as ws,
    ):
        robot_message_adapter.validate_python(robot_ws.receive_json())  # hello
        update = start_test(ws)
        intro = robot_message_adapter.validate_python(robot_ws.receive_json())
        assert intro.type == "say" and intro.utterances[0].text == update["utterances"][0]["text"]
        for _ in TEST_QUESTIONS:
            update = send(ws, update, "test_skip")
        assert (update["event"], update["kind"]) == ("test", "test_finished")
        assert update["test"]["finished"] is True and "Goodbye" in update["utterances"][-1]["text"]
        assert update["session_active"] is False
    (post,) = [e for e in rig.store.events("p1") if e.type is EventType.POSTTEST]
    assert post.session_number == 2  # after the last session (1)
    assert post.data == {"accuracy": [0] * 8, "strategy": [0] * 8, "score": 0.0}
    assert rig.store.get_student("p1").posttest_score == 0.0  # type: ignore[union-attr]
    assert rig.store.get_pending_test("p1") is None
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        assert ws.receive_json()["event"] == "connected"  # nothing pending any more


def test_the_dashboard_sets_one_test_at_a_time_by_the_entry_rules(
    rig: Rig, client: TestClient
) -> None:
    rig.add_student("p1")
    rig.add_student("p2")
    csrf = log_in(client, rig)
    assert set_test(client, csrf, "p1", "pretest").status_code == 303
    again = set_test(client, csrf, "p1", "pretest")
    assert again.status_code == 409 and "already waiting" in again.text
    entered = client.post(
        "/dashboard/students/p1/tests",
        data={"csrf_token": csrf, "test": "pretest", "test_entry": "score", "test_score": "0.5"},
    )
    assert entered.status_code == 409 and "withdraw it first" in entered.text
    assert rig.store.get_student("p1").pretest_score is None  # type: ignore[union-attr]
    assert set_test(client, csrf, "p1", "quiz").status_code == 422
    drive_one_session(rig, "p2")
    late = set_test(client, csrf, "p2", "pretest")
    assert late.status_code == 409 and "before the first session" in late.text
    assert rig.store.get_pending_test("p2") is None
    assert (
        client.post(
            "/dashboard/students/nobody/tablet-test", data={"csrf_token": csrf, "test": "pretest"}
        ).status_code
        == 404
    )


def test_setting_a_test_needs_a_login_and_the_csrf_token(rig: Rig, client: TestClient) -> None:
    rig.add_student("p1")
    anonymous = client.post(
        "/dashboard/students/p1/tablet-test", data={"test": "pretest"}, follow_redirects=False
    )
    assert anonymous.status_code == 303 and anonymous.headers["location"].startswith(
        "/dashboard/login"
    )
    csrf = log_in(client, rig)
    forged = client.post(
        "/dashboard/students/p1/tablet-test", data={"test": "pretest", "csrf_token": "x" * 20}
    )
    assert forged.status_code == 403
    withdraw = client.post(
        "/dashboard/students/p1/tablet-test/withdraw", data={"csrf_token": "wrong"}
    )
    assert withdraw.status_code == 403
    assert rig.store.get_pending_test("p1") is None
    assert (
        client.post(
            "/dashboard/students/p1/tablet-test/withdraw", data={"csrf_token": csrf}
        ).status_code
        == 409
    )


def test_a_connected_tablet_is_offered_the_test_when_it_is_set_and_drops_it_when_withdrawn(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("p1")
    csrf = log_in(client, rig)
    with client.websocket_connect(f"/ws/tablet/{token}") as ws:
        assert ws.receive_json()["event"] == "connected"
        assert set_test(client, csrf, "p1", "pretest").status_code == 303
        offered = ws.receive_json()
        assert (offered["event"], offered["kind"]) == ("test", "test_pending")
        ws.send_json({"type": "start"})
        update = fill(ws, ws.receive_json(), {"q0": 8})
        page = client.get("/dashboard/students/p1").text
        assert "at question 1 of 8" in page
        withdrawn = client.post(
            "/dashboard/students/p1/tablet-test/withdraw",
            data={"csrf_token": csrf},
            follow_redirects=False,
        )
        assert withdrawn.status_code == 303
        back = ws.receive_json()
        assert back["event"] == "connected" and back.get("test") is None
        late = send(ws, update, "test_box", box="p0", value="56")
        assert late["code"] == "no_test"
        ws.send_json({"type": "start"})  # the normal session now
        assert ws.receive_json()["event"] == "started"
    assert rig.store.get_pending_test("p1") is None
    assert not [e for e in rig.store.events("p1") if e.type is EventType.PRETEST]
