"""The robot channel: every utterance and gesture of a session, for a robot to follow.

A robot (the full-screen ``/robot`` page on a second device, or an adapter driving a physical
robot) subscribes to the websocket ``/robot/{robot_key}``. The robot key of a session is a
capability separate from the tablet's token: it lets a subscriber hear what the robot says and,
once it has sent ``attach``, report when it has spoken each utterance (so the tablet waits for
a physical robot), never answer for the child. The message format is documented in
``docs/robot-protocol.md`` and defined by the pydantic models below, which the server uses to
build every message it sends and to validate every message it receives.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Final, Literal

import numpy as np
from fastapi import APIRouter, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from atpomdp.domain.model import StateLayout
from atpomdp.tutoring import script
from atpomdp.tutoring.actions import HelpAction, UtteranceKind
from atpomdp.tutoring.policies import Decision
from atpomdp.tutoring.session import Phase
from atpomdp.web import secure_page_headers, templates
from atpomdp.web.auth import FormFields
from atpomdp.web.joining import JOIN_CODE_MAX, join_code_refusal, try_join_code
from atpomdp.web.serving import receive_frames

PROTOCOL: Final = "atpomdp-robot"
PROTOCOL_VERSION = 2
#: Close code sent to a subscriber whose robot key names no session.
CLOSE_UNKNOWN_KEY = 4404

#: Utterance ids are ``"{seq}.{index}"``: the ``seq`` of their ``say`` and the place in it.
UTTERANCE_ID_PATTERN = r"^[1-9][0-9]{0,9}\.(0|[1-9][0-9]{0,3})$"

#: What in the session made the tutor speak (a ``say`` message's ``event``).
SayCause = Literal["started", "reply", "resumed", "ended", "stopped"]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RobotUtterance(_Message):
    """One thing to say, with the gesture to make while saying it.

    ``fills`` (worked example): box ids the screen fills in once this has been said.
    ``reveal_cell`` (tic-tac-toe): the cell the robot plays once this has been said.
    """

    id: str = Field(pattern=UTTERANCE_ID_PATTERN)
    text: str
    gesture: str | None = None
    kind: UtteranceKind | None = None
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
    """Utterances to say in order; ``seq`` grows by one per message within an ``epoch``.

    ``game_result``: who won the tic-tac-toe game this message ends, else ``None``.
    ``awaited``: whether the tablet waits for this robot's ``speech_done`` reports (it sent
    ``attach`` and has not gone silent).
    """

    type: Literal["say"] = "say"
    seq: int = Field(ge=1)
    event: SayCause
    kind: Literal["invalid", "right", "wrong", "help", "ended"] | None
    help_action: str | None
    utterances: list[RobotUtterance]
    timestamp_ms: int
    awaited: bool = False
    game_result: Literal["child", "robot", "draw"] | None = None


class BeliefSummary(_Message):
    """The belief at a decision: P(knowledge level), lowest first, and P(high engagement)."""

    knowledge: list[float]
    engaged: float = Field(ge=0, le=1)


class DecisionMessage(_Message):
    """The help action chosen before an attempt, sent before the ``say`` of the same ``seq``."""

    type: Literal["decision"] = "decision"
    seq: int = Field(ge=1)
    action: str
    value: float
    action_values: dict[str, float]
    alternative_action: str
    belief: BeliefSummary


class AttachedMessage(_Message):
    """The answer to ``attach``: from the next ``say`` on the tablet waits for this robot."""

    type: Literal["attached"] = "attached"
    robot: str
    timeout_s: float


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
    HelloMessage
    | SayMessage
    | StateMessage
    | DecisionMessage
    | AttachedMessage
    | ErrorMessage
    | PongMessage,
    Field(discriminator="type"),
]
#: Validates any message the robot channel sends (used by the tests and by adapters in Python).
robot_message_adapter: TypeAdapter[Any] = TypeAdapter(RobotMessage)


# --- messages from the robot ------------------------------------------------------------------

#: Largest frame a robot may send; its messages are a few dozen bytes.
MAX_ROBOT_FRAME_BYTES = 512


class _RobotInput(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class RobotPing(_RobotInput):
    type: Literal["ping"]


class RobotAttach(_RobotInput):
    """A physical robot declares itself: the tablet will wait for its speech reports."""

    type: Literal["attach"]
    robot: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. /-]+$")


class _UtteranceReport(_RobotInput):
    utterance_id: str = Field(pattern=UTTERANCE_ID_PATTERN)


class SpeechStarted(_UtteranceReport):
    type: Literal["speech_started"]


class SpeechDone(_UtteranceReport):
    type: Literal["speech_done"]


class GestureDone(_UtteranceReport):
    type: Literal["gesture_done"]


RobotInput = Annotated[
    RobotPing | RobotAttach | SpeechStarted | SpeechDone | GestureDone, Field(discriminator="type")
]
ROBOT_INPUT_TYPES = ("ping", "attach", "speech_started", "speech_done", "gesture_done")
#: The tablet's inputs: a robot that sends one is told the channel cannot act for the child.
TABLET_ONLY_TYPES = frozenset({"start", "answer", "help", "test_box", "test_answer", "test_skip"})
_robot_inputs: TypeAdapter[Any] = TypeAdapter(RobotInput)


class BadRobotMessage(ValueError):
    """A robot message that cannot be used; ``code`` names the kind of problem."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def parse_robot_input(
    text: str | None,
) -> RobotPing | RobotAttach | SpeechStarted | SpeechDone | GestureDone:
    """The robot's message in a frame, validated; raises :class:`BadRobotMessage`."""
    if text is None:
        raise BadRobotMessage("bad_message", "Messages must be JSON text frames, not binary.")
    if len(text.encode("utf-8", errors="replace")) > MAX_ROBOT_FRAME_BYTES:
        raise BadRobotMessage(
            "too_large", f"A robot message may have at most {MAX_ROBOT_FRAME_BYTES} bytes."
        )
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise BadRobotMessage("bad_message", f"The message is not valid JSON: {exc}.") from None
    if isinstance(data, dict) and data.get("type") in TABLET_ONLY_TYPES:
        raise BadRobotMessage(
            "read_only",
            f"The robot channel cannot act in the session: {data['type']!r} is the tablet's to "
            "send.",
        )
    try:
        return _robot_inputs.validate_python(data)
    except ValidationError as exc:
        error = exc.errors(include_url=False)[0]
        if error["type"] in (
            "union_tag_invalid",
            "union_tag_not_found",
            "model_type",
            "model_attributes_type",
        ):
            types = ", ".join(repr(name) for name in ROBOT_INPUT_TYPES)
            got = data.get("type") if isinstance(data, dict) else data
            raise BadRobotMessage(
                "bad_message",
                f"The 'type' of a robot message must be one of {types}. Got {got!r} instead.",
            ) from None
        where = ".".join(str(part) for part in error["loc"][1:]) or "message"
        raise BadRobotMessage(
            "bad_message",
            f"The {where!r} of a {error['loc'][0]!r} message is not valid: {error['msg']}.",
        ) from None


