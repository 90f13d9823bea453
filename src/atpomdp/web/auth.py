"""The dashboard's side of researcher accounts: the login cookie, CSRF, the researcher
dependency and form parsing. The account rules themselves (passwords, login sessions kept on
the server, set-up links) are in :mod:`atpomdp.service.accounts`.

- A logged-in browser's cookie holds the random token of a login session kept on the server
  (``login_sessions``); the session's row holds its CSRF token, expiry and last-seen time.
  Deleting the row (logout, password change, an administrator's reset or disabling the
  account, or ending it from another session) makes a copied cookie worthless at once.
- An anonymous visitor's cookie only holds a CSRF token for the login and set-up forms,
  signed with the server's secret (``itsdangerous``), so no row is written for visitors.
- Every POST is refused with 403 unless it carries the session's CSRF token.
- Failed logins are counted per username and client address; after
  :data:`MAX_LOGIN_FAILURES` within :data:`LOGIN_WINDOW_S` that pair must wait.
- Cookies are ``Secure`` when the request came over TLS (directly, or through a proxy whose
  forwarded headers the app trusts, see ``forwarded_allow_ips``) or when ``secure_cookies``
  is set.
"""

from __future__ import annotations

import hmac
import secrets
from dataclasses import dataclass
from typing import Annotated
from urllib.parse import parse_qsl, quote

from fastapi import Depends, HTTPException, Request, Response
from fastapi.concurrency import run_in_threadpool
from itsdangerous import BadSignature, URLSafeTimedSerializer
from starlette.requests import ClientDisconnect

from atpomdp.service import accounts
from atpomdp.storage import SqlStore
from atpomdp.web.limits import SlidingWindowLimiter

SESSION_COOKIE = "atpomdp_dashboard"
SESSION_MAX_AGE_S = accounts.LOGIN_SESSION_HOURS * 3600
COOKIE_PATH = "/dashboard"
CSRF_FIELD = "csrf_token"
CSRF_HEADER = "x-csrf-token"
LOGIN_PATH = "/dashboard/login"
API_PREFIX = "/dashboard/api/"
MAX_LOGIN_FAILURES = 5
LOGIN_WINDOW_S = 15 * 60
MAX_FORM_FIELDS = 100


@dataclass(frozen=True)
class LoginSession:
    """The visitor's session: its CSRF token, and for a login the researcher, the login
    session's id and the cookie's token. ``is_new``: the cookie must be (re)written."""

    csrf: str
    username: str | None = None
    session_id: int | None = None
    token: str | None = None
    is_new: bool = False

    @classmethod
    def anonymous(cls) -> LoginSession:
        return cls(csrf=secrets.token_urlsafe(32), is_new=True)


class DashboardAuth:
    """Per-app authentication state: the cookie signer and the login rate limiter."""

    def __init__(self, secret: str, *, secure_cookies: bool = False) -> None:
        if not secret:
            raise ValueError("The dashboard's session secret must be a non-empty string.")
        self.serializer = URLSafeTimedSerializer(secret, salt="atpomdp.dashboard.session")
        self.secure_cookies = secure_cookies
        self.limiter = SlidingWindowLimiter(MAX_LOGIN_FAILURES, LOGIN_WINDOW_S)

    def load(self, store: SqlStore, cookie: str | None) -> LoginSession | None:
        """The session the cookie names: a live login, an anonymous visitor's CSRF token, or
        ``None`` (altered, too old, or a login that has ended)."""
        if not cookie or len(cookie) > 4096:
            return None
        try:
            data = self.serializer.loads(cookie, max_age=SESSION_MAX_AGE_S)
        except BadSignature:
            return None
        if not isinstance(data, dict):
            return None
        if "login" in data:
            record = accounts.login_session(store, data["login"])
            if record is None:
                return None
            return LoginSession(record.csrf_token, record.username, record.id, data["login"])
        csrf = data.get("csrf")
        return LoginSession(csrf=csrf) if isinstance(csrf, str) else None

    def dump(self, session: LoginSession) -> str:
        if session.token is not None:
            return self.serializer.dumps({"login": session.token})
        return self.serializer.dumps({"csrf": session.csrf})


def dashboard_auth(request: Request) -> DashboardAuth:
    """The app's :class:`DashboardAuth` (made by ``create_app``)."""
    return request.app.state.dashboard_auth


def store_of(request: Request) -> SqlStore:
    return request.app.state.runtime.store


def current_session(request: Request) -> LoginSession:
    """The visitor's session (a new anonymous one if the cookie is missing, invalid, or names
    a login that has ended). Reads the database: call it off the event loop."""
    cached = getattr(request.state, "login_session", None)
    if cached is not None:
        return cached
    session = (
        dashboard_auth(request).load(store_of(request), request.cookies.get(SESSION_COOKIE))
        or LoginSession.anonymous()
    )
    request.state.login_session = session
    return session


def save_session(request: Request, response: Response) -> None:
    """Write the session cookie if the session was made in this request (a first visit, a login)."""
    session = current_session(request)
    if not session.is_new:
        return
    auth = dashboard_auth(request)
    response.set_cookie(
        SESSION_COOKIE,
        auth.dump(session),
        max_age=SESSION_MAX_AGE_S,
        path=COOKIE_PATH,
        httponly=True,
        samesite="lax",
        secure=auth.secure_cookies or request.url.scheme == "https",
    )


