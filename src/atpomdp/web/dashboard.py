"""The researcher dashboard: log in, set up a study, watch sessions live, export the data.

Every page and data route needs a logged-in researcher (:func:`auth.require_researcher`);
only the login and first-account set-up pages and the dashboard's own script and style sheet
are public. Children's data leaves the server only through the authenticated exports.

Routes parse the request, call one function of the study service
(:class:`atpomdp.service.study.StudyService`) or of :mod:`atpomdp.service.accounts`, and
render; the study's rules (who may take the posttest, how conditions are balanced) live there.

Study set-up
    Students are pseudonymous: a generated (or researcher-given) id and a short join code the
    child types on the tablet. The condition is set by hand or by balanced randomisation. A
    pretest score (entered here as a number, or as the points of each of the 8 questions, or
    taken by the child on the tablet) sets the knowledge level the first session's belief
    starts from and is logged as a PRETEST event; a posttest is entered or taken the same way.
Live view
    The sessions in progress (those the store holds without an end, marked with whether a
    tablet is connected, from the session hub), and per student the belief over knowledge and
    engagement after every attempt, the decisions with the value of each action, accuracy and
    time left. The pages poll the JSON routes under ``/dashboard/api/``.
Export
    The event log as CSV in the deployed tutor's columns or as JSON lines, and the study
    analysis report as a zip where the server has the study package.
Model and policy
    The policy the study runs on, its parameters next to those fitted to the study's own log
    (each entry's solved value, fitted value and interval, the changed ones marked), fitting
    and solving a policy from the fit in the background (progress polled from
    ``/dashboard/api/policy-job``), switching the study to it for the sessions that start
    from then on, and the switch log (:mod:`atpomdp.service.policies`).
Account
    A researcher's own login sessions (where and when each was last seen; end any of the
    others), and changing the password (which ends them all).

Demo students (the start page's throw-away sessions) are left out of the study: not listed,
not counted in the randomisation, not exported; their open sessions show in the live view,
marked as demos.
"""

from __future__ import annotations

import io
import math
import string
import tempfile
import zipfile
from collections import Counter
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from atpomdp.runtime import Runtime
from atpomdp.service import accounts
from atpomdp.service.policies import PolicyRuleError, PolicyService
from atpomdp.service.study import DEMO_PREFIX, StudyRuleError, StudyService, TestResult, is_demo
from atpomdp.storage.repository import PendingTestRecord
from atpomdp.study.report import report_available, write_report
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import TestRun, TestScore
from atpomdp.tutoring.content.test_questions import TEST_QUESTIONS
from atpomdp.tutoring.events import Event, EventType, write_csv, write_jsonl
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web import PAGE_SECURITY_HEADERS, STATIC_DIR, auth, templates
from atpomdp.web.auth import FormFields, ResearcherDep
from atpomdp.web.deps import HubDep, PoliciesDep, RuntimeDep, StoreDep, StudyDep

STUDENT_ID_MAX = 32
STUDENT_ID_CHARACTERS = frozenset(string.ascii_letters + string.digits + "_-")
MAX_BATCH = 100
REFRESH_SECONDS = 5
#: Form fields whose values are never shown back in a message.
SECRET_FIELDS = frozenset({"password", "password_again", "current_password"})


class _SecureRoute(APIRoute):
    """Adds the app's page security headers (no caching, no framing, own scripts only, no
    Referer) to every dashboard reply."""

    def get_route_handler(self) -> Callable[[Request], Any]:
        handler = super().get_route_handler()

        async def secured(request: Request) -> Response:
            response = await handler(request)
            for name, value in PAGE_SECURITY_HEADERS.items():
                response.headers.setdefault(name, value)
            return response

        return secured


router = APIRouter(prefix="/dashboard", tags=["dashboard"], route_class=_SecureRoute)


# --- input schemas -------------------------------------------------------------------------


def _blank_to_none(value: Any) -> Any:
    return None if isinstance(value, str) and not value.strip() else value


class _Form(BaseModel):
    """A submitted form: unknown fields are refused. Passwords keep their spaces."""

    model_config = ConfigDict(extra="forbid")


class _StudyForm(_Form):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)


class LoginForm(_Form):
    username: str = Field(min_length=1, max_length=accounts.USERNAME_MAX)
    password: str = Field(min_length=1)
    next: str | None = Field(default=None, max_length=500)


class _NewPasswordForm(_Form):
    """A form that sets a password: ``password`` and ``password_again`` must match and follow
    the account rules (messages name the rule, never the password)."""

    password: str
    password_again: str

    @field_validator("password")
    @classmethod
    def _password(cls, value: str) -> str:
        return accounts.check_password(value)

    @model_validator(mode="after")
    def _same_twice(self) -> _NewPasswordForm:
        if self.password != self.password_again:
            raise ValueError("The two passwords differ; type the same password twice.")
        return self


