"""Reliability: a server killed mid-session, two tabs for one child, a failing database commit.

The crash test runs ``atpomdp serve`` as a real process and SIGKILLs it between two attempts,
then starts it again on the same database; an uninterrupted engine fed the same inputs is the
independent reference for "nothing lost": the same problem, attempt and belief, bit for bit.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import socket
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.exc import OperationalError
from websockets.asyncio.client import connect as async_connect
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.runtime import database_url
from atpomdp.storage import SqlStore, make_engine, upgrade
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.session import ManualClock, TutorEngine
from atpomdp.tutoring.store import InMemoryStore, StudentRecord
from atpomdp.web import hub as hub_module
from atpomdp.web.hub import capability_token, state_position

Rig = Any  # tests/web/conftest.py's Rig
ATTEMPTS = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
SECRET = "web-tests-secret-key-0123456789abcdef"  # the key ServeProcess gives the server


def correct_answer(problem: dict[str, Any]) -> str:
    quotient, remainder = divmod(problem["dividend"], problem["divisor"])
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def wrong_answer(problem: dict[str, Any]) -> str:
    return str(problem["dividend"] // problem["divisor"] + 1)


def next_update(ws: Any) -> dict[str, Any]:
    while True:
        message = json.loads(ws.recv(timeout=20))
        if message["type"] == "update":
            return message
        if message["type"] == "error":
            raise AssertionError(f"the server refused an input: {message}")


class Driver:
    """Sends a tablet's inputs and records them, so they can be replayed on another engine."""

    def __init__(self) -> None:
        self.inputs: list[tuple[str, str, float]] = []  # (kind, text or value, seconds)

    def answer(self, ws: Any, update: dict[str, Any], text: str, seconds: float) -> dict[str, Any]:
        ws.send(
            json.dumps(
                {"type": "answer", "text": text, "seconds": seconds, "position": update["position"]}
            )
        )
        self.inputs.append(("answer", text, seconds))
        return next_update(ws)

    def finish_help(self, ws: Any, update: dict[str, Any]) -> dict[str, Any]:
        """Complete a running tutorial (right entries) or tic-tac-toe game (first legal cell)."""
        while update["view"]["phase"] == "help":
            help_view = update["view"]["help"]["view"]
            if update["view"]["help"]["action"] == "break":
                value = str(help_view["legal_moves"][0])
            else:
                example = help_view["example"]
                boxes = {
                    b.box_id: b.value
                    for b in long_division_layout(example["dividend"], example["divisor"]).boxes
                }
                value = str(boxes[help_view["current_box"]])
            ws.send(json.dumps({"type": "help", "value": value, "position": update["position"]}))
            self.inputs.append(("help", value, 0.0))
            update = next_update(ws)
        return update

    def replay(self, engine: TutorEngine, student_id: str) -> Any:
        session = engine.open_session(student_id)
        for kind, text, seconds in self.inputs:
            if kind == "answer":
                session.submit_answer(text, seconds)
            else:
                session.submit_help_input(text)
        return session


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_killed_server_restarts_and_the_child_continues_with_nothing_lost(
    serve_process, request, backend: str, paper_params, paper_model, paper_policy
) -> None:
    db_url = request.getfixturevalue(f"{backend}_db_url")
    sql = make_engine(database_url(db_url))
    upgrade(sql)
    store = SqlStore(sql)
    student = StudentRecord("kid", difficulty_group="hard", pretest_level=1)
    store.add_student(student)
    url = f"/ws/tablet/{capability_token(SECRET, 'tablet', 'kid')}"
    driver = Driver()

    first = serve_process(db_url).start()
    with connect(first.ws_url + url) as ws:
        assert next_update(ws)["event"] == "connected"
        ws.send(json.dumps({"type": "start"}))
        update = next_update(ws)
        problem = update["view"]["problem"]
        update = driver.finish_help(ws, driver.answer(ws, update, wrong_answer(problem), 0.5))
        assert update["view"]["attempt"] == 2 and update["view"]["phase"] == "answer"
        saved_state = store.load_state("kid")
        saved_events = len(store.events("kid"))
        first.kill()  # between two attempts; nothing is flushed or shut down
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=10)

    printed = first.log_path.read_text()
    assert f"Tutor running at http://127.0.0.1:{first.port}/" in printed
    assert re.search(
        rf"create the first one .*: http://127\.0\.0\.1:{first.port}/dashboard/setup/\S+",
        printed,
        re.IGNORECASE,
    )

    second = serve_process(db_url, port=first.port).start()  # the address the tablet knows
    with connect(second.ws_url + url) as ws:
        resumed = next_update(ws)
        assert resumed["event"] == "resumed"
        assert resumed["position"] == update["position"] == state_position(saved_state)
        for key in ("problem", "attempt", "phase", "help", "session_number"):
            assert resumed["view"][key] == update["view"][key]
        assert store.load_state("kid") == saved_state and len(store.events("kid")) == saved_events
        after = driver.answer(ws, resumed, correct_answer(problem), 0.75)
        assert after["kind"] == "right"
    second.stop()

    logged = [e for e in store.events("kid") if e.type in ATTEMPTS]
    assert [(e.type, e.data["attempt"], e.data["seconds"]) for e in logged] == [
        (EventType.ATTEMPT_WRONG, 1, 0.5),
        (EventType.ATTEMPT_RIGHT, 2, 0.75),
    ]
    # The reference: an engine that never stopped, fed the same inputs.
    reference_store = InMemoryStore()
    reference_store.add_student(student)
    reference = TutorEngine(
        params=paper_params,
        model=paper_model,
        policy=LookaheadPolicy(paper_model, paper_policy),
        store=reference_store,
        clock=ManualClock(0),
    )
    uninterrupted = driver.replay(reference, "kid")
    final = store.load_state("kid")
    assert final["belief"] == [float(x) for x in uninterrupted.belief]  # exact, float for float
    assert final["problem_index"] == uninterrupted.problem_index
    assert final["active"]["problem_id"] == uninterrupted.problem.problem_id
    assert final["speed"] == uninterrupted.to_state()["speed"]
    sql.dispose()


