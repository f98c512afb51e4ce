"""Machines over REST, and the device manager's place in the app's lifespan.

- Registry (admins): create, update, enable/disable; therapists list and read; patient logins
  get 403 on every machine endpoint (a machine's live state tells who is being treated now).
- Live (staff): connect/disconnect, firmware settings, unlock, set work zero, confirm the
  position, acknowledge a settings mismatch. While someone else (another login session)
  controls the machine over the WebSocket these are refused with 409 `not_controller`.
- Every change is in the audit trail; device refusals reach the client through the one error
  handler as `{"error": <device error kind>, "detail": <operator message>}`.

`lifespan(app)` (picked up by main.py) builds the `MachineManager` from the settings, loads the
registry, starts it on the running event loop, records lease lapses in the audit trail, and
closes every port at shutdown.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager, contextmanager
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Path, status
from fastapi.requests import HTTPConnection
from sqlalchemy.orm import Session

from opencpm.core.config import Settings
from opencpm.core.db import Database
from opencpm.core.errors import AppError, Conflict, NotFound, ServiceUnavailable, ValidationFailed
from opencpm.core.validation import MAX_DB_INT
from opencpm.device.errors import DeviceError, NotConnected, ProgramRejected, TransportError
from opencpm.device.events import AlarmEvent, Disconnected, Outcome, ProgramFinished
from opencpm.device.manager import ControlLapsed, MachineManager, UnknownMachine
from opencpm.device.manager import MachineUpdate as ManagerUpdate
from opencpm.device.transport import list_ports
from opencpm.domain.audit.service import Actor
from opencpm.domain.machines import service
from opencpm.domain.machines.models import Machine
from opencpm.domain.machines.schemas import (
    FirmwareSettingsOut,
    MachineCreate,
    MachineLive,
    MachineOut,
    MachineUpdate,
)
from opencpm.domain.machines.service import MachineAction, PortPolicy

from .contract import errors
from .deps import AdminUser, CurrentAuth, RequestActor, SessionDep, SettingsDep, StaffUser
from .routing import APIRouter

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/machines", tags=["machines"], responses=errors(409))

MachineId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]


# --- the manager in the app -------------------------------------------------------------------


async def get_manager(connection: HTTPConnection) -> MachineManager:
    manager = getattr(connection.app.state, "machine_manager", None)
    if manager is None:
        raise ServiceUnavailable("the device manager is not running")
    return manager  # type: ignore[no-any-return]  # app.state is untyped (Starlette)


ManagerDep = Annotated[MachineManager, Depends(get_manager)]


def build_manager(settings: Settings) -> MachineManager:
    return MachineManager(
        auto_connect=settings.machines_auto_connect,
        lease_timeout_s=settings.machine_lease_timeout_s,
        poll_hz=settings.machine_poll_hz,
        # Every run streams within the motion-ahead bound (device/motion_ahead.py).
        controller_options={"max_motion_ahead_s": settings.max_motion_ahead_s},
    )


class BackgroundAudit:
    """Appends audit records from outside a request (WebSocket commands, the watchdog), off the
    event loop, on one worker thread: records land in the order they happened (a take-over
    before the release that follows it), and `close()` waits for the last one at shutdown.
    A failed write is logged, never raised into the caller."""

    def __init__(self, database: Database) -> None:
        self._database = database
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="opencpm-audit")

    def record(self, machine_id: int, action: str, actor: Actor, detail: dict[str, Any]) -> None:
        def write() -> None:
            try:
                with self._database.unit_of_work() as db:
                    service.record_action(db, machine_id, action, actor=actor, detail=detail)
            except Exception:
                log.exception("could not record %s for machine %s", action, machine_id)

        try:
            self._writer.submit(write)
        except RuntimeError:  # already closed (a late event during shutdown): write here
            write()

    def close(self) -> None:
        self._writer.shutdown(wait=True)


def record_machine_action(
    connection: HTTPConnection,
    machine_id: int,
    action: str,
    actor: Actor,
    detail: dict[str, Any],
) -> None:
    """Record a command already carried out; during shutdown (no writer any more) it is written
    here rather than dropped."""
    audit: BackgroundAudit | None = getattr(connection.app.state, "machine_audit", None)
    if audit is not None:
        audit.record(machine_id, action, actor, detail)
        return
    try:
        with connection.app.state.database.unit_of_work() as db:
            service.record_action(db, machine_id, action, actor=actor, detail=detail)
    except Exception:
        log.exception("could not record %s for machine %s", action, machine_id)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    database: Database = app.state.database
    manager = build_manager(settings)
    audit = BackgroundAudit(database)
    loop = asyncio.get_running_loop()
    manager.start(loop)

    def record_safety_events(update: ManagerUpdate) -> None:
        # Why a machine was held or stopped is part of the clinical record, not only a log
        # line: a lapsed control lease, an alarm, a lost link, a run that did not complete.
        event = update.event
        if isinstance(event, ControlLapsed):
            audit.record(
                update.machine_id,
                MachineAction.CONTROL_LAPSED,
                Actor.SYSTEM,
                {
                    "holder": event.holder,
                    "held": event.held,
                    "state": event.state,
                    "reason": event.reason,
                    "silence_s": event.silence_s,
                    "program": event.program,
                },
            )
        elif isinstance(event, AlarmEvent):
            audit.record(
                update.machine_id,
                MachineAction.ALARM,
                Actor.SYSTEM,
                {"code": event.code, "meaning": event.meaning},
            )
        elif isinstance(event, Disconnected):
            audit.record(
                update.machine_id, MachineAction.LINK_LOST, Actor.SYSTEM, {"reason": event.reason}
            )
        elif isinstance(event, ProgramFinished) and event.outcome is not Outcome.COMPLETED:
            audit.record(
                update.machine_id,
                MachineAction.PROGRAM_INTERRUPTED,
                Actor.SYSTEM,
                {
                    "label": event.label,
                    "outcome": event.outcome.value,
                    "reason": event.reason,
                    "lines_acked": event.lines_acked,
                    "lines_total": event.lines_total,
                    "alarm": event.alarm,
                    "errors": [e.as_dict() for e in event.errors],
                },
            )

    manager.listen(record_safety_events)
    try:
        with database.unit_of_work() as db:
            configs = service.configs(db, service.PortPolicy.from_settings(settings))
        manager.load(configs)
    except Exception:
        manager.close()
        audit.close()
        raise
    app.state.machine_manager = manager
    app.state.machine_audit = audit
    try:
        yield
    finally:
        app.state.machine_manager = None
        await loop.run_in_executor(None, manager.close)
        # After the manager: its last events (a lapse while closing) are recorded too.
        app.state.machine_audit = None
        await loop.run_in_executor(None, audit.close)


# --- device errors -> the one error shape -------------------------------------------------------


class MachineRefused(Conflict):
    """The machine cannot do this now (its state, the control lease...): 409 with the device
    error's own kind, e.g. `not_controller`, `invalid_state`, `position_untrusted`."""

    def __init__(self, error: DeviceError) -> None:
        super().__init__(error.message)
        self.device_kind = error.kind

    def body(self) -> dict[str, Any]:
        return {"error": self.device_kind, "detail": self.detail}


