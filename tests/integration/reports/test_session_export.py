"""The session report (CSV and XLSX) through the API, on known records (SQLite and PostgreSQL):
the CSV reads back with the csv module, formulas are neutralised and numbers stay numbers,
de-identified exports name no patient and keep pseudonyms stable, the workbook holds the same
rows, filters narrow the rows, bad filters are 422, each role gets what it may, and every
export is audited with its filters and row count."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from typing import Any

import openpyxl
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import event, func, insert, select, update

from opencpm.cli.demo import insert_run, template_for
from opencpm.core.db import Database
from opencpm.domain.audit.models import AuditEvent
from opencpm.domain.audit.service import Actor
from opencpm.domain.limits import service as limits
from opencpm.domain.limits.schemas import GoniometerMeasurement
from opencpm.domain.machines.models import Machine
from opencpm.domain.machines.schemas import MachineCreate
from opencpm.domain.machines.service import create_machine, profile_of
from opencpm.domain.patients.models import Patient
from opencpm.domain.privacy.models import PatientAnonymisation
from opencpm.domain.reports import session_rows
from opencpm.domain.routines import service as routines
from opencpm.domain.routines.models import PrescriptionVersion
from opencpm.domain.routines.schemas import PrescriptionCreate, RoutineCreate
from opencpm.domain.sessions.models import (
    EventKind,
    SessionEvent,
    SessionKind,
    SessionStatus,
    TherapySession,
)
from opencpm.domain.users.models import User
from opencpm.motion.geometry import MachineKind
from opencpm.motion.movements import Routine

MONDAY = date(2026, 11, 2)
AMPLITUDE_MM = 20.0
CYCLES = 5
# Patient B's name would run as formulas in a spreadsheet if it were not neutralised.
NAMES = {"a": "Ana Núñez", "b": '=HYPERLINK("http://x")', "c": "-Carla"}
THERAPIST_NAMES = {"t1": "Tomás Uno", "t2": "+Teo Dos"}
# (patient, day offset from MONDAY, status, fraction that ran, pain before, after)
SESSIONS = [
    ("a", 0, SessionStatus.COMPLETED, 1.0, 5, 3),
    ("a", 2, SessionStatus.STOPPED, 0.5, 6, 7),
    ("a", 9, SessionStatus.COMPLETED, 1.0, 4, 2),
    ("b", 1, SessionStatus.COMPLETED, 1.0, 3, 3),
    ("b", 3, SessionStatus.INTERRUPTED, 0.3, 4, None),
    ("c", 4, SessionStatus.ABORTED, 0.6, 2, 2),
]


def _at(day: date, hour: int = 10) -> datetime:
    return datetime(day.year, day.month, day.day, hour, tzinfo=UTC)


def stroke(cycles: int = CYCLES) -> dict[str, Any]:
    return {"name": "Dorsiflexion", "movements": [
        {"type": "stroke", "movement": "dorsiflexion", "amplitude": {"mm": AMPLITUDE_MM},
         "feed": 400, "cycles": cycles}]}  # fmt: skip


@dataclass
class Clinic:
    admin: TestClient
    t1: TestClient
    t2: TestClient
    patient: TestClient
    t1_id: int
    t2_id: int
    patients: dict[str, int]
    machine_id: int
    routine_id: int
    session_ids: list[int]
    sessions_of: dict[str, list[int]]
    lever_arm_mm: float


@pytest.fixture
def clinic(
    app: FastAPI,
    db: Database,
    make_user: Callable[..., Any],
    login: Callable[..., TestClient],
    make_patient: Callable[..., int],
) -> Clinic:
    """T1 treats A (right ankle) and C (left ankle), T2 treats B (right ankle); one machine,
    one 5-cycle dorsiflexion routine, the SESSIONS above (and one dry run of A's), two holds
    and a comfort request in A's first session."""
    t1 = make_user("therapist", full_name=THERAPIST_NAMES["t1"])
    t2 = make_user("therapist", full_name=THERAPIST_NAMES["t2"])
    admin, patient_login = make_user("admin"), make_user("patient")
    owners = {"a": t1, "b": t2, "c": t1}
    sides = {"a": "right", "b": "right", "c": "left"}
    patients = {
        key: make_patient(therapist=owners[key], user=patient_login if key == "a" else None,
                          name=NAMES[key], joint="ankle", treated_side=sides[key])
        for key in NAMES
    }  # fmt: skip
    ids: list[int] = []
    sessions_of: dict[str, list[int]] = {key: [] for key in NAMES}
    with db.unit_of_work() as s:
        therapist = s.get(User, t1.id)
        assert therapist is not None
        actor = Actor(user_id=t1.id, username=t1.username)
        machine = create_machine(
            s, MachineCreate(name="Ankle R1", kind=MachineKind.ANKLE,
                             port_url="/dev/ttyOPENCPM-none", enabled=False), actor=actor,
        )  # fmt: skip
        routine, _ = routines.create_routine(
            s, therapist, RoutineCreate(kind="ankle", definition=Routine.model_validate(stroke())),
            actor=actor, at=_at(MONDAY - timedelta(days=7)),
        )  # fmt: skip
        templates = {}
        for key, pid in patients.items():
            owner = s.get(User, owners[key].id)
            assert owner is not None
            limits.record_goniometer(
                s, owner, pid,
                GoniometerMeasurement(movement="dorsiflexion", angle_deg=12.0, pain_score=2,
                                      measured_at=_at(MONDAY - timedelta(days=7), 9)),
                actor=actor,
            )  # fmt: skip
            view = routines.create_prescription(
                s, owner, pid, PrescriptionCreate(routine_id=routine.id, start_date=MONDAY),
                actor=actor, at=_at(MONDAY - timedelta(days=7), 11),
            )  # fmt: skip
            terms = s.get(PrescriptionVersion, view.terms.id)
            record = s.get(Patient, pid)
            assert terms is not None and record is not None
            templates[key] = template_for(s, terms, record, machine, SessionKind.THERAPY)
            if key == "a":
                dry = template_for(s, terms, record, machine, SessionKind.DRY_RUN)
                insert_run(s, dry.run(therapist_id=owner.id, created_at=_at(MONDAY, 8),
                                      status=SessionStatus.COMPLETED))  # fmt: skip
        for key, offset, status, fraction, before, after in SESSIONS:
            run = templates[key].run(
                therapist_id=owners[key].id, created_at=_at(MONDAY + timedelta(days=offset)),
                status=status, fraction=fraction, pain_before=before, pain_after=after,
            )  # fmt: skip
            sid = insert_run(s, run)
            ids.append(sid)
            sessions_of[key].append(sid)
        first = sessions_of["a"][0]
        seq = s.scalar(select(func.max(SessionEvent.seq)).where(SessionEvent.session_id == first))
        s.execute(insert(SessionEvent), [
            {"session_id": first, "seq": (seq or 0) + n, "at": _at(MONDAY, 11), "t_s": 5.0 + n,
             "kind": kind, "detail": {}, "text": ""}
            for n, kind in enumerate((EventKind.HOLD, EventKind.COMFORT_REQUEST, EventKind.HOLD),
                                     start=1)
        ])  # fmt: skip
        stored = s.get(Machine, machine.id)
        assert stored is not None
        lever = profile_of(stored).lever_arm_mm
        machine_id, routine_id = machine.id, routine.id
    return Clinic(
        admin=login(admin), t1=login(t1), t2=login(t2), patient=login(patient_login),
        t1_id=t1.id, t2_id=t2.id, patients=patients, machine_id=machine_id,
        routine_id=routine_id, session_ids=ids, sessions_of=sessions_of, lever_arm_mm=lever,
    )  # fmt: skip


def read_csv(response: Any) -> list[dict[str, str]]:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "text/csv; charset=utf-8"
    assert "attachment" in response.headers["content-disposition"]
    return list(csv.DictReader(io.StringIO(response.content.decode("utf-8-sig"), newline="")))


def export(client: TestClient, fmt: str = "csv", **params: Any) -> Any:
    return client.get(f"/api/reports/sessions.{fmt}", params=params)


def exports_audited(db: Database) -> list[AuditEvent]:
    with db.unit_of_work() as s:
        return list(
            s.scalars(
                select(AuditEvent).where(AuditEvent.action == "export").order_by(AuditEvent.id)
            )
        )


# --- content ------------------------------------------------------------------------------------


def test_the_csv_reads_back_one_row_per_session(clinic: Clinic) -> None:
    rows = read_csv(export(clinic.admin))
    assert [int(r["session_id"]) for r in rows] == clinic.session_ids  # dry run left out
    by_id = {int(r["session_id"]): r for r in rows}

    first = by_id[clinic.sessions_of["a"][0]]
    assert first["patient"] == NAMES["a"] and int(first["patient_id"]) == clinic.patients["a"]
    assert first["therapist"] == THERAPIST_NAMES["t1"] and first["machine"] == "Ankle R1"
    assert first["routine"] == "Dorsiflexion" and first["routine_version"] == "1"
    assert int(first["routine_id"]) == clinic.routine_id
    assert first["end_state"] == "completed" and first["kind"] == "therapy"
    assert (first["prescribed_cycles"], first["completed_cycles"]) == (str(CYCLES), str(CYCLES))
    assert (first["pain_before"], first["pain_after"]) == ("5", "3")
    assert (first["holds"], first["comfort_requests"]) == ("2", "1")
    started = datetime.fromisoformat(first["started_at"])
    ended = datetime.fromisoformat(first["ended_at"])
    assert started.tzinfo is not None and started.date() == MONDAY
    assert float(first["duration_s"]) == pytest.approx((ended - started).total_seconds(), abs=1)
    assert float(first["duration_s"]) == pytest.approx(float(first["planned_duration_s"]), abs=1)
    # The stroke reached its amplitude: atan(20 mm / lever arm), dorsiflexion only.
    reached = math.degrees(math.atan(AMPLITUDE_MM / clinic.lever_arm_mm))
    assert float(first["max_dorsiflexion_deg"]) == pytest.approx(reached, abs=0.05)
    assert float(first["max_plantarflexion_deg"]) == 0.0
    assert first["max_shoulder_flexion_deg"] == ""  # not a movement of this machine

    stopped = by_id[clinic.sessions_of["a"][1]]
    assert stopped["end_state"] == "stopped" and stopped["end_reason"]
    assert float(stopped["duration_s"]) < float(stopped["planned_duration_s"])
    interrupted = by_id[clinic.sessions_of["b"][1]]
    assert interrupted["pain_after"] == "" and interrupted["holds"] == "0"


def test_text_that_a_spreadsheet_would_run_is_neutralised_numbers_stay_numbers(
    clinic: Clinic,
) -> None:
    rows = read_csv(export(clinic.admin))
    names = {r["patient"] for r in rows}
    assert "'" + NAMES["b"] in names and "'" + NAMES["c"] in names and NAMES["a"] in names
    assert not any(r["therapist"].startswith("+") for r in rows)
    assert "'" + THERAPIST_NAMES["t2"] in {r["therapist"] for r in rows}
    for row in rows:  # every numeric cell parses as a number, with no quote in front
        for name in ("session_id", "patient_id", "duration_s", "max_dorsiflexion_deg"):
            float(row[name])


def test_a_deidentified_export_names_no_patient_and_its_pseudonyms_are_stable(
    clinic: Clinic,
) -> None:
    first = export(clinic.admin, deidentified="true")
    assert first.status_code == 200, first.text
    text = first.content.decode("utf-8-sig")
    for name in NAMES.values():
        assert name not in text and name.lstrip("=-") not in text
    rows = list(csv.DictReader(io.StringIO(text, newline="")))
    assert "patient" not in rows[0] and "patient_id" not in rows[0]
    pseudonyms = {int(r["session_id"]): r["patient_pseudonym"] for r in rows}
    a_sessions = clinic.sessions_of["a"]
    assert len({pseudonyms[sid] for sid in a_sessions}) == 1  # one patient, one pseudonym
    assert len(set(pseudonyms.values())) == len(NAMES)
    for pid in clinic.patients.values():
        assert all(str(pid) != p.removeprefix("P-") for p in pseudonyms.values())
    again = read_csv(export(clinic.admin, deidentified="true", patient_id=clinic.patients["a"]))
    assert {r["patient_pseudonym"] for r in again} == {pseudonyms[a_sessions[0]]}


def test_the_workbook_holds_the_same_rows_as_the_csv(clinic: Clinic) -> None:
    rows = read_csv(export(clinic.admin))
    response = export(clinic.admin, "xlsx")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/vnd.openxmlformats")
    sheet = openpyxl.load_workbook(io.BytesIO(response.content), read_only=True).active
    assert sheet is not None
    values = list(sheet.iter_rows(values_only=True))
    assert list(values[0]) == list(rows[0].keys())
    assert len(values) == len(rows) + 1
    width = len(values[0])
    for csv_row, xlsx_row in zip(rows, values[1:], strict=True):
        padded = (*xlsx_row, *(None,) * (width - len(xlsx_row)))  # trailing empty cells
        for (name, text), value in zip(csv_row.items(), padded, strict=True):
            if value is None:
                assert text == "", name
            elif isinstance(value, datetime):
                assert value == datetime.fromisoformat(text).replace(tzinfo=None), name
            elif isinstance(value, int | float):
                assert value == pytest.approx(float(text)), name
            else:
                assert value == text, name


def test_filters_narrow_the_rows(clinic: Clinic) -> None:
    def ids(**params: Any) -> list[int]:
        return [int(r["session_id"]) for r in read_csv(export(clinic.admin, **params))]

    a, b, c = (clinic.sessions_of[k] for k in "abc")
    assert ids(patient_id=clinic.patients["a"]) == a
    assert ids(therapist_id=clinic.t2_id) == b
    assert ids(**{"from": (MONDAY + timedelta(days=2)).isoformat(),
                  "to": (MONDAY + timedelta(days=4)).isoformat()}) == [a[1], b[1], c[0]]  # fmt: skip
    assert ids(status=["completed"]) == [a[0], a[2], b[0]]
    assert ids(status=["stopped", "aborted"]) == [a[1], c[0]]
    assert ids(machine_id=clinic.machine_id, routine_id=clinic.routine_id) == clinic.session_ids
    assert len(ids(include_dry_runs="true")) == len(clinic.session_ids) + 1
    assert ids(**{"from": "2030-01-01"}) == []


@pytest.mark.parametrize(
    "params",
    [
        {"from": "2026-13-01"},
        {"from": "0.0"},  # not read as a Unix time
        {"to": "2026-11-1"},
        {"from": "2026-11-10", "to": "2026-11-01"},
        {"status": "finished"},
        {"patient_id": "abc"},
        {"therapist_id": "0"},
        {"deidentified": "perhaps"},
    ],
)
def test_bad_filters_are_422_with_the_error_model(clinic: Clinic, params: dict[str, str]) -> None:
    for fmt in ("csv", "xlsx"):
        response = export(clinic.admin, fmt, **params)
        assert response.status_code == 422, response.text
        body = response.json()
        assert body["error"] == "validation_failed" and body["detail"]


def test_unknown_ids_are_404(clinic: Clinic) -> None:
    for params in ({"machine_id": 999_999}, {"routine_id": 999_999}, {"patient_id": 999_999}):
        response = export(clinic.admin, **params)
        assert response.status_code == 404, response.text
        assert response.json()["error"] == "not_found"


# --- access and audit ---------------------------------------------------------------------------


def test_a_therapist_exports_their_own_patients_only(clinic: Clinic) -> None:
    own = [int(r["session_id"]) for r in read_csv(export(clinic.t1))]
    assert own == sorted(clinic.sessions_of["a"] + clinic.sessions_of["c"])
    assert [int(r["session_id"]) for r in read_csv(export(clinic.t2))] == clinic.sessions_of["b"]
    for params in ({"patient_id": clinic.patients["b"]}, {"therapist_id": clinic.t2_id},
                   {"patient_id": 999_999}):  # fmt: skip
        for fmt in ("csv", "xlsx"):
            response = export(clinic.t1, fmt, **params)
            assert response.status_code == 403, response.text
            assert response.json()["error"] == "forbidden"


def test_patients_and_strangers_may_not_export(clinic: Clinic, client: TestClient) -> None:
    for fmt in ("csv", "xlsx"):
        assert export(clinic.patient, fmt).status_code == 403
        assert export(client, fmt).status_code == 401


def test_every_export_is_audited_with_its_filters_and_row_count(
    clinic: Clinic, db: Database
) -> None:
    read_csv(export(clinic.t1, status=["completed"], deidentified="true"))
    assert export(clinic.admin, "xlsx", patient_id=clinic.patients["b"]).status_code == 200
    assert export(clinic.t1, patient_id=clinic.patients["b"]).status_code == 403
    csv_event, xlsx_event = exports_audited(db)  # the refused one left none
    assert csv_event.actor_id == clinic.t1_id and csv_event.target_type == "session_report"
    assert csv_event.detail == {
        "report": "sessions", "format": "csv", "rows": 2, "complete": True,
        "filters": {"statuses": ["completed"], "deidentified": True},
    }  # fmt: skip
    assert xlsx_event.detail["format"] == "xlsx" and xlsx_event.detail["rows"] == 2
    assert xlsx_event.detail["filters"] == {"patient_id": clinic.patients["b"]}


def test_a_stream_abandoned_midway_is_audited_as_incomplete(
    clinic: Clinic, db: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    from opencpm.domain.reports import session_rows

    monkeypatch.setattr(session_rows, "PAGE_ROWS", 2)  # three pages of rows
    with clinic.admin.stream("GET", "/api/reports/sessions.csv") as response:
        assert response.status_code == 200
        next(response.iter_raw())  # the header, then the client goes away
    events = exports_audited(db)
    assert len(events) == 1
    assert events[0].detail["complete"] is False
    assert events[0].detail["rows"] < len(clinic.session_ids)


def test_an_anonymised_patient_appears_under_the_anonymisation_pseudonym(
    clinic: Clinic, db: Database
) -> None:
    with db.unit_of_work() as s:
        s.add(PatientAnonymisation(patient_id=clinic.patients["a"], pseudonym="ANON-0001",
                                   reason="the patient asked"))  # fmt: skip
    rows = read_csv(export(clinic.admin, patient_id=clinic.patients["a"]))
    assert {r["patient"] for r in rows} == {"ANON-0001"}
    assert NAMES["a"] not in {r["patient"] for r in read_csv(export(clinic.admin))}


def test_sessions_recorded_before_the_extremes_were_kept_read_them_from_the_trace(
    clinic: Clinic, db: Database
) -> None:
    before = {r["session_id"]: r for r in read_csv(export(clinic.admin))}
    with db.unit_of_work() as s:
        s.execute(update(TherapySession).values(x_deg_min=None, x_deg_max=None, y_deg_min=None,
                                                y_deg_max=None))  # fmt: skip
    after = {r["session_id"]: r for r in read_csv(export(clinic.admin))}
    angles = [c for c in next(iter(after.values())) if c.startswith("max_")]
    assert float(before[str(clinic.sessions_of["a"][0])]["max_dorsiflexion_deg"]) > 0
    for sid, row in after.items():
        for column in angles:
            assert row[column] == before[sid][column], (sid, column)


def test_the_export_reads_a_page_in_one_query_and_never_the_program_or_the_trace(
    clinic: Clinic, db: Database
) -> None:
    statements: list[str] = []

    def watch(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        statements.append(statement)

    def export_statements(**params: Any) -> tuple[int, list[str]]:
        statements.clear()
        event.listen(db.engine, "before_cursor_execute", watch)
        try:
            rows = read_csv(export(clinic.admin, **params))
        finally:
            event.remove(db.engine, "before_cursor_execute", watch)
        return len(rows), list(statements)

    one, few = export_statements(patient_id=clinic.patients["c"])
    every, many = export_statements()
    assert (one, every) == (1, len(clinic.session_ids))
    # Six rows cost no more statements than one: nothing is read per row (counts, names,
    # extremes all come with the page).
    assert len(many) <= len(few) + 1  # (the patient filter's own lookup aside)
    assert sum("session_events" in s for s in many) == 1  # inside the page query
    for statement in many:
        assert "program_gz" not in statement and "session_trace_chunks" not in statement


def test_the_csv_is_the_same_byte_for_byte_whether_the_pages_carry_texts_or_their_keys(
    clinic: Clinic, db: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    # SQLite has no cheap hash: its pages always carry the texts, so there it is the small
    # pages alone that are checked (every session, once).
    keyings = (False, True) if session_rows.keyed_texts(db) else (False,)
    assert len(keyings) == 2 or db.engine.dialect.name == "sqlite"
    # Small pages: the texts read for the first page serve the later ones.
    monkeypatch.setattr(session_rows, "PAGE_ROWS", 2)
    bodies = {}
    for keyed in keyings:
        monkeypatch.setattr(session_rows, "keyed_texts", lambda _db, keyed=keyed: keyed)
        for deidentified in ("false", "true"):
            response = export(clinic.admin, deidentified=deidentified)
            assert len(read_csv(response)) == len(clinic.session_ids)
            bodies[keyed, deidentified] = response.content
    if True in keyings:
        assert bodies[True, "false"] == bodies[False, "false"]
        assert bodies[True, "true"] == bodies[False, "true"]
