"""The jog pump (controller/jogging.py) against the simulator's core: one jog line in flight,
0x85 only after its `ok` (no ghost jog), hold-to-run increments and their keep-alive, and the
clamp along the requested vector."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from controller_rig import Rig
from hypothesis import given
from hypothesis import strategies as st

from opencpm.device.controller.jogging import (
    JOG_DT_S,
    MIN_FEED,
    JogBound,
    JogLine,
    JogPump,
    capped_feed,
    clamp_jog,
    jog_line,
    on_step_grid,
    rounded_target,
    trunc3,
)
from opencpm.device.controller.polling import StatusPoller
from opencpm.device.errors import InvalidState
from opencpm.device.protocol import Error, GrblState, Ok, PositionTracker, Status
from opencpm.device.streamer import LineChannel
from opencpm.motion.geometry import Box, published_ankle_profile

BOX = Box(x_min=-20.0, x_max=20.0, y_min=-10.0, y_max=10.0)
STEPS_PER_MM = (25.0, 25.0)  # the ankle preset's $100/$101: one step is 0.04 mm


class Jogger:
    """A jog pump on a rig, with the controller's line handling reduced to what it needs."""

    def __init__(self, rig: Rig, box: Box = BOX, bound: JogBound | None = None) -> None:
        self.rig = rig
        self.box = box
        self.channel = LineChannel()
        self.poller = StatusPoller(rig.write, 0.1)
        self.tracker = PositionTracker()
        self.pump = JogPump(
            self.channel,
            rig.write,
            self.poller,
            self.tracker,
            lambda: self.box,
            lambda: True,
            STEPS_PER_MM,
            bound,
        )
        self.errors: list[int] = []
        self.poller.request(rig.now)
        self.read()

    def read(self) -> None:
        for message in self.rig.take():
            if isinstance(message, (Ok, Error)):
                entry = self.channel.answered()
                assert entry is not None and isinstance(entry.tag, JogLine)
                if isinstance(message, Error):
                    self.errors.append(message.code)
                self.pump.on_answer(entry.tag, isinstance(message, Ok), self.rig.now)
            elif isinstance(message, Status):
                self.poller.on_report()
                self.tracker.update(message)
                self.pump.on_report(message.state is GrblState.JOG, message, now=self.rig.now)
                self.poller.send_queued(self.rig.now)

    def run(self, seconds: float, step: float = 0.01) -> None:
        end = self.rig.now + seconds
        while self.rig.now < end:
            self.rig.advance(step)
            self.poller.tick(self.rig.now)
            self.read()

    @property
    def grbl_jogging(self) -> bool:
        return self.rig.sim.state == "Jog"

    def sent_lines(self) -> list[bytes]:
        """The jog lines written, without the realtime bytes written between them."""
        lines = bytes(self.rig.written).replace(b"?", b"").replace(b"\x85", b"").split(b"\n")
        return [line for line in lines if line.startswith(b"$J=")]

    def run_until(self, predicate: Callable[[], bool], limit: float = 5.0) -> None:
        end = self.rig.now + limit
        while not predicate():
            assert self.rig.now < end, "condition not met in machine time"
            self.run(0.01)


def test_a_step_jog_is_clamped_along_the_vector_and_ends_where_it_was_sent() -> None:
    jogger = Jogger(Rig())
    request = jogger.pump.step(
        (0.0, 0.0), 40.0, 10.0, 300.0, now=jogger.rig.now
    )  # x would leave the box at 20
    assert request.clamped and request.target == (20.0, 5.0)  # not (20, 10): along the vector
    assert request.line == "$J=G21G91X20Y5F300"
    jogger.run(6.0)
    assert jogger.rig.sim.machine_position[:2] == (20.0, 5.0)
    assert not jogger.pump.active(jogger.grbl_jogging) and jogger.pump.target is None


def test_step_jogs_queue_behind_the_one_line_in_flight() -> None:
    jogger = Jogger(Rig())
    for _ in range(3):
        jogger.pump.step(jogger.pump.base(jogger.grbl_jogging), 1.0, 0.0, 300.0, now=jogger.rig.now)
    # The first line was answered at once (the simulator is synchronous), the others follow
    # one per `ok`: never two unanswered.
    assert jogger.channel.count <= 1
    jogger.run(2.0)
    assert jogger.sent_lines() == [b"$J=G21G91X1Y0F300"] * 3
    assert jogger.rig.sim.machine_position[:2] == (3.0, 0.0)


