"""The researcher dashboard: log in, set up a study, watch sessions live, export the data.

Every page and data route needs a logged-in researcher (:func:`auth.require_researcher`);
only the login and first-account set-up pages and the dashboard's own script and style sheet
are public. Children's data leaves the server only through the authenticated exports.

Study set-up
    Students are pseudonymous: a generated (or researcher-given) id and a short join code the
    child types on the tablet. The condition is set by hand or by balanced randomisation
    (:func:`balanced_condition`). A pretest score (entered here as a number, or as the points
    of each of the 8 questions, or taken by the child on the tablet) sets the knowledge level
    the first session's belief starts from and is logged as a PRETEST event; a posttest is
    entered or taken the same way (see :mod:`atpomdp.web.tablet_tests`).
Live view
    The sessions in progress (those the store holds without an end, marked with whether a
    tablet is connected, from the session hub), and per student the belief over knowledge and
    engagement after every attempt, the decisions with the value of each action, accuracy and
    time left. The pages poll the JSON routes under ``/dashboard/api/``.
Export
    The event log as CSV in the deployed tutor's columns or as JSON lines, and the study
    analysis report as a zip where the server has the study package.

Demo students (the start page's throw-away sessions) are left out of the study: not listed,
not counted in the randomisation, not exported; their open sessions show in the live view,
marked as demos.
"""

from __future__ import annotations

import importlib
import io
import math
import secrets
import tempfile
import zipfile
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from atpomdp.runtime import Runtime
from atpomdp.storage import SqlStore
from atpomdp.storage.repository import PendingTestRecord
from atpomdp.storage.tables import EventRow, SessionRow
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import (
    TEST_QUESTIONS,
    TestRun,
    TestScore,
    knowledge_level_for_score,
)
from atpomdp.tutoring.events import Event, EventType, write_csv, write_jsonl
from atpomdp.tutoring.session import TutorSession
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web import PAGE_SECURITY_HEADERS, STATIC_DIR, auth, tablet_tests, templates
from atpomdp.web.auth import FormFields, ResearcherDep
from atpomdp.web.tablet import DEMO_PREFIX, JOIN_CODE_ALPHABET
from atpomdp.web.tablet_tests import log_test

#: The study's conditions, in the order a seeded tie-break indexes them.
CONDITIONS: tuple[str, str] = ("pomdp", "fixed")
DIFFICULTY_GROUPS: tuple[str, str] = ("easy", "hard")

JOIN_CODE_LENGTH = 6
GENERATED_ID_LENGTH = 6
STUDENT_ID_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"
MAX_BATCH = 100
#: Seeds the tie-breaks of the balanced randomisation (settings ``randomisation_seed``).
DEFAULT_RANDOMISATION_SEED = 2019
REFRESH_SECONDS = 5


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
    username: str = Field(min_length=1, max_length=auth.USERNAME_MAX)
    password: str = Field(min_length=1, max_length=auth.PASSWORD_MAX)
    next: str | None = Field(default=None, max_length=500)


class SetupForm(_Form):
    username: str = Field(max_length=auth.USERNAME_MAX)
    password: str = Field(max_length=auth.PASSWORD_MAX)
    password_again: str = Field(max_length=auth.PASSWORD_MAX)

    @field_validator("username")
    @classmethod
    def _username(cls, value: str) -> str:
        return auth.check_username(value)

    @field_validator("password")
    @classmethod
    def _password(cls, value: str) -> str:
        return auth.check_password(value)

    @model_validator(mode="after")
    def _same_twice(self) -> SetupForm:
        if self.password != self.password_again:
            raise ValueError("The two passwords differ; type the same password twice.")
        return self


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

    def event_data(self) -> dict[str, Any] | None:
        """The PRETEST/POSTTEST event's data: the points and score, or just the score."""
        points = self.question_points()
        if points is not None:
            return points.to_dict()
        score = self.score()
        return None if score is None else {"score": score}


