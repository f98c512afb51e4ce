"""Sessions over REST, session messages on the machine WebSocket, and the runner's lifespan.

REST (`/api/sessions`):
    POST   /api/sessions                      start a session or a dry run of a prescription
                                              on a machine (201; the record is committed
                                              before the first byte is streamed)
    GET    /api/sessions                      list (newest first; filters patient_id,
                                              machine_id, kind, status; audited)
    GET    /api/sessions/{id}                 the record with its timeline (audited)
    GET    /api/sessions/{id}/trace           the position trace as columns (audited)
    GET    /api/sessions/{id}/program         the G-code that ran (staff; audited)
    PATCH  /api/sessions/{id}                 post-session pain and notes (staff)
    POST   /api/sessions/{id}/events          during the run: pain report / note (staff)
    POST   /api/sessions/{id}/events/{seq}/lower-limit
                                              after a comfort request: that movement's limit
                                              becomes the recorded position (staff)

Starting. The caller's login session must control the machine (take control over its
WebSocket and keep the heartbeats going: the run is supervised by that tab). The start runs
the prescription's pre-flight (`domain.routines.preflight.prepare_run`: access, the proof
against the patient's current limits, the machine's state) and refuses unless it is ready:
422 `limits_violated` (with the violations, in the motion library's words) when the routine no
longer fits, 409 `not_startable` with the blocking problems otherwise. A therapy session seats
the patient on the machine (their side, and jogs clamped to their limits); a dry run (nobody
on the machine) runs the very same program and takes no pain score.
Access: admins all sessions, therapists their patients' sessions, a patient login its own
therapy sessions without staff-internal parts (service.py); others get 404, patient logins
trying to change anything 403.

WebSocket (`/ws/machines/{id}`, see domain/sessions/live.py for the messages): on join the
machine's session is replayed after the machine's snapshot, then `session_*` messages follow;
the controlling client may send `comfort` (held at once, in the urgent lane) and `back_off`.

`lifespan(app)` (after the machines' one, so the device manager exists; stopped before it):
settles sessions a crash left running (recovery), starts the runner and its writer thread,
and at shutdown ends running sessions as interrupted and writes everything before the
machine manager stops the machines.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Path, Query
from fastapi.requests import HTTPConnection
from starlette.concurrency import run_in_threadpool

from opencpm.core.errors import ServiceUnavailable, ValidationFailed
from opencpm.core.validation import MAX_DB_INT
from opencpm.device.manager import MachineManager
from opencpm.domain.audit.service import Actor
from opencpm.domain.limits.schemas import SeatRequest
from opencpm.domain.limits.service import seat_patient
from opencpm.domain.routines.preflight import prepare_run
from opencpm.domain.routines.service import LimitsViolated
from opencpm.domain.sessions import comfort, service
from opencpm.domain.sessions.live import SessionFeed, for_viewer
from opencpm.domain.sessions.models import EventKind, SessionKind, SessionStatus
from opencpm.domain.sessions.plan import plan_for_prescription
from opencpm.domain.sessions.recovery import interrupt_running_sessions
from opencpm.domain.sessions.runner import SessionBlocked, SessionRunner
from opencpm.domain.sessions.schemas import (
    EventCreate,
    EventOut,
    LimitLowered,
    LowerLimit,
    ProgramOut,
    SessionDetail,
    SessionOut,
    SessionPage,
    SessionStart,
    SessionUpdate,
    TraceOut,
)
from opencpm.domain.users.models import Role

from .contract import errors
from .deps import CurrentAuth, CurrentUser, RequestActor, SessionDep, StaffUser
from .limits import SeatingDep
from .machines import ManagerDep, device_errors
from .routing import APIRouter

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

SessionId = Annotated[int, Path(ge=1, le=MAX_DB_INT)]
FilterId = Annotated[int | None, Query(ge=1, le=MAX_DB_INT)]


# --- the runner in the app ------------------------------------------------------------------


def runner_of(connection: HTTPConnection) -> SessionRunner:
    runner = getattr(connection.app.state, "session_runner", None)
    if runner is None:
        raise ServiceUnavailable("the session runner is not running")
    return runner  # type: ignore[no-any-return]  # app.state is untyped (Starlette)


async def get_runner(connection: HTTPConnection) -> SessionRunner:
    return runner_of(connection)


RunnerDep = Annotated[SessionRunner, Depends(get_runner)]


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    database = app.state.database
    manager: MachineManager = app.state.machine_manager
    with database.unit_of_work() as db:
        interrupted = interrupt_running_sessions(db)
    if interrupted:
        log.warning("sessions left running by the last server process: %s", interrupted)
    loop = asyncio.get_running_loop()
    feed = SessionFeed()
    feed.bind(loop)
    runner = SessionRunner(database, manager, feed=feed)
    runner.start()
    app.state.session_runner = runner
    try:
        yield
    finally:
        app.state.session_runner = None
        await loop.run_in_executor(None, runner.close)


# --- REST -----------------------------------------------------------------------------------


def _controller_user(manager: MachineManager, machine_id: int) -> int | None:
    holder = manager.holder(machine_id) if manager.has(machine_id) else None
    return holder.get("user_id") if holder else None


@router.post("", response_model=SessionDetail, status_code=201, responses=errors(409, 503))
def start_session(
    body: SessionStart,
    user: StaffUser,
    auth: CurrentAuth,
    db: SessionDep,
    runner: RunnerDep,
    manager: ManagerDep,
    seating: SeatingDep,
) -> SessionDetail:
    actor = auth.actor
    if body.kind is SessionKind.DRY_RUN and body.pain_before is not None:
        raise ValidationFailed.field("pain_before", "a dry run has nobody on the machine")
    preflight = prepare_run(
        db,
        user,
        body.prescription_id,
        body.machine_id,
        actor=actor,
        device=manager,
        controller_user_id=_controller_user(manager, body.machine_id),
        ran_before=service.ran_before,
    )
    if any(b.code in ("limits_violated", "routine_invalid") for b in preflight.blocking):
        raise LimitsViolated(preflight.violations or [b.as_dict() for b in preflight.blocking])
    if not preflight.ready:
        raise SessionBlocked([b.as_dict() for b in preflight.blocking])
    plan = plan_for_prescription(preflight, body.kind)
    run = preflight.run
    assert run is not None  # ready implies proven

    def seat() -> None:
        seat_patient(
            db,
            user,
            body.machine_id,
            SeatRequest(patient_id=run.patient.id, side=run.side),
            actor=actor,
            seating=seating,
            device=manager,
        )

    with device_errors():
        session_id = runner.start_session(
            db,
            plan,
            actor=actor,
            owner=str(auth.session.id),
            pain_before=body.pain_before,
            patient_name=run.patient.name,
            patient_therapist_id=run.patient.therapist_id,
            seat=seat if body.kind is SessionKind.THERAPY else None,
        )
    return service.view_session(db, user, session_id, actor=actor, live=True)


@router.get("", response_model=SessionPage)
def list_sessions(
    user: CurrentUser,
    actor: RequestActor,
    db: SessionDep,
    patient_id: FilterId = None,
    machine_id: FilterId = None,
    kind: SessionKind | None = None,
    status: SessionStatus | None = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> SessionPage:
    items, total = service.list_sessions(
        db,
        user,
        service.SessionQuery(
            patient_id=patient_id,
            machine_id=machine_id,
            kind=kind,
            status=status,
            limit=limit,
            offset=offset,
        ),
        actor=actor,
    )
    staff = service.is_staff(user)
    return SessionPage(
        items=[service.listed_session_out(s, staff=staff) for s in items],
        total=total,
        limit=limit,
        offset=offset,
    )


@router.get("/{session_id}", response_model=SessionDetail, responses=errors(503))
def get_session(
    session_id: SessionId,
    user: CurrentUser,
    actor: RequestActor,
    db: SessionDep,
    runner: RunnerDep,
) -> SessionDetail:
    recorder = runner.recorder(session_id)
    detail = service.view_session(db, user, session_id, actor=actor, live=recorder is not None)
    if recorder is not None:  # fresher than the row (refreshed every few seconds)
        state = recorder.session_state(with_events=False)
        detail.progress = state["progress"]
        detail.sample_count = state["sample_count"]
    return detail


@router.get("/{session_id}/trace", response_model=TraceOut)
def get_trace(
    session_id: SessionId, user: CurrentUser, actor: RequestActor, db: SessionDep
) -> TraceOut:
    return service.view_trace(db, user, session_id, actor=actor)


@router.get("/{session_id}/program", response_model=ProgramOut)
def get_program(
    session_id: SessionId, user: StaffUser, actor: RequestActor, db: SessionDep
) -> ProgramOut:
    return service.view_program(db, user, session_id, actor=actor)


@router.patch("/{session_id}", response_model=SessionOut, responses=errors(409))
def update_session(
    session_id: SessionId,
    body: SessionUpdate,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    runner: RunnerDep,
) -> SessionOut:
    """Post-session pain (once the session has ended) and notes. Right after the end the
    browser has its `session_ended` message a moment before the writer commits the end: the
    runner's word that it ended counts (this update writes only the fields it changes)."""
    recorder = runner.recorder(session_id)
    ended = recorder is not None and recorder.ended
    session = service.update_session(db, user, session_id, body, actor=actor, ended=ended)
    return service.session_out(session, staff=True)


