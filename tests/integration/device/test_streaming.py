"""Streaming programs to the simulator over a real pty: character counting, errors, progress."""

from __future__ import annotations

import math
import time

import pytest

from opencpm.device.errors import PositionUntrusted, ProgramRejected
from opencpm.device.events import (
    ControllerState,
    ErrorEvent,
    Outcome,
    ProgramFinished,
    Progress,
    StateChanged,
)

STEP_MM = 1 / 25  # the ankle machine's resolution: 25 steps/mm


def circle_segments(n: int, radius: float = 25.0, per_turn: int = 400) -> tuple[list[str], tuple[float, float]]:
    """`n` short G1 segments (about 0.4 mm) going round a circle; returns lines and end point."""
    lines = [f"G1X{radius:.3f}Y0F1000"]
    x, y = radius, 0.0
    for i in range(1, n):
        angle = 2 * math.pi * i / per_turn
        x, y = round(radius * math.cos(angle), 3), round(radius * math.sin(angle), 3)
        lines.append(f"G1X{x:.3f}Y{y:.3f}")
    return lines, (x, y)


def test_2000_short_segments_every_line_acked_once_and_no_byte_lost(make_sim, make_controller, wait_until) -> None:
    sim = make_sim(time_factor=40.0)
    controller = make_controller(sim)
    lines, end = circle_segments(2000)
    received_before = sim.stats.lines_received
    controller.run_program(lines, label="circle x5")
    finished = controller.wait_for_program(60.0)
    assert finished is not None and finished.outcome is Outcome.COMPLETED, finished
    assert (finished.lines_sent, finished.lines_acked, finished.lines_ok) == (2000, 2000, 2000)
    assert finished.errors == ()

    acked = [e.lines_acked for e in controller.log.of(Progress) if e.label == "circle x5"]
    assert acked == list(range(0, 2001)), "each line acknowledged exactly once, in order"
    # 2000 program lines plus the modal preamble and the closing drain dwell; nothing sent
    # twice, nothing lost.
    assert sim.stats.lines_received - received_before == 2002
    assert sim.stats.lost_rx_bytes == 0
    assert sim.stats.max_rx_fill < 128

    wait_until(lambda: controller.snapshot().state is ControllerState.IDLE, 5.0)
    x, y = sim.position[0], sim.position[1]
    assert abs(x - end[0]) <= STEP_MM / 2 + 1e-6 and abs(y - end[1]) <= STEP_MM / 2 + 1e-6
    work = wait_until(lambda: controller.snapshot().work, 2.0)
    assert abs(work[0] - end[0]) < STEP_MM and abs(work[1] - end[1]) < STEP_MM


def test_send_and_wait_keeps_one_line_in_flight(make_sim, make_controller, wait_until) -> None:
    sim = make_sim(time_factor=40.0)
    controller = make_controller(sim)
    lines, end = circle_segments(60)
    controller.run_program(lines, send_and_wait=True, label="ping-pong")
    finished = controller.wait_for_program(30.0)
    assert finished is not None and finished.outcome is Outcome.COMPLETED
    assert finished.lines_ok == 60
    longest = max(len(line) + 1 for line in lines)
    assert sim.stats.max_rx_fill <= longest
    assert sim.stats.lost_rx_bytes == 0
    wait_until(lambda: controller.snapshot().state is ControllerState.IDLE, 5.0)
    assert abs(sim.position[0] - end[0]) <= STEP_MM and abs(sim.position[1] - end[1]) <= STEP_MM


def test_error_mid_stream_holds_stops_sending_and_reports_the_source_line(make_sim, make_controller, wait_until) -> None:
    sim = make_sim(time_factor=10.0)
    controller = make_controller(sim)
    lines = ["G1X0Y0F600"] + [f"G1X{(i % 2) * 2 + 0.1 * i:.3f}Y{0.1 * i:.3f}" for i in range(1, 200)]
    lines[40] = "G99"  # GRBL: error:20, unsupported command
    numbers = [3 + 2 * i for i in range(len(lines))]  # source lines (comments between them)
    controller.run_program(lines, numbers, label="with error")
    error = controller.log.wait_for(ErrorEvent, timeout=30.0)
    assert error.line == numbers[40] and error.code == 20
    assert "unsupported" in error.meaning
    finished = controller.log.wait_for(ProgramFinished)
    assert finished.outcome is Outcome.ERROR
    assert finished.errors[0].line == numbers[40]
    assert finished.lines_sent < len(lines)

    # The machine is held (lines already in GRBL's buffer must not run on)...
    controller.log.wait_for(StateChanged, lambda e: e.new is ControllerState.HOLDING, timeout=5.0)
    wait_until(lambda: controller.snapshot().grbl_state == "Hold:0", 5.0)
    received = sim.stats.lines_received
    held_at = sim.position
    time.sleep(0.6)
    assert sim.stats.lines_received == received, "nothing is sent after the error"
    assert sim.position == held_at, "the hold keeps the machine still"
    # ...until the operator stops it cleanly: no alarm, position kept, idle.
    controller.stop()
    wait_until(lambda: controller.snapshot().state is ControllerState.IDLE, 10.0)
    snap = controller.snapshot()
    assert snap.last_alarm is None and snap.position_trusted
    assert abs(snap.machine[0] - sim.position[0]) < 1e-6


