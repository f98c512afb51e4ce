"""`APIRouter` for every feature router: an endpoint and its unit of work's commit run in one
worker thread.

    from .routing import APIRouter
    router = APIRouter(prefix="/api/things", tags=["things"], responses=errors(409))

Why. FastAPI runs a plain `def` endpoint in a worker thread and leaves the thread when it
returns; the request's unit of work (`SessionDep`) would commit later, in another hop, holding
its connection (on SQLite the write lock, on PostgreSQL its row locks) while it waits to be
scheduled again. Under load that wait, repeated by every request, turned a busy server into a
stuck one. The route class here runs, in the endpoint's thread and in this order:
1. the request's login, when the endpoint or a dependency asked for it (`RequestLogin.check`
   in api/deps.py: session, CSRF, roles), and the login values (`Deferred`) replaced by the
   AuthContext, user or actor they stand for;
2. the endpoint;
3. the commit of the request's unit of work (the rollback if the endpoint raised), so the
   connection is back in the pool before the thread is let go;
4. the validation of the result against the response model (which reads the records the
   endpoint returns: better here than on the event loop, where a lazy load would block it);
5. its serialisation to the JSON body, exactly as FastAPI would write it (the route's
   response model and options), returned as a ready `Response`: FastAPI then sends it as it
   is, without validating and encoding the value a second time on the event loop, where a
   large page would hold the loop (and the machines' WebSockets) for milliseconds. The
   declared response model, and so the OpenAPI document, stay as they are. A route whose
   endpoint or dependencies take a `Response` parameter (to set cookies or headers), or that
   has a response class of its own, is left to FastAPI.

A request refused before its endpoint runs (a parameter that does not validate, a missing
service) is authenticated first all the same, in a short unit of work of its own: the caller
who may not use the route gets its 401 or 403, not a description of the route's parameters.

`async def` endpoints are left alone: they run on the event loop and must do no blocking I/O
(if one takes `SessionDep`, its commit happens in a worker thread after it). They cannot take
the login dependencies, whose check is blocking I/O: such a route is refused when it is built.
A test checks that every HTTP route of the app has this route class.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter as FastAPIRouter
from fastapi.datastructures import DefaultPlaceholder
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from fastapi.utils import is_body_allowed_for_status_code
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import Response

from opencpm.core.errors import AppError

from .deps import Deferred, database_of, get_auth, request_login, request_unit_of_work


class UnitOfWorkRoute(APIRoute):
    """An `APIRoute` whose plain `def` endpoint commits in its own thread (see the module)."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        holder: list[_ResponsePlan | None] = [None]  # known once FastAPI has built the route
        is_async = inspect.iscoroutinefunction(endpoint)
        if not is_async:
            endpoint = _in_one_thread(endpoint, holder)
        super().__init__(path, endpoint, **kwargs)
        if is_async and _asks_for_login(self.dependant):
            raise TypeError(
                f"{path}: an async endpoint cannot take the login dependencies (their check "
                "runs in the endpoint's thread): make it a plain def"
            )
        if holder[0] is None:
            holder[0] = self._response_plan()

    def get_route_handler(self) -> Callable[[Request], Any]:
        handle = super().get_route_handler()

        async def login_first(request: Request) -> Response:
            request_login.set(None)  # get_auth sets it, if the route asks for a login
            try:
                response: Response = await handle(request)
            except (RequestValidationError, HTTPException, AppError):
                login = request_login.get()
                if login is not None and not login.checked:
                    await run_in_threadpool(login.check_alone, database_of(request))
                raise
            return response

        return login_first

    def _response_plan(self) -> _ResponsePlan:
        status_code = self.status_code or 200
        serialize = (
            self.response_field is not None
            and isinstance(self.response_class, DefaultPlaceholder)
            and is_body_allowed_for_status_code(status_code)
            and not _takes_response(self.dependant)
        )
        return _ResponsePlan(
            field=self.response_field,
            serialize=serialize,
            status_code=status_code,
            options={
                "include": self.response_model_include,
                "exclude": self.response_model_exclude,
                "by_alias": self.response_model_by_alias,
                "exclude_unset": self.response_model_exclude_unset,
                "exclude_defaults": self.response_model_exclude_defaults,
                "exclude_none": self.response_model_exclude_none,
            },
        )


@dataclass(frozen=True)
class _ResponsePlan:
    """What the endpoint's thread does with the result: validate it against `field`, and if
    `serialize`, write the JSON body with the route's options and status code."""

    field: Any
    serialize: bool
    status_code: int
    options: dict[str, Any]


def _asks_for_login(dependant: Dependant) -> bool:
    return dependant.call is get_auth or any(_asks_for_login(sub) for sub in dependant.dependencies)


def _takes_response(dependant: Dependant) -> bool:
    """Whether the endpoint or any of its dependencies sets headers, cookies or the status on
    FastAPI's sub-response (which FastAPI merges only into a response it builds itself)."""
    return dependant.response_param_name is not None or any(
        _takes_response(sub) for sub in dependant.dependencies
    )


def _in_one_thread(
    endpoint: Callable[..., Any], holder: list[_ResponsePlan | None]
) -> Callable[..., Any]:
    @functools.wraps(endpoint)  # FastAPI reads the parameters through __wrapped__
    async def run_endpoint(**values: Any) -> Any:
        return await run_in_threadpool(_endpoint_then_commit, endpoint, values, holder[0])

    return run_endpoint


def _endpoint_then_commit(
    endpoint: Callable[..., Any], values: dict[str, Any], plan: _ResponsePlan | None
) -> Any:
    work = request_unit_of_work.get()
    login = request_login.get()
    try:
        if login is not None:
            login.check()
            values = {
                name: value.value() if isinstance(value, Deferred) else value
                for name, value in values.items()
            }
        result = endpoint(**values)
        if work is not None and not work.finished:
            work.commit()
    except BaseException:
        if work is not None and not work.finished:
            work.rollback()
        raise
    if plan is None or plan.field is None or isinstance(result, Response):
        return result
    value, errors = plan.field.validate(result, {}, loc=("response",))
    if errors:
        return result  # FastAPI validates again and reports them as it always does
    if not plan.serialize:
        return value
    body = plan.field.serialize_json(value, **plan.options)
    return Response(content=body, status_code=plan.status_code, media_type="application/json")


class APIRouter(FastAPIRouter):
    """`fastapi.APIRouter` whose routes are `UnitOfWorkRoute`s."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("route_class", UnitOfWorkRoute)
        super().__init__(**kwargs)
