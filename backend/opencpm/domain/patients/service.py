"""Patient records and who may touch them.

Visibility (one rule, applied in one place, `visible_to`):
- admin: every patient;
- therapist: the patients assigned to them;
- patient: only the record linked to their own login, read-only.

A record you may not see does not exist for you: 404, exactly as for an unknown id, so ids
cannot be probed. A patient login asking to change anything gets 403 (the role check happens
before the record is looked up). Records are archived, never deleted.

Linking a patient's own login to a record (`user_id`) is an administrator's action. A
therapist who sends `user_id` gets 403 before anything about that login is looked up, so a
therapist cannot learn whether a login exists, has the patient role, or belongs to another
therapist's patient (they used to get 409 "already linked" or 422, and could attach any
unlinked patient login to their own patient).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from sqlalchemy import ColumnElement, Row, Select, bindparam, false, func, or_, select, true
from sqlalchemy.orm import Session

from opencpm.core.db import utcnow
from opencpm.core.errors import Conflict, Forbidden, NotFound, ValidationFailed
from opencpm.domain.audit.service import Actor, AuditAction, record
from opencpm.domain.privacy.models import PatientAnonymisation
from opencpm.domain.users.models import Role, User

from .models import Patient
from .schemas import PatientCreate, PatientOut, PatientUpdate


def visible_to(user: User) -> ColumnElement[bool]:
    if user.role is Role.ADMIN:
        return true()
    if user.role is Role.THERAPIST:
        return Patient.therapist_id == user.id
    if user.role is Role.PATIENT:
        return Patient.user_id == user.id
    return false()


def _visible_to_role(role: Role) -> ColumnElement[bool]:
    """`visible_to` for any user of `role`, the user's id left as the bound parameter
    `user_id`: for statements built once and run with each user's id (`_role_parameters`)."""
    if role is Role.ADMIN:
        return true()
    if role is Role.THERAPIST:
        return _PATIENTS.c.therapist_id == bindparam("user_id")
    if role is Role.PATIENT:
        return _PATIENTS.c.user_id == bindparam("user_id")
    return false()


def _role_parameters(user: User) -> dict[str, Any]:
    return {} if user.role is Role.ADMIN else {"user_id": user.id}


@dataclass(frozen=True)
class PatientQuery:
    search: str | None = None
    include_archived: bool = False
    therapist_id: int | None = None
    limit: int = 20
    offset: int = 0


_PATIENTS = Patient.__table__
_LIST_COLUMNS = [_PATIENTS.c[name] for name in PatientOut.model_fields]


def _build_list_statements(
    role: Role, include_archived: bool, by_therapist: bool, search: str | None
) -> tuple[Select[Any], Select[Any]]:
    """The count and the page of `list_patients` for one shape of query. The user's id, the
    therapist, the limit and the offset are bound parameters; a search term is part of the
    statement (its LIKE pattern is escaped as it is built)."""
    t = _PATIENTS
    conditions = [_visible_to_role(role)]
    if not include_archived:
        conditions.append(t.c.archived_at.is_(None))
    if by_therapist:
        conditions.append(t.c.therapist_id == bindparam("therapist_id"))
    if search is not None:
        conditions.append(
            or_(
                t.c.name.icontains(search, autoescape=True),
                t.c.diagnosis.icontains(search, autoescape=True),
            )
        )
    count = select(func.count()).select_from(t).where(*conditions)
    page = (
        select(*_LIST_COLUMNS)
        .where(*conditions)
        .order_by(func.lower(t.c.name), t.c.id)
        .limit(bindparam("limit"))
        .offset(bindparam("offset"))
    )
    return count, page


@functools.cache
def _list_statements(
    role: Role, include_archived: bool, by_therapist: bool
) -> tuple[Select[Any], Select[Any]]:
    """`_build_list_statements` without a search, built once per shape: building them and
    their cache keys cost more than running them. Searches are built each time."""
    return _build_list_statements(role, include_archived, by_therapist, None)