class SetupForm(_NewPasswordForm):
    username: str

    @field_validator("username")
    @classmethod
    def _username(cls, value: str) -> str:
        return accounts.check_username(value)


class ChangePasswordForm(_NewPasswordForm):
    current_password: str = Field(min_length=1)


_POINT_FIELDS = tuple(
    f"{kind}_{i}" for kind in ("accuracy", "strategy") for i in range(1, len(TEST_QUESTIONS) + 1)
)


class _TestEntry(_StudyForm):
    """A test result: an overall score in [0, 1], or the points (ticked boxes
    ``accuracy_1``..``accuracy_8``, ``strategy_1``..``strategy_8``) of each question."""

    test_entry: Literal["later", "score", "questions"] = "later"
    test_score: float | None = Field(default=None, ge=0.0, le=1.0, allow_inf_nan=False)
    points: dict[str, Literal["1"]] = Field(default_factory=dict)

    _blank_score = field_validator("test_score", mode="before")(_blank_to_none)

    @model_validator(mode="before")
    @classmethod
    def _gather_points(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        data["points"] = {name: data.pop(name) for name in list(data) if name in _POINT_FIELDS}
        return data

    @model_validator(mode="after")
    def _score_needed(self) -> _TestEntry:
        if self.test_entry == "score" and self.test_score is None:
            raise ValueError(
                "Enter the 'test_score' (a number from 0 to 1), or choose another way to enter "
                "the test."
            )
        return self

    def question_points(self) -> TestScore | None:
        if self.test_entry != "questions":
            return None
        n = len(TEST_QUESTIONS)
        return TestScore(
            tuple(int(f"accuracy_{i}" in self.points) for i in range(1, n + 1)),
            tuple(int(f"strategy_{i}" in self.points) for i in range(1, n + 1)),
        )

    def score(self) -> float | None:
        """The overall score entered (or made from the points); ``None`` for "later"."""
        points = self.question_points()
        if points is not None:
            return points.score
        return self.test_score if self.test_entry == "score" else None

    def result(self) -> TestResult | None:
        """The result to record: the points and score, or just the score (``None``: later)."""
        points = self.question_points()
        if points is not None:
            return TestResult.from_score(points)
        score = self.score()
        return None if score is None else TestResult(score, {"score": score})


class NewStudentForm(_TestEntry):
    student_id: str | None = None
    difficulty_group: Literal["easy", "hard"]
    condition: Literal["balanced", "pomdp", "fixed"] = "balanced"

    _blank_id = field_validator("student_id", mode="before")(_blank_to_none)

    @field_validator("student_id")
    @classmethod
    def _plain_code(cls, value: str | None) -> str | None:
        if value is None:
            return value
        if not 1 <= len(value) <= STUDENT_ID_MAX or not set(value) <= STUDENT_ID_CHARACTERS:
            raise ValueError(
                f"a student code has 1 to {STUDENT_ID_MAX} letters, digits, - and _ (no spaces)"
            )
        if value.startswith(DEMO_PREFIX):
            raise ValueError(
                f"a student code must not start with {DEMO_PREFIX!r} (kept for demo sessions)"
            )
        return value


class SolveForm(_StudyForm):
    fit_id: int = Field(ge=1)


class SwitchForm(_StudyForm):
    policy_id: str = Field(min_length=1, max_length=64)


class BatchForm(_StudyForm):
    count: int = Field(ge=1, le=MAX_BATCH)
    difficulty_group: Literal["easy", "hard"]
    condition: Literal["balanced", "pomdp", "fixed"] = "balanced"


class TestForm(_TestEntry):
    test: Literal["pretest", "posttest"] = "pretest"
    test_entry: Literal["score", "questions"] = "score"


class TabletTestForm(_StudyForm):
    """Set a test for the child to take on the tablet."""

    test: Literal["pretest", "posttest"]


def validation_messages(error: ValidationError) -> list[str]:
    """One sentence per problem, naming the field and the value given (never the value of a
    password field, nor any part of it)."""
    messages = []
    for item in error.errors(include_url=False):
        where = ".".join(str(part) for part in item["loc"] if part != "points")
        text = str(item["msg"]).removeprefix("Value error, ").rstrip(".")
        if item["type"] == "extra_forbidden":
            messages.append(f"The form has an unexpected field {where[:40]!r}.")
        elif where:
            given = item.get("input")
            shown = (
                ""
                if isinstance(given, dict) or given is None or where in SECRET_FIELDS
                else f" Got {str(given)[:60]!r} instead."
            )
            messages.append(f"The {where!r} field: {text[:1].lower() + text[1:]}.{shown}")
        else:
            messages.append(text + ".")
    return messages


def _validated(
    fields: dict[str, str], schema: type[BaseModel]
) -> tuple[dict[str, str], Any, list[str]]:
    """(the fields without the CSRF token, the parsed form or ``None``, the error messages)."""
    values = {name: value for name, value in fields.items() if name != auth.CSRF_FIELD}
    try:
        return values, schema.model_validate(values), []
    except ValidationError as exc:
        return values, None, validation_messages(exc)


# --- shared objects ------------------------------------------------------------------------


def render(
    request: Request, template: str, context: dict[str, Any] | None = None, status_code: int = 200
) -> HTMLResponse:
    """A page, with the visitor's CSRF token in the context and the session cookie saved."""
    session = auth.current_session(request)
    values: dict[str, Any] = {
        "csrf_token": session.csrf,
        "username": session.username,
        "refresh_seconds": REFRESH_SECONDS,
        "errors": [],
    }
    values.update(context or {})
    response = templates.TemplateResponse(request, template, values, status_code=status_code)
    auth.save_session(request, response)
    return response


# --- reading the store ---------------------------------------------------------------------


def accuracy(events: Sequence[Event], session_number: int | None = None) -> dict[str, Any]:
    """Attempts and right answers (all, and first attempts only) in the events."""
    attempts = [
        e
        for e in events
        if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
        and (session_number is None or e.session_number == session_number)
    ]
    right = sum(e.type is EventType.ATTEMPT_RIGHT for e in attempts)
    first = [e for e in attempts if e.data.get("attempt") == 1]
    first_right = sum(e.type is EventType.ATTEMPT_RIGHT for e in first)
    return {
        "attempts": len(attempts),
        "right": right,
        "accuracy": right / len(attempts) if attempts else None,
        "first_attempts": len(first),
        "first_attempt_accuracy": first_right / len(first) if first else None,
    }


def live_state(runtime: Runtime, student: StudentRecord) -> dict[str, Any] | None:
    """Where the student's session in progress stands, as last committed (``None`` when no
    session is in progress). Reads only: never starts or changes a session."""
    session = runtime.engine.session_in_progress(student.student_id)
    if session is None:
        return None
    view = session.view()
    problem = view.get("problem") or {}
    help_view = view.get("help") or {}
    return {
        "session_number": view["session_number"],
        "phase": view["phase"],
        "attempt": view["attempt"],
        "time_left_s": view["time_left_s"],
        "problem_id": problem.get("id"),
        "problem": problem.get("expression"),
        "help_action": help_view.get("action"),
    }


def belief_summary(
    runtime: Runtime, beliefs: Sequence[Sequence[float]]
) -> tuple[np.ndarray, np.ndarray]:
    """For beliefs over the model's states: P(knowledge level) ``(n, n_knowledge)`` and
    P(high engagement) ``(n,)``."""
    layout = runtime.engine.layout
    if not beliefs:
        return np.zeros((0, layout.n_knowledge)), np.zeros(0)
    b = np.asarray(beliefs, dtype=float)  # (point, state)
    return layout.knowledge_marginal(b), layout.engagement_marginal(b)[:, -1]


def decision_timeline(events: Sequence[Event]) -> list[dict[str, Any]]:
    """The DECISION events: the help chosen, the other condition's choice and the value the
    AT-POMDP policy gives each action."""
    labels = [a.label for a in HelpAction]
    out = []
    for e in events:
        if e.type is not EventType.DECISION:
            continue
        values = [float(v) for v in e.data.get("action_values", [])]
        named = len(values) == len(labels)
        out.append(
            {
                "timestamp_ms": e.timestamp_ms,
                "session_number": e.session_number,
                "problem_id": e.problem_id,
                "attempt": e.data.get("attempt"),
                "action": e.data.get("action"),
                "alternative_action": e.data.get("alternative_action"),
                "action_values": dict(zip(labels, values, strict=True)) if named else {},
                "highest_value_action": labels[int(np.argmax(values))] if named else None,
                "reason": "highest value" if e.condition == "pomdp" else "fixed order",
            }
        )
    return out


def _student_or_404(study: StudyService, student_id: str) -> StudentRecord:
    student = study.student(student_id)
    if student is None:
        raise HTTPException(404, f"There is no student {student_id[:64]!r}.")
    return student


def _student_json(student: StudentRecord) -> dict[str, Any]:
    return {
        "student_id": student.student_id,
        "join_code": student.join_code,
        "condition": student.condition,
        "difficulty_group": student.difficulty_group,
        "pretest_score": student.pretest_score,
        "pretest_level": student.pretest_level,
        "posttest_score": student.posttest_score,
        "demo": is_demo(student.student_id),
    }


async def connected_students(hub: HubDep) -> dict[str, int]:
    """Tablets connected now, per student, from the session hub. Runs on the event loop,
    where the hub's state belongs."""
    return {info.student_id: int(info.tablets) for info in hub.live_sessions()}


ConnectedDep = Annotated[dict[str, int], Depends(connected_students)]


async def robot_statuses(hub: HubDep) -> dict[str, str]:
    """Per connected student, their physical robot: ``attached``, ``silent`` (it stopped
    reporting; the on-screen robot speaks) or ``none`` (the on-screen robot only)."""
    return {info.student_id: info.robot for info in hub.live_sessions()}


RobotStatusDep = Annotated[dict[str, str], Depends(robot_statuses)]


# --- public pages --------------------------------------------------------------------------


@router.get("/assets/{name}", include_in_schema=False)
def asset(name: Literal["dashboard.js", "dashboard.css"]) -> FileResponse:
    media = "text/javascript" if name.endswith(".js") else "text/css"
    return FileResponse(STATIC_DIR / name, media_type=media)


def _login_page(
    request: Request,
    next_path: str,
    errors: Sequence[str] = (),
    name: str = "",
    status_code: int = 200,
) -> HTMLResponse:
    context = {
        "next": next_path,
        "errors": list(errors),
        "login_name": name[: accounts.USERNAME_MAX],
        "password_changed": request.query_params.get("changed") == "1",
    }
    return render(request, "dashboard/login.html", context, status_code)


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, next: str | None = None) -> Response:
    if auth.current_session(request).username is not None:
        return RedirectResponse(auth.safe_next(next), status_code=303)
    return _login_page(request, auth.safe_next(next))


