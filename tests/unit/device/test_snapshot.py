"""The snapshot and the StatusEvent (controller/snapshot.py) built from the controller's parts on
the simulator's core: what each part knows ends up in its field, positions from the last report
(both of them, through the work offset), the overrides last reported, and no report yet is no
position rather than a guess."""

from __future__ import annotations

import pytest
from controller_rig import Rig
from machine_parts import BOX, MachineParts

from opencpm.device.controller.connection import DEFAULT_PLANNER_BLOCKS
from opencpm.device.controller.snapshot import (
    ControllerSnapshot,
    controller_snapshot,
    position_report,
    status_event,
)
from opencpm.device.errors import PositionUntrusted
from opencpm.device.events import ControllerState
from opencpm.device.protocol import Status
from opencpm.device.streamer import DEFAULT_RX_SIZE
from opencpm.motion.geometry import Box


class Parts(MachineParts):
    """The parts a controller reads its snapshot from, on a rig."""

    def report(self) -> Status:
        self.rig.write(b"?")
        (status,) = self.rig.reports()
        self.grbl.on_status(status)
        return status

    def snapshot(self, state: ControllerState = ControllerState.IDLE) -> ControllerSnapshot:
        """The snapshot as the controller takes it, its state derived first; `state`: the
        state the parts must give."""
        self.state.update()
        snap = controller_snapshot(self.parts, name="m", port="sim://m", now=self.rig.now)
        assert snap.state is state
        return snap


def test_before_any_report_there_is_no_position() -> None:
    parts = Parts(Rig())
    snap = parts.snapshot(ControllerState.DISCONNECTED)
    assert snap.connected is False and snap.grbl_state is None
    assert snap.work is None and snap.machine is None and snap.feed is None
    assert snap.program is None and snap.last_program is None
    assert snap.firmware_version is None and snap.planner_blocks == DEFAULT_PLANNER_BLOCKS
    assert snap.rx_size == DEFAULT_RX_SIZE and snap.settings == {}
    assert snap.can_run is False


def test_each_part_ends_up_in_its_field() -> None:
    rig = Rig()
    parts = Parts(rig)
    parts.link.opening()
    parts.link.opened(rig.now)
    parts.link.established(rig.now)
    parts.connection.settings = {100: 25.0}
    rig.write(b"G10L20P1X0Y0\nG1X-4Y3F600\n")
    rig.take()
    rig.advance(2.0)
    for _ in range(30):  # GRBL adds `Ov:` to one report in 10-20
        if parts.grbl.overrides is not None:
            break
        parts.report()
    snap = parts.snapshot()
    assert snap.connected and snap.responsive and snap.grbl_state == "Idle"
    assert snap.work == pytest.approx((-4.0, 3.0)) and snap.machine == pytest.approx((-4.0, 3.0))
    assert snap.overrides == (100, 100, 100) and snap.feed == 0.0
    assert snap.position_trusted and snap.settings_mismatch == ()
    assert snap.allowed_box == BOX and snap.moving is False and snap.can_run
    assert snap.settings == {100: 25.0} and snap.settings is not parts.connection.settings
    parts.trust.lose_position("the link was lost while the machine was moving")
    parts.link.silent = True
    snap = parts.snapshot(ControllerState.ERROR)
    assert not snap.responsive and not snap.position_trusted and not snap.can_run
    assert snap.untrusted_reason == "the link was lost while the machine was moving"
    assert snap.as_dict()["work"] == {"x": -4.0, "y": 3.0}
    narrowed = Box(x_min=-5.0, x_max=5.0, y_min=-5.0, y_max=5.0)
    parts.box.narrow(narrowed)
    parts.state.hold_reason = "operator hold"
    snap = parts.snapshot(ControllerState.ERROR)
    assert snap.allowed_box == narrowed and snap.hold_reason == "operator hold"


def test_a_report_becomes_one_status_event_with_both_positions() -> None:
    rig = Rig()
    parts = Parts(rig)
    parts.report()  # Idle at X0 Y0: the work offset is known from here on
    rig.write(b"G1X-20F600\n")
    rig.take()
    rig.advance(0.5)
    rig.write(b"?")
    (status,) = rig.reports()
    folded = parts.grbl.on_status(status)
    assert folded is not None
    event = status_event(ControllerState.RUNNING, status, folded, parts.grbl.overrides)
    assert event.state is ControllerState.RUNNING and event.grbl_state == "Run"
    assert event.work == (folded.work[0], folded.work[1])
    assert event.machine_position == (folded.machine[0], folded.machine[1])
    assert -20.0 < event.work[0] < 0.0 and event.feed == status.feed == 600.0
    assert event.overrides == parts.grbl.overrides
    assert (event.planner_free, event.rx_free, event.pins) == (
        status.planner_free,
        status.rx_free,
        status.pins,
    )


def test_a_position_report_needs_a_reported_position_and_keeps_what_it_said() -> None:
    parts = Parts(Rig())
    with pytest.raises(PositionUntrusted, match="no position reported yet"):
        position_report(parts.grbl, ControllerState.IDLE, False)
    parts.rig.write(b"G10L20P1X0Y0\nG1X-3Y2F600\n")
    parts.rig.take()
    parts.rig.advance(0.2)
    parts.report()
    moving = position_report(parts.grbl, ControllerState.RUNNING, True)
    assert moving.grbl_state == "Run" and moving.state is ControllerState.RUNNING and moving.moving
    parts.rig.advance(2.0)
    parts.report()
    report = position_report(parts.grbl, ControllerState.IDLE, False)
    assert report.work == pytest.approx((-3.0, 2.0)) and report.machine == pytest.approx(
        (-3.0, 2.0)
    )
    assert report.grbl_state == "Idle" and not report.moving
    assert report.as_dict()["work"] == [-3.0, 2.0]
