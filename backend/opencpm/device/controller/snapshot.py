"""What a controller reports about itself: the snapshot of one machine at one moment, the
running program's progress in it, a position read from a fresh report, and each report as a
StatusEvent. Data, and the functions that build the snapshot, the PositionReport and the
StatusEvent from the controller's parts; the controller calls them under its lock, so each is
consistent."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from opencpm.motion.geometry import Box

from ..errors import PositionUntrusted
from ..events import (
    AlarmEvent,
    ControllerState,
    ErrorEvent,
    ProgramFinished,
    SettingDifference,
    StatusEvent,
    fields_dict,
)
from ..protocol import Status, TrackedPosition

if TYPE_CHECKING:  # running.py imports ProgramSnapshot from here: no import cycle at run time
    from .parts import Parts
    from .reported import Reported


@dataclass(frozen=True, slots=True)
class PositionReport:
    """Where the machine is, from a status report requested after the command began (see
    `Controller.fresh_position`): work and machine position (mm), GRBL's state as it printed
    it (`Idle`, `Jog`, `Hold:0`...), the controller's state, and whether it still moves."""

    work: tuple[float, float]
    machine: tuple[float, float]
    grbl_state: str
    state: ControllerState
    moving: bool

    def as_dict(self) -> dict[str, Any]:
        return fields_dict(self)


@dataclass(frozen=True, slots=True)
class ProgramSnapshot:
    """The program run under way: lines sent and acknowledged, the source line and trace entry
    of the last acknowledged one, and whether it is paused (held) or halted."""

    label: str
    lines_total: int
    lines_sent: int
    lines_acked: int
    source_line: int | None
    trace: Any
    send_and_wait: bool
    paused: bool
    halted: bool
    halt_reason: str
    elapsed_s: float


@dataclass(frozen=True, slots=True)
class ControllerSnapshot:
    """The state of one machine at one moment (see `Controller.snapshot`)."""

    name: str
    port: str
    connected: bool
    responsive: bool
    state: ControllerState
    grbl_state: str | None
    work: tuple[float, float] | None
    machine: tuple[float, float] | None
    feed: float | None
    overrides: tuple[int, int, int] | None
    program: ProgramSnapshot | None
    last_program: ProgramFinished | None
    last_alarm: AlarmEvent | None
    last_error: ErrorEvent | None
    settings_mismatch: tuple[SettingDifference, ...]
    settings_acknowledged: bool
    position_trusted: bool
    untrusted_reason: str
    hold_reason: str
    allowed_box: Box
    firmware_version: str | None
    rx_size: int
    planner_blocks: int
    settings: dict[int, float] = field(default_factory=dict)
    link_error: str | None = None  # why the last connection attempt or link failed
    # A run or jog is under way or the last report said the machine moves: true also in the
    # `error` state ("not answering"), where the state alone says nothing about motion.
    moving: bool = False

    @property
    def can_run(self) -> bool:
        return (
            self.connected
            and self.state is ControllerState.IDLE
            and self.position_trusted
            and (not self.settings_mismatch or self.settings_acknowledged)
        )

    def as_dict(self) -> dict[str, Any]:
        def xy(v: tuple[float, float] | None) -> dict[str, float] | None:
            return None if v is None else {"x": round(v[0], 4), "y": round(v[1], 4)}

        data = fields_dict(self)
        data["work"], data["machine"] = xy(self.work), xy(self.machine)
        data["can_run"] = self.can_run
        data["settings"] = {str(k): v for k, v in self.settings.items()}
        return data


def position_report(grbl: Reported, state: ControllerState, moving: bool) -> PositionReport:
    """The PositionReport of GRBL's last report (the caller makes sure it is one requested
    after the command began); PositionUntrusted while no report has given a position."""
    work, machine, text = grbl.tracker.work, grbl.tracker.machine, grbl.text
    if work is None or machine is None or text is None:
        raise PositionUntrusted("cannot read the position: no position reported yet")
    return PositionReport(
        work=(work[0], work[1]),
        machine=(machine[0], machine[1]),
        grbl_state=text,
        state=state,
        moving=moving,
    )


def status_event(
    state: ControllerState,
    status: Status,
    tracked: TrackedPosition,
    overrides: tuple[int, int, int] | None,
) -> StatusEvent:
    """One report as subscribers get it: both positions as folded (a report gives one of them;
    the tracker derives the other through the work offset), the overrides last reported (a
    report carries them only now and then) and the controller's state after folding it."""
    return StatusEvent(
        state=state,
        grbl_state=status.state_text,
        work=(tracked.work[0], tracked.work[1]),
        machine_position=(tracked.machine[0], tracked.machine[1]),
        feed=status.feed,
        overrides=overrides,
        planner_free=status.planner_free,
        rx_free=status.rx_free,
        pins=status.pins,
    )


def controller_snapshot(parts: Parts, *, name: str, port: str, now: float) -> ControllerSnapshot:
    """The snapshot from the controller's parts, read in one go under its lock: the state, the
    link, what GRBL last said, the trust in the position and the settings, the allowed box, the
    run slot and what the last connection learnt."""
    link, grbl, trust, connection = parts.link, parts.grbl, parts.trust, parts.connection
    work, machine, status = grbl.tracker.work, grbl.tracker.machine, grbl.status
    return ControllerSnapshot(
        name=name,
        port=port,
        connected=link.up,
        responsive=not link.silent,
        state=parts.state.current,
        grbl_state=grbl.text,
        work=None if work is None else (work[0], work[1]),
        machine=None if machine is None else (machine[0], machine[1]),
        feed=None if status is None else status.feed,
        overrides=grbl.overrides,
        program=parts.runs.snapshot(now),
        last_program=parts.runs.last,
        last_alarm=grbl.last_alarm,
        last_error=grbl.last_error,
        settings_mismatch=trust.mismatch,
        settings_acknowledged=trust.acknowledged,
        position_trusted=trust.position_trusted,
        untrusted_reason=trust.untrusted_reason,
        hold_reason=parts.state.hold_reason,
        allowed_box=parts.box.box,
        firmware_version=connection.version,
        rx_size=parts.channel.rx_size,
        planner_blocks=connection.planner_blocks,
        settings=dict(connection.settings),
        link_error=link.error,
        moving=parts.motion.under_way(grbl.state, grbl.substate),
    )
