"""The ASGI application: `create_app(settings)`.

Everything the app holds lives on `app.state`: `settings`, `database` (engine + session
factory), `passwords` (the Argon2id hasher). The routers are listed by name in `ROUTERS`, in
the order they are included (and appear in the API documentation); long-lived services that
start and stop with the app are listed in `LIFESPANS`: async context managers entered in that
order at start-up and left in reverse order at shutdown. The machines feature's lifespan
starts and stops the device manager (one controller per machine, in this single uvicorn worker
process).

A new feature adds its router module's `router` to `ROUTERS` (one line), and its `lifespan` to
`LIFESPANS` if it has one. A test checks that every router module under `opencpm.api` is
included.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from typing import Any

import anyio.to_thread
from fastapi import APIRouter, FastAPI

from opencpm import __version__
from opencpm.api import (
    audit,
    auth,
    limits,
    machines,
    patients,
    preflight,
    prescriptions,
    progress,
    records,
    reports,
    routines,
    sessions,
    system,
    users,
    ws,
)
from opencpm.api.contract import install_contract, prepare_routes
from opencpm.api.routing import UnitOfWorkRoute
from opencpm.core.admission import AdmissionControl, lanes_for
from opencpm.core.body_limit import RequestBodyLimit
from opencpm.core.config import Settings, get_settings
from opencpm.core.db import Database
from opencpm.core.security import Passwords
from opencpm.web import SecurityHeaders, mount_frontend

log = logging.getLogger(__name__)

Lifespan = Callable[[FastAPI], AbstractAsyncContextManager[Any]]

ROUTERS: tuple[APIRouter, ...] = (
    system.router,
    auth.router,
    users.router,
    patients.router,
    audit.router,
    machines.router,
    ws.router,
    limits.router,
    routines.router,
    prescriptions.router,
    preflight.router,
    progress.router,
    sessions.router,
    records.router,
    reports.router,
)

LIFESPANS: tuple[Lifespan, ...] = (
    machines.lifespan,  # the device manager: opens the serial ports, closes them at shutdown
    limits.lifespan,  # who is seated on which machine (sets the machines' jog boxes)
    # Sessions: recovery at start; at shutdown (before the device manager stops the machines)
    # running sessions end as interrupted and everything is written.
    sessions.lifespan,
)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    lanes = lanes_for(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Every admitted request may hold a worker thread; keep threads for the rest too
        # (WebSocket commands, session re-checks, the machines' audit records, static files).
        threads = anyio.to_thread.current_default_thread_limiter()
        threads.total_tokens = max(threads.total_tokens, sum(lane.limit for lane in lanes) + 24)
        prepare_routes(app)  # again, for routes added after create_app (nothing to do if none)
        async with AsyncExitStack() as stack:
            # Device manager and any other long-lived service start here (feature lifespans).
            for feature_lifespan in LIFESPANS:
                await stack.enter_async_context(feature_lifespan(app))
            yield
        app.state.database.dispose()

    app = FastAPI(
        title="OpenCPM",
        version=__version__,
        summary="Clinic server for CNC passive-motion rehabilitation machines (GRBL).",
        lifespan=lifespan,
    )
    app.router.route_class = UnitOfWorkRoute  # also for routes added on the app itself
    app.state.settings = settings
    app.state.database = Database.from_settings(settings)
    app.state.passwords = Passwords.from_settings(settings)
    install_contract(app)  # error handlers, 405 + Allow, the documented error responses
    # Before anything reads a body (FastAPI parses JSON before authentication runs).
    app.add_middleware(RequestBodyLimit, max_bytes=settings.max_request_body_bytes)
    # Past capacity a request is answered 503 before anything else runs; WebSockets pass
    # through untouched (core/admission.py).
    app.add_middleware(AdmissionControl, lanes=lanes)
    app.state.admission = lanes
    # Added last = outermost: every response (a 413 or a 503 too) carries the browser
    # security headers.
    app.add_middleware(SecurityHeaders)
    for router in ROUTERS:
        app.include_router(router)
    mount_frontend(app, settings)
    # The 405 guard's table and FastAPI's route contexts, built here rather than on the
    # event loop by the first request (a few tenths of a second, api/contract.py).
    prepare_routes(app)
    return app
