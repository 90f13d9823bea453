"""The robot channel: every utterance and gesture of a session, for a robot to follow.

A robot (the full-screen ``/robot`` page on a second device, or an adapter driving a physical
robot) subscribes to the websocket ``/robot/{robot_key}``. The robot key of a session is a
read-only capability, separate from the tablet's token: it lets a subscriber hear what the
robot says, never act in the session. The message format is documented in
``docs/robot-protocol.md`` and defined by the pydantic models below, which the server uses to
build every message.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from atpomdp.tutoring import script
from atpomdp.web import secure_page_headers, templates
from atpomdp.web.auth import FormFields
from atpomdp.web.joining import JOIN_CODE_MAX, join_code_refusal, try_join_code

PROTOCOL = "atpomdp-robot"
PROTOCOL_VERSION = 1
#: Close code sent to a subscriber whose robot key names no session.
CLOSE_UNKNOWN_KEY = 4404

Event = Literal["started", "reply", "resumed", "ended", "stopped"]
Phase = Literal["answer", "help", "ended"]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RobotUtterance(_Message):
    """One thing to say, with the gesture to make while saying it.

    ``fills`` (worked example): box ids the screen fills in once this has been said.
    ``reveal_cell`` (tic-tac-toe): the cell the robot plays once this has been said.
    """

    text: str
    gesture: str | None = None
    fills: list[str] | None = None
    reveal_cell: int | None = Field(default=None, ge=0, le=8)


class HelloMessage(_Message):
    """First message on every subscription."""

    type: Literal["hello"] = "hello"
    protocol: Literal["atpomdp-robot"] = PROTOCOL
    version: int = PROTOCOL_VERSION
    epoch: str
    session_active: bool
    phase: Phase
    gestures: list[str]


class SayMessage(_Message):
    """Utterances to say in order; ``seq`` grows by one per message within an ``epoch``."""

    type: Literal["say"] = "say"
    seq: int = Field(ge=1)
    event: Event
    kind: Literal["invalid", "right", "wrong", "help", "ended"] | None
    help_action: str | None
    utterances: list[RobotUtterance]
    timestamp_ms: int


class StateMessage(_Message):
    """What the tablet shows after the utterances of the same ``seq``."""

    type: Literal["state"] = "state"
    seq: int = Field(ge=1)
    phase: Phase
    session_number: int = Field(ge=0)
    attempt: int = Field(ge=0, le=3)
    help_action: str | None
    time_left_s: float = Field(ge=0)


class ErrorMessage(_Message):
    type: Literal["error"] = "error"
    code: str
    message: str


class PongMessage(_Message):
    type: Literal["pong"] = "pong"


RobotMessage = Annotated[
    HelloMessage | SayMessage | StateMessage | ErrorMessage | PongMessage, Field(discriminator="type")
]
#: Validates any message the robot channel sends (used by the tests and by adapters in Python).
robot_message_adapter: TypeAdapter[Any] = TypeAdapter(RobotMessage)


def say_message(
    *, seq: int, event: Event, kind: str | None, help_action: str | None,
    utterances: list[dict[str, Any]], timestamp_ms: int,
) -> dict[str, Any]:
    message = SayMessage(
        seq=seq, event=event, kind=kind, help_action=help_action,  # type: ignore[arg-type]
        utterances=[RobotUtterance(**u) for u in utterances], timestamp_ms=timestamp_ms,
    )
    return message.model_dump(exclude_none=False)


def state_message(*, seq: int, view: dict[str, Any]) -> dict[str, Any]:
    help_view = view.get("help")
    return StateMessage(
        seq=seq,
        phase=view["phase"],
        session_number=view["session_number"],
        attempt=view["attempt"],
        help_action=None if help_view is None else help_view["action"],
        time_left_s=view["time_left_s"],
    ).model_dump()


def hello_message(*, epoch: str, view: dict[str, Any] | None) -> dict[str, Any]:
    return HelloMessage(
        epoch=epoch,
        session_active=view is not None and view["phase"] != "ended",
        phase="ended" if view is None else view["phase"],
        gestures=sorted(script.GESTURES),
    ).model_dump()


def error_message(code: str, message: str) -> dict[str, Any]:
    return ErrorMessage(code=code, message=message).model_dump()


# --- routes -------------------------------------------------------------------------------

router = APIRouter()


@router.get("/robot", response_class=HTMLResponse)
def robot_page(request: Request, session: str | None = None) -> Response:
    """The robot alone, full screen, for a second device beside the tablet. Without a
    ``session`` (robot key) it asks for the child's join code."""
    hub = request.app.state.hub
    if session is not None and hub.tokens.student_for_robot_key(session) is None:
        return _robot_form(request, "This robot link is not valid. Type the join code instead.", 404)
    if session is None:
        return _robot_form(request, None, 200)
    response = templates.TemplateResponse(request, "robot.html", {"robot_key": session, **_speech(request)})
    return _private(response)


@router.post("/robot", response_class=HTMLResponse)
async def robot_join(request: Request, fields: FormFields) -> Response:
    """The robot screen for the child whose join code is typed (the same limits as the
    tablet's join form)."""
    code = fields.get("code", "")[: JOIN_CODE_MAX]
    attempt = await try_join_code(request, code)
    if attempt.student is None:
        return _robot_form(request, join_code_refusal(attempt), 429 if attempt.slowed else 404)
    key = request.app.state.hub.tokens.robot_key(attempt.student.student_id)
    return RedirectResponse(f"/robot?session={key}", status_code=303)


@router.websocket("/robot/{session}")
async def robot_socket(websocket: WebSocket, session: str) -> None:
    """Subscribe to a session's utterances; the channel is read-only (ping is answered)."""
    hub = websocket.app.state.hub
    await websocket.accept()
    student_id = await run_in_threadpool(hub.tokens.student_for_robot_key, session)
    if student_id is None:
        await websocket.send_json(error_message("unknown_session", "No session has this robot key."))
        await websocket.close(code=CLOSE_UNKNOWN_KEY, reason="unknown robot key")
        return
    connection = await hub.attach_robot(websocket, student_id)
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            hub.robot_message(connection, message.get("text"), message.get("bytes"))
    except WebSocketDisconnect:
        pass
    finally:
        await hub.detach(connection)


def _speech(request: Request) -> dict[str, Any]:
    settings = request.app.state.settings
    return {"caption_ms_per_char": settings.caption_ms_per_char, "caption_min_ms": settings.caption_min_ms}


def _robot_form(request: Request, error: str | None, status: int) -> Response:
    response = templates.TemplateResponse(
        request, "robot.html", {"robot_key": None, "error": error, **_speech(request)}, status_code=status
    )
    return _private(response)


def _private(response: Response) -> Response:
    return secure_page_headers(response)
