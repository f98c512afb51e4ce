"""The clinic summary (PDF) for a period: how much therapy was done, by whom, on which machine,
and how it matched what was prescribed.

`build_clinic_summary(db, scope, since, until)` → (PDF bytes, sessions counted): no access check,
for the endpoint and the benchmark; `clinic_summary_pdf(db, user, ...)` checks access (the
session report's rule, `filters.resolve_scope`: admins the whole clinic, therapists their own
patients) and audits the download.

What it shows:
- the period's figures: therapy sessions, patients treated, time on the machines, the end
  states, the completion rate and the adherence;
- per therapist (who ran the sessions) and per machine: sessions, completed, stopped, aborted,
  interrupted, completion rate, hours;
- week by week: sessions prescribed, done and completed (a chart and a table).

Definitions (the same as the progress view, `domain.progress.service`, whose functions compute
the prescribed sessions): therapy sessions only (dry runs left out), counted in the week and
period of the day their record was created (UTC). *Done*: sessions that streamed their first
line; *completion rate*: completed / ended; *adherence*: min(done, prescribed) per patient and
week, summed over the patients and weeks, divided by the sessions prescribed (one patient's
extra sessions make up neither for another week nor for another patient); *hours*: first line
streamed to the end, holds included.

The database does the counting: one GROUP BY gives the sessions, the sessions done and their
seconds per therapist, machine, patient, week and end state, folded here into the therapist,
machine, week and period tallies and the sessions done per patient and week (for the
adherence): a clinic's year is one grouped query of some thousands of rows, not a pass over
every session in Python.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, time, timedelta
from typing import Any

from sqlalchemy import Date, Float, cast, func, select
from sqlalchemy.orm import Session

from opencpm.domain.audit.service import Actor
from opencpm.domain.machines.models import Machine
from opencpm.domain.patients.models import Patient
from opencpm.domain.progress.service import _monday, _prescribed, _terms_by_prescription, period
from opencpm.domain.sessions.models import SessionStatus, TherapySession
from opencpm.domain.users.models import Role, User

from . import charts
from .filters import Scope, SessionFilters, record_export, resolve_scope
from .pdf_kit import DEFAULT_CLINIC, ReportDocument

TITLE = "Clinic summary"
MEDIA_TYPE = "application/pdf"
REPORT = "clinic_summary"
ENDED = (
    SessionStatus.COMPLETED,
    SessionStatus.STOPPED,
    SessionStatus.ABORTED,
    SessionStatus.INTERRUPTED,
)


@dataclass
class Tally:
    """Sessions of one therapist, machine or week."""

    sessions: int = 0
    done: int = 0
    by_status: dict[SessionStatus, int] = field(default_factory=lambda: defaultdict(int))
    seconds: float = 0.0
    patients: set[int] = field(default_factory=set)  # kept for the period's total only

    def add_group(self, status: SessionStatus, sessions: int, done: int, seconds: float) -> None:
        """`sessions` sessions that ended in `status`, `done` of them streamed, for `seconds`."""
        self.sessions += sessions
        self.by_status[status] += sessions
        self.done += done
        self.seconds += seconds

    @property
    def ended(self) -> int:
        return sum(self.by_status[s] for s in ENDED)

    @property
    def completion(self) -> float | None:
        return self.by_status[SessionStatus.COMPLETED] / self.ended if self.ended else None


@dataclass
class Summary:
    start: date
    end: date
    total: Tally
    therapists: dict[int, Tally]
    machines: dict[int, Tally]
    weeks: dict[date, Tally]
    prescribed: dict[date, float]
    adherence: float | None


def _start_of(day: date) -> datetime:
    return datetime.combine(day, time.min, tzinfo=UTC)


def _weeks(start: date, end: date) -> list[date]:
    weeks, week = [], _monday(start)
    while week <= end:
        weeks.append(week)
        week += timedelta(weeks=1)
    return weeks


def _week_of_creation(db: Session) -> Any:
    """The Monday (UTC) of the week a session's record was created, in SQL."""
    created = TherapySession.created_at
    if db.get_bind().dialect.name == "postgresql":
        return cast(func.date_trunc("week", func.timezone("UTC", created)), Date)
    # SQLite keeps UTC text: six days back, then forward to a Monday (the same day if it is).
    return func.date(created, "-6 days", "weekday 1")