class NewStudentForm(_TestEntry):
    student_id: str | None = Field(default=None, pattern=STUDENT_ID_PATTERN)
    difficulty_group: Literal["easy", "hard"]
    condition: Literal["balanced", "pomdp", "fixed"] = "balanced"

    _blank_id = field_validator("student_id", mode="before")(_blank_to_none)

    @field_validator("student_id")
    @classmethod
    def _not_demo(cls, value: str | None) -> str | None:
        if value is not None and value.startswith(DEMO_PREFIX):
            raise ValueError(
                f"a student code must not start with {DEMO_PREFIX!r} (kept for demo sessions)"
            )
        return value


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
    """One sentence per problem, naming the field and the value given."""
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
                if isinstance(given, dict) or given is None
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


def runtime_of(request: Request) -> Runtime:
    return request.app.state.runtime


def store_of(request: Request) -> SqlStore:
    return runtime_of(request).store


def settings_of(request: Request) -> object:
    return getattr(request.app.state, "settings", None)


def render(
    request: Request, template: str, context: dict[str, Any] | None = None, status_code: int = 200
) -> HTMLResponse:
    """A page, with the visitor's CSRF token in the context and the session cookie saved."""
    session = auth.current_session(request)
    values = {
        "csrf_token": session.csrf,
        "username": session.username,
        "refresh_seconds": REFRESH_SECONDS,
        "errors": [],
    }
    values.update(context or {})
    response = templates.TemplateResponse(request, template, values, status_code=status_code)
    auth.save_session(request, response)
    return response


def is_demo(student_id: str) -> bool:
    return student_id.startswith(DEMO_PREFIX)


# --- study set-up --------------------------------------------------------------------------


def random_code(length: int = JOIN_CODE_LENGTH) -> str:
    """A code of letters and digits children do not confuse, from the operating system's
    secure randomness: a join code lets a tablet act for a child, so it must not be guessable
    from earlier ones."""
    return "".join(secrets.choice(JOIN_CODE_ALPHABET) for _ in range(length))


def balanced_condition(students: Sequence[StudentRecord], group: str, seed: int) -> str:
    """The condition for the next student of ``group``: balanced randomisation in blocks of two.

    Within each difficulty group the condition with fewer students so far comes next; when
    both have as many, a generator seeded with (seed, group, number of students in the group)
    draws one. So the conditions stay within one student of each other in every group, the
    sequence is reproducible from the seed, and conditions set by hand count toward the
    balance. ``students`` are the study's students so far (demo students left out).
    """
    if group not in DIFFICULTY_GROUPS:
        raise ValueError(f"The 'group' must be 'easy' or 'hard'. Got {group!r} instead.")
    counts = Counter(s.condition for s in students if s.difficulty_group == group)
    pomdp, fixed = counts["pomdp"], counts["fixed"]
    if pomdp != fixed:
        return "pomdp" if pomdp < fixed else "fixed"
    rng = np.random.default_rng([seed, DIFFICULTY_GROUPS.index(group), pomdp + fixed])
    return CONDITIONS[int(rng.integers(len(CONDITIONS)))]


def study_students(store: SqlStore) -> list[StudentRecord]:
    """Every student but the demo ones, by id."""
    return [s for s in store.list_students() if not is_demo(s.student_id)]


def add_study_student(
    store: SqlStore,
    *,
    group: str,
    condition: str,
    seed: int,
    student_id: str | None = None,
    pretest_score: float | None = None,
) -> StudentRecord:
    """Add a student with a fresh join code (and a generated id unless one is given).

    ``condition`` is ``"pomdp"``, ``"fixed"`` or ``"balanced"`` (:func:`balanced_condition`).
    Raises ``ValueError`` if the given id is taken. Callers serialise calls (the balance
    counts the students added so far).
    """
    if condition == "balanced":
        condition = balanced_condition(study_students(store), group, seed)
    level = 0 if pretest_score is None else knowledge_level_for_score(pretest_score)
    taken = f"The student code {student_id!r} is already taken; choose another or leave it empty."
    if student_id is not None and store.get_student(student_id) is not None:
        raise ValueError(taken)
    for _ in range(20):
        record = StudentRecord(
            student_id=student_id or "S" + random_code(GENERATED_ID_LENGTH),
            condition=condition,  # type: ignore[arg-type]
            pretest_level=level,
            difficulty_group=group,  # type: ignore[arg-type]
            pretest_score=pretest_score,
            join_code=random_code(),
        )
        try:
            store.add_student(record)
            return record
        except ValueError:
            if student_id is not None and store.get_student(student_id) is not None:
                raise ValueError(taken) from None
            # the generated id or the join code was taken: draw again
    raise RuntimeError("Could not draw an unused student code and join code in 20 tries.")


