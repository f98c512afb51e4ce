"""The clinic summary PDF through the API, on the session report's records (SQLite and
PostgreSQL): its text (pypdf) names the therapists and machine with their totals, the
completion rate and the prescribed sessions; a therapist's covers their own patients only;
patients may not have it; bad dates are 422; each download is audited."""

from __future__ import annotations

import io
from datetime import UTC, date, datetime, time, timedelta
from typing import Any

import pypdf
from fastapi.testclient import TestClient
from sqlalchemy import select
from test_session_export import (  # the records of the session report's tests
    MONDAY,
    SESSIONS,
    THERAPIST_NAMES,
    Clinic,
    clinic,  # noqa: F401  (a fixture)
)

from opencpm.core.db import Database
from opencpm.domain.audit.models import AuditEvent
from opencpm.domain.reports.clinic_summary import summarise
from opencpm.domain.reports.filters import SessionFilters, resolve_scope
from opencpm.domain.sessions.models import SessionKind, TherapySession
from opencpm.domain.users.models import Role, User

PERIOD = {"from": MONDAY.isoformat(), "to": (MONDAY + timedelta(days=13)).isoformat()}


def summary(client: TestClient, **params: Any) -> Any:
    return client.get("/api/reports/clinic-summary.pdf", params=params)


def pdf_text(response: Any) -> tuple[str, int]:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/pdf"
    assert "attachment" in response.headers["content-disposition"]
    reader = pypdf.PdfReader(io.BytesIO(response.content))
    text = "\n".join(page.extract_text() or "" for page in reader.pages)
    return " ".join(text.split()), len(reader.pages)


def test_the_summary_shows_the_totals_per_therapist_and_machine(clinic: Clinic) -> None:  # noqa: F811
    text, pages = pdf_text(summary(clinic.admin, **PERIOD))
    assert 1 <= pages <= 4
    assert "Clinic summary" in text and PERIOD["from"] in text and PERIOD["to"] in text
    completed = sum(1 for s in SESSIONS if s[2].value == "completed")
    assert f"Therapy sessions {len(SESSIONS)}" in text  # the dry run is left out
    assert "Patients treated 3" in text
    assert f"Completion rate {round(100 * completed / len(SESSIONS))} %" in text
    # Per therapist: T1 ran A's three and C's one (two completed), T2 ran B's two (one).
    assert f"{THERAPIST_NAMES['t1']} 4 2 1 1 0 50 %" in text
    assert f"{THERAPIST_NAMES['t2']} 2 1 0 0 1 50 %" in text
    assert f"Ankle R1 {len(SESSIONS)} {completed} 1 1 1 50 %" in text
    # Three patients, 3 sessions a week each from MONDAY, for the two weeks: 18 prescribed.
    assert "Sessions prescribed 18.0 (6 done)" in text
    assert "Adherence 33 %" in text  # 6 of 18, no patient over their 3 a week


def test_a_therapists_summary_covers_their_own_patients(clinic: Clinic) -> None:  # noqa: F811
    text, _ = pdf_text(summary(clinic.t2, **PERIOD))
    assert "Therapy sessions 2" in text and THERAPIST_NAMES["t1"] not in text
    assert "patients of " + THERAPIST_NAMES["t2"] in text


def test_patients_may_not_have_it_and_bad_dates_are_422(
    clinic: Clinic,  # noqa: F811
    client: TestClient,
) -> None:
    assert summary(clinic.patient).status_code == 403
    assert summary(client).status_code == 401
    for params in ({"from": "2026-02-30"}, {"from": "0.0"}, {"from": "2026-11-10", "to": "2026-11-01"},
                   {"from": "2020-01-01", "to": "2026-01-01"}):  # fmt: skip
        response = summary(clinic.admin, **params)
        assert response.status_code == 422, response.text
        assert response.json()["error"] == "validation_failed"


def test_each_download_is_audited(clinic: Clinic, db: Database) -> None:  # noqa: F811
    pdf_text(summary(clinic.t1, **PERIOD))
    with db.unit_of_work() as s:
        event = s.scalars(select(AuditEvent).where(AuditEvent.action == "export")).one()
    assert event.actor_id == clinic.t1_id
    assert event.detail == {
        "report": "clinic_summary", "format": "pdf", "rows": 4, "complete": True,
        "filters": {"date_from": PERIOD["from"], "date_to": PERIOD["to"]},
    }  # fmt: skip


def test_the_database_counts_weeks_and_seconds_as_python_would(
    clinic: Clinic,  # noqa: F811
    db: Database,
) -> None:
    # A session created late on a Sunday (UTC) belongs to the week before; one that ended a
    # fraction of a millisecond before a whole second keeps its exact duration.
    sunday = clinic.sessions_of["a"][1]
    with db.unit_of_work() as s:
        record = s.get(TherapySession, sunday)
        assert record is not None and record.started_at is not None
        record.created_at = datetime.combine(MONDAY + timedelta(days=6), time(23, 59, 59), UTC)
        record.ended_at = record.started_at + timedelta(seconds=600, microseconds=499_766)
    with db.unit_of_work() as s:
        admin = s.scalars(select(User).where(User.role == Role.ADMIN)).first()
        assert admin is not None
        start, end = MONDAY - timedelta(days=7), MONDAY + timedelta(days=13)
        scope = resolve_scope(s, admin, SessionFilters(date_from=start, date_to=end))
        figures = summarise(s, scope, start, end)
        rows = s.execute(
            select(TherapySession.created_at, TherapySession.started_at, TherapySession.ended_at,
                   TherapySession.therapist_id)
            .where(TherapySession.kind == SessionKind.THERAPY)
        ).all()  # fmt: skip
    seconds: dict[int, float] = {}
    per_week: dict[date, int] = {}
    for created, started, ended, therapist_id in rows:
        seconds[therapist_id] = seconds.get(therapist_id, 0.0) + (ended - started).total_seconds()
        monday = created.date() - timedelta(days=created.weekday())
        per_week[monday] = per_week.get(monday, 0) + 1
    assert {t: round(v.seconds, 6) for t, v in figures.therapists.items()} == {
        t: round(v, 6) for t, v in seconds.items()
    }
    assert {w: t.sessions for w, t in figures.weeks.items() if t.sessions} == per_week
    # Five sessions in the first week (the Sunday one among them), one in the second.
    assert per_week == {MONDAY: 5, MONDAY + timedelta(days=7): 1}
