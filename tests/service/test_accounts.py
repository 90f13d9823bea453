"""Researcher accounts: password hashing and rules, login sessions kept on the server (ended by
logout, a password change, a reset or disabling the account), and first-account set-up tokens,
on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import hashlib
from datetime import timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import select, update

from atpomdp.service import accounts
from atpomdp.service.accounts import (
    AccountError,
    check_password,
    check_username,
    hash_password,
    verify_password,
)
from atpomdp.storage import SqlStore
from atpomdp.storage.tables import LoginSessionRow, SetupTokenRow

PASSWORD = "a long enough password"


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    """A low scrypt cost for the accounts made here (the stored hash names its cost; the
    hashing tests below check the real one's format)."""
    monkeypatch.setattr(accounts, "SCRYPT_N", 2**10)


def b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


# --- passwords -----------------------------------------------------------------------------


def test_a_hash_verifies_its_password_only() -> None:
    stored = hash_password(PASSWORD)
    assert stored.startswith("scrypt$") and PASSWORD not in stored
    assert verify_password(PASSWORD, stored)
    assert not verify_password(PASSWORD + " ", stored)
    assert not verify_password(PASSWORD.upper(), stored)
    assert not verify_password("", stored)


def test_each_hash_has_its_own_salt() -> None:
    first, second = hash_password(PASSWORD), hash_password(PASSWORD)
    assert first != second and first.split("$")[4] != second.split("$")[4]
    assert verify_password(PASSWORD, first) and verify_password(PASSWORD, second)


def test_the_stored_format_is_standard_scrypt() -> None:
    # Made by hand with the standard library: scrypt$n$r$p$salt$key (base64url, unpadded).
    salt = bytes(range(16))
    key = hashlib.scrypt(b"pass phrase here", salt=salt, n=2**10, r=8, p=1, dklen=32)
    stored = f"scrypt${2**10}$8$1${b64(salt)}${b64(key)}"
    assert verify_password("pass phrase here", stored)
    assert not verify_password("pass phrase hers", stored)
    # And a hash from hash_password re-derives with the parameters it names.
    _, n, r, p, salt_text, key_text = hash_password("another phrase").split("$")
    again = hashlib.scrypt(
        b"another phrase",
        salt=base64.urlsafe_b64decode(salt_text + "=="),
        n=int(n),
        r=int(r),
        p=int(p),
        dklen=32,
    )
    assert b64(again) == key_text


@given(st.text(min_size=1, max_size=40), st.text(min_size=1, max_size=40))
@settings(max_examples=8, deadline=None)
def test_hashing_is_a_one_to_one_check(password: str, other: str) -> None:
    stored = hash_password(password)
    assert verify_password(password, stored)
    assert verify_password(other, stored) == (other == password)


@pytest.mark.parametrize(
    "stored",
    [
        "",
        "plain-text-password",
        "scrypt$16384$8$1$c2FsdA",
        "bcrypt$16384$8$1$c2FsdA$a2V5a2V5a2V5a2V5a2V5a2V5",
        "scrypt$abc$8$1$c2FsdA$a2V5a2V5a2V5a2V5a2V5a2V5",
        "scrypt$16384$8$1$!!!$a2V5a2V5a2V5a2V5a2V5a2V5",
        "scrypt$1099511627776$8$1$c2FsdA$a2V5a2V5a2V5a2V5a2V5a2V5",  # absurd cost
        "scrypt$16384$8$1$c2FsdA$a2V5",  # key too short to mean anything
    ],
)
def test_a_malformed_stored_hash_never_verifies(stored: str) -> None:
    assert verify_password("anything at all", stored) is False


@pytest.mark.parametrize("name", ["alice", "a.b-c_d@school", "R2D2"])
def test_good_usernames(name: str) -> None:
    assert check_username(name) == name


@pytest.mark.parametrize(
    "name", ["", " alice", "alice smith", "-alice", "a" * 65, "al\x00ice", "<script>"]
)
def test_bad_usernames_are_refused_by_rule(name: str) -> None:
    with pytest.raises(AccountError, match="A username must be 1 to 64 characters"):
        check_username(name)


@pytest.mark.parametrize(
    ("password", "ok"),
    [
        ("x" * 9, False),
        ("x" * 10, True),
        ("x" * 256, True),
        ("x" * 257, False),
        ("nul\x00inside pass", False),
    ],
)
def test_password_length_rules(password: str, ok: bool) -> None:
    if ok:
        assert check_password(password) == password
    else:
        with pytest.raises(AccountError, match="A password must") as refused:
            check_password(password)
        assert password not in str(refused.value) and password[:5] not in str(refused.value)


# --- accounts and login sessions ----------------------------------------------------------


def login(store: SqlStore, username: str = "alice") -> accounts.StartedLogin:
    return accounts.start_login(store, username, client="10.0.0.7", user_agent="Firefox")


def test_a_login_is_a_row_found_by_its_token_only(sql_store: SqlStore) -> None:
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    started = login(sql_store)
    found = accounts.login_session(sql_store, started.token)
    assert found is not None and found.username == "alice" and found.client == "10.0.0.7"
    assert found.expires_at - found.created_at == timedelta(hours=accounts.LOGIN_SESSION_HOURS)
    with sql_store.engine.connect() as connection:
        (digest,) = connection.execute(select(LoginSessionRow.token_digest)).one()
    assert (
        started.token not in digest and digest == hashlib.sha256(started.token.encode()).hexdigest()
    )
    assert accounts.login_session(sql_store, started.token[:-1] + "x") is None
    assert accounts.login_session(sql_store, digest) is None  # the table's digest is no token


def test_logout_password_change_reset_and_disabling_end_logins(sql_store: SqlStore) -> None:
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    accounts.create_researcher(sql_store, "bob", PASSWORD)
    first, second, bobs = login(sql_store), login(sql_store), login(sql_store, "bob")
    assert accounts.end_login(sql_store, "alice", first.token)
    assert accounts.login_session(sql_store, first.token) is None
    assert accounts.login_session(sql_store, second.token) is not None
    assert not accounts.end_other_login(sql_store, "alice", bobs.session.id)  # not hers to end
    new = "a new long enough password"
    with pytest.raises(AccountError, match="current password is wrong"):
        accounts.change_password(sql_store, "alice", "not the password", new)
    assert accounts.login_session(sql_store, second.token) is not None
    assert accounts.change_password(sql_store, "alice", PASSWORD, new) == 1
    assert accounts.login_session(sql_store, second.token) is None
    assert accounts.authenticate(sql_store, "alice", new)
    third = login(sql_store)
    assert accounts.reset_password(sql_store, "alice", PASSWORD) == 1
    assert accounts.login_session(sql_store, third.token) is None
    fourth = login(sql_store)
    assert accounts.set_disabled(sql_store, "alice", True) == 1
    assert accounts.login_session(sql_store, fourth.token) is None
    assert not accounts.authenticate(sql_store, "alice", PASSWORD)
    with pytest.raises(AccountError):
        login(sql_store)
    accounts.set_disabled(sql_store, "alice", False)
    assert accounts.authenticate(sql_store, "alice", PASSWORD)
    assert accounts.login_session(sql_store, bobs.token) is not None  # bob was never touched


def test_expired_logins_count_as_none_and_are_dropped(sql_store: SqlStore) -> None:
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    old = login(sql_store)
    with sql_store.engine.begin() as connection:
        connection.execute(update(LoginSessionRow).values(expires_at=old.session.created_at))
    assert accounts.login_session(sql_store, old.token) is None
    assert sql_store.login_sessions("alice") == []
    login(sql_store)  # a new login drops the expired row
    with sql_store.engine.connect() as connection:
        assert len(connection.execute(select(LoginSessionRow.id)).all()) == 1


def test_last_seen_moves_on_only_after_the_touch_interval(sql_store: SqlStore) -> None:
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    started = login(sql_store)
    digest = hashlib.sha256(started.token.encode()).hexdigest()
    assert sql_store.login_session(digest).last_seen_at == started.session.last_seen_at
    touched = sql_store.login_session(digest, touch_after_s=0.0)
    assert touched.last_seen_at > started.session.last_seen_at
    assert sql_store.login_sessions("alice")[0].last_seen_at == touched.last_seen_at


def test_messages_never_repeat_a_password(sql_store: SqlStore) -> None:
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    secret = "hunter2-but-the-new-one" * 20  # too long
    for attempt in (
        lambda: accounts.change_password(sql_store, "alice", PASSWORD, secret),
        lambda: accounts.change_password(sql_store, "alice", secret, PASSWORD + "!"),
        lambda: accounts.reset_password(sql_store, "alice", "short"),
        lambda: accounts.create_researcher(sql_store, "bob", secret),
    ):
        with pytest.raises(AccountError) as refused:
            attempt()
        message = str(refused.value)
        assert "hunter2" not in message and "short" not in message and PASSWORD[:6] not in message


# --- first-account set-up ---------------------------------------------------------------------


def test_setup_link_only_while_no_account_exists(sql_store: SqlStore) -> None:
    link = accounts.new_setup_link(sql_store)
    assert link is not None and link.startswith("/dashboard/setup/")
    token = link.rsplit("/", 1)[1]
    with sql_store.engine.connect() as connection:
        (digest,) = connection.execute(select(SetupTokenRow.token_digest)).one()
    assert digest == hashlib.sha256(token.encode()).hexdigest()  # only a digest is kept
    assert sql_store.researcher_count() == 0 and sql_store.list_researchers() == []
    assert accounts.setup_token_valid(sql_store, token)
    assert not accounts.setup_token_valid(
        sql_store, token[:-1] + ("A" if token[-1] != "A" else "B")
    )
    assert accounts.create_first_researcher(sql_store, token, "alice", PASSWORD)
    assert sql_store.researcher_count() == 1
    assert not accounts.setup_token_valid(sql_store, token)
    assert not accounts.create_first_researcher(sql_store, token, "mallory", PASSWORD)
    assert accounts.new_setup_link(sql_store) is None
    assert [r.username for r in sql_store.list_researchers()] == ["alice"]


def test_only_the_latest_setup_tokens_are_kept(sql_store: SqlStore) -> None:
    links = [accounts.new_setup_link(sql_store) for _ in range(accounts.MAX_SETUP_TOKENS + 3)]
    valid = [accounts.setup_token_valid(sql_store, str(link).rsplit("/", 1)[1]) for link in links]
    assert valid == [False] * 3 + [True] * accounts.MAX_SETUP_TOKENS


def test_creating_any_account_retires_every_setup_link(sql_store: SqlStore) -> None:
    token = str(accounts.new_setup_link(sql_store)).rsplit("/", 1)[1]
    accounts.create_researcher(sql_store, "alice", PASSWORD)
    assert not accounts.setup_token_valid(sql_store, token)
    with sql_store.engine.connect() as connection:
        assert connection.execute(select(SetupTokenRow.token_digest)).all() == []
