"""The refusals before motion (controller/guards.py): what the controller trusts, and where a
program may start from."""

from __future__ import annotations

import pytest
from controller_rig import Rig

from opencpm.device.controller.guards import (
    POSITION_LOST_ALARMS,
    AllowedBox,
    Trust,
    default_allowed_box,
    half_step,
    require_at_start,
    require_inside,
    require_jog_allowed,
    require_ready_to_move,
)
from opencpm.device.controller.jogging import JogPump
from opencpm.device.controller.polling import StatusPoller
from opencpm.device.errors import (
    InvalidState,
    NotAtProgramStart,
    PositionUntrusted,
    SettingsNotAcknowledged,
)
from opencpm.device.events import ControllerState, DeviceEvent, MessageEvent, SettingDifference
from opencpm.device.protocol import PositionTracker
from opencpm.device.streamer import LineChannel
from opencpm.motion.geometry import Box, published_ankle_profile

PROFILE = published_ankle_profile()
DIFFERENCE = SettingDifference(100, "steps_per_mm_x", 25.0, 250.0)


def test_a_lost_position_is_announced_once_and_refuses_until_restored() -> None:
    events: list[DeviceEvent] = []
    trust = Trust(events.append)
    trust.require_position("run a program")
    trust.lose_position("ALARM:3: reset while in motion")
    trust.lose_position("a second reason is not the first one")
    assert [e.text for e in events if isinstance(e, MessageEvent)] == [
        "position no longer trusted: ALARM:3: reset while in motion"
    ]
    with pytest.raises(PositionUntrusted, match=r"not trusted \(ALARM:3"):
        trust.require_position("run a program")
    trust.restore_position()
    trust.require_position("run a program")
    trust.lose_position("the controller started in alarm", announce=False)
    assert not trust.position_trusted and len(events) == 1


def test_an_acknowledgement_covers_the_mismatch_that_was_seen() -> None:
    trust = Trust(lambda event: None)
    trust.settings_seen((DIFFERENCE,))
    with pytest.raises(SettingsNotAcknowledged, match="steps"):
        trust.require_settings("jog")
    trust.acknowledged = True
    trust.require_settings("jog")
    trust.settings_seen((DIFFERENCE,))  # the same at a reconnect: still acknowledged
    trust.require_settings("jog")
    other = SettingDifference(110, "max_rate_x", 1000.0, 500.0)
    trust.settings_seen((DIFFERENCE, other))  # something new: acknowledge again
    assert trust.settings_blocked


def test_a_program_starts_only_within_half_a_step_of_its_proven_start() -> None:
    rig = Rig()
    rig.write(b"G1X-10.01Y5F1000\n")
    rig.advance(3.0)
    work = rig.sim.work_position  # whole steps: at 25 steps/mm
    assert work[:2] == (-10.0, 5.0)
    tolerance = half_step(PROFILE)
    assert tolerance == pytest.approx(0.02)
    require_at_start(work, (-10.01, 5.0), tolerance)
    with pytest.raises(NotAtProgramStart, match="checked from X-10.030 Y5.000"):
        require_at_start(work, (-10.03, 5.0), tolerance)
    with pytest.raises(NotAtProgramStart, match="workpiece zero.*go to zero first"):
        require_at_start(work, (0.0, 0.0), tolerance)
    with pytest.raises(PositionUntrusted, match="no position"):
        require_at_start(None, (0.0, 0.0), tolerance)


def test_motion_judged_by_its_start_starts_inside_the_allowed_box() -> None:
    box = Box(x_min=-10.0, x_max=10.0, y_min=-10.0, y_max=10.0)
    require_inside(box, (10.01, 0.0, 0.0), "go to zero", 0.02)
    with pytest.raises(PositionUntrusted, match="outside the allowed region"):
        require_inside(box, (10.05, 0.0, 0.0), "go to zero", 0.02)