async def _until_pong(socket: Any) -> list[dict[str, Any]]:
    """Everything the server sends a tab until it answers a ping sent now: a tab's messages are
    handled in order, so this is all the server had to say about what the tab sent before."""
    await socket.send(json.dumps({"type": "ping"}))
    out = []
    while True:
        message = json.loads(await asyncio.wait_for(socket.recv(), timeout=20))
        if message["type"] == "pong":
            return out
        out.append(message)


def _two_tabs(server_ws_url: str, token: str, rounds: int) -> list[tuple[int, int]]:
    """Both tabs send the same answer at the same moment, ``rounds`` times; returns, per round,
    (replies seen, stale errors seen)."""

    async def run() -> list[tuple[int, int]]:
        url = f"{server_ws_url}/ws/tablet/{token}"
        async with async_connect(url) as tab_a, async_connect(url) as tab_b:
            await _until_pong(tab_a)
            await _until_pong(tab_b)
            await tab_a.send(json.dumps({"type": "start"}))
            latest = [m for m in await _until_pong(tab_a) if m["type"] == "update"][-1]
            assert latest["event"] == "started"
            await _until_pong(tab_b)
            seen = []
            for round_ in range(rounds):
                problem = latest["view"]["problem"]
                text = correct_answer(problem) if round_ % 3 == 2 else wrong_answer(problem)
                message = json.dumps(
                    {"type": "answer", "text": text, "seconds": 0.1, "position": latest["position"]}
                )
                await asyncio.gather(tab_a.send(message), tab_b.send(message))
                got_a, got_b = await asyncio.gather(_until_pong(tab_a), _until_pong(tab_b))
                got = got_a + got_b
                replies = {m["seq"] for m in got if m["type"] == "update" and m["event"] == "reply"}
                stale = sum(1 for m in got if m["type"] == "error" and m["code"] == "stale")
                seen.append((len(replies), stale))
                latest = [m for m in got_a if m["type"] == "update"][-1]
        return seen

    return asyncio.run(run())


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_two_tabs_for_one_child_share_one_session_and_never_double_count(
    make_rig, request, backend: str, thread_server
) -> None:
    rig = make_rig(request.getfixturevalue(f"{backend}_db_url"))
    token = rig.add_student("twin")
    rounds = 6
    rig.policy.force(*[HelpAction.HINT] * (2 * rounds))  # help that keeps the child answering
    with thread_server(rig.app) as server:
        seen = _two_tabs(server.ws_url, token, rounds)
    assert seen == [(1, 1)] * rounds  # one reply (to both tabs), one tab told it was too late
    logged = [e for e in rig.store.events("twin") if e.type in ATTEMPTS]
    assert len(logged) == rounds
    assert [e.data["attempt"] for e in logged] == [1, 2, 3, 1, 2, 3]
    sessions = [e for e in rig.store.events("twin") if e.type is EventType.SESSION_START]
    assert len(sessions) == 1


def test_a_failed_commit_is_reported_changes_nothing_and_the_next_try_works(
    make_rig, sqlite_db_url: str
) -> None:
    rig = make_rig(sqlite_db_url)
    token = rig.add_student("s1")
    store = rig.store
    real_commit = store.commit
    failures = {"left": 1}

    def flaky_commit(*args: Any, **kwargs: Any) -> None:
        if failures["left"]:
            failures["left"] -= 1
            raise OperationalError("COMMIT", {}, Exception("disk I/O error"))
        real_commit(*args, **kwargs)

    with TestClient(rig.app) as client, client.websocket_connect(f"/ws/tablet/{token}") as ws:
        ws.receive_json()
        ws.send_json({"type": "start"})
        started = ws.receive_json()
        state, events = store.load_state("s1"), len(store.events("s1"))
        store.commit = flaky_commit  # type: ignore[method-assign]
        message = {
            "type": "answer",
            "text": correct_answer(started["view"]["problem"]),
            "seconds": 0.3,
            "position": started["position"],
        }
        ws.send_json(message)
        error = ws.receive_json()
        assert (error["type"], error["code"]) == ("error", "waiting") and error["retry_after_s"] > 0
        assert store.load_state("s1") == state and len(store.events("s1")) == events
        ws.send_json(message)
        reply = ws.receive_json()
    assert reply["kind"] == "right"
    assert [e.type for e in store.events("s1") if e.type in ATTEMPTS] == [EventType.ATTEMPT_RIGHT]


