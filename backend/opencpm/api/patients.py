"""Patient records. The ownership rules live in `domain.patients.service`; this router only
maps HTTP to it. Writes need the staff role (403 for patient logins) before any lookup. A
patient login reads its own record without the staff-internal notes (`notes` is null)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Path, Query, status

from opencpm.core.validation import MAX_DB_INT, SingleLineText
from opencpm.domain.patients import service
from opencpm.domain.patients.schemas import PatientCreate, PatientOut, PatientPage, PatientUpdate
from opencpm.domain.users.models import Role, User

from .contract import errors
from .deps import CurrentUser, RequestActor, SessionDep, StaffUser
from .routing import APIRouter

router = APIRouter(prefix="/api/patients", tags=["patients"], responses=errors(409))

PatientId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]
SearchTerm = Annotated[str, SingleLineText(max_length=200)]


def shown_to(user: User, record: Any) -> PatientOut:
    """The record as `user` may read it: staff see everything; the patient's own login sees
    it without the staff-internal notes."""
    out = PatientOut.model_validate(record)
    if user.role is Role.PATIENT:
        out.notes = None
    return out


_OUT_FIELDS = tuple(PatientOut.model_fields)


def listed_to(user: User, row: Any) -> dict[str, Any]:
    """`shown_to` for a row of `service.list_patients` or `service.view_patient`: the row
    holds exactly `PatientOut`'s columns in its order, so it becomes the dict the route
    validates and writes in one pass of pydantic's core (api/routing.py), with no model built
    from attributes first (on a list page, fifty of them were a fifth of the request)."""
    item = dict(zip(_OUT_FIELDS, row, strict=True))
    if user.role is Role.PATIENT:
        item["notes"] = None
    return item


@router.get("", response_model=PatientPage)
def list_patients(
    user: CurrentUser,
    actor: RequestActor,
    db: SessionDep,
    q: Annotated[SearchTerm | None, Query(description="part of the name or diagnosis")] = None,
    include_archived: bool = False,
    therapist_id: Annotated[int | None, Query(ge=1, le=MAX_DB_INT)] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> dict[str, Any]:
    items, total = service.list_patients(
        db,
        user,
        service.PatientQuery(
            search=q,
            include_archived=include_archived,
            therapist_id=therapist_id,
            limit=limit,
            offset=offset,
        ),
        actor=actor,
    )
    return {
        "items": [listed_to(user, row) for row in items],
        "total": total,
        "limit": limit,
        "offset": offset,
    }


@router.post("", response_model=PatientOut, status_code=status.HTTP_201_CREATED)
def create_patient(
    body: PatientCreate, user: StaffUser, actor: RequestActor, db: SessionDep
) -> PatientOut:
    return PatientOut.model_validate(service.create_patient(db, user, body, actor=actor))


@router.get("/{patient_id}", response_model=PatientOut)
def get_patient(
    patient_id: PatientId, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> dict[str, Any]:
    return listed_to(user, service.view_patient(db, user, patient_id, actor=actor))


@router.patch("/{patient_id}", response_model=PatientOut)
def update_patient(
    patient_id: PatientId,
    body: PatientUpdate,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
) -> PatientOut:
    return PatientOut.model_validate(
        service.update_patient(db, user, patient_id, body, actor=actor)
    )


@router.post("/{patient_id}/archive", response_model=PatientOut)
def archive_patient(
    patient_id: PatientId, user: StaffUser, actor: RequestActor, db: SessionDep
) -> PatientOut:
    return PatientOut.model_validate(service.archive_patient(db, user, patient_id, actor=actor))


@router.post("/{patient_id}/restore", response_model=PatientOut)
def restore_patient(
    patient_id: PatientId, user: StaffUser, actor: RequestActor, db: SessionDep
) -> PatientOut:
    return PatientOut.model_validate(service.restore_patient(db, user, patient_id, actor=actor))