def list_patients(
    db: Session, user: User, query: PatientQuery, *, actor: Actor
) -> tuple[list[Row[Any]], int]:
    """A page of the patients `user` may see, and how many there are in all. A page shows
    clinical data (names, diagnoses, the staff's notes), so it is audited: one
    `patient.listed` row naming the patients shown, as the session and prescription lists do.

    The page comes back as plain rows of the columns a `PatientOut` shows (read, never
    changed: fifty tracked ORM objects cost more than the query), ordered by name, read in
    index order (models.py: ix_patients_listing*). The statements are Core statements on the
    session's connection, in its transaction."""
    term = query.search.strip() if query.search else None
    shape = (user.role, query.include_archived, query.therapist_id is not None)
    count, page = _build_list_statements(*shape, term) if term else _list_statements(*shape)
    parameters = _role_parameters(user) | {"limit": query.limit, "offset": query.offset}
    if query.therapist_id is not None:
        parameters["therapist_id"] = query.therapist_id
    connection = db.connection()
    total = connection.execute(count, parameters).scalar() or 0
    rows = connection.execute(page, parameters).all()
    record(
        db,
        AuditAction.PATIENT_LISTED,
        actor=actor,
        target_type="patient",
        detail={"patient_ids": [row.id for row in rows]},
    )
    return list(rows), int(total)


def _by_id_as_seen_by_each_role(statement: Select[Any]) -> dict[Role, Select[Any]]:
    """`statement` for one patient id, narrowed by `visible_to` for each role, built once:
    nearly every request reads its patient this way, and building the statement anew each
    time (and its cache key) cost more than running it."""
    by_id = statement.where(Patient.id == bindparam("patient_id"))
    return {role: by_id.where(_visible_to_role(role)) for role in Role}


_PATIENT_AS_SEEN = _by_id_as_seen_by_each_role(select(Patient))
_ROW_AS_SEEN = _by_id_as_seen_by_each_role(select(*_LIST_COLUMNS))


def _as_seen_by(
    statements: dict[Role, Select[Any]], user: User, patient_id: int
) -> tuple[Select[Any] | None, dict[str, int]]:
    """`user`'s statement of `_by_id_as_seen_by_each_role` and its parameters (None: a role
    that sees no patient)."""
    parameters = {"patient_id": patient_id}
    if user.role is not Role.ADMIN:
        parameters["user_id"] = user.id
    return statements.get(user.role), parameters


def get_patient(db: Session, user: User, patient_id: int) -> Patient:
    """The patient if `user` may see it (`visible_to`), else NotFound (no existence leak)."""
    statement, parameters = _as_seen_by(_PATIENT_AS_SEEN, user, patient_id)
    patient: Patient | None = None if statement is None else db.scalar(statement, parameters)
    if patient is None:
        raise NotFound(f"no patient with id {patient_id}")
    return patient


def view_patient(db: Session, user: User, patient_id: int, *, actor: Actor) -> Row[Any]:
    """The patient as `get_patient` finds it (NotFound alike), as a plain row of the columns a
    `PatientOut` shows, like a list page's (read, never changed: no ORM object), with a
    `patient.viewed` audit record."""
    statement, parameters = _as_seen_by(_ROW_AS_SEEN, user, patient_id)
    row = None if statement is None else db.execute(statement, parameters).first()
    if row is None:
        raise NotFound(f"no patient with id {patient_id}")
    record(db, AuditAction.PATIENT_VIEWED, actor=actor, target_type="patient", target_id=row.id)
    return row


def _require_staff(user: User) -> None:
    if user.role not in (Role.ADMIN, Role.THERAPIST):
        raise Forbidden("only therapists and administrators change patient records")


def _check_therapist(db: Session, editor: User, therapist_id: int | None) -> None:
    if editor.role is Role.THERAPIST and therapist_id != editor.id:
        raise Forbidden("a therapist can only assign patients to themselves")
    if therapist_id is None:
        return
    therapist = db.get(User, therapist_id)
    if therapist is None or therapist.role is not Role.THERAPIST or not therapist.is_active:
        raise ValidationFailed.field("therapist_id", "must be the id of an active therapist")


def _require_admin_to_link(editor: User) -> None:
    if editor.role is not Role.ADMIN:
        raise Forbidden(
            "linking a patient's login to a record is an administrator's action; "
            "ask an administrator to link or unlink it"
        )


def _check_login(db: Session, user_id: int | None, patient_id: int | None) -> None:
    """Admins only (see the module): whether the login exists, and where it is linked."""
    if user_id is None:
        return
    login = db.get(User, user_id)
    if login is None or login.role is not Role.PATIENT:
        raise ValidationFailed.field("user_id", "must be the id of a user with the patient role")
    taken = db.scalar(select(Patient.id).where(Patient.user_id == user_id))
    if taken is not None and taken != patient_id:
        raise Conflict("this login is already linked to another patient")


