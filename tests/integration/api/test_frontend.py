"""The built frontend is served at / with client-side routing; the API keeps its JSON 404s."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient


@pytest.fixture
def settings_overrides(tmp_path: Path) -> dict[str, Any]:
    dist = tmp_path / "dist"
    (dist / "assets").mkdir(parents=True)
    (dist / "index.html").write_text("<!doctype html><title>OpenCPM</title>")
    (dist / "assets" / "app.js").write_text("console.log('hi')")
    return {"frontend_dir": dist}


def test_index_assets_and_client_routes(client: TestClient) -> None:
    assert "<title>OpenCPM</title>" in client.get("/").text
    assert client.get("/assets/app.js").text == "console.log('hi')"
    deep = client.get("/patients/3/routines")
    assert deep.status_code == 200 and "<title>OpenCPM</title>" in deep.text


def test_unknown_api_paths_stay_json_404(client: TestClient) -> None:
    response = client.get("/api/does-not-exist")
    assert response.status_code == 404 and response.json()["error"] == "not_found"
    assert client.get("/docs").status_code == 200
