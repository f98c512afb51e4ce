"""FastAPI dependencies shared by every router (Annotated style), and how a request runs.

How a request runs (the README's "Request model" says why)
----------------------------------------------------------
A request the server admits (core/admission.py) does all its database work in one worker
thread, taking its connection late and giving it back before the thread is let go. No request
ever holds a connection, a row lock or SQLite's write lock while it waits for a thread, the
event loop or another request. In that thread, in this order (the route class of
`opencpm.api.routing.APIRouter` runs them):
1. the login (`CurrentAuth`, `CurrentUser`, `RequestActor`, the roles of `require_roles`):
   the session row and its user in one query, then the CSRF header and the roles
   (`RequestLogin.check`). The session's idle clock is restarted when due (at most once a
   minute per session, by one request), and that write is committed at once, before the
   endpoint's own work;
2. the endpoint, in the same transaction as the login's read;
3. the unit of work's commit (or rollback).
The login dependencies themselves run on the event loop and only note what is to be checked:
they give the route `Deferred` values, which it replaces before calling the endpoint. A
request refused before its endpoint runs (a 422, say) is authenticated first all the same
(`RequestLogin.check_alone`): who may not call a route learns that, not how to call it.
Everything else a dependency does (cookies, the app's singletons) is plain code on the event
loop, with no thread hop.

- `SettingsDep`, `PasswordsDep`, `DatabaseDep`: the app's configured singletons (app.state).
- `SessionDep`: the request's SQLAlchemy session = the unit of work. It is committed after the
  path operation returns and *before* the response is sent, and rolled back if anything
  raised. Services never commit. `UnitOfWorkDep` is the same unit of work as an object.
- `CurrentAuth` / `CurrentUser`: the logged-in user from the session cookie. For every
  state-changing method (POST, PUT, PATCH, DELETE) the CSRF header must match the session.
- `require_roles(Role.ADMIN, ...)`: `user: Annotated[User, require_roles(Role.ADMIN)]`.
  `AdminUser` and `StaffUser` (admin or therapist) are the common ones.
- `RequestActor`: who is acting, with the client IP, for the audit trail.
- WebSockets: `authenticate_websocket(websocket, *roles)` checks the Origin (a WebSocket carries
  no CSRF header, and browsers send cookies cross-site on the handshake) and the session cookie,
  and returns a detached `Principal`; `WebSocketPrincipal` is the same as a dependency that
  refuses the handshake with close code 1008. `principal_still_valid` re-checks later (logout,
  revocation, expiry) without holding a database session open for the socket's lifetime.

Writing an endpoint: a plain `def` on a router made with `opencpm.api.routing.APIRouter`,
taking what it needs (`db: SessionDep`, `user: CurrentUser`, `actor: RequestActor`, ...), and
returning the response model built from the records (`PatientOut.model_validate(patient)`).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Annotated, Any
from urllib.parse import urlsplit

import anyio
from fastapi import Depends, Request, WebSocket, WebSocketException, status
from fastapi.requests import HTTPConnection
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from opencpm.core.config import Settings
from opencpm.core.db import Database, UnitOfWork
from opencpm.core.errors import CsrfFailed, Forbidden, Unauthorized
from opencpm.core.security import Passwords, csrf_token_matches
from opencpm.domain.audit.service import Actor
from opencpm.domain.users.models import Role, User, UserSession
from opencpm.domain.users.service import look_up_session, resolve_session

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS", "TRACE"})


# --- app singletons -------------------------------------------------------------------------


# Starlette's `app.state` is untyped (every attribute is Any); create_app sets these three.
# `async def` without any I/O: FastAPI runs a plain `def` dependency in a worker thread, a hop
# that costs more than the attribute read itself.


def settings_of(connection: HTTPConnection) -> Settings:
    return connection.app.state.settings  # type: ignore[no-any-return]


def database_of(connection: HTTPConnection) -> Database:
    return connection.app.state.database  # type: ignore[no-any-return]


async def get_settings(connection: HTTPConnection) -> Settings:
    return settings_of(connection)


async def get_database(connection: HTTPConnection) -> Database:
    return database_of(connection)


async def get_passwords(connection: HTTPConnection) -> Passwords:
    return connection.app.state.passwords  # type: ignore[no-any-return]


SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_database)]
PasswordsDep = Annotated[Passwords, Depends(get_passwords)]


request_unit_of_work: ContextVar[UnitOfWork | None] = ContextVar(
    "opencpm_request_unit_of_work", default=None
)
"""The unit of work of the request being handled (set by `get_unit_of_work`; worker threads
see it because the thread pool runs each call in a copy of the request's context)."""


async def get_unit_of_work(database: DatabaseDep) -> AsyncIterator[UnitOfWork]:
    """One unit of work per request. No connection is taken here (that happens at the first
    statement, in a worker thread). When the endpoint's route already committed or rolled
    back in the endpoint's thread (opencpm.api.routing), closing it is free and happens here;
    otherwise (an error before the endpoint, an endpoint on another route class) the commit
    or rollback runs in a worker thread, shielded from cancellation."""
    work = database.begin()
    request_unit_of_work.set(work)
    try:
        yield work
    except BaseException:
        await _settle(work, commit=False)
        raise
    else:
        await _settle(work, commit=True)


async def _settle(work: UnitOfWork, *, commit: bool) -> None:
    if work.finished and not work.in_transaction:
        work.close()
        return

    def settle() -> None:
        try:
            if not work.finished:
                (work.commit if commit else work.rollback)()
        finally:
            work.close()  # a transaction opened after the commit (a late lazy load) ends here

    with anyio.CancelScope(shield=True):
        await run_in_threadpool(settle)


UnitOfWorkDep = Annotated[UnitOfWork, Depends(get_unit_of_work, scope="function")]


async def get_db_session(work: UnitOfWorkDep) -> Session:
    """The request's session (see `get_unit_of_work`)."""
    return work.session


SessionDep = Annotated[Session, Depends(get_db_session)]


# --- authentication -------------------------------------------------------------------------


def client_ip(connection: HTTPConnection) -> str | None:
    return connection.client.host if connection.client else None


@dataclass
class AuthContext:
    """The authenticated request: user, the session row and the raw cookie token."""

    user: User
    session: UserSession
    token: str
    ip_address: str | None

    @property
    def actor(self) -> Actor:
        return Actor(user_id=self.user.id, username=self.user.username, ip_address=self.ip_address)


class RequestLogin:
    """The login of one request, checked in the endpoint's thread (see the module).

    `get_auth` makes it on the event loop, without any I/O; `require_roles` adds the roles
    the route needs. `check()` then authenticates, in the request's unit of work, in this
    order: the session (401), the CSRF header of a state-changing method (403), the roles
    (403); the first failure raises. Once it has let the request in, later calls return the
    same AuthContext."""

    def __init__(self, request: Request, work: UnitOfWork, settings: Settings) -> None:
        self._request = request
        self._work = work
        self._settings = settings
        self._roles: list[tuple[frozenset[Role], str]] = []
        self._context: AuthContext | None = None
        self.checked = False  # check() was called (whether it let the request in or not)

    def require_roles(self, allowed: frozenset[Role], names: str) -> None:
        self._roles.append((allowed, names))

    def check(self) -> AuthContext:
        if self._context is None:
            self.checked = True
            self._context = self._authenticate(self._work)
        return self._context

    def check_alone(self, database: Database) -> None:
        """The same checks in a unit of work of their own, for a request refused before its
        endpoint ran (a 422, say): who may not call the route learns that first."""
        with database.work() as work:
            self._authenticate(work)

    def _authenticate(self, work: UnitOfWork) -> AuthContext:
        request, settings = self._request, self._settings
        token = request.cookies.get(settings.session_cookie_name)
        session, touched = look_up_session(work.session, settings, token)
        if touched:
            work.release()  # the idle clock's write, committed before the endpoint's work
        if session is None or token is None:
            raise Unauthorized("not logged in or the session has expired")
        if request.method not in SAFE_METHODS:
            presented = request.headers.get(settings.csrf_header_name)
            if not csrf_token_matches(settings, token, presented):
                raise CsrfFailed(
                    f"state-changing requests need the {settings.csrf_header_name} header "
                    "from the login response"
                )
        for allowed, names in self._roles:
            if session.user.role not in allowed:
                raise Forbidden(f"this requires the role {names}")
        return AuthContext(
            user=session.user, session=session, token=token, ip_address=client_ip(request)
        )


request_login: ContextVar[RequestLogin | None] = ContextVar("opencpm_request_login", default=None)
"""The login of the request being handled, once a dependency asked for it (`get_auth`)."""


@dataclass(frozen=True)
class Deferred:
    """What a login dependency gives until the endpoint's thread has checked the login: the
    route (api/routing.py) replaces it by `value()` (the AuthContext, its user or its actor)
    before it calls the endpoint."""

    login: RequestLogin
    pick: Callable[[AuthContext], Any]

    def value(self) -> Any:
        return self.pick(self.login.check())


def _whole(auth: AuthContext) -> AuthContext:
    return auth


def _user(auth: AuthContext) -> User:
    return auth.user


def _actor(auth: AuthContext) -> Actor:
    return auth.actor


async def get_auth(request: Request, work: UnitOfWorkDep, settings: SettingsDep) -> Deferred:
    """The request's login, to be checked in the endpoint's thread (see the module): no
    database work and no thread hop here."""
    login = RequestLogin(request, work, settings)
    request_login.set(login)
    return Deferred(login, _whole)


CurrentAuth = Annotated[AuthContext, Depends(get_auth)]
_Login = Annotated[Deferred, Depends(get_auth)]  # what the dependencies below are given


async def get_current_user(auth: _Login) -> Deferred:
    return Deferred(auth.login, _user)


CurrentUser = Annotated[User, Depends(get_current_user)]


async def get_request_actor(auth: _Login) -> Deferred:
    return Deferred(auth.login, _actor)


RequestActor = Annotated[Actor, Depends(get_request_actor)]


def require_roles(*roles: Role) -> Any:
    """A dependency marker: `Annotated[User, require_roles(Role.ADMIN, Role.THERAPIST)]`."""
    allowed = frozenset(roles)
    names = ", ".join(sorted(role.value for role in allowed))

    async def check_role(auth: _Login) -> Deferred:
        auth.login.require_roles(allowed, names)
        return Deferred(auth.login, _user)

    check_role.__name__ = f"require_{'_or_'.join(sorted(r.value for r in allowed))}"
    return Depends(check_role)


AdminUser = Annotated[User, require_roles(Role.ADMIN)]
StaffUser = Annotated[User, require_roles(Role.ADMIN, Role.THERAPIST)]


# --- WebSockets -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Principal:
    """A detached snapshot of who is on a WebSocket (no ORM object, no open DB session)."""

    user_id: int
    username: str
    role: Role
    session_id: int
    token: str


def origin_allowed(connection: HTTPConnection, settings: Settings) -> bool:
    """Same-origin (Origin host == Host header) or listed in OPENCPM_ALLOWED_ORIGINS.

    A missing Origin means a non-browser client (CLI, tests): it still needs the cookie, and
    cross-site hijacking needs a browser, which always sends Origin.
    """
    origin = connection.headers.get("origin")
    if origin is None:
        return True
    if origin.rstrip("/") in {o.rstrip("/") for o in settings.allowed_origins}:
        return True
    host = connection.headers.get("host")
    netloc = urlsplit(origin).netloc
    return bool(host) and netloc.lower() == (host or "").lower()


def _principal(connection: HTTPConnection, roles: tuple[Role, ...]) -> Principal:
    settings = settings_of(connection)
    if not origin_allowed(connection, settings):
        raise Forbidden("cross-origin WebSocket refused")
    token = connection.cookies.get(settings.session_cookie_name)
    with database_of(connection).unit_of_work() as db:
        session = resolve_session(db, settings, token)
        if session is None or token is None:
            raise Unauthorized("not logged in or the session has expired")
        user = session.user
        if roles and user.role not in roles:
            raise Forbidden("your role may not open this channel")
        return Principal(
            user_id=user.id,
            username=user.username,
            role=user.role,
            session_id=session.id,
            token=token,
        )


def authenticate_websocket(websocket: WebSocket, *roles: Role) -> Principal:
    """The principal behind a WebSocket handshake; raises Unauthorized / Forbidden (AppError).

    Call before `websocket.accept()`; on error close with 1008 (policy violation). It opens
    and closes its own short database session.
    """
    return _principal(websocket, roles)


def principal_still_valid(connection: HTTPConnection, principal: Principal) -> bool:
    """Re-check a principal's session (not revoked, not expired, account active). Call it
    periodically or before honouring a command on a long-lived socket. It does blocking
    database I/O: from async code use `await run_in_threadpool(principal_still_valid, ...)`
    (the same holds for `authenticate_websocket`; `websocket_auth` dependencies are sync
    functions and FastAPI already runs them in the threadpool)."""
    settings = settings_of(connection)
    with database_of(connection).unit_of_work() as db:
        session = resolve_session(db, settings, principal.token)
        return session is not None and session.id == principal.session_id


def websocket_auth(*roles: Role) -> Callable[[WebSocket], Principal]:
    """A WebSocket dependency that refuses the handshake (close 1008) when not allowed:
    `principal: Annotated[Principal, Depends(websocket_auth(Role.ADMIN, Role.THERAPIST))]`."""

    def dependency(websocket: WebSocket) -> Principal:
        try:
            return _principal(websocket, roles)
        except (Unauthorized, Forbidden) as exc:
            raise WebSocketException(
                code=status.WS_1008_POLICY_VIOLATION, reason=str(exc.detail)[:120]
            ) from exc

    return dependency


WebSocketPrincipal = Annotated[Principal, Depends(websocket_auth())]
