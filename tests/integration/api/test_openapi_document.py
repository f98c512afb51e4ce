"""The OpenAPI document describes what the API really answers: the app's own error shape on
every error (422 included), the errors each operation can give, the rules the validators
enforce, and 405 with a correct Allow header. The browser's client is generated from it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from opencpm.api import contract
from opencpm.core.errors import ErrorBody, ValidationErrorBody

REF = "#/components/schemas/"


@pytest.fixture
def document(app: FastAPI) -> dict[str, Any]:
    return app.openapi()


def _operations(document: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        (path, method, operation)
        for path, item in document["paths"].items()
        for method, operation in item.items()
    ]


def _schema(document: dict[str, Any], name: str) -> dict[str, Any]:
    schema: dict[str, Any] = document["components"]["schemas"][name]
    return schema


def test_every_error_response_has_the_apps_error_shape(document: dict[str, Any]) -> None:
    assert "HTTPValidationError" not in document["components"]["schemas"]
    for path, method, operation in _operations(document):
        for code, response in operation["responses"].items():
            if int(code) < 400:
                continue
            ref = response["content"]["application/json"]["schema"]["$ref"]
            expected = "ValidationErrorBody" if code == "422" else "ErrorBody"
            assert ref == REF + expected, (method, path, code)
            assert response["description"] not in ("", "Validation Error")


def test_the_published_validation_error_matches_a_real_one(
    document: dict[str, Any], client_as: Callable[..., tuple[TestClient, Any]]
) -> None:
    item = _schema(document, "ValidationErrorItem")
    assert set(item["required"]) == {"field", "message"}
    body = _schema(document, "ValidationErrorBody")
    assert set(body["required"]) == {"error", "detail"}
    admin, _ = client_as("admin")
    response = admin.post("/api/patients", json={"treated_side": "left"})
    assert response.status_code == 422
    parsed = ValidationErrorBody.model_validate(response.json())
    assert {"body.name", "body.joint"} <= {i.field for i in parsed.detail if not isinstance(i, str)}
    assert ErrorBody.model_validate(admin.get("/api/patients/424242").json()).error == "not_found"


@pytest.mark.parametrize(
    ("method", "path", "statuses"),
    [
        ("post", "/api/patients", {201, 400, 401, 403, 409, 413, 415, 422, 503}),
        ("get", "/api/patients", {200, 401, 422, 503}),
        ("patch", "/api/patients/{patient_id}", {200, 400, 401, 403, 404, 409, 413, 415, 422}),
        ("get", "/api/audit", {200, 401, 403, 422}),
        ("post", "/api/auth/login", {200, 400, 401, 413, 415, 422, 429}),
        ("post", "/api/auth/logout", {204, 401, 403}),
        ("get", "/api/auth/me", {200, 401}),
        ("post", "/api/users", {201, 400, 401, 403, 409, 413, 415, 422}),
        ("post", "/api/machines/{machine_id}/connect", {200, 401, 403, 404, 409, 422, 503}),
        ("get", "/api/machines/ports", {200, 401, 403}),
    ],
)
def test_operations_document_the_errors_they_give(
    document: dict[str, Any], method: str, path: str, statuses: set[int]
) -> None:
    documented = {int(code) for code in document["paths"][path][method]["responses"]}
    assert statuses <= documented, sorted(statuses - documented)


def test_login_is_published_as_security_schemes(document: dict[str, Any]) -> None:
    schemes = document["components"]["securitySchemes"]
    assert schemes["session"] == {**schemes["session"], "in": "cookie", "type": "apiKey"}
    assert schemes["csrf"]["in"] == "header"
    assert document["paths"]["/api/patients"]["post"]["security"] == [{"session": [], "csrf": []}]
    assert document["paths"]["/api/patients"]["get"]["security"] == [{"session": []}]
    assert "security" not in document["paths"]["/api/auth/login"]["post"]


def test_the_validators_rules_are_in_the_schema(document: dict[str, Any]) -> None:
    create = _schema(document, "MachineCreate")["properties"]
    assert "pattern" in create["port_url"] and create["port_url"]["maxLength"] == 500
    patient = _schema(document, "PatientCreate")["properties"]
    for field in ("name", "diagnosis", "notes"):
        assert "\\x00-" in patient[field]["pattern"] and "\\u202e" in patient[field]["pattern"]
    assert "\\x0b" in patient["notes"]["pattern"]  # notes: only \t \n \r allowed
    assert "user_id" in patient and "administrator" in str(patient["user_id"])
    audit = {p["name"]: p for p in document["paths"]["/api/audit"]["get"]["parameters"]}
    until = audit["until"]["schema"]
    pattern = next(o for o in until["anyOf"] if o.get("type") == "string")["pattern"]
    assert pattern.startswith("^[0-9]{4}-")


def test_nullable_in_the_schema_means_null_is_accepted(document: dict[str, Any]) -> None:
    def nullable(schema: dict[str, Any]) -> bool:
        return {"type": "null"} in schema.get("anyOf", [])

    machine = _schema(document, "MachineUpdate")["properties"]
    assert not any(nullable(machine[f]) for f in machine)
    patient = _schema(document, "PatientUpdate")["properties"]
    assert {f for f in patient if nullable(patient[f])} == {
        "date_of_birth",
        "therapist_id",
        "user_id",
    }
    user = _schema(document, "UserUpdate")["properties"]
    assert not any(nullable(user[f]) for f in user)


def test_null_is_refused_where_the_schema_says_so(
    client_as: Callable[..., tuple[TestClient, Any]],
) -> None:
    admin, me = client_as("admin")
    patient = admin.post(
        "/api/patients", json={"name": "Ana", "treated_side": "left", "joint": "ankle"}
    ).json()
    refused = admin.patch(f"/api/patients/{patient['id']}", json={"name": None})
    assert refused.status_code == 422
    assert refused.json()["detail"][0]["field"] == "body.name"
    cleared = admin.patch(f"/api/patients/{patient['id']}", json={"date_of_birth": None})
    assert cleared.status_code == 200
    user = admin.patch(f"/api/users/{me.id}", json={"full_name": None})
    assert user.status_code == 422 and user.json()["detail"][0]["field"] == "body.full_name"


@pytest.mark.parametrize("value", ["4720", "0", "1700000000", "yesterday", "2026-01-31"])
def test_audit_filters_take_iso_8601_date_times_only(
    client_as: Callable[..., tuple[TestClient, Any]], value: str
) -> None:
    admin, _ = client_as("admin")
    response = admin.get("/api/audit", params={"until": value})
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["field"] == "query.until"


@pytest.mark.parametrize(
    "value", ["2026-01-31T08:00:00Z", "2026-01-31T08:00:00.250+01:00", "2026-01-31T08:00"]
)
def test_audit_filters_accept_iso_8601(
    client_as: Callable[..., tuple[TestClient, Any]], value: str
) -> None:
    admin, _ = client_as("admin")
    assert admin.get("/api/audit", params={"since": value}).status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("OPTIONS", "/api/users", "GET, POST"),
        ("DELETE", "/api/users", "GET, POST"),
        ("PATCH", "/api/machines/ports", "GET"),  # not taken by /{machine_id}
        ("DELETE", "/api/machines/7", "GET, PATCH"),
        ("PUT", "/api/patients/7", "GET, PATCH"),
        ("GET", "/api/auth/logout", "POST"),
        ("POST", "/api/health", "GET"),
    ],
)
def test_unsupported_methods_are_405_with_the_paths_methods(
    client_as: Callable[..., tuple[TestClient, Any]], method: str, path: str, allow: str
) -> None:
    admin, _ = client_as("admin")
    response = admin.request(method, path)
    assert response.status_code == 405, response.text
    assert response.headers["allow"] == allow
    assert response.json()["error"] == "method_not_allowed"


def test_documented_methods_agree_with_allow(
    document: dict[str, Any], client_as: Callable[..., tuple[TestClient, Any]]
) -> None:
    admin, _ = client_as("admin")
    for path, item in document["paths"].items():
        concrete = path.replace("{", "").replace("}", "").replace("_id", "1")
        concrete = "/".join("1" if part.endswith("1") else part for part in concrete.split("/"))
        response = admin.request("TRACE", concrete)
        assert response.status_code == 405, (path, response.text)
        assert set(response.headers["allow"].split(", ")) == {m.upper() for m in item}, path


def test_the_405_table_is_built_before_the_first_request(
    app: FastAPI, client_as: Callable[..., tuple[TestClient, Any]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """create_app builds the guard's table (and FastAPI's route contexts with it), so the
    first request does not hold the event loop for it; the answers for paths with ids are
    right and stay right when they come from the guard's cache."""
    guard = app.state.method_guard
    assert guard.prepared

    def rebuilt(_: FastAPI) -> None:
        raise AssertionError("the 405 table was built by a request")

    monkeypatch.setattr(contract, "_http_routes", rebuilt)
    admin, _ = client_as("admin")
    for machine_id in (7, 8, 7):
        response = admin.delete(f"/api/machines/{machine_id}")
        assert response.status_code == 405, response.text
        assert response.headers["allow"] == "GET, PATCH"
    response = admin.patch("/api/machines/ports")  # the literal, not /{machine_id}
    assert response.status_code == 405
    assert response.headers["allow"] == "GET"
    assert admin.get("/api/machines/7").status_code != 405
    assert admin.put("/api/patients/12").headers["allow"] == "GET, PATCH"


def test_a_route_added_after_create_app_counts_for_405(app: FastAPI, client: TestClient) -> None:
    assert client.post("/api/added-later").status_code == 404

    @app.get("/api/added-later")
    def added_later() -> dict[str, str]:
        return {}

    response = client.post("/api/added-later")
    assert response.status_code == 405
    assert response.headers["allow"] == "GET"