def client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def log_in(request: Request, response: Response, username: str) -> None:
    """Start a login session on the server with a fresh CSRF token (no fixation of an
    earlier one) and put its token in the cookie."""
    started = accounts.start_login(
        store_of(request),
        username,
        client=client_address(request),
        user_agent=request.headers.get("user-agent", ""),
    )
    request.state.login_session = LoginSession(
        started.session.csrf_token, username, started.session.id, started.token, is_new=True
    )
    save_session(request, response)


def log_out(request: Request, response: Response) -> None:
    """End the login session on the server, then forget the cookie."""
    session = current_session(request)
    if session.username is not None and session.token is not None:
        accounts.end_login(store_of(request), session.username, session.token)
    response.delete_cookie(SESSION_COOKIE, path=COOKIE_PATH)
    request.state.login_session = LoginSession.anonymous()


# --- forms and CSRF ------------------------------------------------------------------------


async def read_form(request: Request) -> dict[str, str]:
    """The submitted URL-encoded form as a dict, read once per request: the app's one form
    parser (the body's size is capped before, by the app's request-size limit).

    Refuses (4xx) other content types, more than :data:`MAX_FORM_FIELDS` fields, a field given
    twice and text that is not UTF-8.
    """
    cached = getattr(request.state, "form_fields", None)
    if cached is not None:
        return cached
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type != "application/x-www-form-urlencoded":
        raise HTTPException(
            415,
            "Forms must be sent as application/x-www-form-urlencoded. "
            f"Got {content_type[:60]!r} instead.",
        )
    try:
        body = await request.body()
    except ClientDisconnect:  # the size limit refused the body (its 413 has been sent)
        raise HTTPException(413, "The form is too large.") from None
    try:
        pairs = parse_qsl(
            body.decode("utf-8"), keep_blank_values=True, max_num_fields=MAX_FORM_FIELDS
        )
    except UnicodeDecodeError:
        raise HTTPException(400, "The form is not valid UTF-8 text.") from None
    except ValueError:
        raise HTTPException(413, f"A form may have at most {MAX_FORM_FIELDS} fields.") from None
    fields: dict[str, str] = {}
    for name, value in pairs:
        if name in fields:
            raise HTTPException(422, f"The form field {name[:40]!r} was given more than once.")
        fields[name] = value
    request.state.form_fields = fields
    return fields


def _csrf_matches(session: LoginSession, submitted: str | None) -> bool:
    return (
        not session.is_new
        and isinstance(submitted, str)
        and hmac.compare_digest(submitted.encode("utf-8", "replace"), session.csrf.encode("utf-8"))
    )


async def require_csrf(request: Request) -> None:
    """POSTs must carry the session's CSRF token (form field or ``X-CSRF-Token`` header)."""
    if request.method in ("GET", "HEAD", "OPTIONS"):
        return
    submitted = request.headers.get(CSRF_HEADER)
    if submitted is None and request.headers.get("content-type", "").startswith(
        "application/x-www-form-urlencoded"
    ):
        submitted = (await read_form(request)).get(CSRF_FIELD)
    session = await run_in_threadpool(current_session, request)
    if not _csrf_matches(session, submitted):
        raise HTTPException(
            403,
            "The form's security token is missing or out of date. Reload the page and try again.",
        )


# --- the researcher dependency -------------------------------------------------------------


@dataclass(frozen=True)
class Researcher:
    """The logged-in researcher, and which of their login sessions this request belongs to."""

    username: str
    session_id: int


def _is_api(request: Request) -> bool:
    return request.url.path.startswith(API_PREFIX)


def _login_redirect(request: Request) -> HTTPException:
    target = "/dashboard"
    if request.method in ("GET", "HEAD"):
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return HTTPException(
        303,
        "Log in to see the dashboard.",
        headers={"Location": f"{LOGIN_PATH}?next={quote(target)}"},
    )


async def require_researcher(request: Request) -> Researcher:
    """The logged-in researcher; otherwise pages redirect to the login page (303) and API
    calls get 401 (a form sent without a login is redirected too, and not acted on). A login
    that has ended (logout, password change, account disabled) counts as none. A POST without
    the session's CSRF token gets 403."""
    session = await run_in_threadpool(current_session, request)
    if session.username is None or session.session_id is None:
        if _is_api(request):
            raise HTTPException(401, "Log in first.", headers={"WWW-Authenticate": "Cookie"})
        raise _login_redirect(request)
    await require_csrf(request)
    return Researcher(session.username, session.session_id)


ResearcherDep = Annotated[Researcher, Depends(require_researcher)]
FormFields = Annotated[dict[str, str], Depends(read_form)]


def safe_next(target: str | None) -> str:
    """Where to go after logging in: only paths inside the dashboard (no open redirects)."""
    if (
        target
        and target.startswith("/dashboard")
        and not target.startswith("//")
        and "\\" not in target
    ):
        return target
    return "/dashboard"


__all__ = [
    "CSRF_FIELD",
    "DashboardAuth",
    "FormFields",
    "LoginSession",
    "Researcher",
    "ResearcherDep",
    "current_session",
    "dashboard_auth",
    "log_in",
    "log_out",
    "read_form",
    "require_csrf",
    "require_researcher",
    "safe_next",
    "save_session",
]
