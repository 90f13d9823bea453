"""The dashboard in a real browser (Debian's chromium, headless): a researcher logs in, adds a
student, watches the belief chart fill in as the child answers, and downloads the log; sees
where they are logged in and ends a login left open on another computer; every page passes
axe-core without serious or critical violations. Screenshots go to
``artifacts/screenshots/``."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, expect
from websockets.sync.client import connect

from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.runtime import Runtime
from atpomdp.service import accounts
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.session import ManualClock, TutorEngine, TutorSession
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.app import create_app
from atpomdp.web.hub import capability_token
from atpomdp.web.settings import Settings

SECRET = "browser-test-secret-0123456789abcdef"
USERNAME, PASSWORD = "researcher", "a long enough password"
DEPLOYED_COLUMNS = [
    "participant_id",
    "condition",
    "session",
    "timestamp",
    "question_id",
    "type",
    "other_info",
]


@pytest.fixture
def runtime(paper_params, paper_model, paper_policy, tmp_path: Path) -> Iterator[Runtime]:
    sql = make_engine(default_sqlite_url(tmp_path / "tutor.db"))
    upgrade(sql)
    store = SqlStore(sql)
    engine = TutorEngine(
        params=paper_params,
        model=paper_model,
        policy=LookaheadPolicy(paper_model, paper_policy),
        store=store,
        clock=ManualClock(1_700_000_000_000),
    )
    yield Runtime(paper_params, paper_model, paper_policy, store, engine)
    sql.dispose()


@pytest.fixture
def server(runtime: Runtime, tmp_path: Path, thread_server):
    app = create_app(Settings(db=str(tmp_path / "tutor.db"), secret_key=SECRET), runtime)
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    with thread_server(app) as live:
        yield live


def finish_help(session: TutorSession) -> None:
    for _ in range(500):
        if session.phase != "help":
            return
        view = session.view()["help"]["view"]
        session.submit_help_input(
            str(view["legal_moves"][0]) if view.get("kind") == "tictactoe" else "0"
        )
    raise AssertionError("the help activity did not finish")


def test_researcher_logs_in_adds_a_student_sees_the_belief_chart_and_exports(
    server, runtime: Runtime, browser: Browser, tmp_path: Path, assert_accessible, shoot
) -> None:
    context = browser.new_context(accept_downloads=True, viewport={"width": 1280, "height": 900})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on(
        "console", lambda message: errors.append(message.text) if message.type == "error" else None
    )
    page.on(
        "response",
        lambda response: (
            errors.append(f"{response.status} {response.url}") if response.status >= 400 else None
        ),
    )

    # A dashboard page without a login leads to the login form.
    page.goto(server.url + "/dashboard")
    expect(page).to_have_url(re.compile(r"/dashboard/login\?next=/dashboard$"))
    assert_accessible(page, "login")
    shoot(page, "login")
    page.get_by_label("Username").fill(USERNAME)
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Log in").click()
    expect(page.get_by_role("heading", name="Study overview")).to_be_visible()
    expect(page.locator("#live-status")).to_have_text("No session is open right now.")
    assert_accessible(page, "overview")

    # Add a student by hand in the AT-POMDP condition with an entered pretest score.
    form = page.get_by_role("region", name="Add a student")
    form.get_by_label("Student code (leave empty to generate one)").fill("P01")
    form.get_by_label("Condition").select_option("pomdp")
    expect(form.locator(".score-entry")).to_be_hidden()
    form.get_by_label("Enter the pretest score").check()
    expect(form.locator(".points-entry")).to_be_hidden()
    form.get_by_label("Score (0 to 1: points ÷ possible points)").fill("0.6")
    form.get_by_role("button", name="Add student").click()
    expect(page.get_by_role("heading", name="Student P01")).to_be_visible()
    student = runtime.store.get_student("P01")
    assert student is not None and student.condition == "pomdp" and student.pretest_level == 2
    expect(page.locator("#join-code")).to_have_text(student.join_code or "")
    expect(page.locator("#belief-chart svg")).to_have_attribute("data-points", "0")
    shoot(page, "student-added")

    # The child makes a few attempts (driven through the engine), with help in between.
    session = runtime.engine.open_session("P01")
    for right in (False, False, True, False, True):
        finish_help(session)
        runtime.engine.clock.advance(7)  # type: ignore[attr-defined]
        problem = session.problem
        assert problem is not None
        session.submit_answer(problem.answer_text if right else str(problem.quotient + 1), 7)
    decisions = [e for e in runtime.store.events("P01") if e.type is EventType.DECISION]
    attempts = len(runtime.store.belief_history("P01"))
    assert attempts == 5 and decisions

    page.reload()
    chart = page.locator("#belief-chart svg")
    expect(chart).to_have_attribute(
        "data-points", str(1 + attempts)
    )  # the session start + each attempt
    expect(chart.locator("polygon.band")).to_have_count(4)
    expect(chart.locator("polyline.engaged")).to_have_count(1)
    expect(page.locator("#decisions-table tbody tr")).to_have_count(len(decisions))
    expect(page.locator("#student-now")).to_contain_text("2 right of 5 attempts")
    expect(page.locator("#student-now")).to_contain_text("14:25")  # 35 s of 15 min gone
    first_action = page.locator("#decisions-table tbody tr").first.locator("th")
    expect(first_action).to_have_text(decisions[0].data["action"])
    assert_accessible(page, "student")
    shoot(page, "student-belief-chart")

    # The live view on the overview lists the session.
    page.get_by_role("link", name="Overview", exact=True).click()
    row = page.locator("#live-sessions tbody tr[data-student-id='P01']")
    expect(row).to_contain_text("2 / 5")
    expect(page.locator("#students-table")).to_contain_text(student.join_code or "")
    shoot(page, "overview-live")

    # Export the log as CSV.
    with page.expect_download() as download_info:
        page.get_by_role("link", name="Event log as CSV").click()
    target = tmp_path / "events.csv"
    download_info.value.save_as(target)
    rows = list(csv.reader(io.StringIO(target.read_text())))
    events = runtime.store.events()
    assert rows[0] == DEPLOYED_COLUMNS
    assert len(rows) - 1 == len(events)
    assert {row[0] for row in rows[1:]} == {"P01"}
    assert [row[5] for row in rows[1:]] == [str(e.type) for e in events]
    assert rows[1][5] == "pretest" and '"score":0.6' in rows[1][6]

    # Logging out ends the session: the data routes answer 401 to the same browser.
    page.get_by_role("button", name=re.compile("Log out")).click()
    expect(page).to_have_url(re.compile(r"/dashboard/login$"))
    assert page.request.get(server.url + "/dashboard/api/live").status == 401
    assert errors == []
    context.close()


def log_in(page, url: str, password: str = PASSWORD) -> None:
    page.goto(url + "/dashboard/login")
    page.get_by_label("Username").fill(USERNAME)
    page.get_by_label("Password", exact=True).fill(password)
    page.get_by_role("button", name="Log in").click()
    expect(page.get_by_role("heading", name="Study overview")).to_be_visible()


def test_researcher_sees_their_logins_ends_another_and_changes_the_password(
    server, browser: Browser, assert_accessible, shoot
) -> None:
    office = browser.new_context(
        user_agent="Office computer", viewport={"width": 1280, "height": 900}
    )
    laptop = browser.new_context(
        user_agent="Laptop left at school", viewport={"width": 1280, "height": 900}
    )
    page, other = office.new_page(), laptop.new_page()
    log_in(page, server.url)
    log_in(other, server.url)

    page.get_by_role("link", name="Account").click()
    expect(page.get_by_role("heading", name="Where you are logged in")).to_be_visible()
    rows = page.locator("#login-sessions tbody tr")
    expect(rows).to_have_count(2)
    expect(rows.filter(has_text="Office computer")).to_contain_text("this browser")
    laptop_row = rows.filter(has_text="Laptop left at school")
    expect(laptop_row.get_by_role("button", name="End this session")).to_be_visible()
    assert_accessible(page, "account")
    shoot(page, "account-sessions")

    laptop_row.get_by_role("button", name="End this session").click()
    expect(page.get_by_role("status")).to_have_text("That login session has ended.")
    expect(rows).to_have_count(1)
    other.reload()
    expect(other).to_have_url(re.compile(r"/dashboard/login"))  # the laptop's cookie is worthless

    new = "another long enough password"
    page.get_by_label("Current password").fill(PASSWORD)
    page.get_by_label("New password", exact=True).fill(new)
    page.get_by_label("New password again").fill(new)
    page.get_by_role("button", name="Change password").click()
    expect(page.get_by_role("status")).to_contain_text("Your password was changed")
    shoot(page, "password-changed")
    log_in(page, server.url, new)
    office.close()
    laptop.close()


def test_the_live_view_says_when_a_physical_robot_attaches_and_when_it_is_gone(
    server, runtime: Runtime, page
) -> None:
    """A robot client joins a child's session over its websocket and says ``attach``: the live
    view says the physical robot speaks; it disconnects: the live view says the on-screen robot
    speaks again."""
    runtime.store.add_student(StudentRecord(student_id="R01", condition="pomdp"))
    runtime.engine.open_session("R01")
    log_in(page, server.url)
    row = page.locator("#live-sessions tbody tr[data-student-id='R01']")
    expect(row).to_contain_text("not connected; on-screen robot", timeout=15_000)
    key = capability_token(SECRET, "robot", "R01")
    with connect(f"{server.ws_url}/robot/{key}") as robot:
        robot.send(json.dumps({"type": "attach", "robot": "nao"}))
        while json.loads(robot.recv(timeout=10))["type"] != "attached":
            pass
        expect(row).to_contain_text("; physical robot speaking", timeout=15_000)
    expect(row).to_contain_text("not connected; on-screen robot", timeout=15_000)
    expect(row).not_to_contain_text("physical robot")
    attached = [e.type for e in runtime.store.events("R01") if e.type.name.startswith("ROBOT_")]
    assert attached == [EventType.ROBOT_ATTACHED, EventType.ROBOT_DETACHED]