def test_the_cancel_waits_for_the_in_flight_lines_ok_so_no_ghost_jog_runs() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=jogger.rig.now)
    jogger.run(0.5)
    # The planner is full of increments and the last line waits, unanswered, in GRBL's RX
    # buffer: a cancel now would flush the planner and then run that line (the ghost jog).
    assert jogger.pump.line_in_flight
    jogger.pump.cancel(rig.now)
    assert b"\x85" not in rig.written and jogger.pump.cancel_pending
    jogger.run_until(lambda: not jogger.pump.cancel_pending)  # its `ok`, then 0x85
    assert rig.written.rindex(b"\x85") > rig.written.rindex(b"$J=")
    cancelled_at = rig.sim.machine_position[0]
    assert jogger.pump.stopping
    jogger.run(1.0)
    stopped_at = rig.sim.machine_position
    assert rig.sim.state == "Idle" and not jogger.pump.stopping
    braking = (300.0 / 60.0) ** 2 / (2 * 20.0)  # v^2 / 2a at the ankle's $120=20
    assert stopped_at[0] - cancelled_at <= braking + 0.05, "a ghost jog ran after the cancel"
    last = jogger.sent_lines()[-1]
    assert last.startswith(b"$J=") and b"\x85" not in last
    rig.advance(2.0)
    assert rig.sim.machine_position == stopped_at  # nothing ran after the cancel


def test_hold_to_run_sends_short_increments_until_the_edge_of_the_box() -> None:
    rig = Rig()
    jogger = Jogger(rig, Box(x_min=-5.0, x_max=2.0, y_min=-5.0, y_max=5.0))
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 60.0, now=jogger.rig.now)
    jogger.run(3.0)
    step = 300.0 / 60.0 * JOG_DT_S  # 0.2 mm of motion per line
    lines = jogger.sent_lines()
    assert lines[0] == f"$J=G21G91X{step:g}Y0F300".encode()
    assert len(lines) == math.ceil(2.0 / step)  # up to the edge, not beyond
    assert rig.sim.machine_position[0] == pytest.approx(2.0)


def test_a_hold_to_run_jog_expires_without_keep_alives() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.start((0.0, 0.0), (0.0, 1.0), 300.0, deadline=rig.now + 0.5, now=jogger.rig.now)
    assert not jogger.pump.expired(rig.now + 0.4)
    jogger.pump.keep_alive(rig.now + 1.0)
    assert not jogger.pump.expired(rig.now + 0.9) and jogger.pump.expired(rig.now + 1.1)
    jogger.pump.cancel(rig.now)
    with pytest.raises(InvalidState):
        jogger.pump.keep_alive(rig.now + 2.0)


def test_a_refused_jog_line_leaves_the_next_base_where_the_machine_is() -> None:
    rig = Rig(settings={22: 1, 20: 1})  # soft limits: a jog beyond travel is error:15
    rig.write(b"$X\n")
    rig.take()
    jogger = Jogger(rig, Box(x_min=-500.0, x_max=500.0, y_min=-500.0, y_max=500.0))
    request = jogger.pump.step(
        (0.0, 0.0), 10.0, 0.0, 300.0, now=jogger.rig.now
    )  # machine X > 0 is off-travel
    assert request.line is not None
    jogger.read()
    assert jogger.errors == [15] and rig.sim.machine_position[0] == 0.0
    assert jogger.pump.target == (0.0, 0.0)


def test_the_blind_cancel_sends_0x85_at_once_and_again_after_the_ok() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=jogger.rig.now)
    jogger.run(0.3)
    assert jogger.pump.line_in_flight
    jogger.pump.cancel_blind()
    assert rig.written.endswith(b"\x85") and jogger.pump.cancel_pending
    jogger.run_until(lambda: not jogger.pump.cancel_pending)
    assert rig.written.count(b"\x85") == 2
    jogger.run(1.0)
    stopped_at = rig.sim.machine_position
    rig.advance(1.0)
    assert rig.sim.state == "Idle" and rig.sim.machine_position == stopped_at


def test_feeds_must_be_positive_and_are_capped() -> None:
    assert capped_feed(500.0, 300.0) == 300.0 and capped_feed(120, 300.0) == 120.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidState):
            capped_feed(bad, 300.0)


@pytest.mark.parametrize("feed", [0.0004, 0.5, 0.999])
def test_a_feed_that_would_be_written_as_f0_or_below_grbls_minimum_is_refused(
    feed: float,
) -> None:
    with pytest.raises(InvalidState, match="at least 1 mm/min"):
        capped_feed(feed, 300.0)
    assert capped_feed(MIN_FEED, 300.0) == 1.0
    line = jog_line((0.0, 0.0), (1.0, 0.0), capped_feed(1.0004, 300.0))
    assert line == "$J=G21G91X1Y0F1"  # at least F1 once written: never F0
    rig = Rig()
    rig.write(f"{line}\n".encode())
    assert isinstance(rig.take()[0], Ok)  # GRBL takes it (F0 would be error:22)


