"""The dashboard's login cookie, CSRF, the login rate limit and the first-account set-up pages
(the account rules themselves are tested in tests/service/test_accounts.py)."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from atpomdp.service import accounts
from atpomdp.service.accounts import new_setup_link, verify_password
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.web import auth, dashboard
from atpomdp.web.auth import DashboardAuth, LoginSession, safe_next
from atpomdp.web.settings import Settings

SECRET = "auth-test-secret-0123456789abcdef"
PASSWORD = "a long enough password"


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(accounts, "SCRYPT_N", 2**10)


def b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


# --- cookies ---------------------------------------------------------------------------------


def test_anonymous_cookies_are_signed_and_bound_to_the_secret(store: SqlStore) -> None:
    signer = DashboardAuth(SECRET)
    cookie = signer.dump(LoginSession(csrf="token"))
    assert signer.load(store, cookie) == LoginSession(csrf="token")
    assert DashboardAuth(SECRET + "-other").load(store, cookie) is None
    forged = cookie.replace(cookie.split(".")[0], b64(b'{"csrf":"token","login":"x"}'))
    assert signer.load(store, forged) is None
    assert signer.load(store, "") is None and signer.load(store, "x" * 5000) is None


def test_a_login_cookie_counts_only_while_its_session_lives(store: SqlStore) -> None:
    accounts.create_researcher(store, "alice", PASSWORD)
    started = accounts.start_login(store, "alice", client="127.0.0.1", user_agent="test")
    signer = DashboardAuth(SECRET)
    cookie = signer.dump(LoginSession(csrf="ignored", token=started.token))
    loaded = signer.load(store, cookie)
    assert loaded is not None and loaded.username == "alice"
    assert loaded.csrf == started.session.csrf_token  # the server's token, not the cookie's
    assert accounts.end_login(store, "alice", started.token)
    assert signer.load(store, cookie) is None


def test_an_empty_secret_is_refused() -> None:
    with pytest.raises(ValueError, match="secret"):
        DashboardAuth("")


@pytest.mark.parametrize(
    ("target", "expected"),
    [
        ("/dashboard/students/P1", "/dashboard/students/P1"),
        ("/dashboard", "/dashboard"),
        (None, "/dashboard"),
        ("https://evil.example", "/dashboard"),
        ("//evil.example", "/dashboard"),
        ("/dashboard\\..\\x", "/dashboard"),
        ("/robot", "/dashboard"),
    ],
)
def test_safe_next_stays_in_the_dashboard(target: str | None, expected: str) -> None:
    assert safe_next(target) == expected


# --- the app: login rate limit and first-account set-up ------------------------------------


@pytest.fixture
def store(tmp_path: Path) -> SqlStore:
    engine = make_engine(default_sqlite_url(tmp_path / "tutor.db"))
    upgrade(engine)
    return SqlStore(engine)


class _Runtime:
    def __init__(self, store: SqlStore) -> None:
        self.store = store


def small_app(store: SqlStore, tmp_path: Path) -> FastAPI:
    """Just the dashboard's public routes need no engine: a store is enough."""
    app = FastAPI()
    app.state.runtime = _Runtime(store)
    app.state.settings = Settings(db=str(tmp_path / "tutor.db"), secret_key=SECRET)
    app.state.hub = None
    app.state.dashboard_auth = DashboardAuth(SECRET)
    app.include_router(dashboard.router)
    return app


def token_on(client: TestClient, path: str) -> str:
    match = re.search(r'name="csrf_token" value="([^"]+)"', client.get(path).text)
    assert match is not None
    return match.group(1)


def test_failed_logins_are_rate_limited_per_username(store: SqlStore, tmp_path: Path) -> None:
    accounts.create_researcher(store, "alice", PASSWORD)
    accounts.create_researcher(store, "bob", PASSWORD)
    client = TestClient(small_app(store, tmp_path))
    token = token_on(client, "/dashboard/login")
    for _ in range(auth.MAX_LOGIN_FAILURES):
        reply = client.post(
            "/dashboard/login",
            data={"csrf_token": token, "username": "alice", "password": "wrong wrong wrong"},
        )
        assert reply.status_code == 401
    blocked = client.post(
        "/dashboard/login",
        data={"csrf_token": token, "username": "alice", "password": PASSWORD},
        follow_redirects=False,
    )
    assert blocked.status_code == 429 and int(blocked.headers["retry-after"]) > 0
    assert "Too many failed logins" in blocked.text
    assert auth.SESSION_COOKIE not in blocked.headers.get("set-cookie", "")
    other = client.post(
        "/dashboard/login",
        data={"csrf_token": token, "username": "bob", "password": PASSWORD},
        follow_redirects=False,
    )
    assert other.status_code == 303


