"""Researcher accounts: password rules and hashing, login sessions kept on the server, and the
one-time links that create the first account.

- Passwords are hashed with scrypt (standard library) and a random salt per password; the
  stored text names its parameters (``scrypt$n$r$p$salt$key``), so they can be raised later
  without breaking existing accounts.
- A login session is a row of the ``login_sessions`` table with an expiry and a last-seen
  time; the browser holds a random token whose SHA-256 digest names the row. Logging out,
  changing the password, an administrator's reset or disabling the account delete the rows,
  so a copied cookie stops working at once.
- While no account exists, :func:`new_setup_link` makes a one-time link that creates the first
  one; only a digest of its token is kept (``setup_tokens``), so a printed link survives
  restarts until an account exists.
- No message here ever repeats a password or any part of one.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
import string
from dataclasses import dataclass
from datetime import timedelta

from atpomdp.storage import LoginSessionRecord, SqlStore

SCRYPT_N = 2**14
SCRYPT_R = 8
SCRYPT_P = 1
SCRYPT_KEY_BYTES = 32
SALT_BYTES = 16
_SCRYPT_MAXMEM = 64 * 1024 * 1024

USERNAME_MAX = 64
USERNAME_CHARACTERS = frozenset(string.ascii_letters + string.digits + "_.@-")
PASSWORD_MIN = 10
PASSWORD_MAX = 256
#: How long a login lasts without logging in again.
LOGIN_SESSION_HOURS = 12
#: Set-up links kept at once (each start of a server without an account prints a new one).
MAX_SETUP_TOKENS = 20
SETUP_PATH_PREFIX = "/dashboard/setup/"


class AccountError(ValueError):
    """A request about an account that the rules refuse; the message is for the researcher."""


# --- passwords ------------------------------------------------------------------------------


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode("ascii").rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int, length: int) -> bytes:
    return hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=n, r=r, p=p, dklen=length, maxmem=_SCRYPT_MAXMEM
    )


def hash_password(password: str) -> str:
    """The text to store for ``password``: ``scrypt$n$r$p$salt$key`` (salt and key base64url)."""
    if not isinstance(password, str) or not password:
        raise ValueError("A password to hash must be a non-empty string.")
    salt = secrets.token_bytes(SALT_BYTES)
    key = _scrypt(password, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P, SCRYPT_KEY_BYTES)
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(key)}"


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` is the one ``stored`` was made from (constant-time comparison).

    A stored text that is not a hash from :func:`hash_password` never verifies.
    """
    parts = stored.split("$") if isinstance(stored, str) else []
    if len(parts) != 6 or parts[0] != "scrypt" or not isinstance(password, str):
        return False
    try:
        n, r, p = int(parts[1]), int(parts[2]), int(parts[3])
        salt, key = _unb64(parts[4]), _unb64(parts[5])
        if not (2 <= n <= 2**20 and 1 <= r <= 32 and 1 <= p <= 16 and 16 <= len(key) <= 64):
            return False
        candidate = _scrypt(password, salt, n, r, p, len(key))
    except (ValueError, MemoryError):
        return False
    return hmac.compare_digest(candidate, key)


# A hash to verify against when the username is unknown, so that a failed login takes as
# long whether or not the account exists.
_DUMMY_HASH = hash_password(secrets.token_urlsafe(16))


def check_username(username: object) -> str:
    """The username if it is a valid account name; ``AccountError`` naming the rule otherwise."""
    if (
        not isinstance(username, str)
        or not 1 <= len(username) <= USERNAME_MAX
        or not set(username) <= USERNAME_CHARACTERS
        or not username[0].isalnum()
    ):
        shown = repr(username[:USERNAME_MAX]) if isinstance(username, str) else "nothing"
        raise AccountError(
            f"A username must be 1 to {USERNAME_MAX} characters: letters, digits and . _ @ -, "
            f"starting with a letter or digit. Got {shown} instead."
        )
    return username


def check_password(password: object) -> str:
    """The password if it is long enough and not too long; ``AccountError`` otherwise (the
    message gives the rule only, never the password)."""
    if not isinstance(password, str) or not PASSWORD_MIN <= len(password) <= PASSWORD_MAX:
        raise AccountError(f"A password must be {PASSWORD_MIN} to {PASSWORD_MAX} characters long.")
    if "\x00" in password:
        raise AccountError("A password must not contain NUL characters.")
    return password