def _randomisation_seed(request: Request) -> int:
    return int(auth.setting(settings_of(request), "randomisation_seed", DEFAULT_RANDOMISATION_SEED))


# --- reading the store ---------------------------------------------------------------------


@dataclass(frozen=True)
class StudentSummary:
    """A student with their counts, for the overview table."""

    record: StudentRecord
    sessions_done: int
    open_session: int | None
    attempts: int
    right: int


def student_summaries(store: SqlStore) -> list[StudentSummary]:
    """Every study student with sessions done, the open session and attempt counts (three
    queries, however many students)."""
    sessions: dict[str, list[SessionRow]] = {}
    counts: Counter[tuple[str, str]] = Counter()
    attempt_types = [EventType.ATTEMPT_RIGHT.value, EventType.ATTEMPT_WRONG.value]
    with Session(store.engine) as db:
        for row in db.scalars(select(SessionRow)):
            sessions.setdefault(row.student_id, []).append(row)
        grouped = (
            select(EventRow.student_id, EventRow.type, func.count())
            .where(EventRow.type.in_(attempt_types))
            .group_by(EventRow.student_id, EventRow.type)
        )
        for student_id, type_, n in db.execute(grouped):
            counts[(student_id, type_)] = int(n)
    out = []
    for record in study_students(store):
        own = sessions.get(record.student_id, [])
        open_numbers = [s.session_number for s in own if s.ended_ms is None]
        right = counts[(record.student_id, EventType.ATTEMPT_RIGHT.value)]
        wrong = counts[(record.student_id, EventType.ATTEMPT_WRONG.value)]
        out.append(
            StudentSummary(
                record,
                sessions_done=sum(s.ended_ms is not None for s in own),
                open_session=max(open_numbers) if open_numbers else None,
                attempts=right + wrong,
                right=right,
            )
        )
    return out


def open_session_students(store: SqlStore) -> list[str]:
    """Students with a session started and not ended, by id."""
    with Session(store.engine) as db:
        return sorted(
            db.scalars(
                select(SessionRow.student_id).where(SessionRow.ended_ms.is_(None)).distinct()
            )
        )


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
    """Where the student's session in progress stands, from the committed snapshot
    (``None`` when no session is in progress). Reads only: never starts or changes a session."""
    state = runtime.store.load_state(student.student_id)
    if not state or state.get("active") is None:
        return None
    view = TutorSession(runtime.engine, student, state).view()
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


def _student_or_404(store: SqlStore, student_id: str) -> StudentRecord:
    student = store.get_student(student_id) if len(student_id) <= 64 else None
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


async def connected_students(request: Request) -> dict[str, int]:
    """Tablets connected now, per student, from the session hub (empty without one). Runs on
    the event loop, where the hub's state belongs."""
    hub = getattr(request.app.state, "hub", None)
    if hub is None or not hasattr(hub, "live_sessions"):
        return {}
    return {info.student_id: int(info.tablets) for info in hub.live_sessions()}


ConnectedDep = Annotated[dict[str, int], Depends(connected_students)]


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
    context = {"next": next_path, "errors": list(errors), "login_name": name[: auth.USERNAME_MAX]}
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
    if not auth.authenticate(store_of(request), form.username, form.password):
        limiter.record_failure(key)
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


def _setup_or_404(request: Request, token: str) -> None:
    if not auth.setup_token_valid(store_of(request), settings_of(request), token):
        raise HTTPException(
            404,
            "This set-up link is not valid: it was used already, or an account exists. Log in instead.",
        )


@router.get("/setup/{token}", response_class=HTMLResponse)
def setup_page(request: Request, token: str) -> HTMLResponse:
    _setup_or_404(request, token)
    return render(request, "dashboard/setup.html", {"token": token})