class MachineUnreachable(ServiceUnavailable):
    def __init__(self, error: DeviceError) -> None:
        super().__init__(error.message)
        self.device_kind = error.kind

    def body(self) -> dict[str, Any]:
        return {"error": self.device_kind, "detail": self.detail}


def app_error_for(error: DeviceError) -> AppError:
    if isinstance(error, UnknownMachine):
        return NotFound(error.message)
    if isinstance(error, (NotConnected, TransportError)):
        return MachineUnreachable(error)
    if isinstance(error, ProgramRejected):
        return ValidationFailed(error.message)
    return MachineRefused(error)


@contextmanager
def device_errors() -> Iterator[None]:
    try:
        yield
    except DeviceError as error:
        raise app_error_for(error) from error


# --- helpers ----------------------------------------------------------------------------------


def _live(manager: MachineManager, machine: Machine) -> MachineLive | None:
    if not manager.has(machine.id):
        return None
    return MachineLive.model_validate(manager.view(machine.id))


def _out(manager: MachineManager, machine: Machine) -> MachineOut:
    out = MachineOut.model_validate(machine)
    out.profile = service.profile_of(machine)
    out.live = _live(manager, machine)
    return out


def _managed(manager: MachineManager, machine: Machine, ports: PortPolicy) -> int:
    """The machine's id, registered with the manager (a row added by another process, e.g. the
    CLI, is picked up here)."""
    if not manager.has(machine.id):
        manager.apply(service.to_config(machine, ports), connect=False)
    return machine.id


