"""``atpomdp admin``: researcher accounts from the shell (create, reset a password, disable,
enable, list)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from atpomdp.cli.main import app
from atpomdp.service.accounts import (
    authenticate,
    login_session,
    new_setup_link,
    setup_token_valid,
    start_login,
    verify_password,
)
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade

PASSWORD = "a long enough password"


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "tutor.db"


def store_at(db: Path) -> SqlStore:
    engine = make_engine(default_sqlite_url(db))
    upgrade(engine)
    return SqlStore(engine)


def run(*args: str, input: str | None = None, command: str = "create"):
    return CliRunner().invoke(app, ["admin", command, *args], input=input)


def test_password_from_stdin_creates_a_verifiable_account(db: Path) -> None:
    result = run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD + "\n")
    assert result.exit_code == 0, result.output
    assert "alice" in result.output and PASSWORD not in result.output
    record = store_at(db).get_researcher("alice")
    assert record is not None and verify_password(PASSWORD, record.password_hash)
    assert PASSWORD not in record.password_hash


def test_the_prompt_asks_twice_and_again_on_a_mismatch(db: Path) -> None:
    result = run(
        "--db",
        str(db),
        "--username",
        "bob",
        input=f"{PASSWORD}\n{PASSWORD}x\n{PASSWORD}\n{PASSWORD}\n",
    )
    assert result.exit_code == 0, result.output
    assert result.output.count("Password") >= 2 and "do not match" in result.output
    record = store_at(db).get_researcher("bob")
    assert record is not None and verify_password(PASSWORD, record.password_hash)
    assert not verify_password(PASSWORD + "x", record.password_hash)


def test_a_url_works_as_well_as_a_path(db: Path) -> None:
    result = run(
        "--db", default_sqlite_url(db), "--username", "carol", "--password-stdin", input=PASSWORD
    )
    assert result.exit_code == 0, result.output
    assert store_at(db).get_researcher("carol") is not None


@pytest.mark.parametrize(
    ("username", "password", "message"),
    [
        ("alice smith", PASSWORD, "A username must be"),
        ("", PASSWORD, "A username must be"),
        ("dave", "short", "A password must be 10 to 256 characters"),
        ("dave", "", "A password must be"),
    ],
)
def test_bad_names_and_passwords_are_refused_and_create_nothing(
    db: Path, username: str, password: str, message: str
) -> None:
    result = run("--db", str(db), "--username", username, "--password-stdin", input=password + "\n")
    assert result.exit_code == 2
    assert message in " ".join(result.output.split())
    if password:
        assert password not in result.output.replace(message, "")
    if db.exists():
        assert store_at(db).get_researcher(username) is None


def test_a_taken_username_is_refused(db: Path) -> None:
    assert (
        run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD).exit_code
        == 0
    )
    second = run(
        "--db", str(db), "--username", "alice", "--password-stdin", input="another long password"
    )
    assert second.exit_code == 2 and "is taken" in second.output
    record = store_at(db).get_researcher("alice")
    assert record is not None and verify_password(PASSWORD, record.password_hash)


def test_a_missing_database_folder_is_a_clear_error(tmp_path: Path) -> None:
    result = run(
        "--db",
        str(tmp_path / "nowhere" / "tutor.db"),
        "--username",
        "alice",
        "--password-stdin",
        input=PASSWORD,
    )
    assert result.exit_code == 2 and "Could not open the database" in " ".join(
        result.output.split()
    )


def test_creating_an_account_retires_the_setup_link(db: Path) -> None:
    store = store_at(db)
    link = new_setup_link(store)
    assert link is not None and setup_token_valid(store, link.rsplit("/", 1)[1])
    result = run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD)
    assert result.exit_code == 0
    assert not setup_token_valid(store, link.rsplit("/", 1)[1])
    assert new_setup_link(store) is None
    assert [r.username for r in [store.get_researcher("alice")] if r] == ["alice"]


def test_the_installed_command_runs(db: Path) -> None:
    command = [
        sys.executable,
        "-m",
        "atpomdp.cli.main",
        "admin",
        "create",
        "--db",
        str(db),
        "--username",
        "erin",
        "--password-stdin",
    ]
    done = subprocess.run(
        command, check=False, input=PASSWORD + "\n", capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    record = store_at(db).get_researcher("erin")
    assert record is not None and verify_password(PASSWORD, record.password_hash)


def test_reset_password_sets_the_new_one_and_ends_every_login(db: Path) -> None:
    assert (
        run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD).exit_code
        == 0
    )
    store = store_at(db)
    login = start_login(store, "alice", client="127.0.0.1", user_agent="test")
    assert login_session(store, login.token) is not None
    new = "a brand new long password"
    result = run(
        "--db",
        str(db),
        "--username",
        "alice",
        "--password-stdin",
        input=new,
        command="reset-password",
    )
    assert result.exit_code == 0, result.output
    assert "1 login session(s) ended" in result.output and new not in result.output
    assert login_session(store, login.token) is None
    assert store.login_sessions("alice") == []
    assert authenticate(store, "alice", new) and not authenticate(store, "alice", PASSWORD)


def test_reset_password_of_an_unknown_account_or_a_short_password_is_refused(db: Path) -> None:
    unknown = run(
        "--db",
        str(db),
        "--username",
        "nobody",
        "--password-stdin",
        input=PASSWORD,
        command="reset-password",
    )
    assert unknown.exit_code == 2 and "no researcher account 'nobody'" in unknown.output
    assert (
        run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD).exit_code
        == 0
    )
    short = run(
        "--db",
        str(db),
        "--username",
        "alice",
        "--password-stdin",
        input="tiny9",
        command="reset-password",
    )
    assert short.exit_code == 2 and "tiny9" not in short.output
    assert authenticate(store_at(db), "alice", PASSWORD)


def test_disable_ends_the_logins_and_refuses_new_ones_until_enabled(db: Path) -> None:
    assert (
        run("--db", str(db), "--username", "alice", "--password-stdin", input=PASSWORD).exit_code
        == 0
    )
    store = store_at(db)
    start_login(store, "alice", client="127.0.0.1", user_agent="test")
    disabled = run("--db", str(db), "--username", "alice", command="disable")
    assert disabled.exit_code == 0 and "1 login session(s) ended" in disabled.output
    assert store.login_sessions("alice") == [] and not authenticate(store, "alice", PASSWORD)
    listed = run("--db", str(db), command="list")
    assert "alice" in listed.output and "disabled" in listed.output
    assert run("--db", str(db), "--username", "alice", command="enable").exit_code == 0
    assert authenticate(store, "alice", PASSWORD)
    assert "enabled" in run("--db", str(db), command="list").output
