"""Bodies built from plain rows instead of ORM records (the patient list and the patient) are
byte for byte what the response model writes from the records, for staff and for the
patient's own login (notes null)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from opencpm.domain.patients.models import Patient
from opencpm.domain.patients.schemas import PatientOut, PatientPage

MakeUser = Callable[..., Any]
Login = Callable[..., TestClient]

ANA = {
    "name": "Ana Pérez",
    "date_of_birth": "1961-04-02",
    "sex": "female",
    "treated_side": "left",
    "joint": "ankle",
    "diagnosis": "post-stroke spasticity, left ankle",
    "notes": 'Prefers morning sessions.\nUse the "heel" strap ✓.',
}


def _through_the_model(app: FastAPI, ids: list[int], *, hide_notes: bool) -> list[PatientOut]:
    with app.state.database.unit_of_work() as db:
        records = db.scalars(
            select(Patient).where(Patient.id.in_(ids)).order_by(func.lower(Patient.name))
        ).all()
        shown = [PatientOut.model_validate(record) for record in records]
    for out in shown:
        if hide_notes:
            out.notes = None
    return shown


def test_patient_list_and_detail_bodies_match_the_response_model(
    app: FastAPI, make_user: MakeUser, login: Login
) -> None:
    therapist = make_user("therapist")
    staff = login(therapist)
    own_login = make_user("patient")
    ids = [staff.post("/api/patients", json=ANA).json()["id"]]
    ids.append(
        staff.post(
            "/api/patients",
            json={"name": "bruno Silva", "treated_side": "right", "joint": "shoulder"},
        ).json()["id"]
    )
    admin = login(make_user("admin"))
    assert admin.patch(f"/api/patients/{ids[0]}", json={"user_id": own_login.id}).status_code == 200
    assert staff.post(f"/api/patients/{ids[1]}/archive").status_code == 200

    listed = staff.get("/api/patients", params={"include_archived": True, "limit": 7})
    assert listed.status_code == 200
    assert listed.headers["content-type"] == "application/json"
    expected = PatientPage(
        items=_through_the_model(app, ids, hide_notes=False), total=2, limit=7, offset=0
    )
    assert listed.content == expected.model_dump_json().encode()
    assert PatientPage.model_validate_json(listed.content) == expected

    for patient_id, out in zip(ids, _through_the_model(app, ids, hide_notes=False), strict=True):
        detail = staff.get(f"/api/patients/{patient_id}")
        assert detail.status_code == 200
        assert detail.content == out.model_dump_json().encode()

    patient = login(own_login)
    (own,) = _through_the_model(app, ids[:1], hide_notes=True)
    assert own.notes is None
    assert patient.get(f"/api/patients/{ids[0]}").content == own.model_dump_json().encode()
    page = patient.get("/api/patients")
    assert (
        page.content
        == PatientPage(items=[own], total=1, limit=20, offset=0).model_dump_json().encode()
    )
