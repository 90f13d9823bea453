"""Closing the loop in a real browser (Debian's chromium, headless): with a study's logs in the
database and a child's session in progress, a researcher fits the model to the study's data,
sees the fitted values beside the ones the policy was solved with (changed entries marked),
solves a policy from the fit while the progress shows, switches the study to it, and sees the
switch in the log; the session in progress keeps its policy. Screenshots go to
``artifacts/screenshots/``."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import Browser, expect

from atpomdp.domain import load_params
from atpomdp.fitting.simulate import simulate_model_children
from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.runtime import Runtime
from atpomdp.service import accounts
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.session import ManualClock, TutorEngine
from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.app import create_app
from atpomdp.web.settings import Settings

SECRET = "browser-test-secret-0123456789abcdef"
USERNAME, PASSWORD = "researcher", "a long enough password"
#: Milliseconds the page may take to show a background job's result.
JOB_MS = 240_000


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
    # The study's data so far: 30 children's logs (drawn from the variant preset).
    events = simulate_model_children(load_params("variant"), 30, np.random.default_rng(8))
    for student_id in sorted({e.student_id for e in events}):
        own = [replace(e, condition="pomdp") for e in events if e.student_id == student_id]
        store.add_student(StudentRecord(student_id, "pomdp"), events=own)
    store.add_student(StudentRecord("P01", "pomdp", pretest_level=1))
    yield Runtime(paper_params, paper_model, paper_policy, store, engine)
    sql.dispose()


@pytest.fixture
def server(runtime: Runtime, tmp_path: Path, thread_server):
    settings = Settings(db=str(tmp_path / "tutor.db"), secret_key=SECRET, solver_time_limit=3.0)
    app = create_app(settings, runtime)
    accounts.create_researcher(runtime.store, USERNAME, PASSWORD)
    with thread_server(app) as live:
        yield live


def test_researcher_fits_solves_and_switches_the_policy_between_sessions(
    server, runtime: Runtime, browser: Browser, assert_accessible, shoot
) -> None:
    started = runtime.engine.current_policy.policy_id
    in_progress = runtime.engine.open_session("P01")  # a child's session, open throughout
    assert in_progress.runs_on.policy_id == started

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on(
        "console", lambda message: errors.append(message.text) if message.type == "error" else None
    )
    page.goto(server.url + "/dashboard")
    page.get_by_label("Username").fill(USERNAME)
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Log in").click()
    page.get_by_role("link", name="Model and policy").click()
    expect(page.get_by_role("heading", name="Model and policy", level=1)).to_be_visible()
    expect(page.locator("#current-policy")).to_contain_text(str(started))
    expect(page.locator("#fit")).to_contain_text("No fit yet")
    assert_accessible(page, "policy page before a fit")

    # Fit: the progress shows while it runs, then the table of solved against fitted values.
    page.get_by_role("button", name="Fit the model to the study's data").click()
    expect(page.locator("#job-status")).to_contain_text("Fit (started by researcher)")
    table = page.locator("#fit-table")
    expect(table).to_be_visible(timeout=JOB_MS)
    expect(table.locator("thead")).to_contain_text("Solved with")
    expect(table.locator("thead")).to_contain_text("Interval")
    fit = runtime.store.latest_fit()
    assert fit is not None
    estimates = fit.report["estimates"]
    expect(table.locator("tbody tr")).to_have_count(len(estimates))
    first = estimates[0]
    row = table.locator("tbody tr").filter(has_text=first["name"]).first
    expect(row.locator("td").nth(0)).to_have_text(f"{first['start']:.4g}")
    expect(row.locator("td").nth(1)).to_have_text(f"{first['fitted']:.4g}")
    changed = page.locator("#changed-count").inner_text().split(" of ")[0]
    expect(table.locator("tbody tr.changed")).to_have_count(int(changed))
    assert int(changed) > 0  # variant children against the paper policy: something moved
    shoot(page, "fitted")
    assert_accessible(page, "policy page with a fit")

    # Solve from the fit: progress, then the new policy and the offer to switch.
    page.get_by_role("button", name="Solve a new policy from the fitted parameters").click()
    expect(page.locator("#job-status")).to_contain_text("Solve (started by researcher)")
    expect(page.locator("#job-progress")).to_be_visible()
    shoot(page, "solving")
    switch = page.get_by_role("button", name="Switch the study to this policy")
    expect(switch).to_be_visible(timeout=JOB_MS)
    policy = runtime.store.latest_policy_of_fit(fit.id)
    assert policy is not None and policy.id != started
    expect(page.locator("#fit-policy")).to_contain_text(policy.id)

    switch.click()
    expect(page.locator("#current-policy")).to_contain_text(policy.id)
    log = page.locator("#switch-log tbody tr")
    expect(log).to_have_count(1)
    expect(log.first).to_contain_text(USERNAME)
    expect(log.first.locator("td").nth(2)).to_contain_text(str(started))
    expect(log.first.locator("td").nth(3)).to_contain_text(policy.id)
    expect(page.locator("#fit")).to_contain_text("The study runs on this policy.")
    shoot(page, "switched")
    assert_accessible(page, "policy page after the switch")

    switches = runtime.store.policy_switches()
    assert [(s.researcher, s.from_policy_id, s.to_policy_id) for s in switches] == [
        (USERNAME, started, policy.id)
    ]
    # The child's session in progress finishes on the policy it started with; the next one
    # starts on the new policy.
    resumed = runtime.engine.open_session("P01")
    assert resumed.session_number == 1 and resumed.runs_on.policy_id == started
    resumed.end("stopped by researcher")
    assert runtime.engine.open_session("P01").runs_on.policy_id == policy.id
    assert [s.policy_id for s in runtime.store.sessions("P01")] == [started, policy.id]
    assert errors == []