def link_login(db: Session, patient_id: int, user_id: int | None, *, actor: Actor) -> Patient:
    """Link (or with None unlink) a patient login, as the system or an administrator would."""
    patient = db.get(Patient, patient_id)
    if patient is None:
        raise NotFound(f"no patient with id {patient_id}")
    _check_login(db, user_id, patient.id)
    if patient.user_id != user_id:
        patient.user_id = user_id
        db.flush()
        record(
            db,
            AuditAction.PATIENT_UPDATED,
            actor=actor,
            target_type="patient",
            target_id=patient.id,
            detail={"changed": ["user_id"]},
        )
    return patient


def create_patient(db: Session, user: User, data: PatientCreate, *, actor: Actor) -> Patient:
    _require_staff(user)
    therapist_id = data.therapist_id
    if user.role is Role.THERAPIST and therapist_id is None:
        therapist_id = user.id
    _check_therapist(db, user, therapist_id)
    if data.user_id is not None:
        _require_admin_to_link(user)
        _check_login(db, data.user_id, None)
    patient = Patient(
        name=data.name,
        date_of_birth=data.date_of_birth,
        sex=data.sex,
        treated_side=data.treated_side,
        joint=data.joint,
        diagnosis=data.diagnosis,
        notes=data.notes,
        therapist_id=therapist_id,
        user_id=data.user_id,
        created_by_id=actor.user_id,
    )
    db.add(patient)
    db.flush()
    record(
        db,
        AuditAction.PATIENT_CREATED,
        actor=actor,
        target_type="patient",
        target_id=patient.id,
        detail={"therapist_id": therapist_id},
    )
    return patient


# What anonymisation removed (domain/privacy): setting one again would undo it.
IDENTIFYING_FIELDS = frozenset({"name", "date_of_birth", "notes", "user_id"})


def _refuse_reidentifying(db: Session, patient: Patient, changes: dict[str, object]) -> None:
    touched = sorted(IDENTIFYING_FIELDS & changes.keys())
    if not touched:
        return
    anonymised = db.scalar(
        select(PatientAnonymisation.id).where(PatientAnonymisation.patient_id == patient.id)
    )
    if anonymised is not None:
        raise Conflict(
            "the record was anonymised on request; its identifying details "
            f"({', '.join(touched)}) cannot be set again"
        )


def update_patient(
    db: Session, user: User, patient_id: int, data: PatientUpdate, *, actor: Actor
) -> Patient:
    _require_staff(user)
    patient = get_patient(db, user, patient_id)
    if patient.is_archived:
        raise Conflict("the patient is archived; restore the record before editing it")
    changes = data.model_dump(exclude_unset=True)
    _refuse_reidentifying(db, patient, changes)
    if "therapist_id" in changes:
        _check_therapist(db, user, changes["therapist_id"])
    if "user_id" in changes:
        _require_admin_to_link(user)
        _check_login(db, changes["user_id"], patient.id)
    changed = []
    for name, value in changes.items():
        if getattr(patient, name) != value:
            setattr(patient, name, value)
            changed.append(name)
    if changed:
        db.flush()
        record(
            db,
            AuditAction.PATIENT_UPDATED,
            actor=actor,
            target_type="patient",
            target_id=patient.id,
            detail={"changed": sorted(changed)},
        )
    return patient


def archive_patient(db: Session, user: User, patient_id: int, *, actor: Actor) -> Patient:
    _require_staff(user)
    patient = get_patient(db, user, patient_id)
    if not patient.is_archived:
        patient.archived_at = utcnow()
        db.flush()
        record(
            db,
            AuditAction.PATIENT_ARCHIVED,
            actor=actor,
            target_type="patient",
            target_id=patient.id,
        )
    return patient


def restore_patient(db: Session, user: User, patient_id: int, *, actor: Actor) -> Patient:
    _require_staff(user)
    patient = get_patient(db, user, patient_id)
    if patient.is_archived:
        patient.archived_at = None
        db.flush()
        record(
            db,
            AuditAction.PATIENT_RESTORED,
            actor=actor,
            target_type="patient",
            target_id=patient.id,
        )
    return patient
