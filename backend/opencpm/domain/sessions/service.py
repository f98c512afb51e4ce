"""Reading and annotating session records, and who may.

Visibility (one rule, `visible_to`, like patients'): admins see every session; therapists the
sessions of their patients; a patient login its own therapy sessions (not dry runs: nobody was
on the machine), without the staff-internal parts (the notes, the proof, internal events). A
session you may not see does not exist for you (404). Patient logins may change nothing (403).
Every read of a session, its trace or its program and every change is audited.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from hashlib import sha256
from typing import Any

from sqlalchemy import ColumnElement, and_, func, select
from sqlalchemy.orm import Session, defer

from opencpm.core.db import utcnow
from opencpm.core.errors import Conflict, Forbidden, NotFound
from opencpm.domain.audit.service import Actor, record
from opencpm.domain.patients.models import Patient
from opencpm.domain.patients.service import visible_to as patients_visible_to
from opencpm.domain.users.models import Role, User

from .models import (
    EventKind,
    SessionEvent,
    SessionKind,
    SessionStatus,
    SessionTraceChunk,
    TherapySession,
)
from .plan import RunPlan
from .recorder import SessionAction
from .schemas import EventOut, ProgramOut, SessionDetail, SessionOut, SessionUpdate, TraceOut
from .trace import Sample, decode_samples

TARGET = "session"


def visible_to(user: User) -> ColumnElement[bool]:
    """Sessions `user` may read (with a join on the patient): those of the patients they may
    see (`patients.service.visible_to`), and for a patient login only therapy sessions."""
    rule = patients_visible_to(user)
    if user.role is Role.PATIENT:
        return and_(rule, TherapySession.kind == SessionKind.THERAPY)
    return rule


def is_staff(user: User) -> bool:
    return user.role in (Role.ADMIN, Role.THERAPIST)


def require_staff(user: User) -> None:
    if not is_staff(user):
        raise Forbidden("only therapists and administrators change sessions")


@dataclass(frozen=True)
class SessionQuery:
    patient_id: int | None = None
    machine_id: int | None = None
    kind: SessionKind | None = None
    status: SessionStatus | None = None
    limit: int = 20
    offset: int = 0


@dataclass(frozen=True)
class ListedSession:
    """A session of a list page, with the two fields of its routine and proof it shows."""

    session: TherapySession
    routine_name: str
    max_motion_ahead_s: float | None


_ROUTINE_NAME = TherapySession.routine["name"].as_string()
_MAX_MOTION_AHEAD = TherapySession.proof["max_motion_ahead_s"].as_float()


def list_sessions(
    db: Session, user: User, query: SessionQuery, *, actor: Actor
) -> tuple[list[ListedSession], int]:
    """Newest first. A listing shows clinical data (status, pain before and after), so it is
    audited: one `session.listed` row naming the sessions shown (and the patient, when the
    listing is one patient's), like a prescription listing."""
    conditions = [visible_to(user)]
    if query.patient_id is not None:
        conditions.append(TherapySession.patient_id == query.patient_id)
    if query.machine_id is not None:
        conditions.append(TherapySession.machine_id == query.machine_id)
    if query.kind is not None:
        conditions.append(TherapySession.kind == query.kind)
    if query.status is not None:
        conditions.append(TherapySession.status == query.status)
    base = select(TherapySession).join(Patient, Patient.id == TherapySession.patient_id)
    total = db.scalar(
        select(func.count())
        .select_from(TherapySession)
        .join(Patient, Patient.id == TherapySession.patient_id)
        .where(*conditions)
    )
    rows = db.execute(
        base.add_columns(_ROUTINE_NAME, _MAX_MOTION_AHEAD)
        .where(*conditions)
        # A page shows no G-code and, of the routine and the proof, one field each (read by
        # the database): the compressed program and those documents stay there (decoding
        # them was a fifth of the request).
        .options(
            defer(TherapySession.program_gz),
            defer(TherapySession.routine),
            defer(TherapySession.proof),
        )
        .order_by(TherapySession.created_at.desc(), TherapySession.id.desc())
        .limit(query.limit)
        .offset(query.offset)
    ).all()
    record(
        db,
        SessionAction.LISTED,
        actor=actor,
        target_type="patient" if query.patient_id is not None else TARGET,
        target_id=query.patient_id,
        detail={"session_ids": [session.id for session, _, _ in rows]},
    )
    listed = [ListedSession(session, name or "", ahead) for session, name, ahead in rows]
    return listed, int(total or 0)


def get_session(db: Session, user: User, session_id: int) -> TherapySession:
    session = db.scalar(
        select(TherapySession)
        .join(Patient, Patient.id == TherapySession.patient_id)
        .where(TherapySession.id == session_id, visible_to(user))
    )
    if session is None:
        raise NotFound(f"no session with id {session_id}")
    return session


def audit(db: Session, action: str, session: TherapySession, actor: Actor, **detail: Any) -> None:
    record(db, action, actor=actor, target_type=TARGET, target_id=session.id, detail=detail)


def session_out(session: TherapySession, *, staff: bool) -> SessionOut:
    return SessionOut(**_fields(session, staff=staff))


def listed_session_out(listed: ListedSession, *, staff: bool) -> SessionOut:
    """`session_out` for a list page's session, whose routine and proof were not loaded."""
    return SessionOut(
        **_fields(
            listed.session,
            staff=staff,
            routine_name=listed.routine_name,
            max_motion_ahead_s=listed.max_motion_ahead_s,
        )
    )


def _fields(
    session: TherapySession,
    *,
    staff: bool,
    routine_name: str | None = None,
    max_motion_ahead_s: float | None = None,
) -> dict[str, Any]:
    """The fields of a SessionOut. A list page passes the routine's name and the proof's
    motion-ahead bound, read by the database; otherwise they come from the documents."""
    if routine_name is None:
        routine_name = str((session.routine or {}).get("name", ""))
        max_motion_ahead_s = (session.proof or {}).get("max_motion_ahead_s")
    duration = None
    if session.started_at is not None and session.ended_at is not None:
        duration = round(max(0.0, (session.ended_at - session.started_at).total_seconds()), 3)
    return {
        "id": session.id,
        "kind": session.kind,
        "status": session.status,
        "end_reason": session.end_reason,
        "patient_id": session.patient_id,
        "therapist_id": session.therapist_id,
        "machine_id": session.machine_id,
        "prescription_id": session.prescription_id,
        "routine_version_id": session.routine_version_id,
        "routine_name": routine_name,
        "side": session.side,
        "program_sha256": session.program_sha256,
        "program_lines": session.program_lines,
        "max_motion_ahead_s": max_motion_ahead_s,
        "planned_duration_s": session.planned_duration_s,
        "duration_s": duration,
        "pain_before": session.pain_before,
        "pain_after": session.pain_after,
        "notes": session.notes if staff else None,
        "created_at": session.created_at,
        "started_at": session.started_at,
        "ended_at": session.ended_at,
        "progress": session.progress,
        "sample_count": session.sample_count,
    }


def events_of(db: Session, session: TherapySession, *, staff: bool) -> list[SessionEvent]:
    query = select(SessionEvent).where(SessionEvent.session_id == session.id)
    if not staff:
        query = query.where(SessionEvent.internal.is_(False))
    return list(db.scalars(query.order_by(SessionEvent.seq)).all())


def view_session(
    db: Session, user: User, session_id: int, *, actor: Actor, live: bool = False
) -> SessionDetail:
    """The session with its timeline, audited (`session.viewed`)."""
    session = get_session(db, user, session_id)
    staff = is_staff(user)
    audit(db, SessionAction.VIEWED, session, actor)
    return SessionDetail(
        **_fields(session, staff=staff),
        routine=session.routine,
        proof=session.proof if staff else None,
        events=[EventOut.model_validate(e) for e in events_of(db, session, staff=staff)],
        live=live,
    )


def samples_of(db: Session, session_id: int) -> list[Sample]:
    chunks = db.execute(
        select(SessionTraceChunk.data, SessionTraceChunk.samples)
        .where(SessionTraceChunk.session_id == session_id)
        .order_by(SessionTraceChunk.seq)
    ).all()
    samples: list[Sample] = []
    for data, count in chunks:
        samples.extend(decode_samples(data, count))
    return samples


def view_trace(db: Session, user: User, session_id: int, *, actor: Actor) -> TraceOut:
    session = get_session(db, user, session_id)
    samples = samples_of(db, session.id)
    audit(db, SessionAction.TRACE_VIEWED, session, actor, samples=len(samples))
    return TraceOut(
        session_id=session.id,
        count=len(samples),
        t=[s.t_ms / 1000.0 for s in samples],
        x=[s.x for s in samples],
        y=[s.y for s in samples],
        x_deg=[s.x_deg for s in samples],
        y_deg=[s.y_deg for s in samples],
    )


def program_text(session: TherapySession) -> str:
    return zlib.decompress(session.program_gz).decode("utf-8")


def view_program(db: Session, user: User, session_id: int, *, actor: Actor) -> ProgramOut:
    """The G-code that ran (staff only: it is the staff's working material)."""
    require_staff(user)
    session = get_session(db, user, session_id)
    audit(db, SessionAction.PROGRAM_VIEWED, session, actor)
    return ProgramOut(
        session_id=session.id,
        sha256=session.program_sha256,
        lines=session.program_lines,
        gcode=program_text(session),
    )


def update_session(
    db: Session,
    user: User,
    session_id: int,
    data: SessionUpdate,
    *,
    actor: Actor,
    ended: bool = False,
) -> TherapySession:
    """Post-session pain and notes. The pain after a session is asked once it has ended
    (`ended`: the runner knows it ended though the row may not say so yet)."""
    require_staff(user)
    session = get_session(db, user, session_id)
    changes = data.model_dump(exclude_unset=True)
    if "pain_after" in changes and not (session.ended or ended):
        raise Conflict("the session is still running: record the pain after it ends")
    changed = []
    for name, value in changes.items():
        if getattr(session, name) != value:
            setattr(session, name, value)
            changed.append(name)
    if changed:
        db.flush()
        audit(db, SessionAction.UPDATED, session, actor, changed=sorted(changed))
    return session


def has_run(
    db: Session,
    *,
    machine_id: int,
    routine_version_id: int | None = None,
    program_sha256: str | None = None,
    kind: SessionKind | None = None,
    status: SessionStatus | None = SessionStatus.COMPLETED,
) -> bool:
    """Whether a session (default: any kind, completed) ran this routine version and/or this
    exact program on this machine — e.g. "this prescription was never dry-run here"."""
    conditions = [TherapySession.machine_id == machine_id]
    if routine_version_id is not None:
        conditions.append(TherapySession.routine_version_id == routine_version_id)
    if program_sha256 is not None:
        conditions.append(TherapySession.program_sha256 == program_sha256)
    if kind is not None:
        conditions.append(TherapySession.kind == kind)
    if status is not None:
        conditions.append(TherapySession.status == status)
    return db.scalar(select(TherapySession.id).where(*conditions).limit(1)) is not None


def create_session(
    db: Session, plan: RunPlan, *, actor: Actor, pain_before: int | None
) -> TherapySession:
    """The session row of a run about to start (status running), with its audit record.
    Flushed, not committed: the runner commits it before the first byte is streamed."""
    text = plan.gcode.encode("utf-8")
    session = TherapySession(
        kind=plan.kind,
        status=SessionStatus.RUNNING,
        patient_id=plan.patient_id,
        therapist_id=actor.user_id,
        machine_id=plan.machine_id,
        side=plan.side,
        routine=plan.routine.model_dump(mode="json"),
        program_gz=zlib.compress(text, 9),
        program_sha256=sha256(text).hexdigest(),
        program_lines=len(plan.lines),
        proof=plan.proof(),
        planned_duration_s=round(plan.simulation.duration_s, 3),
        pain_before=pain_before,
        prescription_id=plan.prescription_id,
        prescription_version_id=plan.prescription_version_id,
        routine_version_id=plan.routine_version_id,
    )
    db.add(session)
    db.flush()
    audit(
        db,
        SessionAction.CREATED,
        session,
        actor,
        kind=plan.kind.value,
        patient_id=plan.patient_id,
        machine_id=plan.machine_id,
        prescription_id=plan.prescription_id,
        routine_version_id=plan.routine_version_id,
        program_sha256=session.program_sha256,
    )
    return session


def ran_before(db: Session, routine_version_id: int, machine_id: int) -> bool:
    """Pre-flight's question (domain.routines.preflight.RanBefore): has this routine version
    run to its end on this machine, as a dry run or a session?"""
    return has_run(db, machine_id=machine_id, routine_version_id=routine_version_id)


def append_event(
    db: Session,
    session: TherapySession,
    kind: EventKind,
    *,
    actor: Actor,
    text: str = "",
    pain: int | None = None,
    position: tuple[float, float] | None = None,
    detail: dict[str, Any] | None = None,
) -> SessionEvent:
    """An event added to a session that is not being recorded any more (after its end)."""
    seq = db.scalar(select(func.max(SessionEvent.seq)).where(SessionEvent.session_id == session.id))
    now = utcnow()
    event = SessionEvent(
        session_id=session.id,
        seq=(seq or 0) + 1,
        at=now,
        t_s=round((now - session.created_at).total_seconds(), 3),
        kind=kind,
        x=None if position is None else position[0],
        y=None if position is None else position[1],
        pain=pain,
        text=text,
        detail=dict(detail or {}),
        actor_id=actor.user_id,
    )
    db.add(event)
    db.flush()
    return event


def event_of(db: Session, session: TherapySession, seq: int) -> SessionEvent:
    event = db.scalar(
        select(SessionEvent).where(SessionEvent.session_id == session.id, SessionEvent.seq == seq)
    )
    if event is None:
        raise NotFound(f"session {session.id} has no event {seq}")
    return event


def running_on(db: Session, machine_id: int) -> TherapySession | None:
    return db.scalar(
        select(TherapySession).where(
            TherapySession.machine_id == machine_id,
            TherapySession.status == SessionStatus.RUNNING,
        )
    )