def test_the_allowed_box_judges_the_start_with_its_own_box_and_tolerance() -> None:
    allowed = AllowedBox(PROFILE)
    tolerance = allowed.tolerance
    allowed.require_at_start((-10.0 + tolerance, 5.0, 0.0), (-10.0, 5.0))
    with pytest.raises(NotAtProgramStart, match="checked from X-10.000 Y5.000"):
        allowed.require_at_start((-10.0 + 2 * tolerance, 5.0, 0.0), (-10.0, 5.0))
    allowed.narrow(Box(x_min=-10.0, x_max=10.0, y_min=-10.0, y_max=10.0))
    allowed.require_inside((10.0 + tolerance, 0.0, 0.0), "go to zero")
    with pytest.raises(PositionUntrusted, match="cannot go to zero: .*outside the allowed"):
        allowed.require_inside((10.0 + 3 * tolerance, 0.0, 0.0), "go to zero")  # narrowed
    allowed.narrow(None)
    allowed.require_inside((10.0 + 3 * tolerance, 0.0, 0.0), "go to zero")  # the default box


def test_the_default_box_is_travel_within_both_sides_anatomical_caps() -> None:
    box = default_allowed_box(PROFILE)
    assert (box.x_min, box.x_max) == pytest.approx((-126.249, 126.249), abs=1e-3)
    assert (box.y_min, box.y_max) == pytest.approx((-220.0, 148.903), abs=1e-3)
    assert 2 not in POSITION_LOST_ALARMS and {1, 3} <= POSITION_LOST_ALARMS


def jog_pump(rig: Rig) -> JogPump:
    return JogPump(
        LineChannel(),
        rig.write,
        StatusPoller(rig.write, 0.1),
        PositionTracker(),
        lambda: default_allowed_box(PROFILE),
        lambda: True,
        (PROFILE.grbl.steps_per_mm_x, PROFILE.grbl.steps_per_mm_y),
    )


def test_runs_start_only_from_idle_with_settings_acknowledged_and_the_position_trusted() -> None:
    trust = Trust(lambda event: None)
    require_ready_to_move(ControllerState.IDLE, trust, "run a program")
    for state in set(ControllerState) - {ControllerState.IDLE}:
        with pytest.raises(InvalidState, match=f"cannot go to zero: the machine is {state.value}"):
            require_ready_to_move(state, trust, "go to zero")
    trust.settings_seen((DIFFERENCE,))
    with pytest.raises(SettingsNotAcknowledged):
        require_ready_to_move(ControllerState.IDLE, trust, "run a program")
    trust.acknowledged = True
    trust.lose_position("ALARM:3")
    with pytest.raises(PositionUntrusted):
        require_ready_to_move(ControllerState.IDLE, trust, "run a program")


def test_jogs_need_the_settings_but_not_the_position_and_join_only_what_the_pump_allows() -> None:
    rig = Rig()
    trust = Trust(lambda event: None)
    jogs = jog_pump(rig)
    trust.lose_position("ALARM:3")  # the operator jogs back to neutral to re-zero
    require_jog_allowed(ControllerState.IDLE, trust, jogs, continuous=True)
    require_jog_allowed(ControllerState.JOGGING, trust, jogs, continuous=False)  # steps queue
    with pytest.raises(InvalidState, match="wait for the previous jog to finish"):
        require_jog_allowed(ControllerState.JOGGING, trust, jogs, continuous=True)
    jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, rig.now + 0.5, now=rig.now)
    with pytest.raises(InvalidState, match="a continuous jog is active"):
        require_jog_allowed(ControllerState.JOGGING, trust, jogs, continuous=False)
    for state in set(ControllerState) - {ControllerState.IDLE, ControllerState.JOGGING}:
        with pytest.raises(InvalidState, match=f"cannot jog: the machine is {state.value}"):
            require_jog_allowed(state, trust, jogs, continuous=False)
    trust.settings_seen((DIFFERENCE,))
    with pytest.raises(SettingsNotAcknowledged):
        require_jog_allowed(ControllerState.IDLE, trust, jogs, continuous=False)


def test_the_allowed_box_is_the_default_until_narrowed_and_never_leaves_the_travel() -> None:
    allowed = AllowedBox(PROFILE)
    assert allowed.box == default_allowed_box(PROFILE) and allowed.tolerance == half_step(PROFILE)
    travel = PROFILE.travel
    wider = Box(
        x_min=travel.x_min - 10.0, x_max=travel.x_max + 10.0, y_min=-1.0, y_max=travel.y_max + 5.0
    )
    allowed.narrow(wider)
    assert allowed.box == Box(
        x_min=travel.x_min, x_max=travel.x_max, y_min=-1.0, y_max=travel.y_max
    )
    allowed.narrow(None)
    assert allowed.box == default_allowed_box(PROFILE)
