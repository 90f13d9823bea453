"""``atpomdp serve``: the tablet web app, the robot channel and the researcher dashboard."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from atpomdp.cli.common import (
    MAX_SESSION_MINUTES,
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    fail,
    positive,
)

#: Largest websocket frame uvicorn accepts, as a multiple of the app's message limit: frames a
#: little over the limit still reach the app, which answers them with a clear error.
WS_FRAME_HEADROOM = 16


def serve(
    host: str | None = typer.Option(
        None, "--host", help="Address to listen on (env ATPOMDP_HOST, default 127.0.0.1)."
    ),
    port: int | None = typer.Option(None, "--port", help="Port (env ATPOMDP_PORT, default 8000)."),
    db: str | None = typer.Option(
        None,
        "--db",
        help="Database URL (postgresql+psycopg://...) or SQLite file (env ATPOMDP_DB, default "
        "atpomdp.db).",
    ),
    params: str | None = typer.Option(
        None,
        "--params",
        help="Parameter preset (paper, variant) or JSON file (env ATPOMDP_PARAMS, default paper).",
    ),
    policy_file: Path | None = typer.Option(
        None,
        "--policy",
        help="A saved policy (.json or .alpha); solved and cached if omitted (env "
        "ATPOMDP_POLICY_FILE).",
    ),
    session_minutes: float | None = typer.Option(
        None,
        "--session-minutes",
        help="Session length (env ATPOMDP_SESSION_MINUTES, default 15).",
        callback=positive(MAX_SESSION_MINUTES),
    ),
    time_limit: float | None = typer.Option(
        None,
        "--time-limit",
        help="Solver time limit at start-up (env ATPOMDP_SOLVER_TIME_LIMIT, default 20).",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
    ssl_certfile: Path | None = typer.Option(
        None,
        "--ssl-certfile",
        help="TLS certificate (PEM) to serve HTTPS/WSS itself; needs --ssl-keyfile (env "
        "ATPOMDP_SSL_CERTFILE).",
    ),
    ssl_keyfile: Path | None = typer.Option(
        None, "--ssl-keyfile", help="The certificate's private key (PEM) (env ATPOMDP_SSL_KEYFILE)."
    ),
    allow_demo: bool | None = typer.Option(
        None,
        "--demo/--no-demo",
        help="Offer demo sessions for throw-away students on the start page (env "
        "ATPOMDP_ALLOW_DEMO, default off; `make run` turns it on).",
    ),
) -> None:
    """Start the tutor's web server (tablet pages, robot channel, dashboard).

    Migrates the database, loads or solves the policy once, then serves until interrupted.
    Every option can also be set as an ATPOMDP_* environment variable. Run one server
    process per database: it keeps the live sessions.
    """
    # Imported here so that other commands do not pay for the web stack.
    import uvicorn
    from pydantic import ValidationError

    from atpomdp.domain import ParamsError
    from atpomdp.service import accounts
    from atpomdp.web.app import create_app
    from atpomdp.web.serving import WebSocketProtocol
    from atpomdp.web.settings import Settings

    given: dict[str, Any] = {
        "host": host,
        "port": port,
        "db": db,
        "params": params,
        "policy_file": policy_file,
        "session_minutes": session_minutes,
        "solver_time_limit": time_limit,
        "allow_demo": allow_demo,
        "ssl_certfile": ssl_certfile,
        "ssl_keyfile": ssl_keyfile,
    }
    try:
        settings = Settings(**{name: value for name, value in given.items() if value is not None})
    except ValidationError as exc:
        raise fail(str(exc)) from None
    try:
        with SolveProgress(settings.solver_time_limit) as progress:
            runtime = settings.build_runtime(progress)
    except (ParamsError, ValueError, OSError) as exc:
        raise fail(str(exc)) from None
    app = create_app(settings, runtime)
    scheme = "https" if settings.ssl_certfile is not None else "http"
    base_url = f"{scheme}://{_shown_host(settings.host)}:{settings.port}"
    link = accounts.new_setup_link(runtime.store)
    if link is not None:
        console.print(
            "No researcher account yet. Create the first one (this link works once): "
            f"{base_url}{link}\n"
            "  (or run `atpomdp admin create` in a shell)",
            highlight=False,
            soft_wrap=True,
        )
    console.print(
        f"Tutor running at {base_url}/  (Ctrl+C to stop)", highlight=False, soft_wrap=True
    )
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        ws=WebSocketProtocol,
        ws_max_size=settings.max_message_bytes * WS_FRAME_HEADROOM,
        timeout_graceful_shutdown=5,
        # the app reads forwarded headers itself (settings.forwarded_allow_ips)
        proxy_headers=False,
        log_level="warning",
        ssl_certfile=None if settings.ssl_certfile is None else str(settings.ssl_certfile),
        ssl_keyfile=None if settings.ssl_keyfile is None else str(settings.ssl_keyfile),
    )


def _shown_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return "localhost"
    return f"[{host}]" if ":" in host else host
