"""The child's pages: the start page, joining with a code, the tablet and its websocket.

A child reaches their tablet page ``/tablet/{token}`` by typing the join code a researcher gave
them (``/join``) or by starting a demo for a throw-away student. The token in the address is
the child's capability: derived from the server's secret and the student, unguessable, and the
only thing the tablet's websocket ``/ws/tablet/{token}`` accepts (see :mod:`atpomdp.web.hub`
for the messages).
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from atpomdp.service.study import DEMO_PREFIX
from atpomdp.web import secure_page_headers, templates
from atpomdp.web.auth import FormFields, client_address
from atpomdp.web.deps import HubDep, SettingsDep, StudyDep
from atpomdp.web.hub import CLOSE_UNKNOWN_TOKEN
from atpomdp.web.joining import JOIN_CODE_MAX, join_code_refusal, try_join_code
from atpomdp.web.limits import SlidingWindowLimiter
from atpomdp.web.serving import receive_frames

router = APIRouter()


def _page(request: Request, name: str, context: dict[str, Any], status_code: int = 200) -> Response:
    settings = request.app.state.settings
    base = {
        "allow_demo": settings.allow_demo,
        "caption_ms_per_char": settings.caption_ms_per_char,
        "caption_min_ms": settings.caption_min_ms,
    }
    response = templates.TemplateResponse(
        request, name, {**base, **context}, status_code=status_code
    )
    return secure_page_headers(response)


@router.get("/", response_class=HTMLResponse)
def start_page(request: Request) -> Response:
    return _page(request, "index.html", {})


@router.post("/demo")
def start_demo(request: Request, settings: SettingsDep, study: StudyDep, hub: HubDep) -> Response:
    """Create a throw-away demo student and open their tablet (a few per address a minute)."""
    if not settings.allow_demo:
        return _page(
            request, "index.html", {"error": "Demo sessions are switched off on this server."}, 403
        )
    starts: SlidingWindowLimiter = request.app.state.demo_starts
    client = client_address(request)
    wait = starts.retry_after(client)
    if wait is not None:
        message = (
            "Many demos were started from here just now. Please wait a minute, then try again."
        )
        page = _page(request, "index.html", {"error": message}, 429)
        page.headers["Retry-After"] = str(math.ceil(wait))
        return page
    starts.record(client)
    student = study.create_demo_student()
    return RedirectResponse(
        f"/tablet/{hub.tokens.tablet_token(student.student_id)}", status_code=303
    )


@router.get("/join", response_class=HTMLResponse)
def join_page(request: Request, code: str = "") -> Response:
    return _page(request, "join.html", {"code": code[:JOIN_CODE_MAX]})


@router.post("/join", response_class=HTMLResponse)
async def join(request: Request, fields: FormFields, hub: HubDep) -> Response:
    """Turn the join code a researcher gave into the child's tablet page."""
    code = fields.get("code", "")
    if len(code) > JOIN_CODE_MAX:
        message = "A join code has 6 letters and digits. Type the code you were given."
        return _page(request, "join.html", {"code": "", "error": message}, 422)
    if not code.strip():
        return _page(
            request, "join.html", {"code": code, "error": "Type the join code you were given."}, 422
        )
    attempt = await try_join_code(request, code)
    if attempt.student is None:
        status = 429 if attempt.slowed else 404
        return _page(
            request, "join.html", {"code": code, "error": join_code_refusal(attempt)}, status
        )
    return RedirectResponse(
        f"/tablet/{hub.tokens.tablet_token(attempt.student.student_id)}", status_code=303
    )


@router.get("/tablet/{token}", response_class=HTMLResponse)
def tablet_page(request: Request, token: str) -> Response:
    hub = request.app.state.hub
    student_id = hub.tokens.student_for_tablet(token)
    if student_id is None:
        message = "This tablet link is not valid. Type your join code to start."
        return _page(request, "join.html", {"code": "", "error": message}, 404)
    student = request.app.state.runtime.store.get_student(student_id)
    context = {
        "token": token,
        "robot_key": hub.tokens.robot_key(student_id),
        "join_code": None if student is None else student.join_code,
        "is_demo": student_id.startswith(DEMO_PREFIX),
    }
    return _page(request, "tablet.html", context)


@router.websocket("/ws/tablet/{token}")
async def tablet_socket(websocket: WebSocket, token: str) -> None:
    """The tablet's live connection; it acts in its own student's session only."""
    hub = websocket.app.state.hub
    await websocket.accept()
    student_id = await run_in_threadpool(hub.tokens.student_for_tablet, token)
    if student_id is None:
        await websocket.send_json(
            {"type": "error", "code": "unknown_token", "message": "This tablet link is not valid."}
        )
        await websocket.close(code=CLOSE_UNKNOWN_TOKEN, reason="unknown tablet token")
        return
    connection = await hub.attach_tablet(websocket, student_id)
    try:
        await receive_frames(
            websocket,
            lambda frame: hub.tablet_message(connection, frame.get("text"), frame.get("bytes")),
        )
    finally:
        await hub.detach(connection)