def test_progress_carries_source_lines_and_trace_entries(make_sim, make_controller) -> None:
    sim = make_sim(time_factor=40.0)
    controller = make_controller(sim)
    lines = ["G1Y5F1000", "G1Y0"] * 3
    trace = [{"movement": "dorsiflexion", "cycle": i // 2 + 1, "stroke": i % 2} for i in range(6)]
    controller.run_program(lines, [4, 5, 6, 7, 8, 9], trace, label="df")
    assert controller.wait_for_program(20.0).outcome is Outcome.COMPLETED
    progress = [e for e in controller.log.of(Progress) if e.lines_acked > 0]
    assert [e.source_line for e in progress] == [4, 5, 6, 7, 8, 9]
    assert progress[-1].trace == {"movement": "dorsiflexion", "cycle": 3, "stroke": 1}
    assert progress[-1].as_dict()["type"] == "progress"


def test_a_second_run_while_running_is_refused_and_bad_programs_too(make_sim, make_controller) -> None:
    sim = make_sim(time_factor=5.0)
    controller = make_controller(sim)
    with pytest.raises(ProgramRejected):
        controller.run_program([])
    with pytest.raises(ProgramRejected):
        controller.run_program(["G1X1F100", "G1X1?"])
    controller.run_program(["G1X10F600", "G1X0"])
    from opencpm.device.errors import InvalidState

    with pytest.raises(InvalidState):
        controller.run_program(["G1X1F100"])
    assert controller.wait_for_program(20.0).outcome is Outcome.COMPLETED


def test_feed_override_reaches_the_machine(make_sim, make_controller, wait_until) -> None:
    sim = make_sim(time_factor=2.0)
    controller = make_controller(sim)
    controller.run_program(["G1X40F600", "G1X0"], label="override")
    controller.feed_override(50)
    wait_until(lambda: controller.snapshot().overrides is not None and controller.snapshot().overrides[0] == 50, 5.0)
    controller.feed_override(120)
    wait_until(lambda: controller.snapshot().overrides[0] == 120, 5.0)
    from opencpm.device.errors import InvalidState

    with pytest.raises(InvalidState):
        controller.feed_override(500)
    controller.stop()
    assert controller.wait_for_program(10.0).outcome is Outcome.STOPPED


def test_every_run_first_restores_the_modes_the_limit_proof_assumes(make_sim, make_controller, wait_until) -> None:
    # GRBL keeps G20/G91 from one program to the next. Without the modal preamble the second
    # program's "X10" would mean 10 inches further, 259 mm instead of 10 mm.
    sim = make_sim(time_factor=40.0)
    controller = make_controller(sim)
    controller.run_program(["G1X5F600", "G91", "G20"], label="leaves G91 G20 behind")
    assert controller.wait_for_program(10.0).outcome is Outcome.COMPLETED
    controller.run_program(["G1X10F600"], label="absolute mm")
    finished = controller.wait_for_program(10.0)
    assert finished.outcome is Outcome.COMPLETED and finished.lines_total == 1
    wait_until(lambda: controller.snapshot().state is ControllerState.IDLE, 5.0)
    assert sim.position[:2] == (10.0, 0.0)


def test_a_run_from_outside_the_allowed_box_is_refused_before_any_byte(make_sim, make_controller, wait_until) -> None:
    from opencpm.motion.geometry import Box

    sim = make_sim(time_factor=20.0)
    controller = make_controller(sim)
    controller.jog_step(6.0, 0.0, 300.0)
    wait_until(lambda: controller.snapshot().state is ControllerState.IDLE and sim.position[0] > 5.9, 10.0)
    wait_until(lambda: (controller.snapshot().work or (0, 0))[0] > 5.9, 2.0)
    controller.set_allowed_box(Box(x_min=-5.0, x_max=5.0, y_min=-5.0, y_max=5.0))
    received = sim.stats.lines_received
    with pytest.raises(PositionUntrusted, match="outside the allowed region"):
        controller.run_program(["G1X0Y0F300"])
    time.sleep(0.1)
    assert sim.stats.lines_received == received