def test_a_jog_that_moves_nothing_writes_no_line() -> None:
    assert jog_line((1.0, 1.0), (1.0004, 0.9996), 300.0) is None


def test_from_outside_the_box_an_axis_may_only_approach_it() -> None:
    outside = (30.0, 0.0)
    assert clamp_jog(BOX, outside, (25.0, 5.0)) == (25.0, 5.0)  # toward the box
    assert clamp_jog(BOX, outside, (35.0, 0.0)) == outside  # away from it: nothing


@given(
    st.tuples(st.floats(-19, 19), st.floats(-9, 9)),
    st.tuples(st.floats(-100, 100), st.floats(-100, 100)),
)
def test_a_clamped_rounded_jog_stays_in_the_box_and_on_the_vector(
    base: tuple[float, float], delta: tuple[float, float]
) -> None:
    wanted = (base[0] + delta[0], base[1] + delta[1])
    target = rounded_target(base, clamp_jog(BOX, base, wanted))
    assert BOX.contains(target[0], target[1], tolerance=1e-9)
    moved = (target[0] - base[0], target[1] - base[1])
    cross = moved[0] * delta[1] - moved[1] * delta[0]
    assert abs(cross) <= 2e-3 * (abs(delta[0]) + abs(delta[1]))  # on the line (3-decimal grid)
    assert moved[0] * delta[0] >= 0 and moved[1] * delta[1] >= 0  # never backwards


# ---- whole motor steps: GRBL rounds every target to the nearest step -----------------------


def test_a_jog_to_an_edge_between_two_steps_stops_on_the_last_step_inside() -> None:
    # x_max = 2.03 mm lies between steps 50 (2.00) and 51 (2.04): a target of 2.03 would be
    # rounded by GRBL to step 51, 0.01 mm outside the box.
    rig = Rig()
    jogger = Jogger(rig, Box(x_min=-5.0, x_max=2.03, y_min=-5.0, y_max=5.0))
    request = jogger.pump.step((0.0, 0.0), 5.0, 0.0, 300.0, now=jogger.rig.now)
    assert request.clamped and request.target == (2.0, 0.0)
    assert request.line == "$J=G21G91X2Y0F300"
    jogger.run(3.0)
    assert rig.sim.machine_position[0] == 2.0


def test_hold_to_run_stops_on_the_last_whole_step_inside() -> None:
    rig = Rig()
    jogger = Jogger(rig, Box(x_min=-5.0, x_max=1.03, y_min=-5.0, y_max=5.0))
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 60.0, now=jogger.rig.now)
    jogger.run(3.0)
    assert rig.sim.machine_position[0] == 1.0  # 1.04 (the step nearest 1.03) is outside


def test_a_target_safely_between_steps_is_left_to_grbls_rounding() -> None:
    # Not near an edge: the target is sent as clamped, whatever step GRBL rounds it to.
    assert on_step_grid(BOX, (0.0, 0.0), (1.013, -0.5), (0.0, 0.0), STEPS_PER_MM) == (1.013, -0.5)


def _landings(base: float, target: float, offset: float, spm: float) -> set[int]:
    """The steps GRBL may land on for the line from `base` to `target` (work, mm): it adds the
    offset as written (truncated to 3 decimals) to where it is, and rounds to the nearest step
    (both neighbours when it is a tie, or within a float's error of one)."""
    machine = (base + trunc3(target - base) + offset) * spm
    return {math.floor(machine + 0.5 + 1e-9), math.ceil(machine - 0.5 - 1e-9)}


grid_mm = st.integers(-1000, 1000).map(lambda n: n / 25.0)  # positions on the step grid


