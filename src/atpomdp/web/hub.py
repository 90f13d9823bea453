"""The session hub: one live tutoring session per child, shared by all of the child's sockets.

Every tablet socket of a child (two tabs, a reload, a reconnect after a dropped connection)
talks to the same :class:`~atpomdp.tutoring.session.TutorSession`. Inputs for one child are
taken one at a time under that child's lock, and each names the ``position`` (a digest of the
child's committed state) it was made at, so the same answer sent from two tabs at once counts
once: the second finds the position moved on and is told so, changing nothing. Engine calls
(belief update, decision, database commit) run in a thread pool so the event loop keeps serving
other children. Every robot utterance and each new view go to all of the child's tablets and to
the robot subscribers of the session (see :mod:`atpomdp.web.robot`).

Tablet protocol (JSON text messages on ``/ws/tablet/{token}``)
--------------------------------------------------------------
Tablet to server::

    {"type": "start"}                                     start the next session (if none is running)
                                                          or the test set for the child
    {"type": "answer", "text": "16 R 1", "seconds": 12.5, "position": "..."}
    {"type": "help", "value": "3", "position": "..."}     a tutorial box or a tic-tac-toe cell
    {"type": "test_box", "question": 2, "box": "p0", "value": "8", "position": "..."}
    {"type": "test_answer", "question": 2, "text": "21", "position": "..."}
    {"type": "test_skip", "question": 2, "position": "..."}
    {"type": "ping"}

Server to tablet::

    {"type": "update", "seq", "event", "kind", "utterances", "view", "position",
     "session_active", "sessions_completed", "just_ended", "solution", "feedback"}
    {"type": "error", "code", "message"}                  nothing changed
    {"type": "error", "code": "waiting", "message", "retry_after_s"}
                                                          the database cannot take it just now
                                                          (unreachable, disk full): nothing was
                                                          stored; send the same input again later
    {"type": "pong"}

``robot_speaks`` is true when a physical robot is attached (see :mod:`atpomdp.web.robot`) and
will say this update's utterances: the tablet then shows captions without speaking, and its
answer buttons wait for ``{"type": "robot_done", "seq", "reason"}`` (``reason``: ``spoken``,
``timeout``, ``detached`` or ``superseded``); until then the server refuses answers and help
inputs with a ``robot_speaking`` error. Each utterance has an ``id`` (``"{seq}.{index}"``).

``event`` is ``connected`` (idle, no session running), ``started``, ``resumed`` (on connecting
to a session in progress), ``reply`` (to an input of any tablet of the child), ``ended`` or
``stopped``. ``just_ended`` says the child's last session ended in the last
``GOODBYE_HOURS`` (a tablet opened then shows the goodbye, with a way back to the start);
``solution`` (after a last wrong try) is the missed problem with its answer and filled boxes.
``seconds`` is measured on the tablet from when the question became answerable
(the robot stopped talking) to the submit; the server refuses values that are negative, not
finite, over ``max_attempt_seconds``, or longer than the question has been on screen.

Tests on the tablet
-------------------
When a researcher has set a pretest or posttest for the child (:mod:`atpomdp.service.study`)
and no session is running, the tablet takes the test instead: updates then have ``event``
``test``, ``view`` null and a ``test`` field (``TestRun.view()``: the question, its empty box
structure, the entries so far; never the right values), with ``kind`` one of
``test_pending`` (set, not begun: the start card offers it), ``test_started`` (after
``start``: the robot introduces it), ``test_resumed`` (on connecting mid-test, or with a
``stale`` error), ``test_input`` (after a box, an answer or a skip) or ``test_finished``
(posttest over: a goodbye). Each input names the ``question`` (from 1) it was made on, and is
saved before the reply. Nothing says whether an entry is right; an input the test cannot take
(a box of another question, letters, an answer that is not one) gets an
``invalid_test_input`` error and changes nothing. When the last question is done the result
is recorded (the student's score, a PRETEST or POSTTEST event) and, after a pretest, the
first session starts at once (an update with ``event`` ``started``).

One server process owns a database's live sessions: run one process per database.
"""  # noqa: E501 (the tables above are wider than a line)

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import hmac
import json
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Annotated, Any, Literal, TypeVar

from fastapi import WebSocket
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from atpomdp.runtime import Runtime
from atpomdp.service.study import StudyService
from atpomdp.storage import UNAVAILABLE_ERRORS, SqlStore
from atpomdp.storage.repository import PendingTestRecord, StalePendingTestError
from atpomdp.tutoring.actions import Utterance
from atpomdp.tutoring.assessment import InvalidTestInput, TestRun
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.help.tictactoe import ROBOT_TURN_LINE
from atpomdp.tutoring.session import Reply, SessionEndedError, TutorSession, WrongPhaseError
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web import robot
from atpomdp.web.joining import join_code_forms
from atpomdp.web.settings import Settings

log = logging.getLogger(__name__)
T = TypeVar("T")

#: Seconds of network and rendering delay allowed between the server's clock and the tablet's.
SECONDS_SLACK = 2.0
#: Messages queued for one socket before it is considered stuck and closed.
MAX_QUEUED_MESSAGES = 256
#: How often an unknown token may trigger a re-read of the students (seconds).
TOKEN_RESCAN_INTERVAL_S = 1.0
#: Close codes (4000-4999 are the application's): unknown token, server shutting down.
CLOSE_UNKNOWN_TOKEN = 4404
CLOSE_SERVER_RESTART = 1012
#: Close code of a socket the server gave up on (its messages were not being taken): reconnect.
CLOSE_GIVEN_UP = 1013
#: A tablet opened this soon after the child's last session ended shows the goodbye (hours).
GOODBYE_HOURS = 4.0
#: How often sessions whose tablets have all gone are checked for their time limit (seconds).
ABANDONED_CHECK_SECONDS = 15.0

Purpose = Literal["tablet", "robot"]


# --- capability tokens --------------------------------------------------------------------


