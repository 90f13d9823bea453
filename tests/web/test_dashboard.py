"""The researcher dashboard through HTTP: login walls, study set-up, live view, exports.

Every test runs the real app (``create_app``) on a fresh SQLite database with a manual clock
and the run's shared policy (solved once, briefly).
The last test runs the core flow once against a real PostgreSQL server.
"""

from __future__ import annotations

import csv
import io
import json
import re
import zipfile
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.runtime import Runtime
from atpomdp.service import accounts
from atpomdp.service.study import JOIN_CODE_LENGTH, balanced_condition
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import EventType, read_csv, read_jsonl
from atpomdp.tutoring.session import ManualClock, TutorEngine, TutorSession
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web import auth, dashboard
from atpomdp.web.app import create_app
from atpomdp.web.dashboard import NewStudentForm
from atpomdp.web.hub import capability_token
from atpomdp.web.settings import Settings

SECRET = "dashboard-test-secret-0123456789"
START_MS = 1_700_000_000_000
USERNAME, PASSWORD = "alice", "correct horse battery"
# The deployed tutor's log columns (REFERENCE: participant id, condition, session, timestamp,
# question id, event type, extra info).
DEPLOYED_COLUMNS = [
    "participant_id",
    "condition",
    "session",
    "timestamp",
    "question_id",
    "type",
    "other_info",
]


# --- fixtures ------------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Hash test passwords with a low scrypt cost (the stored hash names it; test_auth covers
    the real one)."""
    monkeypatch.setattr(accounts, "SCRYPT_N", 2**10)


@pytest.fixture
def solved(paper_params, paper_model, paper_policy) -> tuple:
    """The paper's params, model and the run's shared policy (solved once per run)."""
    return paper_params, paper_model, paper_policy


def runtime_on(solved: tuple, url: str) -> Runtime:
    params, model, policy = solved
    engine = make_engine(url)
    upgrade(engine)
    store = SqlStore(engine)
    tutor = TutorEngine(
        params=params,
        model=model,
        policy=LookaheadPolicy(model, policy),
        store=store,
        clock=ManualClock(START_MS),
    )
    return Runtime(params, model, policy, store, tutor)


@pytest.fixture
def runtime(solved: tuple, tmp_path: Path) -> Iterator[Runtime]:
    runtime = runtime_on(solved, default_sqlite_url(tmp_path / "tutor.db"))
    yield runtime
    runtime.store.engine.dispose()


@pytest.fixture
def app(runtime: Runtime, tmp_path: Path):
    return create_app(Settings(db=str(tmp_path / "tutor.db"), secret_key=SECRET), runtime)


@pytest.fixture
def client(app) -> TestClient:
    return TestClient(app)


@pytest.fixture
def researcher(client: TestClient, runtime: Runtime) -> str:
    """Logs ``client`` in; returns the session's CSRF token."""
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    return log_in(client)


def csrf_of(client: TestClient, path: str = "/dashboard/login") -> str:
    page = client.get(path)
    match = re.search(r'name="csrf_token" value="([^"]+)"', page.text)
    if match is None:
        raise AssertionError(f"no CSRF token on {path} ({page.status_code})")
    return match.group(1)


def log_in(client: TestClient, username: str = USERNAME, password: str = PASSWORD) -> str:
    token = csrf_of(client)
    reply = client.post(
        "/dashboard/login",
        data={"csrf_token": token, "username": username, "password": password},
        follow_redirects=False,
    )
    assert reply.status_code == 303, reply.text
    return csrf_of(client, "/dashboard")


def add_student(client: TestClient, token: str, **fields: str) -> str:
    data = {"csrf_token": token, "difficulty_group": "easy", **fields}
    reply = client.post("/dashboard/students", data=data, follow_redirects=False)
    assert reply.status_code == 303, reply.text
    match = re.fullmatch(
        r"/dashboard/students/([A-Za-z0-9_-]+)\?created=1", reply.headers["location"]
    )
    assert match is not None, reply.headers["location"]
    return match.group(1)


def finish_help(session: TutorSession) -> None:
    """Play any interactive help to its end: "0" in every tutorial box (the robot fills a box
    after two wrong tries) and the first free cell in tic-tac-toe."""
    for _ in range(500):
        if session.phase != "help":
            return
        view = session.view()["help"]["view"]
        session.submit_help_input(
            str(view["legal_moves"][0]) if view.get("kind") == "tictactoe" else "0"
        )
    raise AssertionError("the help activity did not finish")


def drive(
    runtime: Runtime, student_id: str, answers: list[bool], seconds: float = 5.0
) -> TutorSession:
    """Open the student's session and make one attempt per entry (right or wrong)."""
    session = runtime.engine.open_session(student_id)
    for right in answers:
        finish_help(session)
        runtime.engine.clock.advance(seconds)  # type: ignore[attr-defined]
        quotient = session.problem.quotient  # type: ignore[union-attr]
        text = session.problem.answer_text if right else str(quotient + 1)  # type: ignore[union-attr]
        session.submit_answer(text, seconds)
    return session


def snapshot(store: SqlStore) -> tuple[list[StudentRecord], int]:
    return store.list_students(), len(store.events())


# --- every data route needs a login ------------------------------------------------------

PUBLIC = {
    "/dashboard/login",
    "/dashboard/logout",
    "/dashboard/setup/{token}",
    "/dashboard/assets/{name}",
}


def dashboard_routes() -> list[tuple[str, str]]:
    return sorted(
        (method, route.path)
        for route in dashboard.router.routes
        if isinstance(route, APIRoute)
        for method in route.methods
    )


