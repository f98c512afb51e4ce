"""Pain-free limits and seats over REST. The rules live in `domain.limits.service`.

- `GET /api/patients/{id}/limits`: the current limit of every movement of the patient's joint
  and the speed cap (patient logins: their own, without staff-internal notes).
- `GET /api/patients/{id}/limits/history`: the measurements, newest first.
- `POST /api/patients/{id}/limits`: a goniometer reading (staff).
- `POST /api/patients/{id}/limits/mark`: the machine's current position, read by the server
  from a fresh status report, becomes the limit of a movement (staff controlling the machine).
- `PUT /api/patients/{id}/feed-cap`: the patient's speed cap (staff).
- `GET|PUT|DELETE /api/machines/{id}/patient`: who is seated on a machine; seating sets the
  machine's side and jog box (`MachineManager.set_patient_context`).

`lifespan` puts the seat registry (`domain.limits.seating.Seating`) on `app.state.seating`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import Depends, FastAPI, Path, Query, status
from fastapi.requests import HTTPConnection

from opencpm.core.errors import Conflict, ServiceUnavailable
from opencpm.core.validation import MAX_DB_INT
from opencpm.domain.limits import service
from opencpm.domain.limits.models import RangeOfMotion
from opencpm.domain.limits.schemas import (
    CurrentLimitsOut,
    FeedCapOut,
    FeedCapSet,
    GoniometerMeasurement,
    JogMark,
    MeasurementOut,
    MeasurementPage,
    MovementLimit,
    SeatOut,
    SeatRequest,
)
from opencpm.domain.limits.seating import Seat, Seating
from opencpm.domain.machines.service import PortPolicy, get_machine
from opencpm.domain.users.models import Role, User
from opencpm.motion.geometry import Movement, Side
from opencpm.motion.kinematics import anatomical_cap

from .contract import errors
from .deps import CurrentAuth, CurrentUser, RequestActor, SessionDep, StaffUser
from .machines import ManagerDep, _managed, device_errors, get_port_policy
from .routing import APIRouter

router = APIRouter(tags=["limits"], responses=errors(409, 503))

PatientId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]
MachineId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    app.state.seating = Seating()
    yield


async def get_seating(connection: HTTPConnection) -> Seating:
    seating = getattr(connection.app.state, "seating", None)
    if seating is None:
        raise ServiceUnavailable("the seat registry is not running")
    return seating  # type: ignore[no-any-return]  # app.state is untyped (Starlette)


SeatingDep = Annotated[Seating, Depends(get_seating)]


def is_staff(user: User) -> bool:
    """Staff read the internal notes; a patient login does not."""
    return user.role is not Role.PATIENT


def measurement_out(row: RangeOfMotion, user: User) -> MeasurementOut:
    return MeasurementOut.of(row, staff=is_staff(user))


def _seat_out(seat: Seat) -> SeatOut:
    return SeatOut.model_validate(seat.as_dict())


# --- limits -----------------------------------------------------------------------------------


@router.get("/api/patients/{patient_id}/limits", response_model=CurrentLimitsOut)
def current_limits(
    patient_id: PatientId,
    user: CurrentUser,
    actor: RequestActor,
    db: SessionDep,
    side: Side | None = None,
) -> CurrentLimitsOut:
    patient, limits = service.view_current_limits(db, user, patient_id, side, actor=actor)
    movements = [
        MovementLimit(
            movement=movement,
            anatomical_max_deg=anatomical_cap(movement),
            current=(
                measurement_out(limits.latest[movement], user)
                if movement in limits.latest
                else None
            ),
        )
        for movement in service.joint_movements(patient.joint)
    ]
    return CurrentLimitsOut(
        patient_id=patient.id,
        side=limits.side,
        movements=movements,
        feed_cap=(
            FeedCapOut.of(limits.feed_cap, staff=is_staff(user)) if limits.feed_cap else None
        ),
    )


@router.get("/api/patients/{patient_id}/limits/history", response_model=MeasurementPage)
def limit_history(
    patient_id: PatientId,
    user: CurrentUser,
    actor: RequestActor,
    db: SessionDep,
    movement: Movement | None = None,
    side: Side | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> MeasurementPage:
    rows, total = service.list_measurements(
        db, user, patient_id, movement=movement, side=side, limit=limit, offset=offset, actor=actor
    )
    return MeasurementPage(
        items=[measurement_out(r, user) for r in rows], total=total, limit=limit, offset=offset
    )


@router.post(
    "/api/patients/{patient_id}/limits",
    response_model=MeasurementOut,
    status_code=status.HTTP_201_CREATED,
)
def record_goniometer(
    patient_id: PatientId,
    body: GoniometerMeasurement,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    seating: SeatingDep,
    manager: ManagerDep,
) -> MeasurementOut:
    row = service.record_goniometer(
        db, user, patient_id, body, actor=actor, seating=seating, device=manager
    )
    return measurement_out(row, user)


@router.post(
    "/api/patients/{patient_id}/limits/mark",
    response_model=MeasurementOut,
    status_code=status.HTTP_201_CREATED,
)
def mark_limit_from_jog(
    patient_id: PatientId,
    body: JogMark,
    user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    seating: SeatingDep,
    manager: ManagerDep,
) -> MeasurementOut:
    """The machine's position, read by the server from a status report requested now and
    converted with its lever arm, becomes the limit of `movement` (which must be the movement
    that position reaches). You must control the machine, with the patient seated on it and
    the machine standing still."""

    def read_position(machine_id: int) -> tuple[float, float]:
        holder = manager.holder(machine_id)
        if holder is None or holder.get("user_id") != auth.user.id:
            raise Conflict("take control of the machine first: you mark where you jogged it")
        report = manager.fresh_position(machine_id, owner=str(auth.session.id))
        if report["moving"] or report["state"] != "idle":
            raise Conflict(
                f"the machine is {report['state']} ({report['grbl_state']}): let it stop, "
                "then mark the limit"
            )
        position = report["position"]
        if position is None:
            raise Conflict("the machine reported no position")
        return (float(position["x"]), float(position["y"]))

    with device_errors():
        row = service.mark_from_jog(
            db,
            user,
            patient_id,
            body,
            actor=auth.actor,
            seating=seating,
            device=manager,
            read_position=read_position,
        )
    return measurement_out(row, user)


@router.put("/api/patients/{patient_id}/feed-cap", response_model=FeedCapOut)
def set_feed_cap(
    patient_id: PatientId,
    body: FeedCapSet,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
) -> FeedCapOut:
    row = service.set_feed_cap(db, user, patient_id, body, actor=actor)
    return FeedCapOut.of(row, staff=True)


# --- seats ------------------------------------------------------------------------------------


@router.get("/api/machines/{machine_id}/patient", response_model=SeatOut | None)
def seated_patient(
    machine_id: MachineId, user: StaffUser, db: SessionDep, seating: SeatingDep
) -> SeatOut | None:
    seat = service.seat_of(db, user, machine_id, seating)
    return _seat_out(seat) if seat else None


@router.put("/api/machines/{machine_id}/patient", response_model=SeatOut)
def seat_patient(
    machine_id: MachineId,
    body: SeatRequest,
    user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    seating: SeatingDep,
    manager: ManagerDep,
    ports: Annotated[PortPolicy, Depends(get_port_policy)],
) -> SeatOut:
    """Seat a patient: jogs are clamped to their limits (or, for range finding, to the
    anatomical maxima) and joint angles are reported for their side. Refused while someone
    from another login session controls the machine."""
    _require_not_controlled_by_other(manager, machine_id, auth)
    # A row added while the server runs (e.g. by the CLI) is registered with the manager first.
    _managed(manager, get_machine(db, machine_id), ports)
    with device_errors():
        seat = service.seat_patient(
            db, user, machine_id, body, actor=auth.actor, seating=seating, device=manager
        )
    return _seat_out(seat)


@router.delete("/api/machines/{machine_id}/patient", status_code=status.HTTP_204_NO_CONTENT)
def unseat_patient(
    machine_id: MachineId,
    user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    seating: SeatingDep,
    manager: ManagerDep,
) -> None:
    _require_not_controlled_by_other(manager, machine_id, auth)
    with device_errors():
        service.unseat_patient(
            db, user, machine_id, actor=auth.actor, seating=seating, device=manager
        )


def _require_not_controlled_by_other(
    manager: ManagerDep, machine_id: int, auth: CurrentAuth
) -> None:
    """Changing who sits on a machine while another user drives it would change their jog
    box under their hands."""
    if not manager.has(machine_id):
        return
    holder = manager.holder(machine_id)
    if holder is not None and holder.get("user_id") != auth.user.id:
        raise Conflict(f"{holder.get('username')} controls this machine: take control first")