def _streamed_seconds(db: Session) -> Any:
    """First line streamed -> end, in seconds (NULL unless both are known), in SQL."""
    s = TherapySession
    if db.get_bind().dialect.name == "postgresql":
        return cast(func.extract("epoch", s.ended_at - s.started_at), Float)

    # SQLite keeps 'YYYY-MM-DD HH:MM:SS.ffffff': the whole seconds by strftime, then the
    # microseconds (its date functions work in milliseconds: julianday would round each
    # difference, and strftime rounds :26.9997 up to :27 when given the fraction).
    def whole(column: Any) -> Any:
        return func.strftime("%s", func.substr(column, 1, 19))

    def fraction(column: Any) -> Any:
        return cast(func.substr(column, 20), Float)

    return whole(s.ended_at) - whole(s.started_at) + (fraction(s.ended_at) - fraction(s.started_at))


def _as_date(value: Any) -> date:
    return value if isinstance(value, date) else date.fromisoformat(str(value)[:10])


def summarise(db: Session, scope: Scope, start: date, end: date) -> Summary:
    """The figures of the period for the sessions in `scope` (see the module docstring)."""
    s = TherapySession
    total = Tally()
    therapists: dict[int, Tally] = defaultdict(Tally)
    machines: dict[int, Tally] = defaultdict(Tally)
    weeks: dict[date, Tally] = defaultdict(Tally)
    done: dict[tuple[int, date], int] = defaultdict(int)  # (patient, week) -> sessions done
    week = _week_of_creation(db).label("week")
    groups = db.execute(
        select(
            s.therapist_id, s.machine_id, s.patient_id, week, s.status, func.count(),
            func.count(s.started_at), func.coalesce(func.sum(_streamed_seconds(db)), 0.0),
        )
        .join(Patient, Patient.id == s.patient_id)
        .where(*scope.conditions)
        .group_by(s.therapist_id, s.machine_id, s.patient_id, week, s.status)
    )  # fmt: skip
    for therapist_id, machine_id, patient_id, monday, status, sessions, streamed, seconds in groups:
        monday = _as_date(monday)
        for tally in (total, therapists[therapist_id], machines[machine_id], weeks[monday]):
            tally.add_group(status, int(sessions), int(streamed), float(seconds))
        total.patients.add(patient_id)
        done[(patient_id, monday)] += int(streamed)

    patient_ids = list(db.scalars(select(Patient.id).where(*scope.patients)))
    week_list = _weeks(start, end)
    prescribed: dict[date, float] = defaultdict(float)
    asked = kept = 0.0
    for patient_id, ended_on, versions in _terms_by_prescription(db, patient_ids, start).values():
        for week in week_list:
            share = _prescribed(versions, ended_on, week, end)
            if share > 0:
                prescribed[week] += share
                asked += share
                kept += min(done.get((patient_id, week), 0), share)
    return Summary(
        start=start, end=end, total=total, therapists=dict(therapists), machines=dict(machines),
        weeks={w: weeks.get(w, Tally()) for w in week_list},
        prescribed={w: round(prescribed[w], 1) for w in week_list},
        adherence=round(kept / asked, 3) if asked > 0 else None,
    )  # fmt: skip


# --- the document -----------------------------------------------------------------------------


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{value * 100:.0f} %"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f}"


def _tally_row(name: str, tally: Tally) -> list[Any]:
    s = tally.by_status
    return [
        name, tally.sessions, s[SessionStatus.COMPLETED], s[SessionStatus.STOPPED],
        s[SessionStatus.ABORTED], s[SessionStatus.INTERRUPTED], _percent(tally.completion),
        _hours(tally.seconds),
    ]  # fmt: skip


TALLY_HEADINGS = ["", "Sessions", "Completed", "Stopped", "Aborted", "Interrupted",
                  "Completion", "Hours"]  # fmt: skip
TALLY_WIDTHS = [26, 12, 14, 11, 11, 15, 14, 9]
TALLY_ALIGN = ["L", "R", "R", "R", "R", "R", "R", "R"]


def _names(db: Session, model: Any, ids: Iterable[int]) -> dict[int, str]:
    ids = list(ids)
    if not ids:
        return {}
    if model is User:
        rows = db.execute(select(User.id, User.full_name, User.username).where(User.id.in_(ids)))
        return {uid: full or username for uid, full, username in rows}
    return dict(db.execute(select(Machine.id, Machine.name).where(Machine.id.in_(ids))).all())