def test_every_data_route_requires_login(client: TestClient, runtime: Runtime) -> None:
    runtime.store.add_student(StudentRecord("P01", join_code="JOINME"))
    drive(runtime, "P01", [False, True])
    before = snapshot(runtime.store)
    anonymous_token = csrf_of(client)
    routes = [(m, p) for m, p in dashboard_routes() if p not in PUBLIC]
    assert {p for _, p in routes} >= {
        "/dashboard",
        "/dashboard/api/live",
        "/dashboard/export/events.csv",
        "/dashboard/export/events.jsonl",
        "/dashboard/export/report.zip",
        "/dashboard/api/students/{student_id}/beliefs",
    }
    for method, path in routes:
        url = path.format(student_id="P01", session_id=1)
        form = {
            "csrf_token": anonymous_token,
            "difficulty_group": "easy",
            "count": "2",
            "test_entry": "score",
            "test_score": "0.5",
        }
        reply = client.request(
            method, url, data=form if method == "POST" else None, follow_redirects=False
        )
        if path.startswith("/dashboard/api/"):
            assert reply.status_code == 401, (method, path, reply.status_code)
        else:
            assert reply.status_code == 303, (method, path, reply.status_code)
            assert reply.headers["location"].startswith("/dashboard/login"), (method, path)
        assert "JOINME" not in reply.text and "attempt_wrong" not in reply.text, (method, path)
    assert snapshot(runtime.store) == before


def test_public_routes_show_no_data(client: TestClient, runtime: Runtime) -> None:
    runtime.store.add_student(StudentRecord("P01", join_code="JOINME"))
    for path in (
        "/dashboard/login",
        "/dashboard/assets/dashboard.js",
        "/dashboard/assets/dashboard.css",
    ):
        reply = client.get(path)
        assert reply.status_code == 200 and "P01" not in reply.text and "JOINME" not in reply.text
    assert client.get("/dashboard/assets/secrets.txt").status_code == 422
    assert client.get("/dashboard/setup/not-a-token").status_code == 404


def test_page_redirect_keeps_the_page_to_return_to(client: TestClient, runtime: Runtime) -> None:
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    runtime.store.add_student(StudentRecord("P01"))
    reply = client.get("/dashboard/students/P01", follow_redirects=False)
    assert reply.headers["location"] == "/dashboard/login?next=/dashboard/students/P01"
    token = csrf_of(client, reply.headers["location"])
    data = {
        "csrf_token": token,
        "username": USERNAME,
        "password": PASSWORD,
        "next": "/dashboard/students/P01",
    }
    reply = client.post("/dashboard/login", data=data, follow_redirects=False)
    assert reply.status_code == 303 and reply.headers["location"] == "/dashboard/students/P01"


@pytest.mark.parametrize(
    "target", ["https://evil.example/", "//evil.example/x", "/tablet/abc", "/\\evil.example"]
)
def test_login_never_redirects_outside_the_dashboard(
    client: TestClient, runtime: Runtime, target: str
) -> None:
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    token = csrf_of(client)
    data = {"csrf_token": token, "username": USERNAME, "password": PASSWORD, "next": target}
    reply = client.post("/dashboard/login", data=data, follow_redirects=False)
    assert reply.status_code == 303 and reply.headers["location"] == "/dashboard"


def test_logged_in_researcher_sees_pages_and_logout_ends_the_session(
    client: TestClient, researcher: str
) -> None:
    assert client.get("/dashboard").status_code == 200
    assert client.get("/dashboard/api/live").status_code == 200
    reply = client.post(
        "/dashboard/logout", data={"csrf_token": researcher}, follow_redirects=False
    )
    assert reply.status_code == 303 and reply.headers["location"] == "/dashboard/login"
    assert client.get("/dashboard/api/live").status_code == 401
    assert client.get("/dashboard", follow_redirects=False).status_code == 303


def test_wrong_password_does_not_log_in(client: TestClient, runtime: Runtime) -> None:
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    token = csrf_of(client)
    reply = client.post(
        "/dashboard/login",
        data={"csrf_token": token, "username": USERNAME, "password": "not the password"},
    )
    assert reply.status_code == 401 and "Wrong username or password" in reply.text
    reply = client.post(
        "/dashboard/login", data={"csrf_token": token, "username": "nobody", "password": PASSWORD}
    )
    assert reply.status_code == 401
    assert client.get("/dashboard/api/live").status_code == 401


