"""The app factory, the settings and the child's pages over HTTP."""

from __future__ import annotations

import re
import stat
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from atpomdp.service.study import DEMO_PREFIX
from atpomdp.storage import current_revision, head_revision
from atpomdp.web import STATIC_DIR, TEMPLATE_DIR
from atpomdp.web.app import create_app
from atpomdp.web.hub import capability_token
from atpomdp.web.settings import Settings, read_or_create_secret

Rig = Any  # tests/web/conftest.py's Rig


@pytest.fixture
def rig(make_rig, sqlite_db_url: str) -> Rig:
    return make_rig(
        sqlite_db_url,
        allow_demo=True,
        demo_starts_per_minute=3,
        join_failures_per_minute=3,
        join_slow_seconds=0.2,
        forwarded_allow_ips="testclient",
    )


@pytest.fixture
def client(rig: Rig):
    with TestClient(rig.app) as test_client:
        yield test_client


# --- building the app -------------------------------------------------------------------------


def test_create_app_migrates_the_database_and_keeps_a_secret_key_beside_it(
    tmp_path: Path, paper_policy
) -> None:
    db = tmp_path / "school.db"
    settings = Settings(db=str(db), solver_time_limit=3.0)
    app = create_app(settings)
    state = app.state
    assert current_revision(state.runtime.store.engine) == head_revision()
    assert state.runtime.policy.alphas.shape == paper_policy.alphas.shape  # the run's cached policy
    assert state.hub.runtime is state.runtime and state.settings.db == str(db)

    key_file = tmp_path / "school.db.secret"
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = key_file.read_text().strip()
    assert state.settings.secret() == key and len(key) >= 32
    # A restart reads the same key, so tablet links keep working.
    again = create_app(Settings(db=str(db), solver_time_limit=3.0), state.runtime)
    assert again.state.settings.secret() == key


def test_a_given_secret_key_is_used_and_no_file_is_written(tmp_path: Path, make_rig) -> None:
    rig = make_rig(str(tmp_path / "given.db"))
    assert rig.app.state.settings.secret() == rig.settings.secret()
    assert not (tmp_path / "given.db.secret").exists()


@given(
    st.text(
        alphabet=st.characters(codec="utf-8", exclude_characters="\x00"), min_size=1, max_size=20
    ),
    st.text(min_size=1, max_size=20),
)
def test_capability_tokens_are_distinct_per_student_and_purpose(
    student_a: str, student_b: str
) -> None:
    secret = "property-secret-0123456789"
    tokens = {
        capability_token(secret, p, s) for p in ("tablet", "robot") for s in {student_a, student_b}
    }
    assert len(tokens) == 2 * len({student_a, student_b})
    for token in tokens:
        assert len(token) == 32 and re.fullmatch(r"[A-Za-z0-9_-]+", token)
    assert capability_token("another-secret-0123456789", "tablet", student_a) != capability_token(
        secret, "tablet", student_a
    )


def test_the_secret_file_is_created_once_and_a_bad_one_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "key"
    first = read_or_create_secret(path)
    assert read_or_create_secret(path) == first
    short = tmp_path / "short"
    short.write_text("abc\n")
    with pytest.raises(ValueError, match="at least 16 characters. Got 3 instead"):
        read_or_create_secret(short)


def test_settings_come_from_atpomdp_environment_variables(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("ATPOMDP_PORT", "9123")
    monkeypatch.setenv("ATPOMDP_DB", "postgresql+psycopg://tutor@db/tutor")
    monkeypatch.setenv("ATPOMDP_SESSION_MINUTES", "12.5")
    monkeypatch.setenv("ATPOMDP_SECRET_KEY", "k" * 20)
    settings = Settings()
    assert (settings.port, settings.db, settings.session_minutes) == (
        9123,
        "postgresql+psycopg://tutor@db/tutor",
        12.5,
    )
    assert settings.with_secret_key().secret() == "k" * 20
    assert settings.session_settings().session_minutes == 12.5
    assert settings.default_secret_key_file().name == "atpomdp.secret"
    assert Settings(db=str(tmp_path / "a.db")).default_secret_key_file() == tmp_path / "a.db.secret"


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("port", "0", "port"),
        ("session_minutes", "0", "session_minutes"),
        ("secret_key", "short", "at least 16 characters"),
        ("randomisation_seed", "-1", "randomisation_seed"),
        ("secure_cookies", "perhaps", "secure_cookies"),
        ("join_failures_per_minute", "0", "join_failures_per_minute"),
    ],
)
def test_bad_settings_are_refused_naming_the_setting(
    monkeypatch: pytest.MonkeyPatch, field: str, value: str, message: str
) -> None:
    monkeypatch.setenv(f"ATPOMDP_{field.upper()}", value)
    with pytest.raises(ValidationError, match=message):
        Settings()