def create_researcher(store: SqlStore, username: str, password: str) -> None:
    """Validate and add an account; ``AccountError`` for a bad or taken username or password."""
    check_username(username)
    hashed = hash_password(check_password(password))
    try:
        store.add_researcher(username=username, password_hash=hashed)
    except ValueError:
        raise AccountError(f"The username {username!r} is taken; choose another.") from None
    store.clear_setup_tokens()


def authenticate(store: SqlStore, username: str, password: str) -> bool:
    """Whether the username and password belong to an enabled account."""
    try:
        record = store.get_researcher(check_username(username))
    except AccountError:
        record = None
    if record is None:
        verify_password(password, _DUMMY_HASH)
        return False
    return verify_password(password, record.password_hash) and record.disabled_at is None


def change_password(store: SqlStore, username: str, current: str, new: str) -> int:
    """Change the account's own password (the current one must be given); every login session
    of the account ends, this one included. Returns how many ended."""
    if not authenticate(store, username, current):
        raise AccountError("The current password is wrong; nothing was changed.")
    if new == current:
        raise AccountError("The new password must differ from the current one.")
    return reset_password(store, username, new)


def reset_password(store: SqlStore, username: str, new: str) -> int:
    """Set the account's password (an administrator's reset); every login session of the
    account ends. Returns how many ended; ``AccountError`` for an unknown account."""
    hashed = hash_password(check_password(new))
    try:
        return store.set_password_hash(username, hashed)
    except KeyError:
        raise AccountError(f"There is no researcher account {username!r}.") from None


def set_disabled(store: SqlStore, username: str, disabled: bool) -> int:
    """Disable (ending every login session) or enable the account; returns the sessions ended."""
    try:
        return store.set_researcher_disabled(username, disabled)
    except KeyError:
        raise AccountError(f"There is no researcher account {username!r}.") from None


# --- login sessions -------------------------------------------------------------------------


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class StartedLogin:
    """A new login: ``token`` goes into the browser's cookie (and nowhere else)."""

    token: str
    session: LoginSessionRecord


def start_login(store: SqlStore, username: str, *, client: str, user_agent: str) -> StartedLogin:
    """Start a login session for an account that has just authenticated."""
    token = secrets.token_urlsafe(32)
    try:
        record = store.add_login_session(
            token_digest=_digest(token),
            username=username,
            csrf_token=secrets.token_urlsafe(32),
            client=client,
            user_agent=user_agent,
            lifetime=timedelta(hours=LOGIN_SESSION_HOURS),
        )
    except (KeyError, PermissionError):
        raise AccountError("Wrong username or password.") from None
    return StartedLogin(token, record)


def login_session(store: SqlStore, token: object) -> LoginSessionRecord | None:
    """The live login session the cookie's token names, or ``None``: unknown, ended, expired,
    or its account disabled."""
    if not isinstance(token, str) or not 16 <= len(token) <= 128:
        return None
    return store.login_session(_digest(token))


def end_login(store: SqlStore, username: str, token: str) -> bool:
    """Log out: end the session the token names."""
    return store.end_login_session(username=username, token_digest=_digest(token))


def end_other_login(store: SqlStore, username: str, session_id: int) -> bool:
    """End one of the researcher's own login sessions, named by its id."""
    return store.end_login_session(username=username, session_id=session_id)


# --- first-account set-up ---------------------------------------------------------------------


def new_setup_link(store: SqlStore) -> str | None:
    """The path ``/dashboard/setup/{token}`` that creates the first researcher account, or
    ``None`` when an account exists (then any pending tokens are removed).

    Each call makes a new token beside the earlier ones (the last :data:`MAX_SETUP_TOKENS`),
    so every link printed since then works, once. The caller puts the server's base URL in
    front.
    """
    if store.researcher_count() > 0:
        store.clear_setup_tokens()
        return None
    token = secrets.token_urlsafe(32)
    store.add_setup_token(_digest(token), keep=MAX_SETUP_TOKENS)
    return SETUP_PATH_PREFIX + token


def setup_token_valid(store: SqlStore, token: object) -> bool:
    """Whether ``token`` is a pending set-up token and still no account exists."""
    if not isinstance(token, str) or not 16 <= len(token) <= 128:
        return False
    return store.researcher_count() == 0 and store.has_setup_token(_digest(token))


def create_first_researcher(store: SqlStore, token: str, username: str, password: str) -> bool:
    """Create the first account with a set-up link (one transaction that also retires every
    link); ``False`` when the link is no longer valid."""
    hashed = hash_password(check_password(password))
    return store.add_first_researcher(
        setup_token_digest=_digest(token), username=check_username(username), password_hash=hashed
    )