@router.post(
    "/{session_id}/events", response_model=EventOut, status_code=201, responses=errors(409, 503)
)
def add_event(
    session_id: SessionId,
    body: EventCreate,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    runner: RunnerDep,
) -> EventOut:
    """A pain report (recorded at the machine's current position) or a staff-internal note,
    while the session runs."""
    session = service.get_session(db, user, session_id)
    kind = EventKind(body.kind)
    event = runner.add_event(
        session.id,
        kind,
        actor=actor,
        text=body.text,
        pain=body.pain,
        internal=kind is EventKind.NOTE,
    )
    # Audited (`session.event_added`) by the recorder when the event is written.
    return EventOut.model_validate(event)


@router.post(
    "/{session_id}/events/{seq}/lower-limit",
    response_model=LimitLowered,
    status_code=201,
    responses=errors(409, 503),
)
def lower_limit(
    session_id: SessionId,
    seq: Annotated[int, Path(ge=1, le=MAX_DB_INT)],
    body: LowerLimit,
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    runner: RunnerDep,
    manager: ManagerDep,
    seating: SeatingDep,
) -> LimitLowered:
    """The movement's limit becomes the position recorded with comfort request `seq`
    (domain/sessions/comfort.py): a new measurement, and a `limit_lowered` event. Once the
    run has ended (409 while it runs, held or not)."""
    recorder = runner.recorder(session_id)
    session, request, row = comfort.lower_limit(
        db,
        user,
        session_id,
        seq,
        body.movement,
        actor=actor,
        seating=seating,
        device=manager,
        still_running=recorder is not None and not recorder.ended,
    )
    event = runner.record_event(
        db,
        session,
        EventKind.LIMIT_LOWERED,
        actor=actor,
        text=f"{row.movement.value} limit lowered to {row.angle_deg:.1f}°",
        position=(request.x or 0.0, request.y or 0.0),
        detail={
            "comfort_seq": seq,
            "movement": row.movement.value,
            "angle_deg": round(row.angle_deg, 3),
            "mm": row.mm,
            "measurement_id": row.id,
        },
    )
    return LimitLowered(
        event=EventOut.model_validate(event),
        movement=row.movement,
        angle_deg=round(row.angle_deg, 3),
        mm=row.mm,
        measurement_id=row.id,
    )


