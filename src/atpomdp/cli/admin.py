"""``atpomdp admin``: researcher accounts for the dashboard, from the shell."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

import typer
from sqlalchemy.exc import SQLAlchemyError

from atpomdp.cli.common import console, fail

if TYPE_CHECKING:
    from atpomdp.storage import SqlStore

app = typer.Typer(
    help="Researcher accounts for the dashboard.", no_args_is_help=True, add_completion=False
)

USERNAME_OPTION = typer.Option(
    ..., "--username", help="The account's name (letters, digits and . _ @ -)."
)
DB_OPTION = typer.Option(
    None,
    "--db",
    help="Database URL or SQLite file path (default: the server's, ATPOMDP_DB or atpomdp.db).",
)
PASSWORD_STDIN_OPTION = typer.Option(
    False,
    "--password-stdin",
    help="Read the password from the first line of standard input instead of asking.",
)


def _open_store(db: str | None) -> SqlStore:
    """The server's database, migrated (``fail`` with the reason when it cannot be opened)."""
    from atpomdp.runtime import database_url
    from atpomdp.storage import SqlStore, make_engine, upgrade
    from atpomdp.web.settings import Settings

    settings = Settings(db=db) if db else Settings()
    try:
        engine = make_engine(database_url(settings.db))
        upgrade(engine)
    except (OSError, SQLAlchemyError) as exc:
        raise fail(f"Could not open the database {settings.db!r}: {exc}") from None
    return SqlStore(engine)


def _read_password(from_stdin: bool) -> str:
    from atpomdp.service.accounts import AccountError, check_password

    if from_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        password = typer.prompt("Password", hide_input=True, confirmation_prompt=True)
    try:
        return check_password(password)
    except AccountError as exc:
        raise fail(str(exc)) from None


@app.command("create")
def create(
    username: str = USERNAME_OPTION,
    db: str | None = DB_OPTION,
    password_stdin: bool = PASSWORD_STDIN_OPTION,
) -> None:
    """Create a researcher account (asks for the password twice)."""
    from atpomdp.service.accounts import AccountError, check_username, create_researcher

    try:
        check_username(username)
    except AccountError as exc:
        raise fail(str(exc)) from None
    password = _read_password(password_stdin)
    store = _open_store(db)
    try:
        create_researcher(store, username, password)
    except AccountError as exc:
        raise fail(str(exc)) from None
    console.print(
        f"Created the researcher account [bold]{username}[/]; log in at /dashboard/login.",
        highlight=False,
    )


@app.command("reset-password")
def reset_password(
    username: str = USERNAME_OPTION,
    db: str | None = DB_OPTION,
    password_stdin: bool = PASSWORD_STDIN_OPTION,
) -> None:
    """Set a new password for an account (asks twice); every login of the account ends."""
    from atpomdp.service import accounts

    password = _read_password(password_stdin)
    try:
        ended = accounts.reset_password(_open_store(db), username, password)
    except accounts.AccountError as exc:
        raise fail(str(exc)) from None
    console.print(
        f"Set a new password for [bold]{username}[/]; {ended} login session(s) ended.",
        highlight=False,
    )


@app.command("disable")
def disable(username: str = USERNAME_OPTION, db: str | None = DB_OPTION) -> None:
    """Disable an account: it cannot log in, and every login of it ends now."""
    from atpomdp.service import accounts

    try:
        ended = accounts.set_disabled(_open_store(db), username, True)
    except accounts.AccountError as exc:
        raise fail(str(exc)) from None
    console.print(f"Disabled [bold]{username}[/]; {ended} login session(s) ended.", highlight=False)


@app.command("enable")
def enable(username: str = USERNAME_OPTION, db: str | None = DB_OPTION) -> None:
    """Enable a disabled account again (its password is unchanged)."""
    from atpomdp.service import accounts

    try:
        accounts.set_disabled(_open_store(db), username, False)
    except accounts.AccountError as exc:
        raise fail(str(exc)) from None
    console.print(f"Enabled [bold]{username}[/].", highlight=False)


@app.command("list")
def list_accounts(db: str | None = DB_OPTION) -> None:
    """The accounts, whether each is enabled, and how many logins each has open."""
    store = _open_store(db)
    for record in store.list_researchers():
        state = "disabled" if record.disabled_at is not None else "enabled"
        logins = len(store.login_sessions(record.username))
        console.print(f"{record.username}\t{state}\t{logins} login session(s)", highlight=False)