def test_stopping_the_server_tells_tablets_to_reconnect(
    make_rig, sqlite_db_url: str, thread_server
) -> None:
    rig = make_rig(sqlite_db_url)
    token = rig.add_student("s1")
    server = thread_server(rig.app).__enter__()
    ws = connect(f"{server.ws_url}/ws/tablet/{token}")
    assert next_update(ws)["event"] == "connected"
    server.__exit__(None, None, None)
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012


@pytest.mark.timeout(240)  # if the server never gives up, the test fails instead of hanging
def test_a_tablet_socket_that_stops_reading_is_dropped_by_the_server(
    make_rig,
    sqlite_db_url: str,
    thread_server,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A tablet that no longer reads (its tab frozen, its radio asleep) while its socket stays
    open, as the child goes on on a second tablet: once the updates the server owes the frozen
    tab back up past the kernel's and the transport's buffers and its queue, the server drops
    that socket (the tab's next send fails, so it reconnects), logs it once, and the child's
    session goes on on the other tablet.

    The frozen tab sends nothing: a socket that both floods and never reads stalls in the
    kernel's retransmission backoff on loopback, whatever the server does."""
    monkeypatch.setattr(hub_module, "MAX_QUEUED_MESSAGES", 8)  # a short queue: fewer rounds
    rig = make_rig(sqlite_db_url)
    token = rig.add_student("s1")
    rig.policy.force(*[HelpAction.HINT] * 2000)  # help that keeps the child answering
    warning = "closing a stuck tablet socket of student s1"
    url = f"/ws/tablet/{token}"
    with (
        thread_server(rig.app, send_buffer_bytes=4096, ws_ping_interval_s=None) as server,
        caplog.at_level(logging.WARNING, logger="atpomdp.web.hub"),
    ):
        raw = socket.create_connection(("127.0.0.1", server.port))
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window fills quickly
        # max_queue=1: the frozen tab's library stops reading its socket after one message.
        frozen = connect(
            f"{server.ws_url}{url}", sock=raw, max_queue=1, ping_interval=None, compression=None
        )
        with frozen, connect(f"{server.ws_url}{url}", ping_interval=None) as tablet:
            latest = next_update(tablet)
            tablet.send(json.dumps({"type": "start"}))
            latest = next_update(tablet)
            rounds = 0
            deadline = time.monotonic() + 120
            while warning not in caplog.text and time.monotonic() < deadline:
                problem = latest["view"]["problem"]
                text = correct_answer(problem) if rounds % 3 == 2 else wrong_answer(problem)
                latest = Driver().answer(tablet, latest, text, 0.5)
                assert latest["event"] == "reply", latest
                rounds += 1
            assert warning in caplog.text, "the server kept a socket it could not deliver to"
            dropped: ConnectionClosed | None = None
            try:
                for _ in range(100):
                    frozen.send('{"type":"ping"}')
                    time.sleep(0.05)
            except ConnectionClosed as exc:
                dropped = exc
            assert dropped is not None, "the frozen tab's socket stayed open"
            assert dropped.rcvd is None  # reset, not closed: the close frame could not get out
            # The child goes on on the other tablet.
            problem = latest["view"]["problem"]
            assert Driver().answer(tablet, latest, correct_answer(problem), 0.5)["kind"] == "right"
        time.sleep(0.5)  # time for a second give-up to be logged, were there one
        assert caplog.text.count(warning) == 1, caplog.text
        assert rounds > 8  # it took the buffers' worth of updates, not the queue's alone


def test_a_burst_of_messages_from_a_tablet_that_reads_is_not_taken_for_a_stuck_socket(
    make_rig, sqlite_db_url: str, thread_server, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Frames already received are handled without waiting; the server still lets each reply
    go out before the next frame, so a burst many times the socket's queue is all answered."""
    monkeypatch.setattr(hub_module, "MAX_QUEUED_MESSAGES", 8)
    rig = make_rig(sqlite_db_url)
    token = rig.add_student("s1")
    burst = 200
    with (
        thread_server(rig.app) as server,
        connect(f"{server.ws_url}/ws/tablet/{token}", ping_interval=None) as tablet,
    ):
        assert next_update(tablet)["event"] == "connected"
        with tablet.protocol_mutex:  # the frames of the whole burst, in one write
            for _ in range(burst):
                tablet.protocol.send_text(b'{"type":"ping"}')
            tablet.socket.sendall(b"".join(tablet.protocol.data_to_send()))
        pongs = [json.loads(tablet.recv(timeout=20))["type"] for _ in range(burst)]
    assert pongs == ["pong"] * burst