@router.post("/login", response_class=HTMLResponse, dependencies=[Depends(auth.require_csrf)])
def login(request: Request, fields: FormFields) -> Response:
    values, form, errors = _validated(fields, LoginForm)
    next_path = auth.safe_next(values.get("next"))
    if form is None:
        return _login_page(request, next_path, errors, values.get("username", ""), 422)
    limiter = auth.dashboard_auth(request).limiter
    key = (form.username.lower(), auth.client_address(request))
    wait = limiter.retry_after(key)
    if wait is not None:
        message = f"Too many failed logins. Try again in {math.ceil(wait / 60)} minute(s)."
        page = _login_page(request, next_path, [message], form.username, 429)
        page.headers["Retry-After"] = str(math.ceil(wait))
        return page
    if not accounts.authenticate(auth.store_of(request), form.username, form.password):
        limiter.record(key)
        return _login_page(request, next_path, ["Wrong username or password."], form.username, 401)
    limiter.reset(key)
    response = RedirectResponse(next_path, status_code=303)
    auth.log_in(request, response, form.username)
    return response


@router.post("/logout", dependencies=[Depends(auth.require_csrf)])
def logout(request: Request) -> Response:
    response = RedirectResponse(auth.LOGIN_PATH, status_code=303)
    auth.log_out(request, response)
    return response


