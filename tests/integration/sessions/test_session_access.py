"""Who may read and annotate sessions over REST: therapists their own patients' sessions,
admins all, a patient login its own therapy sessions without the staff-internal parts and
nothing else; every read and change audited; bad input refused with the one error shape."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sessions_support import record_session, recorder_for, status_update, strokes
from sqlalchemy import select

from opencpm.core.db import Database
from opencpm.domain.audit.models import AuditEvent
from opencpm.domain.audit.service import Actor
from opencpm.domain.sessions.models import EventKind, SessionKind, SessionStatus, TherapySession
from opencpm.domain.sessions.schemas import SessionPage
from opencpm.domain.sessions.service import session_out
from opencpm.domain.users.models import Role


@pytest.fixture
def world(
    db: Database,
    client_as: Callable[..., tuple[TestClient, Any]],
    make_user: Callable[..., Any],
    make_patient: Callable[..., int],
    login: Callable[..., TestClient],
) -> dict[str, Any]:
    """Two therapists, each with a patient who has a login; a finished session of patient A
    with a staff note, a pain report and a trace; a running one; a dry run."""
    alice_http, alice = client_as(Role.THERAPIST)
    bob_http, bob = client_as(Role.THERAPIST)
    admin_http, _admin = client_as(Role.ADMIN)
    pat_a_user = make_user(Role.PATIENT)
    pat_b_user = make_user(Role.PATIENT)
    patient_a = make_patient(therapist=alice, user=pat_a_user, name="Ana")
    patient_b = make_patient(therapist=bob, user=pat_b_user, name="Bea")

    done, created, plan = record_session(db, patient_a, alice.id, strokes())
    recorder = recorder_for(done, created, plan)
    for i in range(30):
        recorder.on_update(status_update(plan.machine_id, created.timestamp() + 0.1 * i, i / 2))
    recorder.add_event(EventKind.NOTE, text="staff only: watch the heel", internal=True)
    recorder.add_event(
        EventKind.PAIN_REPORT, pain=5, text="a bit sore", actor=Actor(alice.id, alice.username)
    )
    recorder.end(SessionStatus.COMPLETED, "the program ran to its end")
    recorder.flush(db)
    running, _, _ = record_session(db, patient_a, alice.id, strokes(), machine_id=plan.machine_id)
    dry, _, _ = record_session(
        db, patient_a, alice.id, strokes(), machine_id=plan.machine_id, kind=SessionKind.DRY_RUN
    )
    other, _, _ = record_session(db, patient_b, bob.id, strokes())
    return {
        "alice": (alice_http, alice),
        "bob": (bob_http, bob),
        "admin": admin_http,
        "patient_a": login(pat_a_user),
        "patient_b": login(pat_b_user),
        "ids": {"patient_a": patient_a, "patient_b": patient_b},
        "done": done,
        "running": running,
        "dry": dry,
        "other": other,
    }


def _audited(db: Database, action: str, session_id: int, actor_id: int) -> bool:
    with db.unit_of_work() as s:
        return (
            s.scalar(
                select(AuditEvent.id).where(
                    AuditEvent.action == action,
                    AuditEvent.target_id == str(session_id),
                    AuditEvent.actor_id == actor_id,
                )
            )
            is not None
        )


def test_the_therapist_reads_their_patients_sessions_audited(
    world: dict[str, Any], db: Database
) -> None:
    http, alice = world["alice"]
    page = http.get("/api/sessions", params={"patient_id": world["ids"]["patient_a"]}).json()
    assert {s["id"] for s in page["items"]} == {world["done"], world["running"], world["dry"]}
    assert page["total"] == 3
    detail = http.get(f"/api/sessions/{world['done']}").json()
    assert detail["status"] == "completed" and detail["sample_count"] == 30
    assert detail["proof"]["check"]["ok"] is True and detail["notes"] == ""
    kinds = [e["kind"] for e in detail["events"]]
    assert kinds == ["note", "pain_report", "ended"]
    assert detail["events"][0]["internal"] is True
    trace = http.get(f"/api/sessions/{world['done']}/trace").json()
    assert trace["count"] == 30 and trace["y"][:3] == [0.0, 0.5, 1.0]
    assert trace["units"]["t"] == "s" and len(trace["t"]) == len(trace["y_deg"]) == 30
    program = http.get(f"/api/sessions/{world['done']}/program").json()
    assert program["gcode"].startswith("G21 G90") and len(program["sha256"]) == 64
    for action in ("session.viewed", "session.trace_viewed", "session.program_viewed"):
        assert _audited(db, action, world["done"], alice.id), action
    # Filters.
    only = http.get("/api/sessions", params={"kind": "dry_run"}).json()["items"]
    assert [s["id"] for s in only] == [world["dry"]]
    running = http.get("/api/sessions", params={"status": "running"}).json()["items"]
    assert {s["id"] for s in running} == {world["running"], world["dry"]}


def test_another_therapist_sees_nothing_of_them(world: dict[str, Any]) -> None:
    http, _bob = world["bob"]
    assert [s["id"] for s in http.get("/api/sessions").json()["items"]] == [world["other"]]
    for path in ("", "/trace", "/program"):
        response = http.get(f"/api/sessions/{world['done']}{path}")
        assert response.status_code == 404 and response.json()["error"] == "not_found"
    response = http.patch(f"/api/sessions/{world['done']}", json={"notes": "mine now"})
    assert response.status_code == 404
    response = http.post(f"/api/sessions/{world['running']}/events", json={"kind": "note"})
    assert response.status_code == 404


def test_the_admin_sees_every_session(world: dict[str, Any]) -> None:
    page = world["admin"].get("/api/sessions").json()
    assert page["total"] == 4


def test_a_patient_reads_only_their_own_therapy_sessions_without_staff_notes(
    world: dict[str, Any], db: Database
) -> None:
    mine = world["patient_a"]
    page = mine.get("/api/sessions").json()
    assert {s["id"] for s in page["items"]} == {world["done"], world["running"]}  # no dry run
    assert all(s["notes"] is None for s in page["items"])
    detail = mine.get(f"/api/sessions/{world['done']}").json()
    assert detail["notes"] is None and detail["proof"] is None
    assert [e["kind"] for e in detail["events"]] == ["pain_report", "ended"]
    assert mine.get(f"/api/sessions/{world['done']}/trace").json()["count"] == 30
    assert mine.get(f"/api/sessions/{world['dry']}").status_code == 404
    assert mine.get(f"/api/sessions/{world['other']}").status_code == 404
    # ... and may change nothing, nor read the staff's working material.
    assert mine.get(f"/api/sessions/{world['done']}/program").status_code == 403
    assert mine.patch(f"/api/sessions/{world['done']}", json={"pain_after": 1}).status_code == 403
    response = mine.post(f"/api/sessions/{world['running']}/events", json={"kind": "pain_report"})
    assert response.status_code == 403
    with db.unit_of_work() as s:
        views = s.scalars(
            select(AuditEvent.target_id).where(AuditEvent.action == "session.viewed")
        ).all()
    assert str(world["done"]) in views


def test_post_session_pain_and_notes(world: dict[str, Any], db: Database) -> None:
    http, alice = world["alice"]
    response = http.patch(f"/api/sessions/{world['running']}", json={"pain_after": 2})
    assert response.status_code == 409  # the pain after the session, once it has ended
    response = http.patch(
        f"/api/sessions/{world['done']}", json={"pain_after": 2, "notes": "tolerated well"}
    )
    assert response.status_code == 200, response.text
    assert response.json()["pain_after"] == 2 and response.json()["notes"] == "tolerated well"
    assert _audited(db, "session.updated", world["done"], alice.id)
    assert (
        http.patch(f"/api/sessions/{world['done']}", json={"pain_after": None}).json()["pain_after"]
        is None
    )
    for body in ({"pain_after": 11}, {"pain_after": "3"}, {"notes": None}, {"mood": "ok"}):
        response = http.patch(f"/api/sessions/{world['done']}", json=body)
        assert response.status_code == 422, body
        assert response.json()["error"] == "validation_failed"


def test_events_need_a_running_session_in_this_server(world: dict[str, Any]) -> None:
    http, _alice = world["alice"]
    # The row says running, but no runner records it (it would be a crash's leftover).
    response = http.post(f"/api/sessions/{world['running']}/events", json={"kind": "note"})
    assert response.status_code == 409 and response.json()["error"] == "session_not_running"
    response = http.post(
        f"/api/sessions/{world['running']}/events", json={"kind": "alarm", "text": "fake"}
    )
    assert response.status_code == 422
    assert http.get("/api/sessions/999999").status_code == 404
    assert http.get("/api/sessions/0").status_code == 422


def test_a_list_page_shows_each_session_as_its_own_record_does(
    db: Database, world: dict[str, Any]
) -> None:
    """A list page reads the routine's name and the proof's motion-ahead bound in the
    database instead of loading those documents: its body is byte for byte the one built
    from the full records, for staff (notes included) and for the patient's own login."""
    alice_http, _ = world["alice"]
    patient_a = world["ids"]["patient_a"]
    for http, staff, expected_ids in (
        (alice_http, True, [world["dry"], world["running"], world["done"]]),
        (world["patient_a"], False, [world["running"], world["done"]]),
    ):
        listed = http.get("/api/sessions", params={"patient_id": patient_a, "limit": 10})
        assert listed.status_code == 200, listed.text
        with db.unit_of_work() as s:
            records = [s.get_one(TherapySession, sid) for sid in expected_ids]
            items = [session_out(record, staff=staff) for record in records]
        assert items[0].routine_name  # the fields read in the database are there
        assert all(item.max_motion_ahead_s for item in items)
        page = SessionPage(items=items, total=len(items), limit=10, offset=0)
        assert listed.content == page.model_dump_json().encode()
