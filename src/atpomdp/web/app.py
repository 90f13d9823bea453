"""The FastAPI application: the child's pages, the robot channel and the dashboard, on one
engine built once at start-up.

``create_app()`` migrates the database, loads or solves the policy (cached on disk) and builds
the engine; ``create_app(runtime=...)`` uses a runtime built elsewhere (tests build one whose
policy they control). Shared objects live on ``app.state``: ``settings`` (with the secret key
resolved), ``runtime`` (store, engine, params, model, policy), ``hub`` (the live sessions),
``study`` (the study service), ``policies`` (the study's policies: fit, solve, switch),
``dashboard_auth`` (cookie signer, login limiter) and the start page's limiters
(``join_failures`` per address, ``join_near_misses`` per join code, ``demo_starts``) with the
join form's slow lanes (``join_lanes`` per address, ``join_code_lanes`` per join code).

Forwarded headers (``X-Forwarded-Proto``, ``X-Forwarded-For``) are believed only from the
proxies in ``forwarded_allow_ips``; then the request's scheme and client address are the
ones the proxy saw, so cookies are ``Secure`` behind a TLS proxy and limits count the real
addresses.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

from atpomdp.runtime import Runtime
from atpomdp.service.policies import PolicyService
from atpomdp.service.study import StudyService
from atpomdp.web import STATIC_DIR, dashboard, robot, tablet
from atpomdp.web.auth import DashboardAuth
from atpomdp.web.hub import SessionHub
from atpomdp.web.joining import SlowLanes
from atpomdp.web.limits import SlidingWindowLimiter
from atpomdp.web.settings import Settings


class RequestSizeLimit:
    """Answers 413 to HTTP requests whose body is over ``max_bytes`` (declared or streamed),
    before any route reads it."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_bytes):
            await self._refuse(send, declared.decode("latin-1"))
            return
        received = 0
        started = refused = False

        async def limited_receive() -> Message:
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes and not started:
                    # Answer now and tell the app the client has gone: it stops reading.
                    refused = True
                    await self._refuse(send, f"more than {self.max_bytes}")
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 has been sent; whatever the app answers is dropped
            started = started or message["type"] == "http.response.start"
            await send(message)

        await self.app(scope, limited_receive, guarded_send)

    async def _refuse(self, send: Send, got: str) -> None:
        detail = f"The request body may have at most {self.max_bytes} bytes. Got {got} instead."
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None, runtime: Runtime | None = None) -> FastAPI:
    """The tutor's web application.

    Parameters
    ----------
    settings
        Server settings; read from ``ATPOMDP_*`` environment variables when omitted.
    runtime
        A runtime built elsewhere; by default one is built from ``settings`` (database
        migrated, policy loaded from ``policy_file`` or solved and cached).
    """
    settings = (settings or Settings()).with_secret_key()
    if runtime is None:
        runtime = settings.build_runtime()
    study = StudyService(
        runtime.store, runtime.engine.clock, allocation_seed=settings.randomisation_seed
    )
    hub = SessionHub(runtime, settings, study)
    policies = PolicyService(
        runtime.store,
        runtime.engine,
        params=runtime.params,
        policy=runtime.policy,
        label=str(settings.policy_file or settings.params),
        study_events=study.study_events,
        solver_time_limit=settings.solver_time_limit,
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        hub.start()
        try:
            yield
        finally:
            await hub.close()

    app = FastAPI(
        title="atpomdp tutor", lifespan=lifespan, docs_url=None, redoc_url=None, openapi_url=None
    )
    app.state.settings = settings
    app.state.runtime = runtime
    app.state.hub = hub
    app.state.study = study
    app.state.policies = policies
    app.state.dashboard_auth = DashboardAuth(
        settings.secret(), secure_cookies=settings.secure_cookies
    )
    app.state.join_failures = SlidingWindowLimiter(settings.join_failures_per_minute, 60.0)
    app.state.demo_starts = SlidingWindowLimiter(settings.demo_starts_per_minute, 60.0)
    app.state.join_near_misses = SlidingWindowLimiter(settings.join_near_misses_per_minute, 60.0)
    app.state.join_lanes = SlowLanes()
    app.state.join_code_lanes = SlowLanes()
    app.add_middleware(RequestSizeLimit, max_bytes=settings.max_request_bytes)
    app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=settings.trusted_proxies())
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.include_router(tablet.router)
    app.include_router(robot.router)
    app.include_router(dashboard.router)

    @app.get("/healthz", include_in_schema=False)
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    return app
