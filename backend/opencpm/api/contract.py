"""The HTTP contract: what the OpenAPI document promises is what the API answers.

The browser's typed client is generated from the OpenAPI document, and a schema fuzzer
(tests/integration/api/test_openapi_contract.py) holds the API to it. `install_contract(app)`
(called by `create_app`) makes three things true for every router, including routers added
later, without any work in the router:

1. Errors are documented as they are sent. Every error response has the one shape
   (`ErrorBody`: `{"error", "detail"}`; 422 is `ValidationErrorBody`, whose `detail` lists
   `{"field", "message", "type"}`), replacing FastAPI's default `HTTPValidationError`.
   Each operation lists the errors that the shared machinery can give it, found from how it
   is declared:
   - a JSON body: 400 `invalid_json`, 413 `payload_too_large`, 415 `unsupported_media_type`,
     422;  any parameter or body: 422;  a path parameter, or a body naming records by
     `..._id`: 404;
   - the login dependency (`CurrentUser`, `CurrentAuth`, `RequestActor`...): 401, and 403
     where a role is required (`AdminUser`, `StaffUser`, `require_roles`) or, for POST, PUT,
     PATCH and DELETE, the CSRF header is checked;
   - the database session (`SessionDep`), or the login (which reads the session's row): 503
     `unavailable` when the database is down.
   What only the feature knows (409 conflicts, 429, a machine's 503 `not_connected`) the
   router declares with `responses=errors(...)`, on the router or on one route:

       router = APIRouter(prefix="/api/routines", tags=["routines"], responses=errors(409))
       @router.post("/{routine_id}/run", responses=errors(503))

2. Unsupported methods answer 405 with an `Allow` header listing the methods the path really
   has (Starlette alone lists only the first route's method, and a literal path such as
   `/api/machines/ports` was captured by `/api/machines/{machine_id}` for the methods it lacks).
   A literal path segment wins over a parameter, as a reader of the URL expects.

3. The session cookie and the CSRF header are published as security schemes, and each
   operation that needs a login says so (`security`), so a generated client knows.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.openapi.constants import REF_PREFIX
from fastapi.routing import APIRoute, iter_route_contexts
from starlette.responses import JSONResponse, Response
from starlette.routing import BaseRoute, Match, Route
from starlette.types import Receive, Scope, Send

from opencpm.core.config import Settings
from opencpm.core.errors import ErrorBody, ValidationErrorBody, install_error_handlers
from opencpm.core.header_limits import RequestHeaderLimits

from . import deps

# What each status means in this API, for the document.
STATUS_DESCRIPTIONS: dict[int, str] = {
    400: "Malformed request (`invalid_json`: the body is not JSON; `bad_request`)",
    401: "Not logged in, or the session expired (`unauthorized`): log in again",
    403: "Logged in but not allowed (`forbidden`: role or ownership; `csrf_failed`: the "
    "CSRF header is missing or wrong)",
    404: "No such record, or not one you may see (`not_found`)",
    405: "Method not allowed on this path (`method_not_allowed`); see the Allow header",
    409: "Conflicts with the current state (`conflict`, or the machine's reason such as "
    "`not_controller`, `invalid_state`)",
    413: "The request body is larger than the limit (`payload_too_large`)",
    415: "The body is not `application/json` (`unsupported_media_type`)",
    422: "Well-formed but invalid input (`validation_failed`); `detail` names each field",
    429: "Too many attempts (`too_many_requests`); see Retry-After",
    503: "Temporarily unavailable (`unavailable`: the database or the device manager; "
    "`not_connected`: the machine is not connected)",
}

UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
SESSION_SCHEME = "session"
CSRF_SCHEME = "csrf"


def errors(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """Documented error responses for `APIRouter(responses=...)` or a route's `responses=`:
    each gets the one error body and the API's description of the status."""
    return {
        status: {
            "model": ValidationErrorBody if status == 422 else ErrorBody,
            "description": STATUS_DESCRIPTIONS.get(status, "Error"),
        }
        for status in statuses
    }


def install_contract(app: FastAPI) -> None:
    """The error handlers, the 405 guard and the OpenAPI post-processing (see the module)."""
    install_error_handlers(app)
    app.add_middleware(RequestHeaderLimits)  # header count, request target (core/header_limits)
    guard = MethodGuard(app)
    app.router.routes.insert(0, guard)
    app.state.method_guard = guard
    generate = app.openapi
    processed: set[int] = set()

    def openapi() -> dict[str, Any]:
        schema = generate()  # FastAPI's own, cached until the routes change
        if id(schema) not in processed:
            _document_errors(schema, app)
            processed.add(id(schema))
        return schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented override