_SETUP_GONE = (
    "This set-up link is not valid: it was used already, or an account exists. Log in instead."
)


def _setup_or_404(store: StoreDep, token: str) -> None:
    if not accounts.setup_token_valid(store, token):
        raise HTTPException(404, _SETUP_GONE)


@router.get("/setup/{token}", response_class=HTMLResponse)
def setup_page(request: Request, token: str, store: StoreDep) -> HTMLResponse:
    _setup_or_404(store, token)
    return render(request, "dashboard/setup.html", {"token": token})


@router.post(
    "/setup/{token}", response_class=HTMLResponse, dependencies=[Depends(auth.require_csrf)]
)
def setup(request: Request, token: str, fields: FormFields, store: StoreDep) -> Response:
    _setup_or_404(store, token)
    values, form, errors = _validated(fields, SetupForm)
    if form is None:
        context = {
            "token": token,
            "errors": errors,
            "login_name": values.get("username", "")[: accounts.USERNAME_MAX],
        }
        return render(request, "dashboard/setup.html", context, 422)
    if not accounts.create_first_researcher(store, token, form.username, form.password):
        raise HTTPException(404, _SETUP_GONE)
    response = RedirectResponse("/dashboard", status_code=303)
    auth.log_in(request, response, form.username)
    return response


# --- study pages ---------------------------------------------------------------------------


def _overview(
    request: Request,
    study: StudyService,
    *,
    errors: Sequence[str] = (),
    form: dict[str, str] | None = None,
    status_code: int = 200,
) -> HTMLResponse:
    created = request.query_params.get("created", "")
    context = {
        "students": study.summaries(),
        "errors": list(errors),
        "form": form or {},
        "created": int(created) if created.isdigit() and len(created) < 4 else 0,
        "test_questions": TEST_QUESTIONS,
        "max_batch": MAX_BATCH,
        "allocation_seed": study.allocation_seed,
        "report_available": report_available(),
        "recorded_allocation": study.recorded_allocation(),
    }
    return render(request, "dashboard/overview.html", context, status_code)


@router.get("", response_class=HTMLResponse)
def overview(request: Request, researcher: ResearcherDep, study: StudyDep) -> HTMLResponse:
    return _overview(request, study)