async def get_port_policy(settings: SettingsDep) -> PortPolicy:
    return PortPolicy.from_settings(settings)


PortPolicyDep = Annotated[PortPolicy, Depends(get_port_policy)]


def _owner(auth: CurrentAuth) -> str:
    """Login sessions are the unit of control for REST calls (see device/lease.py)."""
    return str(auth.session.id)


# --- registry ---------------------------------------------------------------------------------


@router.get("", response_model=list[MachineOut])
def list_machines(_user: StaffUser, db: SessionDep, manager: ManagerDep) -> list[MachineOut]:
    return [_out(manager, m) for m in service.list_machines(db)]


@router.get("/ports")
def list_serial_ports(_admin: AdminUser) -> list[dict[str, Any]]:
    """Serial ports present on the server, for the machine setup form."""
    with device_errors():
        return [port.as_dict() for port in list_ports()]


@router.post("", response_model=MachineOut, status_code=status.HTTP_201_CREATED)
def create_machine(
    body: MachineCreate,
    _admin: AdminUser,
    actor: RequestActor,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineOut:
    machine = service.create_machine(db, body, actor=actor, ports=ports)
    with device_errors():
        manager.apply(service.to_config(machine, ports))
    return _out(manager, machine)


@router.get("/{machine_id}", response_model=MachineOut)
def get_machine(
    machine_id: MachineId, _user: StaffUser, db: SessionDep, manager: ManagerDep
) -> MachineOut:
    return _out(manager, service.get_machine(db, machine_id))


@router.patch("/{machine_id}", response_model=MachineOut)
def update_machine(
    machine_id: MachineId,
    body: MachineUpdate,
    _admin: AdminUser,
    actor: RequestActor,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineOut:
    machine = service.update_machine(db, machine_id, body, actor=actor, ports=ports)
    with device_errors():  # busy -> 409 and the unit of work rolls the row back
        manager.apply(service.to_config(machine, ports), connect=False)
    return _out(manager, machine)


def _set_enabled(
    machine_id: int,
    enabled: bool,
    actor: Actor,
    db: Session,
    manager: MachineManager,
    ports: PortPolicy,
) -> MachineOut:
    machine = service.set_enabled(db, machine_id, enabled, actor=actor)
    with device_errors():
        manager.apply(service.to_config(machine, ports), connect=enabled and manager.auto_connect)
    return _out(manager, machine)


@router.post("/{machine_id}/disable", response_model=MachineOut)
def disable_machine(
    machine_id: MachineId,
    _admin: AdminUser,
    actor: RequestActor,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineOut:
    """Disconnect and stop using the machine (refused while it runs or jogs). Kept, not
    deleted: sessions recorded on it still refer to it."""
    return _set_enabled(machine_id, False, actor, db, manager, ports)


@router.post("/{machine_id}/enable", response_model=MachineOut)
def enable_machine(
    machine_id: MachineId,
    _admin: AdminUser,
    actor: RequestActor,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineOut:
    return _set_enabled(machine_id, True, actor, db, manager, ports)


# --- live operations --------------------------------------------------------------------------


def _operate(
    machine_id: int,
    action: str,
    operation: Callable[[int], None],
    *,
    auth: CurrentAuth,
    db: Session,
    manager: MachineManager,
    ports: PortPolicy,
) -> MachineLive:
    """Run one live operation on a registered machine, then record it (same unit of work:
    a refused operation leaves no audit record)."""
    machine = service.get_machine(db, machine_id)
    with device_errors():
        operation(_managed(manager, machine, ports))
    service.record_action(db, machine.id, action, actor=auth.actor, detail={"name": machine.name})
    return MachineLive.model_validate(manager.view(machine.id))


@router.post("/{machine_id}/connect", response_model=MachineLive)
def connect_machine(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    """Open the port (in the background: follow `live.state`, or the WebSocket)."""
    return _operate(
        machine_id,
        MachineAction.CONNECTED,
        manager.connect,
        auth=auth,
        db=db,
        manager=manager,
        ports=ports,
    )


@router.post("/{machine_id}/disconnect", response_model=MachineLive)
def disconnect_machine(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    def disconnect(mid: int) -> None:
        manager.disconnect(mid, owner=_owner(auth))

    return _operate(
        machine_id,
        MachineAction.DISCONNECTED,
        disconnect,
        auth=auth,
        db=db,
        manager=manager,
        ports=ports,
    )


@router.get("/{machine_id}/settings", response_model=FirmwareSettingsOut)
def firmware_settings(
    machine_id: MachineId,
    _user: StaffUser,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> FirmwareSettingsOut:
    """The firmware's `$$` (read at connect) beside what the profile expects."""
    machine = service.get_machine(db, machine_id)
    with device_errors():
        return FirmwareSettingsOut.model_validate(
            manager.firmware_settings(_managed(manager, machine, ports))
        )


@router.post("/{machine_id}/settings/acknowledge", response_model=MachineLive)
def acknowledge_settings(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    """Accept firmware settings that differ from the profile (unblocks runs and jogs)."""

    def acknowledge(mid: int) -> None:
        manager.acknowledge_settings(mid, owner=_owner(auth))

    return _operate(
        machine_id,
        MachineAction.SETTINGS_ACKNOWLEDGED,
        acknowledge,
        auth=auth,
        db=db,
        manager=manager,
        ports=ports,
    )


@router.post("/{machine_id}/unlock", response_model=MachineLive)
def unlock_machine(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    """Clear an alarm (`$X`). After an emergency stop the position must then be re-zeroed
    or confirmed before anything runs."""

    def unlock(mid: int) -> None:
        manager.unlock(mid, owner=_owner(auth))

    return _operate(
        machine_id, MachineAction.UNLOCKED, unlock, auth=auth, db=db, manager=manager, ports=ports
    )


@router.post("/{machine_id}/zero", response_model=MachineLive)
def set_work_zero(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    """Make the current position the workpiece zero (neutral foot / neutral handle)."""

    def zero(mid: int) -> None:
        manager.set_work_zero(mid, owner=_owner(auth))

    return _operate(
        machine_id, MachineAction.ZERO_SET, zero, auth=auth, db=db, manager=manager, ports=ports
    )


@router.post("/{machine_id}/confirm-position", response_model=MachineLive)
def confirm_position(
    machine_id: MachineId,
    _user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    manager: ManagerDep,
    ports: PortPolicyDep,
) -> MachineLive:
    """The operator confirms the machine is where the controller thinks it is."""

    def confirm(mid: int) -> None:
        manager.confirm_position(mid, owner=_owner(auth))

    return _operate(
        machine_id,
        MachineAction.POSITION_CONFIRMED,
        confirm,
        auth=auth,
        db=db,
        manager=manager,
        ports=ports,
    )