# --- the machine WebSocket's session part ----------------------------------------------------


def session_feed(connection: HTTPConnection) -> SessionFeed | None:
    runner: SessionRunner | None = getattr(connection.app.state, "session_runner", None)
    return None if runner is None else runner.feed


def viewer(role: Role, user_id: int) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """What one member of staff may see of the session messages (live.for_viewer)."""
    is_admin = role is Role.ADMIN

    def view(message: dict[str, Any]) -> dict[str, Any]:
        return for_viewer(message, user_id=user_id, is_admin=is_admin)

    return view


def watch_sessions(
    connection: HTTPConnection,
    machine_id: int,
    role: Role,
    user_id: int,
    deliver: Callable[[dict[str, Any]], None],
) -> tuple[dict[str, Any] | None, Callable[[], None]]:
    """Subscribe a machine socket to the machine's session messages. Returns the replay
    message to send after the machine's snapshot (None without a runner) and unsubscribe."""
    feed = session_feed(connection)
    if feed is None:
        return None, lambda: None
    view = viewer(role, user_id)
    unsubscribe = feed.watch(machine_id, lambda message: deliver(view(message)))
    return view(feed.replay(machine_id)), unsubscribe


async def comfort_command(
    connection: HTTPConnection,
    machine_id: int,
    client_key: str,
    actor: Actor,
    pain: int | None,
    note: str | None,
) -> dict[str, Any]:
    """ "Too much": hold at once, then record it on the running session (if any)."""
    runner = runner_of(connection)
    event = await run_in_threadpool(
        runner.comfort, machine_id, client_key, actor=actor, pain=pain, note=note or ""
    )
    return {"event": event}


async def back_off_command(
    connection: HTTPConnection, machine_id: int, client_key: str, actor: Actor, feed: float | None
) -> dict[str, Any]:
    """The therapist confirmed the back-off: stop, then gently back to the workpiece zero."""
    runner = runner_of(connection)

    def back_off() -> dict[str, Any]:
        if feed is None:
            return runner.back_off(machine_id, client_key, actor=actor)
        return runner.back_off(machine_id, client_key, actor=actor, feed=feed)

    return {"event": await run_in_threadpool(back_off)}