@router.post("/students", response_class=HTMLResponse)
def create_student(
    request: Request, researcher: ResearcherDep, fields: FormFields, study: StudyDep
) -> Response:
    values, form, errors = _validated(fields, NewStudentForm)
    if form is None:
        return _overview(request, study, errors=errors, form=values, status_code=422)
    try:
        student = study.create_student(
            group=form.difficulty_group,
            condition=form.condition,
            student_id=form.student_id,
            pretest=form.result(),
        )
    except StudyRuleError as exc:
        return _overview(request, study, errors=[str(exc)], form=values, status_code=409)
    return RedirectResponse(f"/dashboard/students/{student.student_id}?created=1", status_code=303)


@router.post("/students/batch", response_class=HTMLResponse)
def create_students(
    request: Request, researcher: ResearcherDep, fields: FormFields, study: StudyDep
) -> Response:
    values, form, errors = _validated(fields, BatchForm)
    if form is None:
        return _overview(request, study, errors=errors, form=values, status_code=422)
    try:
        study.create_students(form.count, group=form.difficulty_group, condition=form.condition)
    except StudyRuleError as exc:
        return _overview(request, study, errors=[str(exc)], form=values, status_code=409)
    return RedirectResponse(f"/dashboard?created={form.count}#students", status_code=303)


def _student_page(
    request: Request,
    study: StudyService,
    student: StudentRecord,
    *,
    errors: Sequence[str] = (),
    status_code: int = 200,
) -> HTMLResponse:
    runtime: Runtime = request.app.state.runtime
    sessions = study.store.sessions(student.student_id)
    context = {
        "student": student,
        "sessions": sessions,
        "in_progress": any(s.ended_ms is None for s in sessions),
        "errors": list(errors),
        "created": request.query_params.get("created") == "1",
        "test_questions": TEST_QUESTIONS,
        "can_enter_pretest": study.test_refusal(student, "pretest") is None,
        "can_enter_posttest": study.test_refusal(student, "posttest") is None,
        "pending_test": _pending_test_summary(study.store.get_pending_test(student.student_id)),
        "knowledge_levels": list(runtime.params.knowledge_states),
    }
    return render(request, "dashboard/student.html", context, status_code)


def _pending_test_summary(pending: PendingTestRecord | None) -> dict[str, Any] | None:
    """The pending tablet test for the student page: its kind and how far the child has got."""
    if pending is None:
        return None
    try:
        run = TestRun.from_state(pending.state)
    except ValueError:  # a saved run this version cannot read
        return {"kind": pending.kind, "begun": False, "question_number": None, "n_questions": None}
    return {
        "kind": pending.kind,
        "begun": run.question_index > 0 or bool(run.boxes),
        "question_number": run.view()["question_number"],
        "n_questions": len(run.questions),
    }


def _back_to_student(student_id: str) -> RedirectResponse:
    return RedirectResponse(f"/dashboard/students/{student_id}", status_code=303)


@router.get("/students/{student_id}", response_class=HTMLResponse)
def student_page(
    request: Request, student_id: str, researcher: ResearcherDep, study: StudyDep
) -> HTMLResponse:
    return _student_page(request, study, _student_or_404(study, student_id))


@router.post("/students/{student_id}/tests", response_class=HTMLResponse)
def enter_test(
    request: Request,
    student_id: str,
    researcher: ResearcherDep,
    fields: FormFields,
    study: StudyDep,
) -> Response:
    """Enter the pretest or the posttest score (the study service says when each may be)."""
    student = _student_or_404(study, student_id)
    _, form, errors = _validated(fields, TestForm)
    result = None if form is None else form.result()
    if form is None or result is None:
        return _student_page(request, study, student, errors=errors, status_code=422)
    try:
        study.enter_test(student.student_id, form.test, result)
    except StudyRuleError as exc:
        return _student_page(request, study, student, errors=[str(exc)], status_code=409)
    return _back_to_student(student.student_id)


@router.post("/students/{student_id}/tablet-test", response_class=HTMLResponse)
async def set_tablet_test(
    request: Request,
    student_id: str,
    researcher: ResearcherDep,
    fields: FormFields,
    study: StudyDep,
    hub: HubDep,
) -> Response:
    """Set the pretest or the posttest for the child to take on their tablet, the next time
    it connects (at once if it is connected and no session is running)."""
    student = await run_in_threadpool(_student_or_404, study, student_id)
    _, form, errors = _validated(fields, TabletTestForm)
    try:
        if form is None:
            raise StudyRuleError(" ".join(errors))
        await run_in_threadpool(study.set_tablet_test, student.student_id, form.test)
    except StudyRuleError as exc:
        status = 422 if form is None else 409
        return await run_in_threadpool(
            _student_page, request, study, student, errors=errors or [str(exc)], status_code=status
        )
    await hub.pending_test_changed(student.student_id)
    return _back_to_student(student.student_id)