def prepare_routes(app: FastAPI) -> None:
    """Build the 405 guard's table, and FastAPI's route contexts with it, before serving
    (`create_app` once its routers are in, the lifespan again at start): otherwise the first
    request builds them on the event loop."""
    guard: MethodGuard = app.state.method_guard
    guard.prepare()


# --- 405 and Allow -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _PathMethods:
    regex: re.Pattern[str]
    specificity: tuple[int, ...]
    methods: frozenset[str]


def _specificity(path: str) -> tuple[int, ...]:
    """Literal segments sort before parameters: `/machines/ports` beats `/machines/{id}`."""
    return tuple(1 if "{" in part else 0 for part in path.strip("/").split("/"))


def _http_routes(app: FastAPI) -> list[_PathMethods]:
    """Every HTTP route of the app with its full path, included routers flattened."""
    found = []
    for context in iter_route_contexts(app.router.routes):
        route = context.original_route
        if isinstance(route, MethodGuard) or not isinstance(route, Route):
            continue
        regex, path = context.path_regex, context.path
        if regex is None or path is None:
            continue
        found.append(_PathMethods(regex, _specificity(path), frozenset(context.methods or ())))
    return found


def _routers(app: FastAPI) -> list[Any]:
    """The app's router and every router included in it, at any depth."""
    found: list[Any] = []
    pending: list[Any] = [app.router]
    while pending:
        router = pending.pop()
        if any(router is seen for seen in found):
            continue
        found.append(router)
        for route in getattr(router, "routes", ()):
            included = getattr(route, "original_router", None)
            if included is not None:
                pending.append(included)
    return found


class MethodGuard(BaseRoute):
    """First in the route list: a request whose method the path does not have gets 405 with
    the path's `Allow` header, before any route that merely shares the path's shape (a
    parameter standing where the path has a literal) can take it. Every other request goes on
    to the real routes. Routes added later count (the table is rebuilt when they change).

    The table is built by `prepare()`, which `create_app` calls and the lifespan calls again
    before serving: building it also builds FastAPI's route contexts of the included routers,
    a few tenths of a second that would otherwise hold the event loop (and the machines'
    heartbeats) on the first request. Each path's answer is kept in a bounded LRU cache
    (paths carry ids), cleared whenever the table is rebuilt."""

    CACHED_PATHS = 4096

    def __init__(self, app: FastAPI) -> None:
        self._app = app
        self._table: list[_PathMethods] = []
        self._version: object = None
        self._routers: list[Any] = []
        self._cached = functools.lru_cache(maxsize=self.CACHED_PATHS)(self._scan)

    @property
    def prepared(self) -> bool:
        """Whether the table is built for the routes as they are now."""
        version = self._current_version()
        return version[1] is not None and version == self._version

    def prepare(self) -> None:
        """Build the table now (and with it FastAPI's route contexts), unless it is current."""
        self._routes()

    def _current_version(self) -> tuple[int, object]:
        """FastAPI's route-change counters of the app's router and of every router included
        (at any depth) when the table was built: adding a route or including a router bumps
        the counter of the router it goes into. One addition per router, where FastAPI's own
        `_get_routes_version` walks the tree on every call."""
        try:
            changes = sum(router._routes_version for router in self._routers)
        except AttributeError:  # a FastAPI without the counters: rebuild every time
            return len(self._app.router.routes), None
        return len(self._app.router.routes), changes

    def _routes(self) -> list[_PathMethods]:
        version = self._current_version()
        if version != self._version or version[1] is None:
            self._routers = _routers(self._app)
            self._table, self._version = _http_routes(self._app), self._current_version()
            self._cached.cache_clear()
        return self._table

    def _scan(self, path: str) -> frozenset[str] | None:
        matching = [route for route in self._table if route.regex.match(path) is not None]
        if not matching:
            return None
        best = min(route.specificity for route in matching)
        return frozenset(
            m for route in matching if route.specificity == best for m in route.methods
        )

    def allowed_methods(self, path: str) -> set[str] | None:
        """The methods of the most specific route path matching `path`; None: no route."""
        self._routes()
        allowed = self._cached(path)
        return None if allowed is None else set(allowed)

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        if scope["type"] != "http":
            return Match.NONE, {}
        self._routes()
        allowed = self._cached(scope["path"])
        if not allowed or scope["method"] in allowed:
            return Match.NONE, {}
        return Match.FULL, {"allowed_methods": sorted(allowed)}

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        allow = ", ".join(scope["allowed_methods"])
        response: Response = JSONResponse(
            {
                "error": "method_not_allowed",
                "detail": f"{scope['method']} is not supported here; use {allow}",
            },
            status_code=405,
            headers={"Allow": allow},
        )
        await response(scope, receive, send)