def test_login_form_needs_its_csrf_token(store: SqlStore, tmp_path: Path) -> None:
    accounts.create_researcher(store, "alice", PASSWORD)
    client = TestClient(small_app(store, tmp_path))
    reply = client.post(
        "/dashboard/login", data={"username": "alice", "password": PASSWORD}, follow_redirects=False
    )
    assert reply.status_code == 403
    assert client.get("/dashboard/api/live").status_code == 401


def test_logging_in_replaces_the_csrf_token(store: SqlStore, tmp_path: Path) -> None:
    accounts.create_researcher(store, "alice", PASSWORD)
    client = TestClient(small_app(store, tmp_path))
    before = token_on(client, "/dashboard/login")
    reply = client.post(
        "/dashboard/login",
        data={"csrf_token": before, "username": "alice", "password": PASSWORD},
        follow_redirects=False,
    )
    assert reply.status_code == 303
    session = DashboardAuth(SECRET).load(store, client.cookies.get(auth.SESSION_COOKIE))
    assert session is not None and session.username == "alice" and session.csrf != before
    refused = client.post("/dashboard/logout", data={"csrf_token": before}, follow_redirects=False)
    assert refused.status_code == 403  # the token from before the login no longer counts


def test_setup_link_survives_a_restart_and_works_once(store: SqlStore, tmp_path: Path) -> None:
    link = new_setup_link(store)
    assert link is not None
    # "Restart": a new engine, store and app on the same database file.
    engine = make_engine(default_sqlite_url(tmp_path / "tutor.db"))
    restarted = SqlStore(engine)
    second_link = new_setup_link(restarted)
    assert second_link is not None and second_link != link
    client = TestClient(small_app(restarted, tmp_path))
    page = client.get(link)
    assert page.status_code == 200 and "Create the first researcher account" in page.text
    token = token_on(client, link)
    mismatch = client.post(
        link,
        data={
            "csrf_token": token,
            "username": "alice",
            "password": PASSWORD,
            "password_again": PASSWORD + "!",
        },
    )
    assert (
        mismatch.status_code == 422
        and "differ" in mismatch.text
        and restarted.get_researcher("alice") is None
    )
    short = client.post(
        link,
        data={
            "csrf_token": token,
            "username": "alice",
            "password": "short",
            "password_again": "short",
        },
    )
    assert short.status_code == 422 and restarted.get_researcher("alice") is None
    assert "short" not in short.text.replace('value="alice"', "")  # never shown back
    no_token = client.post(
        link, data={"username": "alice", "password": PASSWORD, "password_again": PASSWORD}
    )
    assert no_token.status_code == 403 and restarted.get_researcher("alice") is None
    done = client.post(
        link,
        data={
            "csrf_token": token,
            "username": "alice",
            "password": PASSWORD,
            "password_again": PASSWORD,
        },
        follow_redirects=False,
    )
    assert done.status_code == 303 and done.headers["location"] == "/dashboard"
    record = restarted.get_researcher("alice")
    assert record is not None and verify_password(PASSWORD, record.password_hash)
    session = DashboardAuth(SECRET).load(restarted, client.cookies.get(auth.SESSION_COOKIE))
    assert session is not None and session.username == "alice"  # logged in by the set-up
    stranger = TestClient(client.app)
    stranger_token = token_on(stranger, "/dashboard/login")
    for used in (link, second_link):
        assert stranger.get(used).status_code == 404
        form = {
            "csrf_token": stranger_token,
            "username": "mallory",
            "password": PASSWORD,
            "password_again": PASSWORD,
        }
        assert stranger.post(used, data=form).status_code == 404
    assert restarted.get_researcher("mallory") is None
    engine.dispose()
