"""Prescriptions over REST (the rules live in `domain.routines.service`).

- `GET /api/patients/{id}/prescriptions`, `POST /api/patients/{id}/prescriptions`
- `GET /api/prescriptions` (every prescription you may see; `fits=false`: needs attention)
- `GET /api/prescriptions/{id}`, `PATCH /api/prescriptions/{id}` (adds a version)
- `GET /api/prescriptions/{id}/versions`, `POST /api/prescriptions/{id}/end`
Every save proves the routine against the patient's current limits: a violation is 422
`limits_violated` with each violation in the motion library's words. Every listing carries a
fresh `fit` flag; a prescription that no longer fits is not `startable`. Patient logins read
their own, without staff-internal notes, and change nothing (403).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Path, Query, status

from opencpm.core.validation import MAX_DB_INT
from opencpm.domain.audit.service import Actor
from opencpm.domain.routines import service
from opencpm.domain.routines.models import PrescriptionStatus, PrescriptionVersion, RoutineVersion
from opencpm.domain.routines.schemas import (
    FitOut,
    PrescriptionCreate,
    PrescriptionEnd,
    PrescriptionOut,
    PrescriptionPage,
    PrescriptionRevise,
    PrescriptionVersionOut,
    Problem,
    Violation,
)
from opencpm.domain.routines.service import PrescriptionView
from opencpm.domain.users.models import User

from .contract import errors
from .deps import CurrentUser, RequestActor, SessionDep, StaffUser
from .limits import is_staff
from .routing import APIRouter

router = APIRouter(tags=["prescriptions"], responses=errors(409))

PatientId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]
PrescriptionId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]


def terms_out(
    terms: PrescriptionVersion, routine_version: RoutineVersion, routine_name: str, user: User
) -> PrescriptionVersionOut:
    return PrescriptionVersionOut(
        id=terms.id,
        version=terms.version,
        routine_id=routine_version.routine_id,
        routine_version_id=routine_version.id,
        routine_version=routine_version.version,
        routine_name=routine_name,
        machine_kind=terms.machine_kind,
        treated_side=terms.treated_side,
        sessions_per_week=terms.sessions_per_week,
        start_date=terms.start_date,
        end_date=terms.end_date,
        instructions=terms.instructions,
        staff_notes=terms.staff_notes if is_staff(user) else None,
        created_by_id=terms.created_by_id,
        created_at=terms.created_at,
    )


def prescription_out(
    view: PrescriptionView, user: User, *, with_routine: bool = False
) -> PrescriptionOut:
    p = view.prescription
    staff = is_staff(user)
    return PrescriptionOut(
        id=p.id,
        patient_id=p.patient_id,
        status=p.status,
        latest_version=p.latest_version,
        created_by_id=p.created_by_id,
        created_at=p.created_at,
        updated_at=p.updated_at,
        ended_at=p.ended_at,
        end_reason=p.end_reason if staff else None,
        terms=terms_out(view.terms, view.routine_version, view.routine_name, user),
        fit=FitOut(
            ok=p.fit_ok is not False,
            violations=[Violation.model_validate(v) for v in p.fit_violations or []],
            checked_at=p.fit_checked_at,
        ),
        startable=view.startable,
        blocking=[Problem(**b.as_dict()) for b in view.blocking],
        routine=dict(view.routine_version.definition) if with_routine else None,
    )


@dataclass(frozen=True)
class ListFilters:
    """The query of both prescription listings."""

    status: PrescriptionStatus | None = None
    fits: bool | None = None
    limit: int = 50
    offset: int = 0


async def list_filters(
    status: Annotated[PrescriptionStatus | None, Query()] = None,
    fits: Annotated[
        bool | None, Query(description="false: only those that no longer fit the limits")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 50,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> ListFilters:
    # A function, not the class itself as the dependency: FastAPI would call a class in a
    # worker thread, a hop per request for four attribute writes.
    return ListFilters(status=status, fits=fits, limit=limit, offset=offset)


Filters = Annotated[ListFilters, Depends(list_filters)]


def _page(
    db: SessionDep, user: User, actor: Actor, patient_id: int | None, filters: ListFilters
) -> PrescriptionPage:
    views, total = service.list_prescriptions(
        db,
        user,
        patient_id=patient_id,
        status=filters.status,
        fits=filters.fits,
        limit=filters.limit,
        offset=filters.offset,
        actor=actor,
    )
    return PrescriptionPage(
        items=[prescription_out(v, user) for v in views],
        total=total,
        limit=filters.limit,
        offset=filters.offset,
    )


@router.get("/api/patients/{patient_id}/prescriptions", response_model=PrescriptionPage)
def list_patient_prescriptions(
    patient_id: PatientId, filters: Filters, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> PrescriptionPage:
    return _page(db, user, actor, patient_id, filters)


@router.post(
    "/api/patients/{patient_id}/prescriptions",
    response_model=PrescriptionOut,
    status_code=status.HTTP_201_CREATED,
)
def create_prescription(
    patient_id: PatientId,
    body: PrescriptionCreate,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
) -> PrescriptionOut:
    view = service.create_prescription(db, user, patient_id, body, actor=actor)
    return prescription_out(view, user, with_routine=True)


@router.get("/api/prescriptions", response_model=PrescriptionPage)
def list_prescriptions(
    filters: Filters, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> PrescriptionPage:
    """Every prescription you may see (a therapist: their patients'), newest first."""
    return _page(db, user, actor, None, filters)


@router.get("/api/prescriptions/{prescription_id}", response_model=PrescriptionOut)
def get_prescription(
    prescription_id: PrescriptionId, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> PrescriptionOut:
    view = service.view_prescription(db, user, prescription_id, actor=actor)
    return prescription_out(view, user, with_routine=True)


@router.patch("/api/prescriptions/{prescription_id}", response_model=PrescriptionOut)
def revise_prescription(
    prescription_id: PrescriptionId,
    body: PrescriptionRevise,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
) -> PrescriptionOut:
    view = service.revise_prescription(db, user, prescription_id, body, actor=actor)
    return prescription_out(view, user, with_routine=True)


@router.get(
    "/api/prescriptions/{prescription_id}/versions",
    response_model=list[PrescriptionVersionOut],
)
def list_prescription_versions(
    prescription_id: PrescriptionId, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> list[PrescriptionVersionOut]:
    return [
        terms_out(terms, routine_version, name, user)
        for terms, routine_version, name in service.prescription_versions(
            db, user, prescription_id, actor=actor
        )
    ]


@router.post("/api/prescriptions/{prescription_id}/end", response_model=PrescriptionOut)
def end_prescription(
    prescription_id: PrescriptionId,
    body: PrescriptionEnd,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
) -> PrescriptionOut:
    view = service.end_prescription(db, user, prescription_id, body, actor=actor)
    return prescription_out(view, user)