@router.post("/students/{student_id}/tablet-test/withdraw", response_class=HTMLResponse)
async def withdraw_tablet_test(
    request: Request, student_id: str, researcher: ResearcherDep, study: StudyDep, hub: HubDep
) -> Response:
    """Withdraw the test waiting on the child's tablet (with any answers given so far)."""
    student = await run_in_threadpool(_student_or_404, study, student_id)
    try:
        await run_in_threadpool(study.withdraw_tablet_test, student.student_id)
    except StudyRuleError as exc:
        return await run_in_threadpool(
            _student_page, request, study, student, errors=[str(exc)], status_code=409
        )
    await hub.pending_test_changed(student.student_id)
    return _back_to_student(student.student_id)


@router.post("/students/{student_id}/stop", response_class=HTMLResponse)
async def stop_session(
    student_id: str, researcher: ResearcherDep, study: StudyDep, hub: HubDep
) -> Response:
    """End the student's session in progress now (through the hub, which tells the tablets)."""
    student = await run_in_threadpool(_student_or_404, study, student_id)
    await hub.end_session(student.student_id, "stopped by researcher")
    return _back_to_student(student.student_id)


# --- the study's model and policy -------------------------------------------------------------


def _policy_page(
    request: Request,
    policies: PolicyService,
    *,
    errors: Sequence[str] = (),
    status_code: int = 200,
) -> HTMLResponse:
    state = policies.state()
    context = {
        "state": state,
        "changed": sum(row.changed for row in state.comparison),
        "errors": list(errors),
        "fit_summary": None if state.fit is None else _fit_summary(state.fit.report),
    }
    return render(request, "dashboard/policy.html", context, status_code)


def _fit_summary(report: dict[str, Any]) -> dict[str, Any]:
    return {
        key: report.get(key)
        for key in ("children", "attempts", "loglik", "start_loglik", "confidence", "intervals")
    }


def _back_to_policy() -> RedirectResponse:
    return RedirectResponse("/dashboard/policy", status_code=303)


@router.get("/policy", response_class=HTMLResponse)
def policy_page(request: Request, researcher: ResearcherDep, policies: PoliciesDep) -> HTMLResponse:
    """The policy the study runs on, its parameters against those fitted to the study's log,
    solving a policy from the fit, switching to it, and the switch log."""
    return _policy_page(request, policies)


@router.post("/policy/fit", response_class=HTMLResponse)
def start_fit(
    request: Request, researcher: ResearcherDep, fields: FormFields, policies: PoliciesDep
) -> Response:
    """Fit the model to the study's log, in the background."""
    try:
        policies.start_fit(researcher.username)
    except PolicyRuleError as exc:
        return _policy_page(request, policies, errors=[str(exc)], status_code=409)
    return _back_to_policy()


@router.post("/policy/solve", response_class=HTMLResponse)
def start_solve(
    request: Request, researcher: ResearcherDep, fields: FormFields, policies: PoliciesDep
) -> Response:
    """Solve a policy from a kept fit, in the background."""
    _, form, errors = _validated(fields, SolveForm)
    if form is None:
        return _policy_page(request, policies, errors=errors, status_code=422)
    try:
        policies.start_solve(researcher.username, form.fit_id)
    except PolicyRuleError as exc:
        return _policy_page(request, policies, errors=[str(exc)], status_code=409)
    return _back_to_policy()


@router.post("/policy/switch", response_class=HTMLResponse)
def switch_policy(
    request: Request, researcher: ResearcherDep, fields: FormFields, policies: PoliciesDep
) -> Response:
    """Switch the study to a kept policy for the sessions that start from now on."""
    _, form, errors = _validated(fields, SwitchForm)
    if form is None:
        return _policy_page(request, policies, errors=errors, status_code=422)
    try:
        policies.switch(researcher.username, form.policy_id)
    except PolicyRuleError as exc:
        return _policy_page(request, policies, errors=[str(exc)], status_code=409)
    return _back_to_policy()


class PolicyJob(BaseModel):
    kind: Literal["fit", "solve"]
    started_by: str
    message: str
    fraction: float | None
    running: bool
    error: str | None


class PolicyJobState(BaseModel):
    job: PolicyJob | None


@router.get("/api/policy-job", response_model=PolicyJobState)
def policy_job(researcher: ResearcherDep, policies: PoliciesDep) -> PolicyJobState:
    """The fit or solve in the background (or the last one), for the policy page's progress."""
    job = policies.job()
    if job is None:
        return PolicyJobState(job=None)
    return PolicyJobState(
        job=PolicyJob(
            kind=job.kind,
            started_by=job.started_by,
            message=job.message,
            fraction=job.fraction,
            running=job.running,
            error=job.error,
        )
    )