@router.post(
    "/setup/{token}", response_class=HTMLResponse, dependencies=[Depends(auth.require_csrf)]
)
def setup(request: Request, token: str, fields: FormFields) -> Response:
    _setup_or_404(request, token)
    values, form, errors = _validated(fields, SetupForm)
    if form is None:
        context = {
            "token": token,
            "errors": errors,
            "login_name": values.get("username", "")[: auth.USERNAME_MAX],
        }
        return render(request, "dashboard/setup.html", context, 422)
    store = store_of(request)
    with auth.dashboard_auth(request).account_lock:
        _setup_or_404(request, token)
        auth.create_researcher(store, form.username, form.password)
        auth.finish_setup(store, settings_of(request))
    response = RedirectResponse("/dashboard", status_code=303)
    auth.log_in(request, response, form.username)
    return response


# --- study pages ---------------------------------------------------------------------------


def _overview(
    request: Request,
    *,
    errors: Sequence[str] = (),
    form: dict[str, str] | None = None,
    status_code: int = 200,
) -> HTMLResponse:
    created = request.query_params.get("created", "")
    context = {
        "students": student_summaries(store_of(request)),
        "errors": list(errors),
        "form": form or {},
        "created": int(created) if created.isdigit() and len(created) < 4 else 0,
        "test_questions": TEST_QUESTIONS,
        "max_batch": MAX_BATCH,
        "report_available": report_writer() is not None,
    }
    return render(request, "dashboard/overview.html", context, status_code)


@router.get("", response_class=HTMLResponse)
def overview(request: Request, researcher: ResearcherDep) -> HTMLResponse:
    return _overview(request)


@router.post("/students", response_class=HTMLResponse)
def create_student(request: Request, researcher: ResearcherDep, fields: FormFields) -> Response:
    values, form, errors = _validated(fields, NewStudentForm)
    if form is None:
        return _overview(request, errors=errors, form=values, status_code=422)
    runtime = runtime_of(request)
    with auth.dashboard_auth(request).account_lock:
        try:
            student = add_study_student(
                runtime.store,
                group=form.difficulty_group,
                condition=form.condition,
                seed=_randomisation_seed(request),
                student_id=form.student_id,
                pretest_score=form.score(),
            )
        except ValueError as exc:
            return _overview(request, errors=[str(exc)], form=values, status_code=409)
    data = form.event_data()
    if data is not None:
        log_test(runtime.store, runtime.engine.clock.now_ms(), student, EventType.PRETEST, 0, data)
    return RedirectResponse(f"/dashboard/students/{student.student_id}?created=1", status_code=303)


@router.post("/students/batch", response_class=HTMLResponse)
def create_students(request: Request, researcher: ResearcherDep, fields: FormFields) -> Response:
    values, form, errors = _validated(fields, BatchForm)
    if form is None:
        return _overview(request, errors=errors, form=values, status_code=422)
    store, seed = store_of(request), _randomisation_seed(request)
    with auth.dashboard_auth(request).account_lock:
        for _ in range(form.count):
            add_study_student(
                store, group=form.difficulty_group, condition=form.condition, seed=seed
            )
    return RedirectResponse(f"/dashboard?created={form.count}#students", status_code=303)