def capability_token(secret: str, purpose: Purpose, student_id: str) -> str:
    """A 192-bit token bound to one student and one purpose, unguessable without the secret.

    Derived (HMAC-SHA256) rather than stored, so it survives restarts and needs no table; it
    reveals nothing about the student id.
    """
    message = f"atpomdp/{purpose}/v1\x00{student_id}".encode()
    digest = hmac.new(secret.encode(), message, hashlib.sha256).digest()
    return base64.urlsafe_b64encode(digest[:24]).decode("ascii")


class TokenDirectory:
    """Maps tablet tokens and robot keys back to students (cached; re-read on a miss)."""

    def __init__(self, secret: str, store: SqlStore) -> None:
        self._secret = secret
        self._store = store
        self._students: dict[tuple[Purpose, str], str] = {}
        self._last_scan = -float("inf")
        self._lock = threading.Lock()
        self._scan_lock = threading.Lock()

    def tablet_token(self, student_id: str) -> str:
        return self._remember("tablet", student_id)

    def robot_key(self, student_id: str) -> str:
        return self._remember("robot", student_id)

    def student_for_tablet(self, token: str) -> str | None:
        return self._lookup("tablet", token)

    def student_for_robot_key(self, key: str) -> str | None:
        return self._lookup("robot", key)

    def _remember(self, purpose: Purpose, student_id: str) -> str:
        token = capability_token(self._secret, purpose, student_id)
        with self._lock:
            self._students[(purpose, token)] = student_id
        return token

    def _lookup(self, purpose: Purpose, token: str) -> str | None:
        if not isinstance(token, str) or len(token) != 32:
            return None
        with self._lock:
            found = self._students.get((purpose, token))
        if found is not None:
            return found
        with self._scan_lock:  # a look-up arriving during a scan waits for its result
            with self._lock:
                found = self._students.get((purpose, token))
                if (
                    found is not None
                    or time.monotonic() - self._last_scan < TOKEN_RESCAN_INTERVAL_S
                ):
                    return found
            for student in self._store.list_students():
                self._remember("tablet", student.student_id)
                self._remember("robot", student.student_id)
            with self._lock:
                self._last_scan = time.monotonic()
                return self._students.get((purpose, token))


# --- messages from tablets ----------------------------------------------------------------