def test_the_dashboard_is_served_by_the_same_app(client: TestClient) -> None:
    login = client.get("/dashboard/login")
    assert login.status_code == 200 and "<form" in login.text


# --- pages -----------------------------------------------------------------------------------


def test_the_start_page_offers_a_demo_and_a_join_code(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert 'action="/demo"' in page.text and 'action="/join"' in page.text
    assert '<label for="join-code">Join code</label>' in page.text
    assert "default-src 'none'" in page.headers["content-security-policy"]
    assert page.headers["referrer-policy"] == "no-referrer"


def test_a_demo_creates_a_throw_away_student_and_opens_their_tablet(
    rig: Rig, client: TestClient
) -> None:
    before = rig.store.list_students()
    response = client.post("/demo", follow_redirects=False)
    assert response.status_code == 303
    (student,) = [s for s in rig.store.list_students() if s not in before]
    assert student.student_id.startswith(DEMO_PREFIX) and student.join_code
    token = capability_token(rig.settings.secret(), "tablet", student.student_id)
    assert response.headers["location"] == f"/tablet/{token}"
    page = client.get(response.headers["location"])
    assert page.status_code == 200
    assert f'data-token="{token}"' in page.text
    assert student.join_code in page.text
    assert student.student_id not in page.text  # the page names no student


def test_demos_can_be_switched_off(make_rig, sqlite_db_url: str) -> None:
    rig = make_rig(sqlite_db_url, allow_demo=False)
    with TestClient(rig.app) as client:
        assert 'action="/demo"' not in client.get("/").text
        assert client.post("/demo").status_code == 403
    assert rig.store.list_students() == []


def test_a_join_code_opens_that_students_tablet_in_any_case(rig: Rig, client: TestClient) -> None:
    token = rig.add_student("s7", join_code="KQ4M7P")
    for typed in ("KQ4M7P", " kq4m7p "):
        response = client.post("/join", data={"code": typed}, follow_redirects=False)
        assert response.status_code == 303 and response.headers["location"] == f"/tablet/{token}"


def from_address(address: str, **headers: str) -> dict[str, str]:
    """Headers of a request a trusted proxy forwarded from ``address``."""
    return {"x-forwarded-for": address, **headers}


def test_wrong_join_codes_slow_their_address_but_never_refuse_a_correct_code(
    rig: Rig, client: TestClient
) -> None:
    token = rig.add_student("s7", join_code="KQ4M7P")
    school = from_address("203.0.113.9")
    empty = client.post("/join", data={"code": "  "}, headers=school)
    assert empty.status_code == 422 and "Type the join code" in empty.text
    for _ in range(3):
        wrong = client.post("/join", data={"code": "NOPE00"}, headers=school)
        assert wrong.status_code == 404 and "That join code is not known" in wrong.text
    slowed = client.post("/join", data={"code": "NOPE01"}, headers=school)
    assert slowed.status_code == 429 and "each try takes a moment" in slowed.text
    # A classmate behind the same school address types their correct code: let in.
    right = client.post("/join", data={"code": "kq4m7p"}, headers=school, follow_redirects=False)
    assert right.status_code == 303 and right.headers["location"] == f"/tablet/{token}"
    # Another address is not slowed by the school's typos.
    elsewhere = client.post("/join", data={"code": "NOPE02"}, headers=from_address("198.51.100.4"))
    assert elsewhere.status_code == 404


def test_a_slowed_address_is_checked_one_try_at_a_time(rig: Rig) -> None:
    import asyncio
    import time

    import httpx

    rig.add_student("s7", join_code="KQ4M7P")

    async def tries() -> tuple[list[int], float]:
        transport = httpx.ASGITransport(app=rig.app, client=("testclient", 50000))
        async with httpx.AsyncClient(transport=transport, base_url="http://tutor") as http:
            school = from_address("203.0.113.9")
            for _ in range(3):
                await http.post("/join", data={"code": "NOPE00"}, headers=school)
            started = time.monotonic()
            replies = await asyncio.gather(
                *(
                    http.post("/join", data={"code": code}, headers=school)
                    for code in ("NOPE01", "NOPE02", "KQ4M7P")
                )
            )
            return [r.status_code for r in replies], time.monotonic() - started

    statuses, elapsed = asyncio.run(tries())
    assert statuses == [429, 429, 303]
    assert elapsed >= 3 * 0.2  # one after another, each after the pause
    assert len(rig.app.state.join_lanes) == 0  # the lane is gone once nobody waits in it


def test_demos_are_limited_per_address(rig: Rig, client: TestClient) -> None:
    for _ in range(3):
        assert (
            client.post(
                "/demo", headers=from_address("203.0.113.9"), follow_redirects=False
            ).status_code
            == 303
        )
    refused = client.post("/demo", headers=from_address("203.0.113.9"))
    assert refused.status_code == 429 and int(refused.headers["retry-after"]) > 0
    assert len(rig.store.list_students()) == 3
    assert (
        client.post(
            "/demo", headers=from_address("198.51.100.4"), follow_redirects=False
        ).status_code
        == 303
    )


def test_demos_are_off_unless_asked_for() -> None:
    assert Settings().allow_demo is False


def login_cookie(client: TestClient, **headers: str) -> str:
    """The cookie a first visit to the login page is given."""
    client.cookies.clear()
    return client.get("/dashboard/login", headers=headers).headers["set-cookie"]


def test_cookies_are_secure_over_tls_including_behind_a_trusted_proxy(
    make_rig, sqlite_db_url: str
) -> None:
    trusted = make_rig(sqlite_db_url, forwarded_allow_ips="testclient")
    with TestClient(trusted.app) as client:
        assert "secure" not in login_cookie(client).lower()
        assert "secure" in login_cookie(client, **{"x-forwarded-proto": "https"}).lower()
    with TestClient(trusted.app, base_url="https://tutor") as direct_tls:
        assert "secure" in login_cookie(direct_tls).lower()
    untrusted = make_rig(sqlite_db_url)  # the default trusts 127.0.0.1 only
    with TestClient(untrusted.app) as client:
        assert "secure" not in login_cookie(client, **{"x-forwarded-proto": "https"}).lower()
    always = make_rig(sqlite_db_url, secure_cookies=True)
    with TestClient(always.app) as client:
        assert "secure" in login_cookie(client).lower()


def test_an_unknown_tablet_link_gets_a_404_page(client: TestClient) -> None:
    page = client.get("/tablet/" + "A" * 32)
    assert page.status_code == 404 and "This tablet link is not valid" in page.text


def test_an_oversized_request_gets_413_and_changes_nothing(rig: Rig, client: TestClient) -> None:
    limit = rig.settings.max_request_bytes
    declared = client.post(
        "/join",
        content=b"code=" + b"A" * limit,
        headers={"content-type": "application/x-www-form-urlencoded"},
    )
    assert declared.status_code == 413
    assert (
        declared.json()["detail"]
        == f"The request body may have at most {limit} bytes. Got {limit + 5} instead."
    )

    def chunks():
        yield b"code="
        for _ in range(limit // 1024 + 2):
            yield b"A" * 1024

    streamed = client.post(
        "/join", content=chunks(), headers={"content-type": "application/x-www-form-urlencoded"}
    )
    assert streamed.status_code == 413
    assert client.post("/demo", content=b"x" * (limit + 1)).status_code == 413
    assert rig.store.list_students() == []


def test_static_files_are_served_and_nothing_is_loaded_from_elsewhere(client: TestClient) -> None:
    for name, kind in (
        ("tablet.js", "javascript"),
        ("robot.js", "javascript"),
        ("tablet.css", "css"),
        ("robot.css", "css"),
    ):
        response = client.get(f"/static/{name}")
        assert response.status_code == 200 and kind in response.headers["content-type"]
    own = [
        *STATIC_DIR.glob("tablet.*"),
        *STATIC_DIR.glob("robot.*"),
        *(
            TEMPLATE_DIR / n
            for n in ("base.html", "index.html", "join.html", "tablet.html", "robot.html")
        ),
    ]
    for path in own:
        text = path.read_text()
        assert not re.search(r"(src|href)=\"(https?:)?//", text), path.name
        assert "@import" not in text and "url(http" not in text, path.name


def test_serve_refuses_bad_options_naming_them(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from atpomdp.cli.main import app

    result = CliRunner().invoke(app, ["serve", "--port", "0", "--db", str(tmp_path / "x.db")])
    assert result.exit_code == 2
    assert "port" in result.output and "greater than or equal to 1" in result.output
    assert not (tmp_path / "x.db").exists()


def test_health_check(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