def _student_page(
    request: Request, student: StudentRecord, *, errors: Sequence[str] = (), status_code: int = 200
) -> HTMLResponse:
    runtime = runtime_of(request)
    sessions = runtime.store.sessions(student.student_id)
    in_progress = any(s.ended_ms is None for s in sessions)
    pending = runtime.store.get_pending_test(student.student_id)
    can_enter_pretest = not sessions and student.pretest_score is None and pending is None
    can_enter_posttest = (
        bool(sessions) and not in_progress and student.posttest_score is None and pending is None
    )
    context = {
        "student": student,
        "sessions": sessions,
        "in_progress": in_progress,
        "errors": list(errors),
        "created": request.query_params.get("created") == "1",
        "test_questions": TEST_QUESTIONS,
        "can_enter_pretest": can_enter_pretest,
        "can_enter_posttest": can_enter_posttest,
        "pending_test": _pending_test_summary(pending),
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


@router.get("/students/{student_id}", response_class=HTMLResponse)
def student_page(request: Request, student_id: str, researcher: ResearcherDep) -> HTMLResponse:
    return _student_page(request, _student_or_404(store_of(request), student_id))


@router.post("/students/{student_id}/tests", response_class=HTMLResponse)
def enter_test(
    request: Request, student_id: str, researcher: ResearcherDep, fields: FormFields
) -> Response:
    """Enter the pretest (before the first session, whose belief starts from it) or the
    posttest (once the student has had a session and none is in progress); one of each."""
    runtime = runtime_of(request)
    student = _student_or_404(runtime.store, student_id)
    _, form, errors = _validated(fields, TestForm)
    score = None if form is None else form.score()
    if form is None or score is None:
        return _student_page(request, student, errors=errors, status_code=422)
    sessions = runtime.store.sessions(student.student_id)
    pending = runtime.store.get_pending_test(student.student_id)
    if pending is not None:
        message = (
            f"A {pending.kind} is waiting to be taken on the student's tablet; withdraw it first "
            "to enter a score instead."
        )
        return _student_page(request, student, errors=[message], status_code=409)
    if form.test == "pretest":
        if student.pretest_score is not None:
            message = "The pretest has already been entered; a student has one pretest."
            return _student_page(request, student, errors=[message], status_code=409)
        if sessions:
            message = (
                "The pretest can only be entered before the first session: that session's belief "
                "has already started from the pretest level entered earlier."
            )
            return _student_page(request, student, errors=[message], status_code=409)
        updated = replace(
            student, pretest_score=score, pretest_level=knowledge_level_for_score(score)
        )
        kind, number = EventType.PRETEST, 0
    else:
        if student.posttest_score is not None:
            message = "The posttest has already been entered; a student has one posttest."
            return _student_page(request, student, errors=[message], status_code=409)
        if not sessions or any(s.ended_ms is None for s in sessions):
            message = "The posttest can be entered once the student has had a session and none is in progress."
            return _student_page(request, student, errors=[message], status_code=409)
        updated = replace(student, posttest_score=score)
        kind, number = EventType.POSTTEST, max(s.session_number for s in sessions) + 1
    runtime.store.update_student(updated)
    log_test(
        runtime.store,
        runtime.engine.clock.now_ms(),
        updated,
        kind,
        number,
        form.event_data() or {"score": score},
    )
    return RedirectResponse(f"/dashboard/students/{student.student_id}", status_code=303)


async def _tell_hub_test_changed(request: Request, student_id: str) -> None:
    """Let the child's connected tablets show the test just set (or drop the one withdrawn)."""
    hub = getattr(request.app.state, "hub", None)
    if hub is not None and hasattr(hub, "pending_test_changed"):
        await hub.pending_test_changed(student_id)


@router.post("/students/{student_id}/tablet-test", response_class=HTMLResponse)
async def set_tablet_test(
    request: Request, student_id: str, researcher: ResearcherDep, fields: FormFields
) -> Response:
    """Set the pretest (before the first session) or the posttest (once the student has had
    a session and none is in progress) for the child to take on their tablet, the next time
    it connects (at once if it is connected and no session is running)."""
    runtime = runtime_of(request)
    student = await run_in_threadpool(_student_or_404, runtime.store, student_id)
    _, form, errors = _validated(fields, TabletTestForm)
    if form is None:
        return await run_in_threadpool(_student_page, request, student, errors=errors, status_code=422)
    try:
        await run_in_threadpool(tablet_tests.set_pending_test, runtime.store, student, form.test)
    except ValueError as exc:
        return await run_in_threadpool(_student_page, request, student, errors=[str(exc)], status_code=409)
    await _tell_hub_test_changed(request, student.student_id)
    return RedirectResponse(f"/dashboard/students/{student.student_id}", status_code=303)


@router.post("/students/{student_id}/tablet-test/withdraw", response_class=HTMLResponse)
async def withdraw_tablet_test(request: Request, student_id: str, researcher: ResearcherDep) -> Response:
    """Withdraw the test waiting on the child's tablet (with any answers given so far)."""
    runtime = runtime_of(request)
    student = await run_in_threadpool(_student_or_404, runtime.store, student_id)
    removed = await run_in_threadpool(runtime.store.clear_pending_test, student.student_id)
    if not removed:
        message = "No test is waiting on this student's tablet."
        return await run_in_threadpool(_student_page, request, student, errors=[message], status_code=409)
    await _tell_hub_test_changed(request, student.student_id)
    return RedirectResponse(f"/dashboard/students/{student.student_id}", status_code=303)


@router.post("/students/{student_id}/stop", response_class=HTMLResponse)
async def stop_session(request: Request, student_id: str, researcher: ResearcherDep) -> Response:
    """End the student's session in progress now (through the hub, which tells the tablets)."""
    runtime = runtime_of(request)
    student = await run_in_threadpool(_student_or_404, runtime.store, student_id)
    hub = getattr(request.app.state, "hub", None)
    if hub is not None and hasattr(hub, "end_session"):
        await hub.end_session(student.student_id, "stopped by researcher")
    else:
        await run_in_threadpool(_end_from_store, runtime, student)
    return RedirectResponse(f"/dashboard/students/{student.student_id}", status_code=303)


def _end_from_store(runtime: Runtime, student: StudentRecord) -> None:
    state = runtime.store.load_state(student.student_id)
    if state and state.get("active") is not None:
        TutorSession(runtime.engine, student, state).end("stopped by researcher")


# --- JSON for the live views ---------------------------------------------------------------


@router.get("/api/live")
def live(request: Request, researcher: ResearcherDep, connected: ConnectedDep) -> JSONResponse:
    """The sessions in progress: who, where they are, accuracy, time left, tablets connected."""
    runtime = runtime_of(request)
    sessions = []
    for student_id in open_session_students(runtime.store):
        student = runtime.store.get_student(student_id)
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
                **state,
                **accuracy(runtime.store.events(student_id), state["session_number"]),
            }
        )
    return JSONResponse({"now_ms": runtime.engine.clock.now_ms(), "sessions": sessions})


