"""The server's one configuration object, read from ``ATPOMDP_*`` environment variables.

Every field can be set as an environment variable with the ``ATPOMDP_`` prefix
(``ATPOMDP_DB=postgresql+psycopg://tutor@db/tutor``, ``ATPOMDP_SESSION_MINUTES=15``...) or
passed to :class:`Settings` directly; ``atpomdp serve`` sets the ones given on its command line.
"""

from __future__ import annotations

import os
import secrets
import time
from collections.abc import Callable
from pathlib import Path

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from sqlalchemy import make_url

from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.pomdp.solvers import BoundsSnapshot
from atpomdp.runtime import Runtime, build_runtime, database_url
from atpomdp.tutoring.session import SessionSettings
from atpomdp.tutoring.speed import MAX_ATTEMPT_SECONDS

#: Where the generated secret key goes when the database is not a SQLite file.
SERVER_SECRET_FILE = "atpomdp.secret"
MIN_SECRET_KEY_LENGTH = 16


class Settings(BaseSettings):
    """How the server runs.

    Attributes
    ----------
    host, port
        Where to listen (loopback by default: a school network is opened on purpose).
    db
        A database URL (``sqlite:///tutor.db``, ``postgresql+psycopg://user@host/db``) or the
        path of a SQLite file.
    params
        The AT-POMDP parameter preset (``paper``, ``variant``) or a parameter JSON file.
    policy_file
        A saved policy to use instead of solving at start-up.
    bank_file
        A teacher's problem file instead of the default problem bank.
    session_minutes
        Length of a tutoring session; it ends at the first clean point after this.
    solver_time_limit
        Seconds the solver may take at start-up when no cached policy fits the model.
    secret_key
        Signs the tablets' session tokens and the dashboard's cookies. If not given, one is
        generated once and kept in ``secret_key_file``.
    secret_key_file
        Where a generated key is kept; default: beside the SQLite file (``tutor.db.secret``),
        or ``atpomdp.secret`` in the working directory for other databases.
    max_request_bytes
        Largest HTTP request body accepted (413 beyond).
    max_message_bytes
        Largest websocket message a tablet may send (an error reply beyond; nothing changes).
    max_attempt_seconds
        Longest time one attempt may report; longer reports are refused as implausible (at
        most the tutor's own bound, an hour).
    time_check_seconds
        How often the server looks for sessions whose time is up.
    caption_ms_per_char, caption_min_ms
        How long a caption stays up when the browser cannot speak (per character, and at least).
    allow_demo
        Whether the start page offers a demo session for a throw-away student (off unless
        asked for; ``make run`` asks for it).
    demo_starts_per_minute
        Demo sessions one client address may start per minute (each one adds a student row).
    join_failures_per_minute
        Wrong join codes one client address may try per minute at full speed. Beyond that its
        join attempts are answered one at a time, each after ``join_slow_seconds``: guessing
        is slowed to a crawl, while a correct code is still accepted (a whole class behind one
        school address is never locked out by other children's typos).
    join_near_misses_per_minute
        Wrong join codes one typo away from a given code (one character changed, added or left
        out, or two swapped) that may be tried per minute at full speed, from any addresses.
        Beyond that such near misses are answered one at a time, each after
        ``join_slow_seconds``: guessing one after another at a code half seen over a child's
        shoulder crawls, from however many addresses, while the code itself typed right is
        never slowed (guesses sent all at once are held by the per-address limit).
    join_slow_seconds
        How long each join attempt in a slow lane (a slowed address's, or a near miss of a
        slowed code) takes.
    randomisation_seed
        Unset (the default): the balanced randomisation's tie-breaks are concealed (drawn from
        the operating system's cryptographic random source). A number: a reproducible
        allocation from that seed, recorded with the study; a study recorded with one seed
        refuses another.
    secure_cookies
        Mark the dashboard's cookies ``Secure`` always. They are marked anyway when the request
        came over TLS, directly or through a trusted proxy (``forwarded_allow_ips``).
    forwarded_allow_ips
        Comma-separated addresses of reverse proxies whose ``X-Forwarded-Proto`` and
        ``X-Forwarded-For`` headers are believed (``*``: any); requests from elsewhere keep
        their own scheme and address.
    worker_threads
        Threads running engine calls (database commits) beside the event loop.
    cache_dir
        Where solved policies are cached (unset: the domain's default, ``$XDG_CACHE_HOME`` or
        ``~/.cache``, under ``atpomdp``).
    ssl_certfile, ssl_keyfile
        A TLS certificate (PEM, with its chain) and its private key: given both, the server
        speaks HTTPS and WSS itself (uvicorn's TLS) for tablets on a school network.
    robot_speech_timeout_s
        While a physical robot is attached to a child's session, the tablet waits for it to
        report each utterance spoken; after this many seconds without a report the session
        goes on with the on-screen robot, and the timeout is logged.
    """

    model_config = SettingsConfigDict(env_prefix="ATPOMDP_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    db: str = "atpomdp.db"
    params: str = "paper"
    policy_file: Path | None = None
    bank_file: Path | None = None
    session_minutes: float = Field(15.0, gt=0)
    solver_time_limit: float = Field(DEFAULT_TIME_LIMIT, gt=0)
    secret_key: SecretStr | None = None
    secret_key_file: Path | None = None
    max_request_bytes: int = Field(64 * 1024, ge=1024)
    max_message_bytes: int = Field(4 * 1024, ge=256)
    max_attempt_seconds: float = Field(MAX_ATTEMPT_SECONDS, gt=0, le=MAX_ATTEMPT_SECONDS)
    time_check_seconds: float = Field(1.0, gt=0)
    caption_ms_per_char: float = Field(55.0, ge=0)
    caption_min_ms: int = Field(1200, ge=0)
    allow_demo: bool = False
    demo_starts_per_minute: int = Field(5, ge=1)
    join_failures_per_minute: int = Field(60, ge=1)
    join_near_misses_per_minute: int = Field(10, ge=1)
    join_slow_seconds: float = Field(1.0, ge=0, le=60)
    randomisation_seed: int | None = Field(None, ge=0, le=2**63 - 1)
    secure_cookies: bool = False
    forwarded_allow_ips: str = "127.0.0.1"
    worker_threads: int = Field(8, ge=1, le=64)
    cache_dir: Path | None = None
    robot_speech_timeout_s: float = Field(20.0, gt=0, le=600)
    ssl_certfile: Path | None = None
    ssl_keyfile: Path | None = None

    @model_validator(mode="after")
    def _certificate_and_key_together(self) -> Settings:
        if (self.ssl_certfile is None) != (self.ssl_keyfile is None):
            given = "ssl_certfile" if self.ssl_certfile is not None else "ssl_keyfile"
            raise ValueError(
                "TLS needs both the 'ssl_certfile' and the 'ssl_keyfile' settings. Got only "
                f"{given!r}."
            )
        for name, path in (("ssl_certfile", self.ssl_certfile), ("ssl_keyfile", self.ssl_keyfile)):
            if path is not None and not path.is_file():
                raise ValueError(
                    f"The '{name}' setting must name a readable file. Got {str(path)!r}, which is "
                    "not one."
                )
        return self

    @field_validator("secret_key")
    @classmethod
    def _long_enough(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and len(value.get_secret_value()) < MIN_SECRET_KEY_LENGTH:
            raise ValueError(
                f"The 'secret_key' setting must have at least {MIN_SECRET_KEY_LENGTH} characters. "
                f"Got {len(value.get_secret_value())} instead."
            )
        return value

    @property
    def database_url(self) -> str:
        return database_url(self.db)

    def session_settings(self) -> SessionSettings:
        return SessionSettings(session_minutes=self.session_minutes)

    def trusted_proxies(self) -> list[str]:
        """``forwarded_allow_ips`` as a list of addresses (or ``["*"]``)."""
        return [part.strip() for part in self.forwarded_allow_ips.split(",") if part.strip()]

    def build_runtime(self, progress: Callable[[BoundsSnapshot], None] | None = None) -> Runtime:
        """The tutor these settings describe: database migrated, policy loaded or solved."""
        return build_runtime(
            db=self.db,
            params=self.params,
            policy_file=self.policy_file,
            bank_file=self.bank_file,
            settings=self.session_settings(),
            time_limit=self.solver_time_limit,
            progress=progress,
            cache_dir=self.cache_dir,
        )

    def default_secret_key_file(self) -> Path:
        url = make_url(self.database_url)
        if (
            url.get_backend_name() == "sqlite"
            and url.database
            and not url.database.startswith("file:")
        ):
            database = Path(url.database)
            return database.with_name(database.name + ".secret")
        return Path(SERVER_SECRET_FILE).resolve()

    def with_secret_key(self) -> Settings:
        """These settings with ``secret_key`` filled in (read from, or first written to, the
        key file), so every part of the app signs with the same key across restarts."""
        if self.secret_key is not None:
            return self
        path = self.secret_key_file or self.default_secret_key_file()
        return self.model_copy(update={"secret_key": SecretStr(read_or_create_secret(path))})

    def secret(self) -> str:
        """The secret key's text; call on settings returned by :meth:`with_secret_key`."""
        if self.secret_key is None:
            raise RuntimeError(
                "The secret key has not been resolved; use Settings.with_secret_key() first."
            )
        return self.secret_key.get_secret_value()


def read_or_create_secret(path: Path) -> str:
    """The key kept in ``path``; a new random one (readable by the owner only) if there is none."""
    path = Path(path)
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        key = _read_key(path)
        if len(key) < MIN_SECRET_KEY_LENGTH:
            raise ValueError(
                f"The secret key file {path} must hold a key of at least {MIN_SECRET_KEY_LENGTH} "
                f"characters. Got {len(key)} instead; delete the file to have a new key generated."
            ) from None
        return key
    key = secrets.token_urlsafe(32)
    with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
        handle.write(key + "\n")
        handle.flush()
        os.fsync(handle.fileno())
    return key


def _read_key(path: Path, wait_s: float = 2.0) -> str:
    """The key in ``path``, waiting briefly while another process that created it writes it."""
    deadline = time.monotonic() + wait_s
    while True:
        key = path.read_text(encoding="utf-8").strip()
        if key or time.monotonic() > deadline:
            return key
        time.sleep(0.05)