def render(db: Session, summary: Summary, *, scope_note: str, clinic: str) -> bytes:
    doc = ReportDocument(
        title=TITLE,
        subtitle=f"{summary.start.isoformat()} – {summary.end.isoformat()} · {scope_note}",
        clinic=clinic,
    )
    doc.add_page()
    doc.title_block()
    total = summary.total
    s = total.by_status
    done = sum(t.done for t in summary.weeks.values())
    doc.heading("The period")
    doc.key_values([
        ("Therapy sessions", str(total.sessions)),
        ("Patients treated", str(len(total.patients))),
        ("Time on the machines", f"{_hours(total.seconds)} h"),
        ("End states", f"{s[SessionStatus.COMPLETED]} completed, {s[SessionStatus.STOPPED]} "
                       f"stopped, {s[SessionStatus.ABORTED]} aborted, "
                       f"{s[SessionStatus.INTERRUPTED]} interrupted"),
        ("Completion rate", _percent(total.completion)),
        ("Sessions prescribed", f"{sum(summary.prescribed.values()):.1f} ({done} done)"),
        ("Adherence", _percent(summary.adherence)),
    ], key_width=55)  # fmt: skip

    weeks = list(summary.weeks)
    doc.heading("Week by week")
    doc.figure(
        charts.weekly_bars(
            weeks,
            [("done", [summary.weeks[w].done for w in weeks]),
             ("completed", [summary.weeks[w].by_status[SessionStatus.COMPLETED] for w in weeks])],
            title="Sessions per week", ylabel="sessions",
            line=("prescribed", [summary.prescribed[w] for w in weeks]),
        )
    )  # fmt: skip

    therapist_names = _names(db, User, summary.therapists)
    doc.heading("Per therapist")
    doc.data_table(
        ["Therapist", *TALLY_HEADINGS[1:]],
        [_tally_row(therapist_names.get(t, f"#{t}"), tally)
         for t, tally in sorted(summary.therapists.items(),
                                key=lambda item: therapist_names.get(item[0], "").lower())],
        widths=TALLY_WIDTHS, align=TALLY_ALIGN, empty="no sessions in this period",
    )  # fmt: skip
    machine_names = _names(db, Machine, summary.machines)
    doc.heading("Per machine")
    doc.data_table(
        ["Machine", *TALLY_HEADINGS[1:]],
        [_tally_row(machine_names.get(m, f"#{m}"), tally)
         for m, tally in sorted(summary.machines.items(),
                                key=lambda item: machine_names.get(item[0], "").lower())],
        widths=TALLY_WIDTHS, align=TALLY_ALIGN, empty="no sessions in this period",
    )  # fmt: skip
    doc.heading("Adherence per week")
    doc.data_table(
        ["Week of", "Prescribed", "Done", "Completed", "Completion"],
        [[w.isoformat(), f"{summary.prescribed[w]:.1f}", summary.weeks[w].done,
          summary.weeks[w].by_status[SessionStatus.COMPLETED],
          _percent(summary.weeks[w].completion)] for w in weeks],
        widths=[30, 20, 20, 20, 20], align=["L", "R", "R", "R", "R"],
    )  # fmt: skip
    doc.paragraph(
        "Therapy sessions only (dry runs are left out), counted on the day their record was "
        "created (UTC). Done: the first line was streamed. Completion rate: completed / ended. "
        "Adherence: per patient and week, min(done, prescribed) / prescribed, summed over the "
        "period. Hours: from the first line streamed to the end, holds included.",
        size=8,
        muted=True,
    )
    return doc.finish()


def build_clinic_summary(
    db: Session, scope: Scope, since: date, until: date, *, scope_note: str = "whole clinic",
    clinic: str = DEFAULT_CLINIC,
) -> tuple[bytes, int]:  # fmt: skip
    """The PDF and how many sessions it counts (no access check, no audit)."""
    summary = summarise(db, scope, since, until)
    return render(db, summary, scope_note=scope_note, clinic=clinic), summary.total.sessions


def clinic_summary_pdf(
    db: Session, user: User, *, since: date | None, until: date | None, actor: Actor,
    clinic: str = DEFAULT_CLINIC,
) -> bytes:  # fmt: skip
    """The summary `user` may read for the period (default: the last 12 weeks), audited."""
    start, end = period(since, until)
    filters = SessionFilters(date_from=start, date_to=end)
    scope = resolve_scope(db, user, filters)
    note = (
        "whole clinic"
        if user.role is Role.ADMIN
        else f"patients of {user.full_name or user.username}"
    )
    pdf, sessions = build_clinic_summary(db, scope, start, end, scope_note=note, clinic=clinic)
    record_export(db, actor, report=REPORT, export_format="pdf", filters=filters, rows=sessions)
    return pdf