class _TabletMessage(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class StartMessage(_TabletMessage):
    type: Literal["start"]


class AnswerMessage(_TabletMessage):
    type: Literal["answer"]
    text: str = Field(max_length=64)
    seconds: float = Field(allow_inf_nan=False)
    position: str = Field(max_length=64)


class HelpMessage(_TabletMessage):
    type: Literal["help"]
    value: str = Field(max_length=16)
    position: str = Field(max_length=64)


class PingMessage(_TabletMessage):
    type: Literal["ping"]


class _TestInput(_TabletMessage):
    """An input to the test the child is taking; ``question`` counts from 1."""

    question: int = Field(ge=1, le=1000)
    position: str = Field(max_length=64)


class TestBoxMessage(_TestInput):
    __test__ = False  # not a pytest test class, whatever its name
    type: Literal["test_box"]
    box: str = Field(max_length=8)
    value: str = Field(max_length=16)


class TestAnswerMessage(_TestInput):
    __test__ = False
    type: Literal["test_answer"]
    text: str = Field(max_length=64)


class TestSkipMessage(_TestInput):
    __test__ = False
    type: Literal["test_skip"]


TEST_INPUTS = (TestBoxMessage, TestAnswerMessage, TestSkipMessage)
MESSAGE_TYPES = ("start", "answer", "help", "test_box", "test_answer", "test_skip", "ping")

#: What a tablet sends that acts on the child's session or test (a ping is answered at once).
SessionInput = (
    StartMessage
    | AnswerMessage
    | HelpMessage
    | TestBoxMessage
    | TestAnswerMessage
    | TestSkipMessage
)
TabletMessage = Annotated[SessionInput | PingMessage, Field(discriminator="type")]
_tablet_messages: TypeAdapter[Any] = TypeAdapter(TabletMessage)


class BadMessage(ValueError):
    """A tablet message that cannot be used; ``code`` names the kind of problem."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def parse_tablet_message(text: str | None, data: bytes | None, max_bytes: int) -> TabletMessage:
    """The message in a websocket frame, validated; raises :class:`BadMessage`."""
    if text is None:
        raise BadMessage("bad_message", "Messages must be JSON text frames, not binary.")
    size = len(text.encode("utf-8", errors="replace"))
    if size > max_bytes:
        raise BadMessage(
            "too_large", f"A message may have at most {max_bytes} bytes. Got {size} instead."
        )
    try:
        return _tablet_messages.validate_json(text)
    except ValidationError as exc:
        raise BadMessage("bad_message", describe_validation_error(exc)) from None


def describe_validation_error(exc: ValidationError) -> str:
    error = exc.errors(include_url=False)[0]
    where = ".".join(str(part) for part in error["loc"]) or "message"
    if error["type"] == "json_invalid":
        return f"The message is not valid JSON: {error['msg']}."
    if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
        types = ", ".join(repr(name) for name in MESSAGE_TYPES)
        return (
            f"The 'type' of a message must be one of {types}. Got {error.get('input')!r} instead."
        )
    shown = repr(error.get("input"))
    if len(shown) > 60:
        shown = shown[:57] + "..."
    loc = [str(part) for part in error["loc"]]
    if len(loc) == 2:
        where = (
            f"{loc[1]!r} of an {loc[0]!r} message"
            if loc[0][0] in "aeiou"
            else f"{loc[1]!r} of a {loc[0]!r} message"
        )
    if error["type"] == "missing":
        return f"The {where} is missing."
    if error["type"] == "extra_forbidden":
        return f"The {where} is not a field messages of this type have."
    return f"The {where} is not valid: {error['msg']}. Got {shown} instead."


# --- connections and live sessions --------------------------------------------------------


class Connection:
    """One websocket, with its own outgoing queue so a slow socket never holds up others."""

    def __init__(self, websocket: WebSocket, kind: Purpose, student_id: str) -> None:
        self.websocket = websocket
        self.kind = kind
        self.student_id = student_id
        self.robot_name: str | None = None  # set when a robot connection sends ``attach``
        self._queue: asyncio.Queue[dict[str, Any] | None] = asyncio.Queue(MAX_QUEUED_MESSAGES)
        self._task = asyncio.create_task(self._pump())
        self._closer: asyncio.Task[None] | None = None

    def send(self, message: dict[str, Any]) -> None:
        if self._closer is not None:
            return  # given up: being closed, nothing more goes out on it
        try:
            self._queue.put_nowait(message)
        except asyncio.QueueFull:
            log.warning("closing a stuck %s socket of student %s", self.kind, self.student_id)
            self._task.cancel()
            self._give_up()

    def _give_up(self) -> None:
        """Really close a socket the server no longer sends on, so the tablet reconnects (and
        nobody types into a socket that will never answer)."""

        if self._closer is not None:
            return

        async def close() -> None:
            with contextlib.suppress(Exception):
                await self.websocket.close(code=CLOSE_GIVEN_UP, reason="not keeping up")

        self._closer = asyncio.get_running_loop().create_task(close())

    async def _pump(self) -> None:
        while True:
            message = await self._queue.get()
            if message is None:
                return
            try:
                await self.websocket.send_text(
                    json.dumps(message, separators=(",", ":"), allow_nan=False)
                )
            except Exception:  # noqa: BLE001  (the socket went away: close it; the receive loop notices)
                self._give_up()
                return

    async def close(self, code: int | None = None, reason: str = "") -> None:
        """Flush what is queued, then stop (and close the socket with ``code`` if given)."""
        with contextlib.suppress(asyncio.QueueFull):
            self._queue.put_nowait(None)
        with contextlib.suppress(Exception, asyncio.CancelledError):
            await asyncio.wait_for(self._task, timeout=2.0)
        if code is not None:
            with contextlib.suppress(Exception):
                await self.websocket.close(code=code, reason=reason)


@dataclass
class RobotSpeech:
    """The utterances of one ``say`` the attached robot has not reported spoken yet, in order,
    and the timer that gives up on it after ``robot_speech_timeout_s`` of silence."""

    seq: int
    pending: list[str]
    timer: asyncio.TimerHandle | None = None


RobotStatus = Literal["none", "attached", "silent"]
#: How many past ``say`` messages' utterance ids a robot may still report on.
REMEMBERED_SAYS = 16


@dataclass
class LiveStudent:
    """A child with at least one socket open: their session and who is listening."""

    student_id: str
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    session: TutorSession | None = None
    loaded: bool = False
    tablets: set[Connection] = field(default_factory=set)
    robots: set[Connection] = field(default_factory=set)
    seq: int = 0
    sessions_completed: int = 0
    last_ended_ms: int | None = None
    position: str = ""
    position_since: float = field(default_factory=time.monotonic)
    last_view: dict[str, Any] | None = None
    test: TestRun | None = (
        None  # the test set for the child (the study service's pending test), as saved
    )
    test_version: int = 0
    speaking_robot: Connection | None = None  # the physical robot that sent ``attach`` last
    robot_silent: bool = False  # it let an utterance time out and has not reported since
    speech: RobotSpeech | None = None  # what the tablet waits for the robot to say
    said_ids: deque[set[str]] = field(default_factory=lambda: deque(maxlen=REMEMBERED_SAYS))

    @property
    def robot_status(self) -> RobotStatus:
        if self.speaking_robot is None:
            return "none"
        return "silent" if self.robot_silent else "attached"

    @property
    def taking_test(self) -> bool:
        """Whether the tablet shows the test: one is set and no session is running."""
        return self.test is not None and (self.session is None or self.session.phase == "ended")


@dataclass(frozen=True)
class LiveSessionInfo:
    """A child currently connected, for the researcher's live view."""

    student_id: str
    tablets: int
    robots: int
    session_active: bool
    session_number: int
    phase: str
    attempt: int
    time_left_s: float
    robot: RobotStatus = "none"  # a physical robot speaking, silent, or the on-screen one only


def state_position(state: dict[str, Any] | None) -> str:
    """A digest of the child's committed state: it changes with every accepted input."""
    text = json.dumps(state, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def test_position(run: TestRun, version: int) -> str:
    """A digest of the saved test run: it changes with every accepted test input."""
    return state_position({"test": run.to_state(), "version": version})


def test_begun(run: TestRun) -> bool:
    return run.question_index > 0 or bool(run.boxes)


def tablet_view(view: dict[str, Any]) -> dict[str, Any]:
    """The engine's view without what the child's screen has no use for (id, study arm)."""
    return {key: value for key, value in view.items() if key not in ("student_id", "condition")}


def annotated_utterances(utterances: list[Utterance], reply: Reply | None) -> list[dict[str, Any]]:
    """Utterances as JSON, each with what the screen does once it has been said: the boxes a
    worked example fills, the cell the robot plays in tic-tac-toe."""
    out: list[dict[str, Any]] = [u.to_dict() for u in utterances]
    if reply is None:
        return out
    help_view = (reply.view.get("help") or {}) if reply.view else {}
    if help_view.get("action") == "worked-example" and reply.decision is not None:
        narration = help_view["view"]["narration"]
        step = 0
        for item in out:
            if step < len(narration) and item["text"] == narration[step]["text"]:
                if narration[step]["fills"]:
                    item["fills"] = list(narration[step]["fills"])
                step += 1
    if reply.feedback is not None and reply.feedback.data.get("robot_move") is not None:
        for item in out:
            if item["text"] == ROBOT_TURN_LINE.text:
                item["reveal_cell"] = int(reply.feedback.data["robot_move"])
                break
    return out


# --- the hub ------------------------------------------------------------------------------


class SessionHub:
    """Live sessions by student, their sockets, and the periodic end-of-time check."""

    def __init__(self, runtime: Runtime, settings: Settings, study: StudyService) -> None:
        self.runtime = runtime
        self.settings = settings
        self.study = study
        self.tokens = TokenDirectory(settings.secret(), runtime.store)
        self.epoch = secrets.token_hex(4)
        self._pool = ThreadPoolExecutor(
            max_workers=settings.worker_threads, thread_name_prefix="tutor-engine"
        )
        self._live: dict[str, LiveStudent] = {}
        self._ticker: asyncio.Task[None] | None = None
        self._closed = False

    # --- life cycle -----------------------------------------------------------------------

    def start(self) -> None:
        """Start the end-of-time check (idempotent; also done on the first connection)."""
        if self._ticker is None or self._ticker.done():
            self._ticker = asyncio.get_running_loop().create_task(self._tick_forever())

    async def close(self) -> None:
        """Tell every socket the server is restarting, wait for engine calls to finish."""
        self._closed = True
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._ticker
        for live in list(self._live.values()):
            if live.speech is not None and live.speech.timer is not None:
                live.speech.timer.cancel()
            for connection in list(live.tablets | live.robots):
                await connection.close(CLOSE_SERVER_RESTART, "server restarting")
        self._pool.shutdown(wait=True)

    # --- queries for pages and the dashboard ------------------------------------------------

    def student_by_join_code(self, code: str) -> StudentRecord | None:
        """The student with this join code (as typed, or in upper or lower case)."""
        for candidate in join_code_forms(code):
            student = self.runtime.store.student_by_join_code(candidate)
            if student is not None:
                return student
        return None

    def join_codes(self) -> list[str]:
        """Every join code the study has given out."""
        return self.runtime.store.join_codes()

    def live_sessions(self) -> list[LiveSessionInfo]:
        """Children with a socket open now, by student id."""
        out = []
        for live in sorted(self._live.values(), key=lambda x: x.student_id):
            session = live.session
            # A session is only read while no engine call is changing it (its lock is free).
            view = live.last_view if session is None or live.lock.locked() else session.view()
            out.append(
                LiveSessionInfo(
                    student_id=live.student_id,
                    tablets=len(live.tablets),
                    robots=len(live.robots),
                    session_active=view is not None and view["phase"] != "ended",
                    session_number=0 if view is None else view["session_number"],
                    phase="ended" if view is None else view["phase"],
                    attempt=0 if view is None else view["attempt"],
                    time_left_s=0.0 if view is None else view["time_left_s"],
                    robot=live.robot_status,
                )
            )
        return out

    def active_student_ids(self) -> list[str]:
        """Connected children whose session is running."""
        return [info.student_id for info in self.live_sessions() if info.session_active]

    async def end_session(self, student_id: str, reason: str = "stopped by researcher") -> bool:
        """End the child's running session now (a researcher's stop), telling their tablets.

        Returns whether a session was running. Use this rather than the engine directly, so the
        hub's live copy of the session stays the one in the database.
        """
        live = self._live_for(student_id)
        try:
            async with live.lock:
                session = await self._load(live)
                if session is None or session.phase == "ended":
                    return False
                reply = await self._call(lambda: session.end(reason))
                self._moved(live)
                self._broadcast(live, "stopped", reply.utterances, reply)
                return True
        finally:
            await self._forget_if_unused(live)

    async def pending_test_changed(self, student_id: str) -> None:
        """Re-read the child's pending test after the dashboard set or withdrew one, and show
        the child's connected tablets where they now stand."""
        live = self._live.get(student_id)
        if live is None:
            return
        async with live.lock:
            await self._load(live)
            had_test = live.taking_test
            await self._reload_test(live)
            run = live.test
            if run is not None and live.taking_test:
                live.seq += 1
                update = self._test_update(
                    live, run, "test_resumed" if test_begun(run) else "test_pending", []
                )
                for connection in list(live.tablets):
                    connection.send(update)
            elif had_test and (live.session is None or live.session.phase == "ended"):
                self._moved(live)
                self._broadcast(live, "connected", [], None)

    # --- sockets ----------------------------------------------------------------------------

    async def attach_tablet(self, websocket: WebSocket, student_id: str) -> Connection:
        """Register an accepted tablet socket and send it where the session stands."""
        self.start()
        live = self._live_for(student_id)
        connection = Connection(websocket, "tablet", student_id)
        live.tablets.add(connection)
        async with live.lock:
            session = await self._load(live)
            if live.test is not None and live.taking_test:
                await self._show_test(live, live.test, connection)
                return connection
            if session is not None and session.phase != "ended" and session.time_left_s() <= 0:
                # No tablet was here when the time ran out (this one is the first back): the
                # session ended then, not now.
                abandoned = live.tablets == {connection}
                reply = await self._call(lambda: session.end_if_time_up(abandoned=abandoned))
                if reply is not None:
                    self._moved(live)
                    self._broadcast(live, "ended", reply.utterances, reply)
                    return connection
            if session is not None and session.phase != "ended":
                self._send_update(live, connection, "resumed", session.resume_lines(), None)
            else:
                self._send_update(live, connection, "connected", [], None)
        return connection

    async def attach_robot(self, websocket: WebSocket, student_id: str) -> Connection:
        self.start()
        live = self._live_for(student_id)
        connection = Connection(websocket, "robot", student_id)
        live.robots.add(connection)
        async with live.lock:
            session = await self._load(live)
            view = None if session is None else session.view()
            connection.send(robot.hello_message(epoch=self.epoch, view=view))
            if view is not None and view["phase"] != "ended":
                connection.send(robot.state_message(seq=max(live.seq, 1), view=view))
        return connection

    async def detach(self, connection: Connection) -> None:
        live = self._live.get(connection.student_id)
        if live is not None:
            live.tablets.discard(connection)
            live.robots.discard(connection)
            if live.speaking_robot is connection:
                live.speaking_robot = None
                self._robot_finished(live, "detached")
                # Logged even when the socket's handler is being cancelled (a server shutdown).
                await asyncio.shield(
                    self._log_robot_locked(
                        live, EventType.ROBOT_DETACHED, robot=connection.robot_name
                    )
                )
        await connection.close()
        if live is not None:
            await self._forget_if_unused(live)

    async def robot_message(self, connection: Connection, text: str | None) -> None:
        """One frame from a robot: a ping, ``attach``, or a report on an utterance it was sent.
        Anything else is answered with an error and changes nothing."""
        try:
            message = robot.parse_robot_input(text)
        except robot.BadRobotMessage as exc:
            connection.send(robot.error_message(exc.code, str(exc)))
            return
        if isinstance(message, robot.RobotPing):
            connection.send(robot.PongMessage().model_dump())
            return
        live = self._live_for(connection.student_id)
        if isinstance(message, robot.RobotAttach):
            async with live.lock:
                connection.robot_name = message.robot
                live.speaking_robot, live.robot_silent = connection, False
                connection.send(
                    robot.AttachedMessage(
                        robot=message.robot, timeout_s=self.settings.robot_speech_timeout_s
                    ).model_dump()
                )
                await self._log_robot(live, EventType.ROBOT_ATTACHED, robot=message.robot)
            return
        if connection is not live.speaking_robot:
            connection.send(
                robot.error_message(
                    "not_attached",
                    'Send {"type": "attach", "robot": NAME} before reporting speech; nothing was '
                    "changed.",
                )
            )
            return
        if not any(message.utterance_id in ids for ids in live.said_ids):
            connection.send(
                robot.error_message(
                    "unknown_utterance",
                    f"No utterance {message.utterance_id!r} was sent to this robot recently; "
                    "nothing was changed.",
                )
            )
            return
        live.robot_silent = False  # it is speaking again: the next say waits for it
        speech = live.speech
        if speech is None or message.utterance_id not in speech.pending:
            # a late report (after a timeout) or a gesture after its speech: nothing to wait for
            return
        if isinstance(message, robot.SpeechDone):
            del speech.pending[: speech.pending.index(message.utterance_id) + 1]
            if not speech.pending:
                self._robot_finished(live, "spoken")
                return
        self._wait_for_robot(live, speech)

    async def tablet_message(
        self, connection: Connection, text: str | None, data: bytes | None
    ) -> None:
        """Handle one frame from a tablet; problems are answered with an error, changing nothing."""
        try:
            message = parse_tablet_message(text, data, self.settings.max_message_bytes)
        except BadMessage as exc:
            connection.send(_error(exc.code, str(exc)))
            return
        if isinstance(message, PingMessage):
            connection.send({"type": "pong"})
            return
        live = self._live_for(connection.student_id)
        async with live.lock:
            try:
                await self._handle(live, connection, message)
            except BadMessage as exc:
                connection.send(_error(exc.code, str(exc)))
            except UNAVAILABLE_ERRORS as exc:
                # Nothing was committed, so nothing is acknowledged; the tablet waits and sends
                # the same input again, and the session is reloaded from the database then.
                log.warning(
                    "the database could not take an input of student %s: %s", live.student_id, exc
                )
                live.session, live.loaded = None, False
                connection.send(
                    {**_error("waiting", WAITING_MESSAGE), "retry_after_s": RETRY_AFTER_S}
                )
            except Exception:  # any failure is logged (log.exception) and reported to the tablet
                # The engine restores its last committed state on a failure; reload it from the
                # database next time in case the failure was the database itself.
                log.exception("a tablet input of student %s failed", live.student_id)
                live.session, live.loaded = None, False
                connection.send(
                    _error(
                        "server_error", "The tutor could not take this just now. Please try again."
                    )
                )

    # --- inputs -----------------------------------------------------------------------------

    async def _handle(
        self, live: LiveStudent, connection: Connection, message: SessionInput
    ) -> None:
        session = await self._load(live)
        if isinstance(message, (AnswerMessage, HelpMessage)) and live.speech is not None:
            raise BadMessage(
                "robot_speaking",
                "The robot is still speaking; answer once it has finished. Nothing was changed.",
            )
        if isinstance(message, TEST_INPUTS):
            await self._test_input(live, connection, message)
            return
        if isinstance(message, StartMessage):
            if session is not None and session.phase != "ended":
                self._send_update(live, connection, "resumed", session.resume_lines(), None)
                return
            await self._reload_test(live)  # a test set since the tablet connected comes first
            if live.test is not None:
                await self._start_test(live, live.test, connection)
                return
            session = await self._call(lambda: self.runtime.engine.open_session(live.student_id))
            live.session = session
            self._moved(live)
            self._broadcast(live, "started", session.opening(), None)
            await self._log_robot_at_start(live)
            return
        if session is None or session.phase == "ended":
            raise BadMessage(
                "no_session", 'No session is running. Send {"type": "start"} to start one.'
            )
        if message.position != live.position:
            self._send_update(live, connection, "resumed", [], None)
            raise BadMessage(
                "stale",
                "The session has moved on since this was sent (another tablet?); nothing was "
                "changed.",
            )
        try:
            if isinstance(message, AnswerMessage):
                seconds = self._plausible_seconds(live, message.seconds)
                reply = await self._call(lambda: session.submit_answer(message.text, seconds))
            else:
                reply = await self._call(lambda: session.submit_help_input(message.value))
        except WrongPhaseError as exc:
            raise BadMessage("wrong_phase", str(exc)) from None
        except SessionEndedError as exc:
            raise BadMessage("no_session", str(exc)) from None
        self._moved(live)
        event = "ended" if reply.kind == "ended" else "reply"
        self._broadcast(live, event, reply.utterances, reply)

    # --- tests on the tablet -----------------------------------------------------------------

    async def _show_test(self, live: LiveStudent, run: TestRun, connection: Connection) -> None:
        """A tablet connects while a test is set: offer it, or carry on where the child was."""
        if run.finished:  # saved finished, not yet recorded (a crash in between): record it now
            await self._finish_test(live, run)
        elif test_begun(run):
            connection.send(self._test_update(live, run, "test_resumed", run.resume_lines()))
        else:
            connection.send(self._test_update(live, run, "test_pending", []))

    async def _start_test(self, live: LiveStudent, run: TestRun, connection: Connection) -> None:
        """The child pressed start with a test set: the robot introduces it."""
        if run.finished:
            await self._finish_test(live, run)
        elif test_begun(run):
            connection.send(self._test_update(live, run, "test_resumed", run.resume_lines()))
        else:
            self._broadcast_test(live, run, "test_started", run.opening())

    async def _test_input(
        self,
        live: LiveStudent,
        connection: Connection,
        message: TestBoxMessage | TestAnswerMessage | TestSkipMessage,
    ) -> None:
        """One input to the test: checked on a copy of the run, saved, then told to every
        tablet; a refused input changes nothing."""
        run = live.test
        if run is None or not live.taking_test:
            raise BadMessage(
                "no_test", "No test is being taken on this tablet now; nothing was changed."
            )
        if run.finished:  # saved finished but not recorded (the recording failed): record it now
            await self._finish_test(live, run)
            raise BadMessage("stale", "The test is already finished; nothing was changed.")
        if message.position != live.position or message.question != run.question_index + 1:
            connection.send(self._test_update(live, run, "test_resumed", []))
            raise BadMessage(
                "stale",
                "The test has moved on since this was sent (another tablet?); nothing was changed.",
            )
        updated = TestRun.from_state(run.to_state())
        try:
            if isinstance(message, TestBoxMessage):
                updated.fill_box(message.box, message.value)
            elif isinstance(message, TestAnswerMessage):
                updated.answer(message.text)
            else:
                updated.skip()
        except InvalidTestInput as exc:
            raise BadMessage("invalid_test_input", str(exc)) from None
        store, version = self.runtime.store, live.test_version
        try:
            live.test_version = await self._call(
                lambda: store.put_pending_test(
                    live.student_id,
                    kind=updated.kind,
                    state=updated.to_state(),
                    expected_version=version,
                )
            )
        except StalePendingTestError:  # withdrawn or set again from the dashboard meanwhile
            await self._reload_test(live)
            if live.test is not None and live.taking_test:
                connection.send(self._test_update(live, live.test, "test_resumed", []))
            else:
                self._send_update(live, connection, "connected", [], None)
            raise BadMessage(
                "stale", "The test was changed from the dashboard; nothing was changed."
            ) from None
        live.test = updated
        self._moved_test(live, updated)
        if updated.finished:
            await self._finish_test(live, updated)
            return
        moved_on = updated.question_index != run.question_index
        self._broadcast_test(
            live, updated, "test_input", updated.question_lines() if moved_on else []
        )

    async def _finish_test(self, live: LiveStudent, run: TestRun) -> None:
        """Record the finished test; after a pretest the first session starts at once."""
        score, student_id, kind = run.score(), live.student_id, run.kind
        await self._call(lambda: self.study.record_tablet_result(student_id, kind, score))
        live.test, live.test_version = None, 0
        closing = run.closing()
        if kind == "pretest" and (live.session is None or live.session.phase == "ended"):
            session = await self._call(lambda: self.runtime.engine.open_session(student_id))
            live.session = session
            self._moved(live)
            self._broadcast(live, "started", [*closing, *session.opening()], None)
            await self._log_robot_at_start(live)
            return
        self._moved(live)
        live.seq += 1
        update = self._test_update(live, run, "test_finished", closing)
        for connection in list(live.tablets):
            connection.send(update)
        self._tell_robots(live, "ended", update["utterances"])

    async def _reload_test(self, live: LiveStudent) -> None:
        """Read the child's pending test again (the dashboard may have set or withdrawn one)."""
        store, student_id = self.runtime.store, live.student_id
        live.test, live.test_version = self._pending_run(
            await self._call(lambda: store.get_pending_test(student_id))
        )
        if live.test is not None and live.taking_test:
            self._moved_test(live, live.test)

    def _pending_run(self, pending: PendingTestRecord | None) -> tuple[TestRun | None, int]:
        if pending is None:
            return None, 0
        try:
            return TestRun.from_state(pending.state), pending.version
        except ValueError:  # a saved run this version cannot read: the researcher can withdraw it
            log.exception(
                "the pending %s of student %s cannot be read", pending.kind, pending.student_id
            )
            return None, 0

    def _moved_test(self, live: LiveStudent, run: TestRun) -> None:
        """Record the position of the saved test run; as :meth:`_moved` for sessions."""
        position = test_position(run, live.test_version)
        if position != live.position:
            live.position = position
            live.position_since = time.monotonic()

    def _test_update(
        self, live: LiveStudent, run: TestRun, kind: str, utterances: list[Utterance]
    ) -> dict[str, Any]:
        live.last_view = None
        return {
            "type": "update",
            "seq": live.seq,
            "event": "test",
            "kind": kind,
            "utterances": [u.to_dict() for u in utterances],
            "view": None,
            "test": run.view(),
            "position": live.position,
            "session_active": False,
            "sessions_completed": live.session.sessions_completed
            if live.session is not None
            else live.sessions_completed,
            "feedback": None,
        }

    def _broadcast_test(
        self, live: LiveStudent, run: TestRun, kind: str, utterances: list[Utterance]
    ) -> None:
        live.seq += 1
        update = self._test_update(live, run, kind, utterances)
        for connection in list(live.tablets):
            connection.send(update)
        self._tell_robots(
            live, "started" if kind == "test_started" else "reply", update["utterances"]
        )

    def _tell_robots(
        self, live: LiveStudent, event: robot.SayCause, utterances: list[dict[str, Any]]
    ) -> None:
        """The robot channel hears what the robot says during a test (no state: no session runs)."""
        self._number_utterances(live, utterances)
        if not live.robots or not utterances:
            return
        say = robot.say_message(
            seq=live.seq,
            event=event,
            kind=None,
            help_action=None,
            utterances=utterances,
            timestamp_ms=self.runtime.engine.clock.now_ms(),
        )
        for connection in list(live.robots):
            connection.send(say)

    def _plausible_seconds(self, live: LiveStudent, seconds: float) -> float:
        limit = self.settings.max_attempt_seconds
        on_screen = time.monotonic() - live.position_since + SECONDS_SLACK
        if not 0 <= seconds <= limit:
            raise BadMessage(
                "implausible_seconds",
                f"The 'seconds' of an answer must be in 0..{limit:g}. Got {seconds!r} instead.",
            )
        if seconds > on_screen:
            raise BadMessage(
                "implausible_seconds",
                f"The 'seconds' of an answer cannot exceed the {on_screen:.1f} s this question "
                f"has been on screen. Got {seconds!r} instead.",
            )
        return float(seconds)

    # --- the engine, in the thread pool -------------------------------------------------------

    async def _call(self, function: Callable[[], T]) -> T:
        return await asyncio.get_running_loop().run_in_executor(self._pool, function)

    async def _load(self, live: LiveStudent) -> TutorSession | None:
        """The child's session in progress (opened from the database the first time), or
        ``None`` when none is running. Never starts a session."""
        if live.loaded:
            return live.session
        engine, store = self.runtime.engine, self.runtime.store

        def load() -> tuple[TutorSession | None, PendingTestRecord | None]:
            return engine.saved_session(live.student_id), store.get_pending_test(live.student_id)

        saved, pending = await self._call(load)
        session = None if saved is None or saved.phase == "ended" else saved
        live.session, live.loaded = session, True
        live.test, live.test_version = self._pending_run(pending)
        live.sessions_completed = 0 if saved is None else saved.sessions_completed
        live.last_ended_ms = None if saved is None else saved.last_ended_ms
        if live.test is not None and live.taking_test:
            position = test_position(live.test, live.test_version)
        else:
            position = state_position(None if session is None else session.to_state())
        if position != live.position:  # reloaded after a failure: the same question stays on screen
            live.position, live.position_since = position, time.monotonic()
        return session

    def _moved(self, live: LiveStudent) -> None:
        """Record the position after an engine call; its clock restarts only if it changed."""
        position = state_position(None if live.session is None else live.session.to_state())
        if position != live.position:
            live.position = position
            live.position_since = time.monotonic()

    # --- sending ------------------------------------------------------------------------------

    def _update(
        self, live: LiveStudent, event: str, utterances: list[Utterance], reply: Reply | None
    ) -> dict[str, Any]:
        session = live.session
        view = (
            reply.view if reply is not None else (session.view() if session is not None else None)
        )
        active = view is not None and view["phase"] != "ended"
        live.last_view = view
        completed = session.sessions_completed if session is not None else live.sessions_completed
        ended_ms = session.last_ended_ms if session is not None else live.last_ended_ms
        just_ended = (
            not active
            and ended_ms is not None
            and self.runtime.engine.clock.now_ms() - ended_ms < GOODBYE_HOURS * 3_600_000
        )
        return {
            "type": "update",
            "seq": live.seq,
            "event": event,
            "kind": None if reply is None else reply.kind,
            "utterances": annotated_utterances(utterances, reply),
            "view": None if view is None else tablet_view(view),
            "position": live.position,
            "session_active": active,
            "sessions_completed": completed,
            "just_ended": just_ended,
            "solution": None if reply is None else reply.solution,
            "feedback": None
            if reply is None or reply.feedback is None
            else {
                "accepted": reply.feedback.accepted,
                "finished": reply.feedback.finished,
                "data": reply.feedback.data,
            },
        }

    def _send_update(
        self,
        live: LiveStudent,
        connection: Connection,
        event: str,
        utterances: list[Utterance],
        reply: Reply | None,
    ) -> None:
        connection.send(self._update(live, event, utterances, reply))

    def _broadcast(
        self, live: LiveStudent, event: str, utterances: list[Utterance], reply: Reply | None
    ) -> None:
        live.seq += 1
        update = self._update(live, event, utterances, reply)
        self._number_utterances(live, update["utterances"])
        self._robot_finished(live, "superseded")
        awaited = live.robot_status == "attached" and bool(update["utterances"])
        update["robot_speaks"] = awaited
        if awaited:
            speech = live.speech = RobotSpeech(live.seq, [u["id"] for u in update["utterances"]])
            self._wait_for_robot(live, speech)
        for connection in list(live.tablets):
            connection.send(update)
        if not live.robots:
            return
        view = update["view"]
        help_view = (view or {}).get("help")
        say = robot.say_message(
            seq=live.seq,
            event=event,  # type: ignore[arg-type]
            kind=update["kind"],
            help_action=None if help_view is None else help_view["action"],
            utterances=update["utterances"],
            timestamp_ms=self.runtime.engine.clock.now_ms(),
            awaited=awaited,
            game_result=None
            if reply is None or reply.feedback is None
            else reply.feedback.data.get("result"),
        )
        decision = None
        if reply is not None and reply.decision is not None:
            decision = robot.decision_message(
                seq=live.seq, decision=reply.decision, layout=self.runtime.engine.layout
            )
        state = None if view is None else robot.state_message(seq=live.seq, view=view)
        for connection in list(live.robots):
            if decision is not None:
                connection.send(decision)
            if update["utterances"]:
                connection.send(say)
            if state is not None:
                connection.send(state)

    # --- the physical robot -------------------------------------------------------------------

    def _number_utterances(self, live: LiveStudent, utterances: list[dict[str, Any]]) -> None:
        """Give each utterance its id (``"{seq}.{index}"``) and remember them for the robot's
        reports."""
        for index, utterance in enumerate(utterances):
            utterance["id"] = robot.utterance_id(live.seq, index)
        if utterances:
            live.said_ids.append({u["id"] for u in utterances})

    def _wait_for_robot(self, live: LiveStudent, speech: RobotSpeech) -> None:
        """(Re)start the silence timer of what the robot is saying."""
        if speech.timer is not None:
            speech.timer.cancel()
        loop = asyncio.get_running_loop()
        speech.timer = loop.call_later(
            self.settings.robot_speech_timeout_s,
            lambda: loop.create_task(self._robot_timed_out(live, speech)),
        )

    def _robot_finished(
        self, live: LiveStudent, reason: Literal["spoken", "timeout", "detached", "superseded"]
    ) -> None:
        """Stop waiting for the robot and let the child's tablets go on."""
        speech, live.speech = live.speech, None
        if speech is None:
            return
        if speech.timer is not None:
            speech.timer.cancel()
        done = {"type": "robot_done", "seq": speech.seq, "reason": reason}
        for connection in list(live.tablets):
            connection.send(done)

    async def _robot_timed_out(self, live: LiveStudent, speech: RobotSpeech) -> None:
        """The robot said nothing for the timeout: the session goes on with the on-screen robot."""
        async with live.lock:
            if live.speech is not speech:
                return
            live.robot_silent = True
            first_unspoken = speech.pending[0]
            self._robot_finished(live, "timeout")
            robot_name = None if live.speaking_robot is None else live.speaking_robot.robot_name
            await self._log_robot(
                live,
                EventType.ROBOT_TIMEOUT,
                robot=robot_name,
                utterance_id=first_unspoken,
                timeout_s=self.settings.robot_speech_timeout_s,
            )

    async def _log_robot_at_start(self, live: LiveStudent) -> None:
        """A session starts with a physical robot already attached: the log says so."""
        if live.speaking_robot is not None:
            await self._log_robot(
                live, EventType.ROBOT_ATTACHED, robot=live.speaking_robot.robot_name
            )

    async def _log_robot_locked(self, live: LiveStudent, type_: EventType, **data: Any) -> None:
        async with live.lock:
            await self._log_robot(live, type_, **data)

    async def _log_robot(self, live: LiveStudent, type_: EventType, **data: Any) -> None:
        """Log a robot event in the running session (none is logged between sessions)."""
        session = live.session
        if session is None or session.phase == "ended":
            return
        try:
            await self._call(lambda: session.record(type_, **data))
        except Exception:  # the session goes on; the failure is in the server's log
            log.exception("logging %s for student %s failed", type_, live.student_id)

    # --- bookkeeping --------------------------------------------------------------------------

    def _live_for(self, student_id: str) -> LiveStudent:
        live = self._live.get(student_id)
        if live is None:
            live = self._live[student_id] = LiveStudent(student_id)
        return live

    async def _forget_if_unused(self, live: LiveStudent) -> None:
        async with live.lock:
            if not live.tablets and not live.robots and self._live.get(live.student_id) is live:
                del self._live[live.student_id]

    async def _tick_forever(self) -> None:
        last_abandoned_check = -float("inf")
        while not self._closed:
            if time.monotonic() - last_abandoned_check >= ABANDONED_CHECK_SECONDS:
                last_abandoned_check = time.monotonic()
                try:
                    await self.end_abandoned_sessions()
                except Exception:  # the next check tries again; the failure is logged
                    log.exception("checking sessions without a tablet for their time limit failed")
            await asyncio.sleep(self.settings.time_check_seconds)
            for live in list(self._live.values()):
                session = live.session
                if live.lock.locked() or session is None:
                    continue  # busy: an input is being taken; look again next time
                if session.phase != "ended" and session.time_left_s() <= 0:
                    try:
                        await self._end_if_time_up(live)
                    except Exception:  # keep checking the others; the failure is logged
                        log.exception(
                            "ending the session of student %s at its time limit failed",
                            live.student_id,
                        )

    async def _end_if_time_up(self, live: LiveStudent) -> None:
        async with live.lock:
            session = live.session
            if session is None:
                return
            abandoned = not live.tablets
            reply = await self._call(lambda: session.end_if_time_up(abandoned=abandoned))
            if reply is not None:
                self._moved(live)
                self._broadcast(live, "ended", reply.utterances, reply)

    async def end_abandoned_sessions(self) -> list[str]:
        """End, at their time limit, the sessions of children with no tablet connected (the tab
        was closed, the tablet slept): the end is recorded when the time ran out, the live view
        and the posttest see it at once. Returns the students whose session was ended."""
        engine, store = self.runtime.engine, self.runtime.store
        connected = {student_id for student_id, live in self._live.items() if live.tablets}

        def sweep() -> list[str]:
            return [
                student.student_id
                for student in store.list_students()
                if student.student_id not in connected
                and engine.past_time_limit(store.load_state(student.student_id))
            ]

        due = await self._call(sweep)
        done = []
        for student_id in due:
            live = self._live_for(student_id)
            try:
                async with live.lock:
                    if live.tablets:
                        continue  # a tablet came back meanwhile: its own check ends it
                    session = await self._load(live)
                    if session is None or session.phase == "ended":
                        continue
                    reply = await self._call(partial(session.end_if_time_up, abandoned=True))
                    if reply is not None:
                        self._moved(live)
                        self._broadcast(live, "ended", reply.utterances, reply)
                        done.append(student_id)
            finally:
                await self._forget_if_unused(live)
        return done


#: What a tablet is told while the database cannot take inputs, and how soon to try again.
WAITING_MESSAGE = (
    "Waiting for the tutor to be ready again. Your answer was not saved yet; it will be sent again."
)
RETRY_AFTER_S = 2.0


def _error(code: str, message: str) -> dict[str, Any]:
    return {"type": "error", "code": code, "message": message}