def test_posts_without_the_session_csrf_token_are_refused_and_change_nothing(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    before = snapshot(runtime.store)
    for data in (
        {"difficulty_group": "easy"},
        {"difficulty_group": "easy", "csrf_token": "forged"},
        {"difficulty_group": "easy", "csrf_token": researcher + "x"},
    ):
        reply = client.post("/dashboard/students", data=data)
        assert reply.status_code == 403 and "security token" in reply.json()["detail"]
    other = TestClient(client.app)
    other_token = csrf_of(other)  # a valid token, but of another visitor's session
    reply = client.post(
        "/dashboard/students", data={"difficulty_group": "easy", "csrf_token": other_token}
    )
    assert reply.status_code == 403
    assert snapshot(runtime.store) == before


def test_header_token_works_for_scripts(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    runtime.store.add_student(StudentRecord("P01"))
    drive(runtime, "P01", [False])
    reply = client.post(
        "/dashboard/students/P01/stop", headers={"X-CSRF-Token": researcher}, follow_redirects=False
    )
    assert reply.status_code == 303
    assert runtime.store.sessions("P01")[0].ended_ms is not None


def test_an_altered_cookie_counts_as_no_session(client: TestClient, researcher: str) -> None:
    cookie = client.cookies.get(auth.SESSION_COOKIE)
    assert cookie
    client.cookies.set(
        auth.SESSION_COOKIE,
        cookie[:-3] + ("AAA" if not cookie.endswith("AAA") else "BBB"),
        path="/dashboard",
    )
    assert client.get("/dashboard/api/live").status_code == 401


def copied(client: TestClient) -> TestClient:
    """Another browser holding a copy of ``client``'s cookie."""
    thief = TestClient(client.app)
    thief.cookies.set(auth.SESSION_COOKIE, client.cookies[auth.SESSION_COOKIE], path="/dashboard")
    return thief


def test_a_copied_cookie_is_refused_after_logout(client: TestClient, researcher: str) -> None:
    thief = copied(client)
    assert thief.get("/dashboard/api/live").status_code == 200
    client.post("/dashboard/logout", data={"csrf_token": researcher})
    assert thief.get("/dashboard/api/live").status_code == 401
    assert (
        thief.get("/dashboard", follow_redirects=False)
        .headers["location"]
        .startswith("/dashboard/login")
    )


def test_a_copied_cookie_is_refused_after_the_account_is_disabled(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    thief = copied(client)
    assert accounts.set_disabled(runtime.store, USERNAME, True) == 1
    assert thief.get("/dashboard/api/live").status_code == 401
    assert client.get("/dashboard/api/live").status_code == 401
    refused = client.post(
        "/dashboard/login",
        data={"csrf_token": csrf_of(client), "username": USERNAME, "password": PASSWORD},
    )
    assert refused.status_code == 401 and "Wrong username or password" in refused.text


def test_changing_the_password_ends_every_login(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    other_browser = TestClient(client.app)
    log_in(other_browser)
    thief = copied(client)
    new = "a different long password"
    wrong = client.post(
        "/dashboard/account/password",
        data={
            "csrf_token": researcher,
            "current_password": "not it at all",
            "password": new,
            "password_again": new,
        },
    )
    assert wrong.status_code == 409 and "current password is wrong" in wrong.text
    assert "not it at all" not in wrong.text and new not in wrong.text
    mismatch = client.post(
        "/dashboard/account/password",
        data={
            "csrf_token": researcher,
            "current_password": PASSWORD,
            "password": new,
            "password_again": new + "!",
        },
    )
    assert mismatch.status_code == 422 and "differ" in mismatch.text and new not in mismatch.text
    short = client.post(
        "/dashboard/account/password",
        data={
            "csrf_token": researcher,
            "current_password": PASSWORD,
            "password": "tiny-pass",
            "password_again": "tiny-pass",
        },
    )
    assert short.status_code == 422 and "tiny-pass" not in short.text
    done = client.post(
        "/dashboard/account/password",
        data={
            "csrf_token": researcher,
            "current_password": PASSWORD,
            "password": new,
            "password_again": new,
        },
        follow_redirects=False,
    )
    assert done.status_code == 303 and done.headers["location"] == "/dashboard/login?changed=1"
    for browser in (client, thief, other_browser):
        assert browser.get("/dashboard/api/live").status_code == 401
    assert "password was changed" in client.get("/dashboard/login?changed=1").text
    log_in(client, password=new)
    assert client.get("/dashboard/api/live").status_code == 200


def test_a_researcher_sees_their_logins_and_ends_another(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    laptop = TestClient(client.app, headers={"user-agent": "Laptop browser"})
    log_in(laptop)
    page = client.get("/dashboard/account")
    assert page.status_code == 200 and "Laptop browser" in page.text and "this browser" in page.text
    sessions = runtime.store.login_sessions(USERNAME)
    assert len(sessions) == 2
    (laptop_session,) = [s for s in sessions if s.user_agent == "Laptop browser"]
    (own,) = [s for s in sessions if s.user_agent != "Laptop browser"]
    refused = client.post(
        f"/dashboard/account/sessions/{own.id}/end", data={"csrf_token": researcher}
    )
    assert refused.status_code == 409 and client.get("/dashboard/api/live").status_code == 200
    ended = client.post(
        f"/dashboard/account/sessions/{laptop_session.id}/end",
        data={"csrf_token": researcher},
        follow_redirects=False,
    )
    assert ended.status_code == 303
    assert laptop.get("/dashboard/api/live").status_code == 401
    assert client.get("/dashboard/api/live").status_code == 200
    again = client.post(
        f"/dashboard/account/sessions/{laptop_session.id}/end", data={"csrf_token": researcher}
    )
    assert again.status_code == 404


def test_no_validation_message_repeats_a_password(client: TestClient, researcher: str) -> None:
    long_password = "p4ss-" + "w" * 300
    login = TestClient(client.app)
    reply = login.post(
        "/dashboard/login",
        data={"csrf_token": csrf_of(login), "username": USERNAME, "password": long_password},
    )
    assert reply.status_code == 401 and "p4ss" not in reply.text


def test_messages_for_researchers_are_plain_words(client: TestClient, researcher: str) -> None:
    reply = client.post(
        "/dashboard/students",
        data={"csrf_token": researcher, "difficulty_group": "easy", "student_id": "bad id!"},
    )
    assert reply.status_code == 422
    errors = reply.text.split('class="errors"', 1)[1].split("</div>", 1)[0]
    assert "letters, digits, - and _" in errors
    assert "^[" not in errors and "pattern" not in errors


def test_pages_carry_security_headers(client: TestClient, researcher: str) -> None:
    reply = client.get("/dashboard")
    assert reply.headers["cache-control"] == "no-store"
    assert "frame-ancestors 'none'" in reply.headers["content-security-policy"]
    assert "script-src 'self'" in reply.headers["content-security-policy"]


# --- study set-up --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("score", "level"), [(0.0, 0), (0.2, 0), (0.3, 1), (0.6, 2), (0.8, 3), (1.0, 3)]
)
def test_entered_pretest_score_sets_the_starting_level_and_logs_an_event(
    client: TestClient, researcher: str, runtime: Runtime, score: float, level: int
) -> None:
    # Bands of the pretest (assessment docs): K0 below 0.25, K1 below 0.5, K2 below 0.75, K3 above.
    student_id = add_student(client, researcher, test_entry="score", test_score=str(score))
    student = runtime.store.get_student(student_id)
    assert student is not None and student.pretest_score == score and student.pretest_level == level
    (event,) = runtime.store.events(student_id)
    assert (event.type, event.session_number, event.data) == (
        EventType.PRETEST,
        0,
        {"score": score},
    )
    assert event.condition == student.condition
    # The first session's belief starts with 0.7 on that level (REFERENCE: deployed initial belief).
    session = runtime.engine.open_session(student_id)
    knowledge = session.belief.reshape(4, 8).sum(axis=1)
    assert knowledge[level] == pytest.approx(0.7)


def test_pretest_points_per_question_are_logged_as_a_test_score(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    ticks = {f"accuracy_{i}": "1" for i in (1, 2, 3, 4, 5)} | {f"strategy_{i}": "1" for i in (1, 2)}
    student_id = add_student(client, researcher, test_entry="questions", **ticks)
    (event,) = runtime.store.events(student_id)
    assert event.type is EventType.PRETEST
    assert event.data["accuracy"] == [1, 1, 1, 1, 1, 0, 0, 0]
    assert event.data["strategy"] == [1, 1, 0, 0, 0, 0, 0, 0]
    assert event.data["score"] == pytest.approx(7 / 16)
    student = runtime.store.get_student(student_id)
    assert (
        student is not None
        and student.pretest_score == pytest.approx(7 / 16)
        and student.pretest_level == 1
    )


def test_a_student_without_pretest_gets_no_event_and_can_enter_it_later(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(
        client, researcher, student_id="P07", condition="fixed", difficulty_group="hard"
    )
    assert student_id == "P07" and runtime.store.events("P07") == []
    student = runtime.store.get_student("P07")
    assert student is not None and (
        student.condition,
        student.difficulty_group,
        student.pretest_score,
    ) == ("fixed", "hard", None)
    page = client.get("/dashboard/students/P07")
    assert (
        page.status_code == 200
        and student.join_code in page.text
        and "Enter a test result" in page.text
    )
    reply = client.post(
        "/dashboard/students/P07/tests",
        data={
            "csrf_token": researcher,
            "test": "pretest",
            "test_entry": "score",
            "test_score": "0.55",
        },
        follow_redirects=False,
    )
    assert reply.status_code == 303
    updated = runtime.store.get_student("P07")
    assert updated is not None and updated.pretest_score == 0.55 and updated.pretest_level == 2
    assert [(e.type, e.data) for e in runtime.store.events("P07")] == [
        (EventType.PRETEST, {"score": 0.55})
    ]
    again = client.post(
        "/dashboard/students/P07/tests",
        data={
            "csrf_token": researcher,
            "test": "pretest",
            "test_entry": "score",
            "test_score": "0.9",
        },
    )
    assert again.status_code == 409 and runtime.store.get_student("P07") == updated


def test_pretest_is_refused_once_a_session_has_started(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher)
    drive(runtime, student_id, [True])
    before = snapshot(runtime.store)
    reply = client.post(
        f"/dashboard/students/{student_id}/tests",
        data={
            "csrf_token": researcher,
            "test": "pretest",
            "test_entry": "score",
            "test_score": "0.5",
        },
    )
    assert reply.status_code == 409 and "before the first session" in reply.text
    assert snapshot(runtime.store) == before


def test_posttest_after_the_sessions_is_logged_after_the_last_session(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher, test_entry="score", test_score="0.25")
    form = {
        "csrf_token": researcher,
        "test": "posttest",
        "test_entry": "score",
        "test_score": "0.75",
    }
    assert (
        client.post(f"/dashboard/students/{student_id}/tests", data=form).status_code == 409
    )  # no session yet
    session = drive(runtime, student_id, [True, False])
    assert (
        client.post(f"/dashboard/students/{student_id}/tests", data=form).status_code == 409
    )  # in progress
    session.end("test over")
    reply = client.post(
        f"/dashboard/students/{student_id}/tests", data=form, follow_redirects=False
    )
    assert reply.status_code == 303
    post = [e for e in runtime.store.events(student_id) if e.type is EventType.POSTTEST]
    assert [(e.session_number, e.data) for e in post] == [(2, {"score": 0.75})]
    student = runtime.store.get_student(student_id)
    assert student is not None and student.posttest_score == 0.75
    # The engine's state was left alone: the next session is number 2 and resumes the belief.
    assert runtime.engine.open_session(student_id).session_number == 2


BAD_STUDENT_FORMS = [
    ({"test_entry": "score", "test_score": "1.5"}, "test_score"),
    ({"test_entry": "score", "test_score": "-0.1"}, "test_score"),
    ({"test_entry": "score", "test_score": "nan"}, "test_score"),
    ({"test_entry": "score", "test_score": "half"}, "test_score"),
    ({"test_entry": "score"}, "test_score"),
    ({"test_entry": "maybe"}, "test_entry"),
    ({"difficulty_group": "medium"}, "difficulty_group"),
    ({"condition": "placebo"}, "condition"),
    ({"student_id": "x" * 33}, "student_id"),
    ({"student_id": "Robert'); DROP TABLE students;--"}, "student_id"),
    ({"student_id": "demo-1234"}, "student_id"),
    ({"test_entry": "questions", "accuracy_1": "yes"}, "accuracy_1"),
    ({"favourite_colour": "blue"}, "favourite_colour"),
]


@pytest.mark.parametrize(("fields", "named"), BAD_STUDENT_FORMS)
def test_bad_student_forms_get_422_naming_the_field_and_change_nothing(
    client: TestClient, researcher: str, runtime: Runtime, fields: dict[str, str], named: str
) -> None:
    before = snapshot(runtime.store)
    data = {"csrf_token": researcher, "difficulty_group": "easy"} | fields
    reply = client.post("/dashboard/students", data=data)
    assert reply.status_code == 422
    assert named in reply.text.replace("&#39;", "'") and "Nothing was changed" in reply.text
    assert snapshot(runtime.store) == before


@pytest.mark.parametrize(
    ("fields", "status"),
    [
        ({"count": "0"}, 422),
        ({"count": str(dashboard.MAX_BATCH + 1)}, 422),
        ({"count": "ten"}, 422),
        ({"count": "3", "difficulty_group": "x"}, 422),
    ],
)
def test_bad_batch_forms_change_nothing(
    client: TestClient, researcher: str, runtime: Runtime, fields: dict[str, str], status: int
) -> None:
    before = snapshot(runtime.store)
    reply = client.post(
        "/dashboard/students/batch",
        data={"csrf_token": researcher, "difficulty_group": "easy"} | fields,
    )
    assert reply.status_code == status
    assert snapshot(runtime.store) == before


def test_oversized_duplicated_or_non_form_bodies_are_refused(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    before = snapshot(runtime.store)
    big = client.post(
        "/dashboard/students",
        data={"csrf_token": researcher, "difficulty_group": "easy", "student_id": "x" * 70_000},
    )
    assert big.status_code == 413
    body = f"csrf_token={researcher}&difficulty_group=easy&difficulty_group=hard"
    twice = client.post(
        "/dashboard/students",
        content=body,
        headers={"Content-Type": "application/x-www-form-urlencoded"},
    )
    assert twice.status_code == 422 and "more than once" in twice.json()["detail"]
    as_json = client.post(
        "/dashboard/students",
        json={"difficulty_group": "easy"},
        headers={"X-CSRF-Token": researcher},
    )
    assert as_json.status_code == 415
    many = "&".join(f"f{i}=1" for i in range(300))
    too_many = client.post(
        "/dashboard/students",
        content=f"csrf_token={researcher}&{many}",
        headers={"Content-Type": "application/x-www-form-urlencoded"},
    )
    assert too_many.status_code == 413
    assert snapshot(runtime.store) == before


def test_a_taken_student_code_is_refused(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    add_student(client, researcher, student_id="P01")
    before = snapshot(runtime.store)
    reply = client.post(
        "/dashboard/students",
        data={"csrf_token": researcher, "difficulty_group": "hard", "student_id": "P01"},
    )
    assert reply.status_code == 409 and "already taken" in reply.text
    assert snapshot(runtime.store) == before


def test_generated_codes_are_unique_and_child_friendly(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    reply = client.post(
        "/dashboard/students/batch",
        data={"csrf_token": researcher, "count": "40", "difficulty_group": "easy"},
        follow_redirects=False,
    )
    assert reply.status_code == 303
    students = runtime.store.list_students()
    assert len(students) == 40
    codes = [s.join_code for s in students]
    assert len(set(codes)) == 40 and len({s.student_id for s in students}) == 40
    for code in codes:
        assert code is not None and len(code) == JOIN_CODE_LENGTH
        assert set(code) <= set("ABCDEFGHJKMNPQRSTUVWXYZ23456789")  # no 0/O, 1/I/L
    page = client.get("/dashboard").text
    assert all(code in page for code in codes)


def test_batch_creation_balances_conditions_in_each_group(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    for group, count in (("easy", 7), ("hard", 10), ("easy", 4)):
        client.post(
            "/dashboard/students/batch",
            data={"csrf_token": researcher, "count": str(count), "difficulty_group": group},
        )
    counts = Counter((s.difficulty_group, s.condition) for s in runtime.store.list_students())
    assert counts[("easy", "pomdp")] + counts[("easy", "fixed")] == 11
    assert abs(counts[("easy", "pomdp")] - counts[("easy", "fixed")]) == 1
    assert counts[("hard", "pomdp")] == counts[("hard", "fixed")] == 5


def test_demo_students_are_left_out_of_the_study(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    for i in range(3):
        runtime.store.add_student(
            StudentRecord(f"demo-{i}", condition="pomdp", difficulty_group="easy")
        )
        drive(runtime, f"demo-{i}", [True])
    client.post(
        "/dashboard/students/batch",
        data={"csrf_token": researcher, "count": "2", "difficulty_group": "easy"},
    )
    study = [s for s in runtime.store.list_students() if not s.student_id.startswith("demo-")]
    assert Counter(s.condition for s in study) == {"pomdp": 1, "fixed": 1}
    assert "demo-0" not in client.get("/dashboard").text
    exported = list(read_csv(io.StringIO(client.get("/dashboard/export/events.csv").text)))
    assert exported == [] and runtime.store.events("demo-0")
    live = client.get("/dashboard/api/live").json()["sessions"]
    assert {s["student_id"] for s in live} == {"demo-0", "demo-1", "demo-2"} and all(
        s["demo"] for s in live
    )


# --- balanced randomisation ----------------------------------------------------------------

groups = st.sampled_from(["easy", "hard"])
steps = st.lists(
    st.tuples(groups, st.sampled_from(["balanced", "balanced", "pomdp", "fixed"])), max_size=60
)


def _assign(sequence: list[tuple[str, str]], seed: int) -> list[StudentRecord]:
    students: list[StudentRecord] = []
    for i, (group, how) in enumerate(sequence):
        condition = balanced_condition(students, group, seed) if how == "balanced" else how
        students.append(StudentRecord(f"S{i}", condition=condition, difficulty_group=group))  # type: ignore[arg-type]
    return students


@given(st.lists(groups, max_size=80), st.integers(0, 2**32 - 1))
def test_balanced_randomisation_keeps_each_group_within_one(sequence: list[str], seed: int) -> None:
    students: list[StudentRecord] = []
    for group in sequence:
        students.append(
            StudentRecord(
                f"S{len(students)}",
                condition=balanced_condition(students, group, seed),
                difficulty_group=group,
            )
        )  # type: ignore[arg-type]
        for g in ("easy", "hard"):
            c = Counter(s.condition for s in students if s.difficulty_group == g)
            assert abs(c["pomdp"] - c["fixed"]) <= 1


@given(steps, st.integers(0, 2**32 - 1))
def test_a_balanced_assignment_never_widens_the_gap(
    sequence: list[tuple[str, str]], seed: int
) -> None:
    students: list[StudentRecord] = []
    for group, how in sequence:
        c = Counter(s.condition for s in students if s.difficulty_group == group)
        gap = c["pomdp"] - c["fixed"]
        condition = balanced_condition(students, group, seed) if how == "balanced" else how
        if how == "balanced" and gap != 0:
            assert condition == ("fixed" if gap > 0 else "pomdp")
        students.append(
            StudentRecord(f"S{len(students)}", condition=condition, difficulty_group=group)
        )  # type: ignore[arg-type]


@given(steps, st.integers(0, 2**32 - 1))
@settings(max_examples=50)
def test_balanced_randomisation_is_reproducible_from_the_seed(
    sequence: list[tuple[str, str]], seed: int
) -> None:
    assert [s.condition for s in _assign(sequence, seed)] == [
        s.condition for s in _assign(sequence, seed)
    ]


@given(st.lists(groups, max_size=40))
@settings(max_examples=30)
def test_concealed_randomisation_keeps_each_group_within_one(sequence: list[str]) -> None:
    students: list[StudentRecord] = []
    for group in sequence:
        condition = balanced_condition(students, group)
        students.append(
            StudentRecord(f"S{len(students)}", condition=condition, difficulty_group=group)
        )  # type: ignore[arg-type]
    for g in ("easy", "hard"):
        c = Counter(s.condition for s in students if s.difficulty_group == g)
        assert abs(c["pomdp"] - c["fixed"]) <= 1


def test_concealed_randomisation_really_draws() -> None:
    firsts = Counter(balanced_condition([], "easy") for _ in range(400))
    assert 150 < firsts["pomdp"] < 250 and firsts["pomdp"] + firsts["fixed"] == 400


def test_balanced_randomisation_really_draws() -> None:
    # Over many seeds, the first student of a group gets either condition, about half each.
    firsts = Counter(balanced_condition([], "easy", seed) for seed in range(400))
    assert 150 < firsts["pomdp"] < 250 and firsts["pomdp"] + firsts["fixed"] == 400


def test_balanced_randomisation_refuses_an_unknown_group() -> None:
    with pytest.raises(ValueError, match="difficulty group must be 'easy' or 'hard'"):
        balanced_condition([], "medium", 1)


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=12)))
def test_a_score_field_is_accepted_only_as_a_number_in_0_1(text: str) -> None:
    fields = {"difficulty_group": "easy", "test_entry": "score", "test_score": text}
    try:
        form = NewStudentForm.model_validate(fields)
    except ValueError:
        try:
            value = float(text)
        except ValueError:
            return
        assert not 0.0 <= value <= 1.0 or not text.strip()
        return
    assert form.score() is not None and 0.0 <= form.score() <= 1.0  # type: ignore[operator]
    assert form.score() == pytest.approx(float(text))


# --- live view -----------------------------------------------------------------------------


def test_live_view_lists_open_sessions_with_accuracy_and_time_left(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher, test_entry="score", test_score="0.4")
    idle = add_student(client, researcher)
    assert client.get("/dashboard/api/live").json()["sessions"] == []
    drive(runtime, student_id, [False, False, True, True], seconds=6.0)  # 24 s of a 15 min session
    (row,) = client.get("/dashboard/api/live").json()["sessions"]
    assert row["student_id"] == student_id and idle != student_id
    assert (row["attempts"], row["right"]) == (4, 2) and row["accuracy"] == 0.5
    assert row["time_left_s"] == pytest.approx(15 * 60 - 24)
    assert row["session_number"] == 1 and row["tablets"] == 0
    assert row["problem_id"] == runtime.engine.open_session(student_id).problem.problem_id  # type: ignore[union-attr]
    runtime.engine.open_session(student_id).end("done")
    assert client.get("/dashboard/api/live").json()["sessions"] == []


def test_a_closed_tab_ends_at_its_time_limit_for_the_live_view_the_posttest_and_the_export(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    """The child closes the tab mid-problem; hours later the server's sweep ends the session.
    The live view no longer shows it, the posttest can be entered, and the exported session
    lasts exactly its time limit (15 minutes), not until the sweep."""
    student_id = add_student(client, researcher)
    tablet = capability_token(SECRET, "tablet", student_id)
    with client:  # the app's lifespan runs: the hub is started and the portal reaches it
        with client.websocket_connect(f"/ws/tablet/{tablet}") as ws:
            assert ws.receive_json()["event"] == "connected"
            ws.send_json({"type": "start"})
            started = ws.receive_json()
            assert started["event"] == "started"
            ws.send_json(
                {"type": "answer", "text": "99999", "seconds": 2.0, "position": started["position"]}
            )
            ws.receive_json()
        runtime.engine.clock.advance(5 * 3600)  # type: ignore[attr-defined]
        (row,) = client.get("/dashboard/api/live").json()["sessions"]  # not noticed yet
        assert row["student_id"] == student_id
        assert client.portal.call(client.app.state.hub.end_abandoned_sessions) == [student_id]  # type: ignore[attr-defined]

        assert client.get("/dashboard/api/live").json()["sessions"] == []
        (shown,) = client.get(f"/dashboard/api/students/{student_id}").json()["sessions"]
        assert shown["ended_ms"] == START_MS + 15 * 60_000
        form = {
            "csrf_token": researcher,
            "test": "posttest",
            "test_entry": "score",
            "test_score": "0.75",
        }
        reply = client.post(
            f"/dashboard/students/{student_id}/tests", data=form, follow_redirects=False
        )
        assert reply.status_code == 303, reply.text
        student = runtime.store.get_student(student_id)
        assert student is not None and student.posttest_score == 0.75

        exported = list(read_csv(io.StringIO(client.get("/dashboard/export/events.csv").text)))
    (begin,) = [e for e in exported if e.type is EventType.SESSION_START]
    (end,) = [e for e in exported if e.type is EventType.SESSION_END]
    assert end.data["reason"] == "time limit"
    assert end.timestamp_ms - begin.timestamp_ms == 15 * 60_000


def test_student_data_has_the_decisions_with_the_value_of_each_action(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher, condition="pomdp")
    drive(runtime, student_id, [False, False, False, False, True])
    data = client.get(f"/dashboard/api/students/{student_id}").json()
    decisions = [e for e in runtime.store.events(student_id) if e.type is EventType.DECISION]
    assert len(data["decisions"]) == len(decisions) >= 2
    labels = [a.label for a in HelpAction]
    assert data["actions"] == labels
    for shown, event in zip(data["decisions"], decisions, strict=True):
        assert (
            shown["action"] == event.data["action"]
            and shown["alternative_action"] == event.data["alternative_action"]
        )
        assert [shown["action_values"][label] for label in labels] == event.data["action_values"]
        best = max(labels, key=lambda label: shown["action_values"][label])
        assert shown["highest_value_action"] == best
        assert shown["attempt"] in (2, 3)
    assert data["accuracy"]["attempts"] == 5 and data["accuracy"]["right"] == 1
    (session,) = data["sessions"]
    assert session["ended_ms"] is None and sum(session["actions"].values()) == len(decisions)
    assert data["live"]["session_number"] == 1


def test_belief_endpoint_gives_knowledge_and_engagement_after_every_attempt(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher, test_entry="score", test_score="0.6")
    drive(runtime, student_id, [False, True, False, True])
    data = client.get(f"/dashboard/api/students/{student_id}/beliefs").json()
    assert data["knowledge_levels"] == ["K0", "K1", "K2", "K3"]
    history = runtime.store.belief_history(student_id)
    points = data["points"]
    assert [p["kind"] for p in points] == ["start"] + ["attempt"] * len(history) and len(
        history
    ) == 4
    start = next(e for e in runtime.store.events(student_id) if e.type is EventType.SESSION_START)
    beliefs = [start.data["belief"]] + [r.belief for r in history]
    for point, belief in zip(points, beliefs, strict=True):
        # state = knowledge * 8 + engagement * 4 + attempt (REFERENCE)
        knowledge = [sum(belief[k * 8 : k * 8 + 8]) for k in range(4)]
        engaged = sum(sum(belief[k * 8 + 4 : k * 8 + 8]) for k in range(4))
        assert point["knowledge"] == pytest.approx(knowledge) and point["engaged"] == pytest.approx(
            engaged
        )
        assert sum(point["knowledge"]) == pytest.approx(1.0)
    assert points[0]["knowledge"][2] == pytest.approx(0.7)


def test_the_student_page_and_overview_render_for_a_student_in_session(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher)
    drive(runtime, student_id, [False])
    page = client.get(f"/dashboard/students/{student_id}")
    assert page.status_code == 200
    assert f'data-beliefs-url="/dashboard/api/students/{student_id}/beliefs"' in page.text
    assert "End this session now" in page.text
    overview = client.get("/dashboard")
    assert "session 1" in overview.text and student_id in overview.text


def test_unknown_students_are_404(client: TestClient, researcher: str) -> None:
    for path in (
        "/dashboard/students/nobody",
        "/dashboard/api/students/nobody",
        "/dashboard/api/students/nobody/beliefs",
        "/dashboard/api/students/" + "x" * 500,
    ):
        assert client.get(path).status_code == 404


def test_stopping_a_session_ends_it_through_the_hub(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    student_id = add_student(client, researcher)
    drive(runtime, student_id, [False, True])
    reply = client.post(
        f"/dashboard/students/{student_id}/stop",
        data={"csrf_token": researcher},
        follow_redirects=False,
    )
    assert reply.status_code == 303
    (session,) = runtime.store.sessions(student_id)
    assert session.ended_ms is not None
    end = [e for e in runtime.store.events(student_id) if e.type is EventType.SESSION_END]
    assert [e.data["reason"] for e in end] == ["stopped by researcher"]


# --- exports -------------------------------------------------------------------------------


def test_csv_export_has_the_deployed_columns_and_every_event(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    first = add_student(client, researcher, test_entry="score", test_score="0.5")
    second = add_student(client, researcher)
    drive(runtime, first, [False, True])
    drive(runtime, second, [True])
    reply = client.get("/dashboard/export/events.csv")
    assert reply.status_code == 200 and reply.headers["content-type"].startswith("text/csv")
    assert reply.headers["content-disposition"].startswith("attachment; filename=")
    rows = list(csv.reader(io.StringIO(reply.text)))
    assert rows[0] == DEPLOYED_COLUMNS
    events = runtime.store.events()
    assert len(rows) - 1 == len(events)
    assert [row[0] for row in rows[1:]] == [e.student_id for e in events]
    assert [row[5] for row in rows[1:]] == [str(e.type) for e in events]
    assert list(read_csv(io.StringIO(reply.text))) == events


def test_jsonl_export_round_trips(client: TestClient, researcher: str, runtime: Runtime) -> None:
    student_id = add_student(client, researcher, test_entry="score", test_score="0.5")
    drive(runtime, student_id, [False, False, True])
    reply = client.get("/dashboard/export/events.jsonl")
    assert reply.status_code == 200
    lines = reply.text.splitlines()
    assert len(lines) == len(runtime.store.events()) and all(
        json.loads(line)["student_id"] == student_id for line in lines
    )
    assert list(read_jsonl(io.StringIO(reply.text))) == runtime.store.events()


def test_report_export_is_a_zip_of_the_study_report(
    client: TestClient, researcher: str, runtime: Runtime
) -> None:
    assert client.get("/dashboard/export/report.zip").status_code == 409  # nothing to analyse yet
    for score in ("0.25", "0.5"):
        student_id = add_student(client, researcher, test_entry="score", test_score=score)
        drive(runtime, student_id, [False, True, True]).end("done")
        client.post(
            f"/dashboard/students/{student_id}/tests",
            data={
                "csrf_token": researcher,
                "test": "posttest",
                "test_entry": "score",
                "test_score": "0.75",
            },
        )
    assert "Study analysis report" in client.get("/dashboard").text
    reply = client.get("/dashboard/export/report.zip")
    assert reply.status_code == 200 and reply.headers["content-type"] == "application/zip"
    archive = zipfile.ZipFile(io.BytesIO(reply.content))
    names = set(archive.namelist())
    assert (
        "report.md" in names
        and any(n.endswith(".png") for n in names)
        and any(n.endswith(".csv") for n in names)
    )
    (table,) = [n for n in names if n.rsplit("/", 1)[-1] == "students.csv"]  # the per-student table
    students = list(csv.DictReader(io.StringIO(archive.read(table).decode())))
    assert len(students) == 2


# --- PostgreSQL ------------------------------------------------------------------------------


def test_core_flow_on_postgresql(solved: tuple, postgresql_url: str) -> None:
    runtime = runtime_on(solved, postgresql_url)
    try:
        server_settings = Settings(db=postgresql_url, secret_key=SECRET)
        client = TestClient(create_app(server_settings, runtime))
        link = accounts.new_setup_link(runtime.store)
        assert link is not None
        token = csrf_of(client, link)
        form = {
            "csrf_token": token,
            "username": USERNAME,
            "password": PASSWORD,
            "password_again": PASSWORD,
        }
        reply = client.post(link, data=form, follow_redirects=False)
        assert reply.status_code == 303 and runtime.store.get_researcher(USERNAME) is not None
        assert not accounts.setup_token_valid(runtime.store, link.rsplit("/", 1)[1])
        thief = copied(client)
        assert thief.get("/dashboard/api/live").status_code == 200
        client.post("/dashboard/logout", data={"csrf_token": csrf_of(client, "/dashboard")})
        assert thief.get("/dashboard/api/live").status_code == 401
        log_in(client)
        token = csrf_of(client, "/dashboard")
        student_id = add_student(client, token, test_entry="score", test_score="0.6")
        drive(runtime, student_id, [False, True])
        (row,) = client.get("/dashboard/api/live").json()["sessions"]
        assert (row["student_id"], row["attempts"], row["right"]) == (student_id, 2, 1)
        points = client.get(f"/dashboard/api/students/{student_id}/beliefs").json()["points"]
        assert len(points) == 3 and points[0]["knowledge"][2] == pytest.approx(0.7)
        rows = list(csv.reader(io.StringIO(client.get("/dashboard/export/events.csv").text)))
        assert rows[0] == DEPLOYED_COLUMNS and len(rows) - 1 == len(runtime.store.events())
        assert rows[1][5] == "pretest"
        # Server-side logins on PostgreSQL: listed, ended by a password change and by disabling.
        laptop = TestClient(client.app, headers={"user-agent": "Laptop browser"})
        log_in(laptop)
        assert "Laptop browser" in client.get("/dashboard/account").text
        new = "a new long enough password"
        changed = client.post(
            "/dashboard/account/password",
            data={
                "csrf_token": csrf_of(client, "/dashboard"),
                "current_password": PASSWORD,
                "password": new,
                "password_again": new,
            },
            follow_redirects=False,
        )
        assert changed.status_code == 303
        assert laptop.get("/dashboard/api/live").status_code == 401
        log_in(client, password=new)
        accounts.set_disabled(runtime.store, USERNAME, True)
        assert client.get("/dashboard/api/live").status_code == 401
    finally:
        runtime.store.engine.dispose()


def test_the_overview_says_how_conditions_are_allocated(
    client: TestClient, researcher: str, runtime: Runtime, tmp_path: Path
) -> None:
    assert "Balanced randomisation is concealed" in client.get("/dashboard").text
    seeded = create_app(
        Settings(db=str(tmp_path / "tutor.db"), secret_key=SECRET, randomisation_seed=42), runtime
    )
    with TestClient(seeded) as other:
        log_in(other)
        assert "reproducible: ties are broken from the seed 42" in other.get("/dashboard").text
        add_student(other, csrf_of(other, "/dashboard"))
        assert "allocated reproducibly from the seed 42" in other.get("/dashboard").text
    assert runtime.store.study_setting("allocation") == {"method": "seeded", "seed": 42}
    before = snapshot(runtime.store)
    refused = client.post(
        "/dashboard/students", data={"csrf_token": researcher, "difficulty_group": "easy"}
    )
    assert refused.status_code == 409 and "Start the server with the study" in refused.text
    assert snapshot(runtime.store) == before