def say_message(
    *,
    seq: int,
    event: SayCause,
    kind: str | None,
    help_action: str | None,
    utterances: list[dict[str, Any]],
    timestamp_ms: int,
    awaited: bool = False,
    game_result: str | None = None,
) -> dict[str, Any]:
    message = SayMessage(
        seq=seq,
        event=event,
        kind=kind,
        help_action=help_action,
        utterances=[RobotUtterance(**u) for u in utterances],
        timestamp_ms=timestamp_ms,
        awaited=awaited,
        game_result=game_result,
    )
    return message.model_dump(exclude_none=False)


def decision_message(*, seq: int, decision: Decision, layout: StateLayout) -> dict[str, Any]:
    belief = np.asarray([decision.belief], dtype=float)  # (1, state)
    knowledge, engaged = (
        layout.knowledge_marginal(belief),
        layout.engagement_marginal(belief)[:, -1],
    )
    values = {action.label: float(decision.action_values[int(action)]) for action in HelpAction}
    return DecisionMessage(
        seq=seq,
        action=decision.action.label,
        value=values[decision.action.label],
        action_values=values,
        alternative_action=decision.alternative_action.label,
        belief=BeliefSummary(
            knowledge=[float(x) for x in knowledge[0]],
            engaged=float(min(1.0, max(0.0, engaged[0]))),
        ),
    ).model_dump()


def utterance_id(seq: int, index: int) -> str:
    return f"{seq}.{index}"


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
        return _robot_form(
            request, "This robot link is not valid. Type the join code instead.", 404
        )
    if session is None:
        return _robot_form(request, None, 200)
    response = templates.TemplateResponse(
        request, "robot.html", {"robot_key": session, **_speech(request)}
    )
    return _private(response)


@router.post("/robot", response_class=HTMLResponse)
async def robot_join(request: Request, fields: FormFields) -> Response:
    """The robot screen for the child whose join code is typed (the same limits as the
    tablet's join form)."""
    code = fields.get("code", "")[:JOIN_CODE_MAX]
    attempt = await try_join_code(request, code)
    if attempt.student is None:
        return _robot_form(request, join_code_refusal(attempt), 429 if attempt.slowed else 404)
    key = request.app.state.hub.tokens.robot_key(attempt.student.student_id)
    return RedirectResponse(f"/robot?session={key}", status_code=303)


@router.websocket("/robot/{session}")
async def robot_socket(websocket: WebSocket, session: str) -> None:
    """Subscribe to a session's utterances; an attached robot reports its speech (nothing else)."""
    hub = websocket.app.state.hub
    await websocket.accept()
    student_id = await run_in_threadpool(hub.tokens.student_for_robot_key, session)
    if student_id is None:
        await websocket.send_json(
            error_message("unknown_session", "No session has this robot key.")
        )
        await websocket.close(code=CLOSE_UNKNOWN_KEY, reason="unknown robot key")
        return
    connection = await hub.attach_robot(websocket, student_id)
    try:
        await receive_frames(
            websocket, lambda frame: hub.robot_message(connection, frame.get("text"))
        )
    finally:
        await hub.detach(connection)


def _speech(request: Request) -> dict[str, Any]:
    settings = request.app.state.settings
    return {
        "caption_ms_per_char": settings.caption_ms_per_char,
        "caption_min_ms": settings.caption_min_ms,
    }


def _robot_form(request: Request, error: str | None, status: int) -> Response:
    response = templates.TemplateResponse(
        request,
        "robot.html",
        {"robot_key": None, "error": error, **_speech(request)},
        status_code=status,
    )
    return _private(response)


def _private(response: Response) -> Response:
    return secure_page_headers(response)