# --- the researcher's own account ------------------------------------------------------------


def _account_page(
    request: Request,
    researcher: auth.Researcher,
    *,
    errors: Sequence[str] = (),
    notice: str | None = None,
    status_code: int = 200,
) -> HTMLResponse:
    sessions = auth.store_of(request).login_sessions(researcher.username)
    context = {
        "login_sessions": sessions,
        "this_session": researcher.session_id,
        "errors": list(errors),
        "notice": notice
        or {"ended": "That login session has ended."}.get(
            request.query_params.get("done", ""), None
        ),
    }
    return render(request, "dashboard/account.html", context, status_code)


@router.get("/account", response_class=HTMLResponse)
def account_page(request: Request, researcher: ResearcherDep) -> HTMLResponse:
    """The researcher's active login sessions and the password form."""
    return _account_page(request, researcher)


@router.post("/account/sessions/{session_id}/end", response_class=HTMLResponse)
def end_login_session(
    request: Request, session_id: int, researcher: ResearcherDep, store: StoreDep
) -> Response:
    """End one of the researcher's other login sessions (a browser left logged in elsewhere)."""
    if session_id == researcher.session_id:
        message = "That is this browser's session; use Log out to end it."
        return _account_page(request, researcher, errors=[message], status_code=409)
    if not accounts.end_other_login(store, researcher.username, session_id):
        message = "That login session has already ended."
        return _account_page(request, researcher, errors=[message], status_code=404)
    return RedirectResponse("/dashboard/account?done=ended", status_code=303)


@router.post("/account/password", response_class=HTMLResponse)
def change_password(
    request: Request, researcher: ResearcherDep, fields: FormFields, store: StoreDep
) -> Response:
    """Change the password; every login session of the account ends, so log in again."""
    _, form, errors = _validated(fields, ChangePasswordForm)
    if form is None:
        return _account_page(request, researcher, errors=errors, status_code=422)
    try:
        accounts.change_password(store, researcher.username, form.current_password, form.password)
    except accounts.AccountError as exc:
        return _account_page(request, researcher, errors=[str(exc)], status_code=409)
    response = RedirectResponse(f"{auth.LOGIN_PATH}?changed=1", status_code=303)
    response.delete_cookie(auth.SESSION_COOKIE, path=auth.COOKIE_PATH)
    return response


# --- JSON for the live views ---------------------------------------------------------------


class Accuracy(BaseModel):
    attempts: int
    right: int
    accuracy: float | None
    first_attempts: int
    first_attempt_accuracy: float | None


class LiveState(BaseModel):
    session_number: int
    phase: str
    attempt: int
    time_left_s: float
    problem_id: str | None
    problem: str | None
    help_action: str | None


class LiveSession(LiveState, Accuracy):
    student_id: str
    demo: bool
    condition: str
    difficulty_group: str
    tablets: int
    robot: Literal["none", "attached", "silent"]


class LiveSessions(BaseModel):
    now_ms: int
    sessions: list[LiveSession]


class StudentJSON(BaseModel):
    student_id: str
    join_code: str | None
    condition: str
    difficulty_group: str
    pretest_score: float | None
    pretest_level: int
    posttest_score: float | None
    demo: bool


class SessionSummary(Accuracy):
    session_number: int
    started_ms: int
    ended_ms: int | None
    actions: dict[str, int]


class LoggedDecision(BaseModel):
    """A help decision as the event log holds it, for the student page."""

    timestamp_ms: int
    session_number: int
    problem_id: str | None
    attempt: int | None
    action: str | None
    alternative_action: str | None
    action_values: dict[str, float]
    highest_value_action: str | None
    reason: str


class StudentData(BaseModel):
    student: StudentJSON
    live: LiveState | None
    tablets: int
    accuracy: Accuracy
    sessions: list[SessionSummary]
    decisions: list[LoggedDecision]
    actions: list[str]


class BeliefPoint(BaseModel):
    timestamp_ms: int
    kind: Literal["start", "attempt"]
    session_number: int
    knowledge: list[float]
    engaged: float


class Beliefs(BaseModel):
    knowledge_levels: list[str]
    engagement_levels: list[str]
    points: list[BeliefPoint]


@router.get("/api/live", response_model=LiveSessions)
def live(
    researcher: ResearcherDep,
    connected: ConnectedDep,
    robots: RobotStatusDep,
    runtime: RuntimeDep,
    study: StudyDep,
) -> dict[str, Any]:
    """The sessions in progress: who, where they are, accuracy, time left, tablets connected,
    and whether a physical robot speaks."""
    sessions = []
    for student_id in runtime.store.open_session_students():
        student = study.student(student_id)
        state = None if student is None else live_state(runtime, student)
        if student is None or state is None:
            continue
        sessions.append(
            {
                "student_id": student_id,
                "demo": is_demo(student_id),
                "condition": student.condition,
                "difficulty_group": student.difficulty_group,
                "tablets": connected.get(student_id, 0),
                "robot": robots.get(student_id, "none"),
                **state,
                **accuracy(runtime.store.events(student_id), state["session_number"]),
            }
        )
    return {"now_ms": runtime.engine.clock.now_ms(), "sessions": sessions}