@given(
    base=st.tuples(grid_mm, grid_mm),
    wco=st.tuples(grid_mm, grid_mm),
    delta=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
    edges=st.tuples(
        st.floats(-30, -0.001), st.floats(0.001, 30), st.floats(-30, -0.001), st.floats(0.001, 30)
    ),
)
def test_no_jog_line_can_land_outside_the_allowed_region(
    base: tuple[float, float],
    wco: tuple[float, float],
    delta: tuple[float, float],
    edges: tuple[float, float, float, float],
) -> None:
    # The box's edges anywhere (patient limits are not on the step grid); the base where GRBL
    # reported it (on the grid), inside the box or not; the work offset where a zero was set.
    box = Box(x_min=edges[0], x_max=edges[1], y_min=edges[2], y_max=edges[3])
    wanted = (base[0] + delta[0], base[1] + delta[1])
    clamped = rounded_target(base, clamp_jog(box, base, wanted))
    target = on_step_grid(box, base, clamped, wco, STEPS_PER_MM)
    lows = (min(box.x_min, base[0]), min(box.y_min, base[1]))
    highs = (max(box.x_max, base[0]), max(box.y_max, base[1]))
    for axis in (0, 1):
        spm = STEPS_PER_MM[axis]
        for step in _landings(base[axis], target[axis], wco[axis], spm):
            landed = step / spm - wco[axis]
            assert lows[axis] - 1e-9 <= landed <= highs[axis] + 1e-9
        # Never beyond the clamp, never backwards, and short of it by less than one step.
        moved, wanted_move = target[axis] - base[axis], clamped[axis] - base[axis]
        assert moved * wanted_move >= 0 and abs(moved) <= abs(wanted_move) + 1e-9
        assert abs(wanted_move - moved) <= 1.0 / spm + 1e-3


# ---- what the controller asks the pump before a jog command, and on its timers -------------


def test_the_next_jogs_base_is_planned_reported_or_unknown_while_a_cancel_stops() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    assert jogger.pump.base_source(jogger.grbl_jogging) == "report"  # nothing under way
    jogger.pump.step((0.0, 0.0), 5.0, 0.0, 300.0, now=jogger.rig.now)
    assert jogger.pump.base_source(jogger.grbl_jogging) == "planned"
    jogger.pump.cancel(rig.now)
    assert jogger.pump.base_source(jogger.grbl_jogging) is None  # stopping short: wait
    jogger.run_until(lambda: not jogger.pump.stopping)
    assert jogger.pump.base_source(jogger.grbl_jogging) == "report"


def test_step_jogs_queue_but_nothing_joins_a_hold_to_run_jog_or_a_cancel() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.step((0.0, 0.0), 5.0, 0.0, 300.0, now=jogger.rig.now)
    jogger.pump.require_another(continuous=False)  # another step jog queues
    with pytest.raises(InvalidState, match="wait for the previous jog"):
        jogger.pump.require_another(continuous=True)
    jogger.pump.cancel(rig.now)
    jogger.run_until(lambda: not jogger.pump.active(jogger.grbl_jogging))
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=jogger.rig.now)
    with pytest.raises(InvalidState, match="continuous jog is active"):
        jogger.pump.require_another(continuous=False)


def test_an_expired_hold_to_run_jog_is_cancelled_the_ghost_free_way() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 0.3, now=jogger.rig.now)
    jogger.run(0.2)
    assert not jogger.pump.expire(rig.now)
    jogger.run(0.15)
    assert jogger.pump.expire(rig.now) and jogger.pump.hold_to_run is None
    assert not jogger.pump.expire(rig.now)  # once
    jogger.run_until(lambda: not jogger.pump.active(jogger.grbl_jogging))
    assert rig.written.rindex(b"\x85") > rig.written.rindex(b"$J=")  # after the last line
    assert rig.sim.state == "Idle"


def test_silence_cancels_a_jog_at_once_and_otherwise_forgets_the_bookkeeping() -> None:
    rig = Rig()
    jogger = Jogger(rig)
    jogger.pump.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=jogger.rig.now)
    jogger.run(0.3)
    jogger.pump.on_silence(jogger.grbl_jogging)
    assert rig.written.endswith(b"\x85") and jogger.pump.hold_to_run is None
    idle = Jogger(Rig())
    idle.pump.on_silence(idle.grbl_jogging)
    assert b"\x85" not in idle.rig.written and not idle.pump.active(idle.grbl_jogging)


def test_a_bounded_step_jog_goes_out_in_pieces_on_the_clock_it_is_given() -> None:
    # Every time the pump judges (the gate's planned motion ahead) is the `now` it is given:
    # here the rig's clock alone, which the wall clock does not move.
    rig = Rig()
    bound = JogBound(published_ankle_profile().grbl, 0.5)
    jogger = Jogger(rig, bound=bound)
    request = jogger.pump.step((0.0, 0.0), 8.0, 0.0, 300.0, now=rig.now)  # 1.6 s of motion
    assert request.target == (8.0, 0.0)
    assert rig.written.count(b"$J=") == 1  # the first piece; the others wait for the bound
    jogger.run(4.0)
    pieces = rig.written.count(b"$J=")
    assert pieces >= 4 and rig.sim.machine_position[0] == pytest.approx(8.0)
    assert not jogger.pump.active(jogger.grbl_jogging)