# --- the OpenAPI document ------------------------------------------------------------------------


def _calls(dependant: Dependant) -> Iterator[Callable[..., Any]]:
    if dependant.call is not None:
        yield dependant.call
    for sub in dependant.dependencies:
        yield from _calls(sub)


def _names_records(body_field: Any) -> bool:
    """Whether a body refers to records by id (`patient_id`, `machine_id`...): one that does
    not exist, or that the caller may not see, is a 404."""
    try:
        schema = json.dumps(body_field.field_info.annotation.model_json_schema())
    except (AttributeError, TypeError):
        return False
    return re.search(r'"\w+_id"\s*:', schema) is not None


def _automatic_errors(methods: set[str], dependant: Dependant) -> set[int]:
    """The errors the shared machinery can answer for this operation (see the module)."""
    calls = set(_calls(dependant))
    found: set[int] = set()
    if dependant.body_params:
        found |= {400, 413, 415, 422}
    if dependant.path_params or dependant.query_params or dependant.header_params:
        found.add(422)
    if dependant.path_params or any(_names_records(field) for field in dependant.body_params):
        found.add(404)
    if deps.get_auth in calls:
        found.add(401)
        if methods & UNSAFE_METHODS or any(
            getattr(call, "__name__", "").startswith("require_") for call in calls
        ):
            found.add(403)
    if deps.get_db_session in calls or deps.get_auth in calls:
        found.add(503)
    return found


def _error_content(status: int) -> dict[str, Any]:
    name = ValidationErrorBody.__name__ if status == 422 else ErrorBody.__name__
    return {"application/json": {"schema": {"$ref": f"{REF_PREFIX}{name}"}}}


def _api_operations(app: FastAPI) -> Iterator[tuple[str, set[str], Dependant]]:
    """(full path as documented, methods, dependant with the router-level dependencies)."""
    for context in iter_route_contexts(app.router.routes):
        if not isinstance(context.original_route, APIRoute) or not context.include_in_schema:
            continue
        dependant = context.dependant or context.original_route.dependant
        yield context.path_format or "", set(context.methods or ()), dependant


def _document_errors(schema: dict[str, Any], app: FastAPI) -> None:
    components = schema.setdefault("components", {})
    schemas = components.setdefault("schemas", {})
    for model in (ErrorBody, ValidationErrorBody):
        definition = model.model_json_schema(ref_template=f"{REF_PREFIX}{{model}}")
        for name, sub in definition.pop("$defs", {}).items():
            schemas[name] = sub
        schemas[model.__name__] = definition
    settings: Settings = app.state.settings
    components["securitySchemes"] = {
        SESSION_SCHEME: {
            "type": "apiKey",
            "in": "cookie",
            "name": settings.session_cookie_name,
            "description": "The login session, set by POST /api/auth/login",
        },
        CSRF_SCHEME: {
            "type": "apiKey",
            "in": "header",
            "name": settings.csrf_header_name,
            "description": "The csrf_token of the login response, on POST/PUT/PATCH/DELETE",
        },
    }
    for path, methods, dependant in _api_operations(app):
        automatic = _automatic_errors(methods, dependant)
        for method in methods:
            operation = schema["paths"].get(path, {}).get(method.lower())
            if operation is None:
                continue
            responses: dict[str, Any] = operation.setdefault("responses", {})
            for status in automatic:
                responses.setdefault(str(status), {})
            for code, response in responses.items():
                if not code.isdigit() or int(code) < 400:
                    continue
                status = int(code)
                # FastAPI's default 422 and responses declared without a model get ours.
                response["content"] = _error_content(status)
                if response.get("description") in (None, "", "Validation Error"):
                    response["description"] = STATUS_DESCRIPTIONS.get(status, "Error")
            if 401 in automatic:
                needs: dict[str, list[str]] = {SESSION_SCHEME: []}
                if method in UNSAFE_METHODS:
                    needs[CSRF_SCHEME] = []
                operation["security"] = [needs]
            operation["responses"] = dict(sorted(responses.items()))
    for unused in ("HTTPValidationError", "ValidationError"):
        if unused in schemas and not _referenced(schema, unused):
            del schemas[unused]


def _referenced(schema: dict[str, Any], name: str) -> bool:
    return f'"{REF_PREFIX}{name}"' in json.dumps(schema)