@router.get("/api/students/{student_id}")
def student_data(
    request: Request, student_id: str, researcher: ResearcherDep, connected: ConnectedDep
) -> JSONResponse:
    """One student's set-up, live state, sessions with accuracy, and the decision timeline."""
    runtime = runtime_of(request)
    student = _student_or_404(runtime.store, student_id)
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
    return JSONResponse(
        {
            "student": _student_json(student),
            "live": live_state(runtime, student),
            "tablets": connected.get(student_id, 0),
            "accuracy": accuracy(events),
            "sessions": sessions,
            "decisions": decision_timeline(events),
            "actions": [a.label for a in HelpAction],
        }
    )


@router.get("/api/students/{student_id}/beliefs")
def student_beliefs(request: Request, student_id: str, researcher: ResearcherDep) -> JSONResponse:
    """The belief over knowledge levels and engagement at each session start (from the
    SESSION_START events) and after every attempt (the belief history), in time order."""
    runtime = runtime_of(request)
    _student_or_404(runtime.store, student_id)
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
    return JSONResponse(
        {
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
    )


# --- exports -------------------------------------------------------------------------------


def study_events(store: SqlStore) -> list[Event]:
    """The event log without the demo students' events."""
    return [e for e in store.events() if not is_demo(e.student_id)]


def _download(content: bytes | str, filename: str, media_type: str) -> Response:
    return Response(
        content,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def _stamp() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


@router.get("/export/events.csv")
def export_csv(request: Request, researcher: ResearcherDep) -> Response:
    """The study's event log in the deployed tutor's columns."""
    out = io.StringIO()
    write_csv(study_events(store_of(request)), out)
    return _download(out.getvalue(), f"atpomdp-events-{_stamp()}.csv", "text/csv; charset=utf-8")


@router.get("/export/events.jsonl")
def export_jsonl(request: Request, researcher: ResearcherDep) -> Response:
    """The study's event log, one JSON object per line."""
    out = io.StringIO()
    write_jsonl(study_events(store_of(request)), out)
    return _download(out.getvalue(), f"atpomdp-events-{_stamp()}.jsonl", "application/x-ndjson")


def report_writer() -> Callable[[list[Event], Path], Path] | None:
    """``atpomdp.study.report.write_report(events, out_dir)`` where the study package has it."""
    try:
        module = importlib.import_module("atpomdp.study.report")
    except ImportError:
        return None
    return getattr(module, "write_report", None)


@router.get("/export/report.zip")
def export_report(request: Request, researcher: ResearcherDep) -> Response:
    """The study analysis report on the data so far: a zip of everything the report writer
    made (report.md, figures, tables)."""
    write_report = report_writer()
    if write_report is None:
        raise HTTPException(
            404,
            "The study report is not available on this server (atpomdp.study.report is missing).",
        )
    events = study_events(store_of(request))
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