@router.get("/api/students/{student_id}", response_model=StudentData)
def student_data(
    student_id: str,
    researcher: ResearcherDep,
    connected: ConnectedDep,
    runtime: RuntimeDep,
    study: StudyDep,
) -> dict[str, Any]:
    """One student's set-up, live state, sessions with accuracy, and the decision timeline."""
    student = _student_or_404(study, student_id)
    events = runtime.store.events(student_id)
    sessions = []
    for s in runtime.store.sessions(student_id):
        decisions = [
            e
            for e in events
            if e.type is EventType.DECISION and e.session_number == s.session_number
        ]
        sessions.append(
            {
                "session_number": s.session_number,
                "started_ms": s.started_ms,
                "ended_ms": s.ended_ms,
                **accuracy(events, s.session_number),
                "actions": dict(Counter(str(e.data.get("action")) for e in decisions)),
            }
        )
    return {
        "student": _student_json(student),
        "live": live_state(runtime, student),
        "tablets": connected.get(student_id, 0),
        "accuracy": accuracy(events),
        "sessions": sessions,
        "decisions": decision_timeline(events),
        "actions": [a.label for a in HelpAction],
    }


@router.get("/api/students/{student_id}/beliefs", response_model=Beliefs)
def student_beliefs(
    student_id: str, researcher: ResearcherDep, runtime: RuntimeDep, study: StudyDep
) -> dict[str, Any]:
    """The belief over knowledge levels and engagement at each session start (from the
    SESSION_START events) and after every attempt (the belief history), in time order."""
    _student_or_404(study, student_id)
    points: list[tuple[int, int, str, int, list[float]]] = [
        (e.timestamp_ms, 0, "start", e.session_number, e.data["belief"])
        for e in runtime.store.events(student_id)
        if e.type is EventType.SESSION_START and "belief" in e.data
    ]
    points += [
        (r.timestamp_ms, 1, "attempt", r.session_number, r.belief)
        for r in runtime.store.belief_history(student_id)
    ]
    points.sort(key=lambda p: (p[0], p[1]))
    knowledge, engaged = belief_summary(runtime, [p[4] for p in points])
    return {
        "knowledge_levels": list(runtime.params.knowledge_states),
        "engagement_levels": list(runtime.params.engagement_states),
        "points": [
            {
                "timestamp_ms": p[0],
                "kind": p[2],
                "session_number": p[3],
                "knowledge": k,
                "engaged": e,
            }
            for p, k, e in zip(points, knowledge.tolist(), engaged.tolist(), strict=True)
        ],
    }


# --- exports -------------------------------------------------------------------------------


def _download(content: bytes | str, filename: str, media_type: str) -> Response:
    return Response(
        content,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def _stamp() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


@router.get("/export/events.csv")
def export_csv(researcher: ResearcherDep, study: StudyDep) -> Response:
    """The study's event log in the deployed tutor's columns."""
    out = io.StringIO()
    write_csv(study.study_events(), out)
    return _download(out.getvalue(), f"atpomdp-events-{_stamp()}.csv", "text/csv; charset=utf-8")


@router.get("/export/events.jsonl")
def export_jsonl(researcher: ResearcherDep, study: StudyDep) -> Response:
    """The study's event log, one JSON object per line."""
    out = io.StringIO()
    write_jsonl(study.study_events(), out)
    return _download(out.getvalue(), f"atpomdp-events-{_stamp()}.jsonl", "application/x-ndjson")


@router.get("/export/report.zip")
def export_report(researcher: ResearcherDep, study: StudyDep) -> Response:
    """The study analysis report on the data so far: a zip of everything the report writer
    made (report.md, figures, tables)."""
    if not report_available():
        raise HTTPException(
            404,
            "The study report is not available on this server: its figures need matplotlib "
            "(pip install 'atpomdp[report]').",
        )
    events = study.study_events()
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="atpomdp-report-") as folder:
        out_dir = Path(folder) / "report"
        out_dir.mkdir()
        try:
            write_report(events, out_dir)
        except ValueError as exc:  # the analysis cannot use the log as it is (say, no students yet)
            raise HTTPException(
                409, f"The study report cannot be made from the data so far: {exc}"
            ) from None
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(out_dir.rglob("*")):
                if path.is_file():
                    archive.write(path, path.relative_to(out_dir).as_posix())
    return _download(buffer.getvalue(), f"atpomdp-report-{_stamp()}.zip", "application/zip")
