"""How a request runs (api/deps.py, api/routing.py): no request holds a database connection
while it waits for a thread, the event loop or another request.

- the login, the endpoint and the commit of its unit of work run in one worker thread, on one
  connection, which is back in the pool before the response is sent; an error rolls back
  there; the idle clock's write is committed before the endpoint's work;
- a request refused before its endpoint runs is authenticated first: 401 and 403 before 422;
- parallel requests on one cookie restart the session's idle clock with one write, not one
  each (they would queue for the same row, or for SQLite's write lock);
- every HTTP route of the app is built this way, and no dependency of one runs in a thread of
  its own.
"""

from __future__ import annotations

import inspect
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute, iter_route_contexts
from sqlalchemy import event, func, select, text, update

from opencpm.api import deps
from opencpm.api.deps import CurrentAuth, CurrentUser, RequestActor, SessionDep
from opencpm.api.routing import APIRouter, UnitOfWorkRoute
from opencpm.core.db import Database, UnitOfWork, utcnow
from opencpm.core.errors import Conflict
from opencpm.domain.audit.models import AuditEvent
from opencpm.domain.audit.service import record
from opencpm.domain.users.models import UserSession

MakeUser = Callable[..., Any]


@pytest.fixture
def probe(app: FastAPI, db: Database, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Two endpoints that look at the pool and their thread from the inside."""
    seen: dict[str, Any] = {"commits": [], "rollbacks": []}
    for name in ("commit", "rollback"):
        original = getattr(UnitOfWork, name)

        def spy(work: UnitOfWork, _original: Any = original, _name: str = name) -> None:
            seen[f"{_name}s"].append(threading.get_ident())
            _original(work)

        monkeypatch.setattr(UnitOfWork, name, spy)
    original_look_up = deps.look_up_session

    def look_up(*args: Any, **kwargs: Any) -> Any:
        seen["login_thread"] = threading.get_ident()
        return original_look_up(*args, **kwargs)

    monkeypatch.setattr(deps, "look_up_session", look_up)
    router = APIRouter(prefix="/api/probe")

    @router.post("/write")
    def write(user: CurrentUser, actor: RequestActor, db_session: SessionDep) -> dict[str, int]:
        seen["before_first_statement"] = db.engine.pool.checkedout()  # type: ignore[attr-defined]
        db_session.execute(text("SELECT 1"))
        seen["during"] = db.engine.pool.checkedout()  # type: ignore[attr-defined]
        seen["endpoint_thread"] = threading.get_ident()
        record(db_session, "test.probe", actor=actor)
        return {"user": user.id}

    @router.get("/seen")
    def seen_elsewhere(auth: CurrentAuth) -> dict[str, str]:
        # What another connection sees of this session while the endpoint runs.
        with db.unit_of_work() as other:
            last_seen = other.scalar(
                select(UserSession.last_seen_at).where(UserSession.id == auth.session.id)
            )
        return {"last_seen_at": str(last_seen)}

    @router.post("/fail")
    def fail(actor: RequestActor, db_session: SessionDep) -> None:
        seen["endpoint_thread"] = threading.get_ident()
        record(db_session, "test.probe", actor=actor)
        db_session.flush()
        raise Conflict("no")

    app.include_router(router)
    return seen


def _probes(db: Database) -> int:
    with db.unit_of_work() as s:
        return int(s.scalar(select(func.count()).where(AuditEvent.action == "test.probe")) or 0)


def test_the_login_the_endpoint_and_the_commit_run_in_one_thread_on_one_connection(
    probe: dict[str, Any], client_as: Callable[..., Any], db: Database
) -> None:
    client, user = client_as("therapist")
    checkouts: list[int] = []

    def checked_out(*_args: Any) -> None:
        checkouts.append(threading.get_ident())

    event.listen(db.engine, "checkout", checked_out)
    try:
        probe["commits"].clear()
        response = client.post("/api/probe/write")
    finally:
        event.remove(db.engine, "checkout", checked_out)
    assert response.status_code == 200 and response.json() == {"user": user.id}
    assert probe["login_thread"] == probe["endpoint_thread"]
    assert probe["before_first_statement"] == 1  # the login's read took it, in this thread
    assert probe["during"] == 1
    assert checkouts == [probe["endpoint_thread"]]  # one connection for the whole request
    assert probe["commits"] == [probe["endpoint_thread"]]
    assert db.engine.pool.checkedout() == 0  # type: ignore[attr-defined]
    assert _probes(db) == 1


def test_the_idle_clocks_write_is_committed_before_the_endpoint_runs(
    probe: dict[str, Any], client_as: Callable[..., Any], db: Database
) -> None:
    client, _user = client_as("therapist")
    long_ago = utcnow() - timedelta(minutes=5)  # due: written at most once a minute
    with db.unit_of_work() as s:
        s.execute(update(UserSession).values(last_seen_at=long_ago))
    response = client.get("/api/probe/seen")
    assert response.status_code == 200
    # Another connection already sees the new time while the endpoint runs: the request does
    # not hold the session's row (or SQLite's write lock) through its own work.
    assert response.json()["last_seen_at"] > str(long_ago + timedelta(minutes=4))
    assert db.engine.pool.checkedout() == 0  # type: ignore[attr-defined]


def test_who_may_not_call_a_route_learns_that_before_how_to_call_it(
    client: Any, client_as: Callable[..., Any], make_user: MakeUser, login: Callable[..., Any]
) -> None:
    bad_query = "/api/patients?limit=not-a-number"
    assert client.get(bad_query).status_code == 401  # not logged in: 401, not 422
    therapist, _ = client_as("therapist")
    assert therapist.get(bad_query).status_code == 422  # logged in: the parameter's error
    # A role the route does not allow: 403 before the body is judged.
    patient, _ = client_as("patient")
    refused = patient.post("/api/users", json={"username": 7})
    assert refused.status_code == 403 and "role" in refused.json()["detail"]
    # A state-changing request without the CSRF header: 403 before the body is judged.
    no_csrf = login(make_user("admin"), csrf=False)
    refused = no_csrf.post("/api/users", json={"username": 7})
    assert refused.status_code == 403 and "header" in refused.json()["detail"]
    # The same bodies from an admin with the header: the body's own error.
    admin, _ = client_as("admin")
    assert admin.post("/api/users", json={"username": 7}).status_code == 422


@pytest.fixture
def session_writes(db: Database) -> Iterator[list[str]]:
    statements: list[str] = []

    def watch(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        if statement.lstrip().upper().startswith("UPDATE USER_SESSIONS"):
            statements.append(statement)

    event.listen(db.engine, "before_cursor_execute", watch)
    yield statements
    event.remove(db.engine, "before_cursor_execute", watch)


def test_parallel_requests_on_one_cookie_restart_the_idle_clock_once(
    client_as: Callable[..., Any], db: Database, session_writes: list[str]
) -> None:
    client, _user = client_as("therapist")
    long_ago = utcnow() - timedelta(minutes=5)  # due: written at most once a minute
    with db.unit_of_work() as s:
        s.execute(update(UserSession).values(last_seen_at=long_ago))
    session_writes.clear()
    parallel = 20
    start = threading.Barrier(parallel)

    def me(_: int) -> int:
        start.wait()
        return client.get("/api/auth/me").status_code

    with ThreadPoolExecutor(max_workers=parallel) as pool:
        assert list(pool.map(me, range(parallel))) == [200] * parallel
    assert len(session_writes) == 1
    with db.unit_of_work() as s:
        last_seen = s.scalar(select(UserSession.last_seen_at))
    assert last_seen is not None and utcnow() - last_seen < timedelta(seconds=30)


def test_every_http_route_is_a_unit_of_work_route(app: FastAPI) -> None:
    routes = [
        (context.path_format, context.original_route)
        for context in iter_route_contexts(app.router.routes)
        if isinstance(context.original_route, APIRoute)
    ]
    assert len(routes) > 20
    assert [path for path, r in routes if not isinstance(r, UnitOfWorkRoute)] == []


def _dependencies(dependant: Dependant) -> Iterator[Dependant]:
    for sub in dependant.dependencies:
        yield sub
        yield from _dependencies(sub)


def test_no_dependency_of_a_route_costs_a_thread_hop(app: FastAPI) -> None:
    """FastAPI runs a plain `def` dependency (or a class) in a worker thread: one more hop per
    request, and for a login one more transaction. A route's only thread is its endpoint's."""
    sync = {
        f"{context.path_format}: {getattr(sub.call, '__qualname__', sub.call)}"
        for context in iter_route_contexts(app.router.routes)
        if isinstance(context.original_route, APIRoute)
        for sub in _dependencies(context.original_route.dependant)
        if sub.call is not None
        and not (inspect.iscoroutinefunction(sub.call) or inspect.isasyncgenfunction(sub.call))
    }
    assert sorted(sync) == []


def test_an_async_endpoint_cannot_take_the_login(app: FastAPI) -> None:
    router = APIRouter(prefix="/api/async-probe")
    with pytest.raises(TypeError, match="an async endpoint cannot take the login"):

        @router.get("/me")
        async def me(user: CurrentUser) -> dict[str, int]:
            return {"user": user.id}
