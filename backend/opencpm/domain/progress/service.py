"""Progress: how a patient's range, adherence, pain and time on the machine evolve, and a
therapist's dashboard of their patients at a glance.

Definitions (what the numbers mean, stated once):
- *Limits over time*: every measurement of the patient's treated side in the period, per
  movement of their joint, with the limit in force when the period began as a baseline.
- *Prescribed sessions* of a week: for each prescription, the sessions per week of the terms
  in force then (the latest version created by the end of that week), pro-rated by the days of
  the week it was active (between its start and end dates, before it ended, up to the end of
  the period), summed over the patient's prescriptions.
- *Done*: therapy sessions (dry runs do not count) that started in the week, whatever their
  end; *completed*: those that ended `completed`. Adherence = sum over the weeks of
  min(done, prescribed) / sum of prescribed: extra sessions in one week do not make up for a
  missed one in another.
- *Completion rate*: completed / ended therapy sessions in the period.
- *Active minutes*: from the first streamed line to the end of the session, holds included.

Access: staff see their patients (admins all); a patient login its own record. Every read is
audited (`progress.viewed`, `progress.dashboard_viewed`). Nothing here writes clinical data.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta

from sqlalchemy import ColumnElement, and_, bindparam, func, select
from sqlalchemy.orm import Session

from opencpm.core.errors import Forbidden, ValidationFailed
from opencpm.domain.audit.service import Actor, record
from opencpm.domain.limits.models import FeedCap, RangeOfMotion
from opencpm.domain.limits.service import joint_movements
from opencpm.domain.patients.models import Patient
from opencpm.domain.patients.service import get_patient, visible_to
from opencpm.domain.routines.models import Prescription, PrescriptionStatus, PrescriptionVersion
from opencpm.domain.sessions.models import SessionKind, SessionStatus, TherapySession
from opencpm.domain.users.models import Role, User
from opencpm.motion.kinematics import anatomical_cap

from .schemas import (
    ActiveMinutes,
    AdherenceSeries,
    Completion,
    DashboardOut,
    DashboardRow,
    FeedCapPoint,
    FeedCapSeries,
    LastSession,
    LimitPoint,
    LimitSeries,
    PainPoint,
    PainSeries,
    PatientProgressOut,
    WeekAdherence,
    WeekMinutes,
)

DEFAULT_WEEKS = 12
MAX_DAYS = 3 * 366  # a period longer than three years is a typo
DASHBOARD_WEEKS = 4


class ProgressAction:
    VIEWED = "progress.viewed"
    DASHBOARD_VIEWED = "progress.dashboard_viewed"


def _monday(day: date) -> date:
    return day - timedelta(days=day.weekday())


def _start_of(day: date) -> datetime:
    return datetime.combine(day, time.min, tzinfo=UTC)


def period(since: date | None, until: date | None, weeks: int = DEFAULT_WEEKS) -> tuple[date, date]:
    """The period asked for: `until` (default today), `since` (default `weeks` weeks before,
    from a Monday). ValidationFailed for an empty or absurdly long one."""
    end = until or datetime.now(UTC).date()
    start = since or _monday(end - timedelta(weeks=weeks) + timedelta(days=7))
    if start > end:
        raise ValidationFailed.field("since", "must not be after until")
    if (end - start).days > MAX_DAYS:
        raise ValidationFailed.field("since", f"the period may span at most {MAX_DAYS} days")
    return start, end


# --- prescribed sessions ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Terms:
    prescription_id: int
    created: date
    start: date
    end: date | None
    sessions_per_week: int


# The statements of a patient's progress, built once: rebuilding them (and their cache keys)
# on every request cost about as much as running them.
_TERMS = (
    select(
        Prescription.id,
        Prescription.patient_id,
        Prescription.ended_at,
        PrescriptionVersion.created_at,
        PrescriptionVersion.start_date,
        PrescriptionVersion.end_date,
        PrescriptionVersion.sessions_per_week,
    )
    .join(PrescriptionVersion, PrescriptionVersion.prescription_id == Prescription.id)
    .where(
        Prescription.patient_id.in_(bindparam("patient_ids", expanding=True)),
        (Prescription.ended_at.is_(None)) | (Prescription.ended_at >= bindparam("from")),
    )
    .order_by(Prescription.id, PrescriptionVersion.version)
)
_MEASUREMENTS = (
    select(RangeOfMotion)
    .where(
        RangeOfMotion.patient_id == bindparam("patient_id"),
        RangeOfMotion.side == bindparam("side"),
        RangeOfMotion.measured_at < bindparam("before"),
    )
    .order_by(RangeOfMotion.measured_at, RangeOfMotion.id)
)
_FEED_CAPS = (
    select(FeedCap)
    .where(
        FeedCap.patient_id == bindparam("patient_id"),
        FeedCap.set_at >= bindparam("from"),
        FeedCap.set_at < bindparam("before"),
    )
    .order_by(FeedCap.set_at, FeedCap.id)
)
_SESSIONS = (
    select(
        TherapySession.id,
        TherapySession.status,
        TherapySession.created_at,
        TherapySession.started_at,
        TherapySession.ended_at,
        TherapySession.pain_before,
        TherapySession.pain_after,
    )
    .where(
        TherapySession.patient_id == bindparam("patient_id"),
        TherapySession.kind == SessionKind.THERAPY,
        TherapySession.created_at >= bindparam("from"),
        TherapySession.created_at < bindparam("before"),
    )
    .order_by(TherapySession.created_at, TherapySession.id)
)


def _terms_by_prescription(
    db: Session, patient_ids: Sequence[int], period_start: date
) -> dict[int, tuple[int, date | None, list[_Terms]]]:
    """prescription id -> (patient id, the day it ended or None, its versions oldest first),
    for the prescriptions of these patients that were not over before the period."""
    rows = db.execute(
        _TERMS, {"patient_ids": list(patient_ids), "from": _start_of(period_start)}
    ).all()
    found: dict[int, tuple[int, date | None, list[_Terms]]] = {}
    for pid, patient_id, ended_at, created, start, end, per_week in rows:
        entry = found.setdefault(pid, (patient_id, ended_at.date() if ended_at else None, []))
        entry[2].append(_Terms(pid, created.date(), start, end, per_week))
    return found


def _prescribed(versions: list[_Terms], ended: date | None, week: date, period_end: date) -> float:
    """Sessions this prescription asked for in the week starting on `week`."""
    last_day = min(week + timedelta(days=6), period_end)
    if last_day < week:
        return 0.0
    in_force = [t for t in versions if t.created <= last_day]
    if not in_force:
        return 0.0
    terms = in_force[-1]
    first = max(week, terms.start, in_force[0].created)
    last = min(last_day, terms.end or last_day, ended or last_day)
    days = (last - first).days + 1
    return terms.sessions_per_week * max(0, days) / 7.0


def _weeks(start: date, end: date) -> list[date]:
    weeks, week = [], _monday(start)
    while week <= end:
        weeks.append(week)
        week += timedelta(weeks=1)
    return weeks


# --- a patient's progress ---------------------------------------------------------------------


def _therapy(patient_ids: Iterable[int]) -> list[ColumnElement[bool]]:
    return [
        TherapySession.patient_id.in_(list(patient_ids)),
        TherapySession.kind == SessionKind.THERAPY,
    ]


def patient_progress(
    db: Session,
    user: User,
    patient_id: int,
    *,
    since: date | None = None,
    until: date | None = None,
    actor: Actor,
) -> PatientProgressOut:
    patient = get_patient(db, user, patient_id)
    start, end = period(since, until)
    lo, hi = _start_of(start), _start_of(end + timedelta(days=1))
    side = patient.treated_side

    measurements = db.scalars(
        _MEASUREMENTS, {"patient_id": patient.id, "side": side, "before": hi}
    ).all()
    baseline: dict[str, LimitPoint] = {}
    points: dict[str, list[LimitPoint]] = defaultdict(list)
    for m in measurements:
        point = LimitPoint(
            t=m.measured_at, value=m.angle_deg, method=m.method.value, pain_score=m.pain_score
        )
        if m.measured_at < lo:
            baseline[m.movement.value] = point
        else:
            points[m.movement.value].append(point)
    limits = [
        LimitSeries(
            movement=movement,
            anatomical_max_deg=anatomical_cap(movement),
            baseline=baseline.get(movement.value),
            points=points.get(movement.value, []),
        )
        for movement in joint_movements(patient.joint)
    ]
    window = {"patient_id": patient.id, "from": lo, "before": hi}
    caps = db.scalars(_FEED_CAPS, window).all()
    sessions = db.execute(_SESSIONS, window).all()
    weeks = _weeks(start, end)
    terms = _terms_by_prescription(db, [patient.id], start)
    done: dict[date, int] = defaultdict(int)
    completed: dict[date, int] = defaultdict(int)
    minutes: dict[date, float] = defaultdict(float)
    ends: dict[SessionStatus, int] = defaultdict(int)
    pain = []
    for sid, status, created, started, ended, before, after in sessions:
        week = _monday(created.date())
        if started is not None:
            done[week] += 1
            if ended is not None:
                minutes[week] += (ended - started).total_seconds() / 60.0
        if status is SessionStatus.COMPLETED:
            completed[week] += 1
        if status is not SessionStatus.RUNNING:
            ends[status] += 1
        if before is not None or after is not None:
            pain.append(PainPoint(t=started or created, session_id=sid, before=before, after=after))
    adherence_weeks = [
        WeekAdherence(
            week_start=week,
            prescribed=round(sum(_prescribed(v, e, week, end) for _, e, v in terms.values()), 1),
            done=done[week],
            completed=completed[week],
        )
        for week in weeks
    ]
    ended_count = sum(ends.values())
    record(
        db,
        ProgressAction.VIEWED,
        actor=actor,
        target_type="patient",
        target_id=patient.id,
        detail={"since": start.isoformat(), "until": end.isoformat()},
    )
    return PatientProgressOut(
        patient_id=patient.id,
        side=side,
        joint=patient.joint,
        period_start=start,
        period_end=end,
        limits=limits,
        feed_cap=FeedCapSeries(
            points=[FeedCapPoint(t=c.set_at, value=c.max_feed_mm_min) for c in caps]
        ),
        adherence=AdherenceSeries(weeks=adherence_weeks, rate=_adherence(adherence_weeks)),
        completion=Completion(
            ended=ended_count,
            completed=ends[SessionStatus.COMPLETED],
            stopped=ends[SessionStatus.STOPPED],
            aborted=ends[SessionStatus.ABORTED],
            interrupted=ends[SessionStatus.INTERRUPTED],
            rate=round(ends[SessionStatus.COMPLETED] / ended_count, 3) if ended_count else None,
        ),
        pain=PainSeries(points=pain),
        active_minutes=ActiveMinutes(
            weeks=[WeekMinutes(week_start=w, minutes=round(minutes[w], 1)) for w in weeks],
            total=round(sum(minutes.values()), 1),
        ),
    )


def _adherence(weeks: Sequence[WeekAdherence]) -> float | None:
    prescribed = sum(w.prescribed for w in weeks)
    if prescribed <= 0:
        return None
    return round(sum(min(w.done, w.prescribed) for w in weeks) / prescribed, 3)


# --- a therapist's dashboard ------------------------------------------------------------------


def dashboard(
    db: Session,
    user: User,
    *,
    therapist_id: int | None = None,
    until: date | None = None,
    weeks: int = DASHBOARD_WEEKS,
    actor: Actor,
) -> DashboardOut:
    """Every active patient of the therapist (an admin: of `therapist_id`, or all): adherence
    over the last `weeks` weeks, the last session, whether a prescription needs changing."""
    if user.role is Role.PATIENT:
        raise Forbidden("the dashboard is for therapists and administrators")
    if user.role is Role.THERAPIST:
        if therapist_id not in (None, user.id):
            raise Forbidden("a therapist sees their own dashboard")
        therapist_id = user.id
    start, end = period(None, until, weeks)
    conditions = [visible_to(user), Patient.archived_at.is_(None)]
    if therapist_id is not None:
        conditions.append(Patient.therapist_id == therapist_id)
    patients = db.execute(
        select(Patient.id, Patient.name, Patient.joint)
        .where(*conditions)
        .order_by(func.lower(Patient.name), Patient.id)
    ).all()
    ids = [p.id for p in patients]
    lo, hi = _start_of(start), _start_of(end + timedelta(days=1))

    done = dict(
        db.execute(
            select(TherapySession.patient_id, func.count())
            .where(
                *_therapy(ids),
                TherapySession.started_at.is_not(None),
                TherapySession.created_at >= lo,
                TherapySession.created_at < hi,
            )
            .group_by(TherapySession.patient_id)
        ).all()
    )
    latest = (
        select(TherapySession.patient_id, func.max(TherapySession.created_at).label("at"))
        .where(*_therapy(ids))
        .group_by(TherapySession.patient_id)
        .subquery()
    )
    last: dict[int, LastSession] = {}
    for sid, pid, at, status, pain_after in db.execute(
        select(
            TherapySession.id,
            TherapySession.patient_id,
            TherapySession.created_at,
            TherapySession.status,
            TherapySession.pain_after,
        ).join(
            latest,
            and_(
                latest.c.patient_id == TherapySession.patient_id,
                latest.c.at == TherapySession.created_at,
            ),
        )
    ).all():
        last[pid] = LastSession(session_id=sid, at=at, status=status.value, pain_after=pain_after)

    active: dict[int, int] = defaultdict(int)
    attention: set[int] = set()
    for pid, fit_ok in db.execute(
        select(Prescription.patient_id, Prescription.fit_ok).where(
            Prescription.patient_id.in_(ids), Prescription.status == PrescriptionStatus.ACTIVE
        )
    ).all():
        active[pid] += 1
        if fit_ok is False:
            attention.add(pid)
    prescribed: dict[int, float] = defaultdict(float)
    for patient_id, ended, versions in _terms_by_prescription(db, ids, start).values():
        prescribed[patient_id] += sum(
            _prescribed(versions, ended, w, end) for w in _weeks(start, end)
        )

    rows = []
    for pid, name, joint in patients:
        asked = round(prescribed[pid], 1)
        count = int(done.get(pid, 0))
        rows.append(
            DashboardRow(
                patient_id=pid,
                name=name,
                joint=joint,
                active_prescriptions=active[pid],
                needs_attention=pid in attention,
                prescribed=asked,
                done=count,
                adherence=round(min(count, asked) / asked, 3) if asked > 0 else None,
                last_session=last.get(pid),
            )
        )
    record(
        db,
        ProgressAction.DASHBOARD_VIEWED,
        actor=actor,
        target_type="user",
        target_id=therapist_id,
        detail={"patients": len(rows), "weeks": weeks},
    )
    return DashboardOut(
        therapist_id=therapist_id, period_start=start, period_end=end, weeks=weeks, patients=rows
    )
