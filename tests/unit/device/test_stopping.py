"""The stop sequences (controller/stopping.py) against the simulator's core: the clean stop
resets only once a report requested after its hold shows the machine at rest, so GRBL raises
no alarm and keeps the position; a hold that never completes is reset anyway."""

from __future__ import annotations

from controller_rig import Rig

from opencpm.device.controller.jogging import JogLine, JogPump
from opencpm.device.controller.polling import StatusPoller
from opencpm.device.controller.running import Runs
from opencpm.device.controller.stopping import HOLD_TIMEOUT_S, MotionStops, StopSequence
from opencpm.device.errors import NotConnected
from opencpm.device.events import DeviceEvent, Outcome
from opencpm.device.protocol import Alarm, Banner, Error, GrblState, Ok, PositionTracker, Status
from opencpm.device.streamer import LineChannel, StreamTag
from opencpm.motion.geometry import Box, published_ankle_profile


class Stopper:
    """A poller and a stop sequence on a rig, with the controller's loop reduced to what they
    need: every status report goes to the poller, then to the stop sequence."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.poller = StatusPoller(rig.write, 0.1)
        self.stops = StopSequence(rig.write, self.poller)
        self.seen: list[object] = []
        self.resets: list[str | None] = []  # what each banner was expected for

    def read(self) -> None:
        for message in self.rig.take():
            self.seen.append(message)
            if isinstance(message, Status):
                self.poller.on_report()
                self.stops.on_report(message)
                self.poller.send_queued(self.rig.now)
            elif isinstance(message, Banner):
                self.resets.append(self.stops.on_banner())
                self.poller.reset()

    def run(self, seconds: float, step: float = 0.02) -> None:
        end = self.rig.now + seconds
        while self.rig.now < end:
            self.rig.advance(step)
            self.poller.tick(self.rig.now)
            self.read()


def moving_rig() -> Rig:
    rig = Rig()
    rig.write(b"G1X-60F1000\n")
    rig.advance(1.0)
    assert rig.sim.state == "Run" and [type(m).__name__ for m in rig.take()] == ["Ok"]
    return rig


def test_the_clean_stop_resets_only_at_rest_and_keeps_the_position() -> None:
    rig = moving_rig()
    stopper = Stopper(rig)
    stopper.stops.clean_stop(rig.now, moving=True, held=False, timeout_s=HOLD_TIMEOUT_S)
    assert rig.written.endswith(b"!?") and stopper.stops.waiting_for_hold
    stopper.run(0.3)
    assert rig.sim.state_text == "Hold:1" and b"\x18" not in rig.written  # still decelerating
    stopper.run(1.0)
    assert b"\x18" in rig.written and not stopper.stops.waiting_for_hold
    assert stopper.resets == ["stop"] and not stopper.stops.stopping  # its banner came back
    assert rig.sim.stats.alarms == 0 and not rig.sim.position_lost
    assert rig.sim.state == "Idle" and rig.sim.planner.empty
    assert not any(isinstance(m, Alarm) for m in stopper.seen)


def test_a_report_from_before_the_hold_does_not_complete_the_stop() -> None:
    rig = moving_rig()
    stopper = Stopper(rig)
    stopper.poller.request(rig.now)  # a `?` in flight: its report shows Run
    rig.sim.feed(b"!")  # GRBL is already holding: `held`
    rig.advance(2.0)  # at rest by now, but the report read next was written before
    stopper.stops.clean_stop(rig.now, moving=True, held=True, timeout_s=HOLD_TIMEOUT_S)
    assert not rig.written.endswith(b"!")  # no second hold
    (stale,) = [m for m in rig.take() if isinstance(m, Status)]
    assert stale.state is GrblState.RUN
    stopper.poller.on_report()
    stopper.stops.on_report(stale)
    assert stopper.stops.waiting_for_hold and b"\x18" not in rig.written
    stopper.poller.send_queued(rig.now)  # the request asked after the hold goes out now
    stopper.read()
    assert b"\x18" in rig.written and rig.sim.stats.alarms == 0


def test_lines_acknowledged_while_the_hold_decelerates_never_run() -> None:
    rig = moving_rig()
    stopper = Stopper(rig)
    stopper.stops.clean_stop(rig.now, moving=True, held=False, timeout_s=HOLD_TIMEOUT_S)
    rig.write(b"G1X-61\nG1X-62\n")  # still read and planned during Hold:1
    stopper.run(1.5)
    oks = [m for m in stopper.seen if type(m).__name__ == "Ok"]
    assert len(oks) == 2 and b"\x18" in rig.written
    stopped_at = rig.sim.machine_position
    rig.advance(2.0)
    assert rig.sim.machine_position == stopped_at and stopped_at[0] > -60.0


def test_a_stop_with_nothing_moving_resets_at_once() -> None:
    rig = Rig()
    stopper = Stopper(rig)
    stopper.stops.clean_stop(rig.now, moving=False, held=False, timeout_s=HOLD_TIMEOUT_S)
    assert rig.written == b"\x18" and stopper.stops.stopping
    stopper.read()
    assert stopper.resets == ["stop"] and not stopper.stops.stopping
    assert rig.sim.stats.alarms == 0


def test_the_stop_after_an_error_holds_an_idle_machine_before_it_starts_what_it_buffered() -> None:
    rig = Rig()
    stopper = Stopper(rig)
    stopper.stops.stop_after_error(rig.now, in_alarm=False)  # last report: Idle
    assert stopper.stops.error_stop and rig.written.startswith(b"!")
    rig.write(b"G1X-5F1000\n")  # a line behind the failed one, still in the RX buffer
    stopper.run(0.5)
    assert b"\x18" in rig.written and rig.sim.machine_position == (0.0, 0.0, 0.0)
    assert rig.sim.stats.alarms == 0 and not stopper.stops.error_stop


def test_a_hold_that_never_completes_is_reset_after_its_timeout() -> None:
    rig = moving_rig()
    stopper = Stopper(rig)
    rig.sim.stop_answering()  # no report will ever show Hold:0
    stopper.stops.clean_stop(rig.now, moving=True, held=False, timeout_s=2.0)
    assert not stopper.stops.tick(rig.now + 1.9)
    assert stopper.stops.tick(rig.now + 2.1)
    assert rig.written.endswith(b"\x18") and stopper.stops.expected_reset == "emergency"


def test_the_emergency_stop_resets_at_once_and_grbl_loses_the_position() -> None:
    rig = moving_rig()
    stopper = Stopper(rig)
    stopper.stops.emergency()
    stopper.read()
    assert any(isinstance(m, Alarm) and m.code == 3 for m in stopper.seen)
    assert rig.sim.position_lost


def test_what_a_reset_was_for_is_told_once_by_its_banner() -> None:
    rig = Rig()
    stops = StopSequence(rig.write, StatusPoller(rig.write, 0.1))
    stops.soft_reset("unlock")
    assert stops.busy and not stops.stopping
    assert stops.on_banner() == "unlock"
    assert stops.on_banner() is None  # the next one nobody asked for
    stops.hold()
    assert stops.hold_sent
    stops.cycle_start()
    assert not stops.hold_sent and rig.written.endswith(b"!~")


# ---- MotionStops: the stops applied to the run and the jog under way ----------------------


class HeldGate:
    """A LineGate that admits nothing until `allowed` program lines may go."""

    allowed = 0

    def admits(self, index: int, now: float) -> bool:
        return index < self.allowed

    def on_sent(self, index: int, now: float) -> None:
        pass

    def on_answer(self, index: int, ok: bool, now: float) -> None:
        pass

    def on_status(self, status: Status, now: float) -> None:
        pass


class Machine:
    """Stops, a jog pump and a run slot on a rig, with the controller's line handling reduced
    to what they need; `state` is what the last report said."""

    def __init__(self, rig: Rig, gate: HeldGate | None = None) -> None:
        self.rig = rig
        self.channel = LineChannel()
        self.poller = StatusPoller(rig.write, 0.1)
        self.tracker = PositionTracker()
        self.events: list[DeviceEvent] = []
        self.stops = StopSequence(rig.write, self.poller)
        box = Box(x_min=-50.0, x_max=50.0, y_min=-50.0, y_max=50.0)
        self.jogs = JogPump(
            self.channel,
            rig.write,
            self.poller,
            self.tracker,
            lambda: box,
            lambda: True,
            (25.0, 25.0),
        )
        self.runs = Runs(
            machine="m",
            channel=self.channel,
            write=rig.write,
            emit=self.events.append,
            settings=published_ankle_profile().grbl,
            max_motion_ahead_s=None,
            gate=None if gate is None else (lambda stream: gate),
            on_finished=lambda: None,
        )
        self.motion = MotionStops(self.stops, self.jogs, self.runs)
        self.state: GrblState | None = None
        self.substate: int | None = None
        self.alarms: list[int] = []
        self.poller.request(rig.now)
        self.read()

    def read(self) -> None:
        for message in self.rig.take():
            if isinstance(message, (Ok, Error)):
                entry = self.channel.answered()
                assert entry is not None
                ok = isinstance(message, Ok)
                if isinstance(entry.tag, JogLine):
                    self.jogs.on_answer(entry.tag, ok, self.rig.now)
                elif isinstance(entry.tag, StreamTag):
                    self.runs.on_answer(entry.tag, ok, getattr(message, "code", None), self.rig.now)
            elif isinstance(message, Status):
                self.poller.on_report()
                self.state, self.substate = message.state, message.substate
                self.tracker.update(message)
                self.stops.on_report(message)
                self.jogs.on_report(message.state is GrblState.JOG, now=self.rig.now)
                self.poller.send_queued(self.rig.now)
            elif isinstance(message, Alarm):
                self.alarms.append(message.code)
            elif isinstance(message, Banner):
                self.stops.on_banner()
                self.poller.reset()
                self.state, self.substate = GrblState.IDLE, None

    def run(self, seconds: float, step: float = 0.01) -> None:
        end = self.rig.now + seconds
        while self.rig.now < end:
            self.rig.advance(step)
            self.poller.tick(self.rig.now)
            self.stops.tick(self.rig.now)
            self.read()
            self.runs.pump(self.rig.now)
            self.jogs.pump(self.rig.now)


def a_gated_line_just_answered() -> Machine:
    """A run that waited at its gate (the last report said Idle), then sent one long line,
    already answered: GRBL has planned it and starts moving, and no report has said so."""
    rig = Rig()
    gate = HeldGate()
    machine = Machine(rig, gate)
    stream = machine.runs.program_stream(
        ["G1X-30F600", "G1X0"], None, None, label="gated", send_and_wait=False, start=(0, 0)
    )
    machine.runs.start(stream)
    machine.run(0.2)
    assert machine.state is GrblState.IDLE and stream.lines_sent == 0
    gate.allowed = 1
    machine.runs.pump(rig.now)
    machine.read()  # its `ok`
    assert machine.channel.empty and stream.lines_acked == 1 and machine.state is GrblState.IDLE
    rig.advance(0.05)
    assert rig.sim.state == "Run"
    return machine


def test_the_clean_stop_holds_first_once_a_gated_run_has_sent_a_line() -> None:
    machine = a_gated_line_just_answered()
    rig = machine.rig
    assert machine.motion.may_be_moving(machine.state, machine.substate)
    machine.motion.clean_stop(rig.now, "stopped by the operator", machine.state, machine.substate)
    assert b"\x18" not in rig.written and rig.written.endswith(b"!?")
    last = machine.runs.last
    assert last is not None and last.outcome is Outcome.STOPPED
    machine.run(2.0)
    assert b"\x18" in rig.written and not machine.stops.stopping
    assert machine.alarms == [] and not rig.sim.position_lost and rig.sim.state == "Idle"


def test_with_nothing_under_way_the_clean_stop_resets_at_once() -> None:
    machine = Machine(Rig())
    assert machine.state is GrblState.IDLE
    assert not machine.motion.may_be_moving(machine.state, machine.substate)
    machine.motion.clean_stop(machine.rig.now, "stop", machine.state, machine.substate)
    assert machine.rig.written.endswith(b"\x18") and not machine.stops.waiting_for_hold
    machine.run(0.2)
    assert machine.alarms == [] and not machine.stops.stopping


def test_the_hold_pauses_a_gated_run_and_holds_grbl_although_the_report_said_idle() -> None:
    machine = a_gated_line_just_answered()
    rig = machine.rig
    run = machine.runs.current
    assert run is not None
    machine.motion.hold(rig.now, machine.state, machine.substate, silent=False)
    assert run.stream.paused and rig.written.endswith(b"!")
    machine.run(2.0)
    assert rig.sim.state_text == "Hold:0"


def test_the_hold_during_a_jog_is_the_ghost_free_cancel() -> None:
    rig = Rig()
    machine = Machine(rig)
    machine.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=machine.rig.now)
    machine.run(0.3)
    assert machine.jogs.line_in_flight
    machine.motion.hold(rig.now, machine.state, machine.substate, silent=False)
    assert b"!" not in rig.written and b"\x85" not in rig.written  # 0x85 waits for the `ok`
    machine.run(1.0)
    assert rig.written.count(b"\x85") == 1 and rig.sim.state == "Idle"


def test_a_silent_controller_gets_every_stop_byte_at_once() -> None:
    rig = Rig()
    machine = Machine(rig)
    machine.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=machine.rig.now)
    machine.run(0.3)
    machine.motion.hold(rig.now, machine.state, machine.substate, silent=True)
    assert rig.written.endswith(b"!\x85") and machine.stops.hold_sent


def test_the_emergency_stop_ends_the_run_and_resets_now() -> None:
    machine = a_gated_line_just_answered()
    machine.motion.emergency_stop(machine.rig.now)
    last = machine.runs.last
    assert last is not None and last.outcome is Outcome.EMERGENCY_STOPPED
    assert machine.rig.written.endswith(b"\x18") and machine.stops.expected_reset == "emergency"
    machine.read()
    assert machine.alarms == [3]  # it was moving: GRBL says the position is lost


def test_before_close_a_jog_line_in_flight_is_cancelled_after_its_ok() -> None:
    rig = Rig()
    machine = Machine(rig)
    machine.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=machine.rig.now)
    machine.run(0.3)
    assert machine.jogs.line_in_flight
    waits = machine.motion.before_close(
        rig.now, machine.state, machine.substate, stuck=False, timeout_s=4.0
    )
    assert waits and b"\x85" not in rig.written
    machine.run(0.5)
    assert b"\x85" in rig.written and not machine.jogs.cancel_pending


def test_before_close_a_run_is_stopped_cleanly_or_only_held_when_stuck() -> None:
    machine = a_gated_line_just_answered()
    rig = machine.rig
    assert not machine.motion.before_close(
        rig.now, machine.state, machine.substate, stuck=True, timeout_s=4.0
    )
    assert rig.written.endswith(b"!") and machine.runs.active  # the caller halts the run
    stuck_free = a_gated_line_just_answered()
    stuck_free.motion.before_close(
        stuck_free.rig.now, stuck_free.state, stuck_free.substate, stuck=False, timeout_s=4.0
    )
    assert stuck_free.stops.waiting_for_hold and not stuck_free.runs.active
    stuck_free.run(2.0)
    assert stuck_free.alarms == [] and b"\x18" in stuck_free.rig.written


def test_close_halts_a_jog_line_left_unanswered_and_nothing_once_its_ok_came() -> None:
    rig = Rig()
    machine = Machine(rig)
    machine.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=rig.now)
    machine.run(0.3)
    assert machine.jogs.line_in_flight
    waits = machine.motion.close(
        rig.now, machine.state, machine.substate, link_up=True, stuck=False, timeout_s=4.0
    )
    assert waits is True and b"\x85" not in rig.written
    # No `ok` read yet: the line must never run.
    assert machine.motion.halt_unanswered_jog(link_up=True)
    assert rig.written.endswith(b"!\x18") and machine.stops.expected_reset == "emergency"
    answered = Machine(Rig())
    answered.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=answered.rig.now + 10, now=0.0)
    answered.run(0.3)
    assert answered.motion.close(
        answered.rig.now, answered.state, answered.substate, link_up=True, stuck=False, timeout_s=4
    )
    answered.run(0.5)  # the `ok`, then 0x85
    written = len(answered.rig.written)
    assert not answered.motion.halt_unanswered_jog(link_up=True)
    assert len(answered.rig.written) == written and b"\x18" not in answered.rig.written


def test_close_without_a_link_or_with_a_failing_port_sends_nothing_and_says_so() -> None:
    machine = a_gated_line_just_answered()
    rig = machine.rig
    written = len(rig.written)
    assert (
        machine.motion.close(
            rig.now, machine.state, machine.substate, link_up=False, stuck=False, timeout_s=4.0
        )
        is None
    )
    assert len(rig.written) == written and machine.runs.active  # the caller halts the run

    def broken(data: bytes) -> None:
        raise NotConnected("m: the port is gone")

    failing = MotionStops(StopSequence(broken, machine.poller), machine.jogs, machine.runs)
    assert (
        failing.close(
            rig.now, machine.state, machine.substate, link_up=True, stuck=False, timeout_s=4.0
        )
        is None
    )
    assert not failing.halt_unanswered_jog(link_up=False)


def test_a_run_report_with_nothing_of_ours_under_way_is_stale_until_a_run_or_jog_starts() -> None:
    rig = Rig()
    machine = Machine(rig)
    assert machine.state is GrblState.IDLE and not machine.runs.active
    # A report from before the last run ended still says Run: a fresh one is asked first.
    assert machine.motion.stale_run(GrblState.RUN)
    assert not machine.motion.stale_run(GrblState.IDLE)
    assert not machine.motion.stale_run(GrblState.JOG)
    machine.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, deadline=rig.now + 10.0, now=rig.now)
    assert not machine.motion.stale_run(GrblState.RUN)  # our jog may be what moves
    ran = a_gated_line_just_answered()
    assert ran.runs.active and not ran.motion.stale_run(GrblState.RUN)


def test_the_resume_after_a_hold_starts_grbl_again_and_unpauses_the_run() -> None:
    machine = a_gated_line_just_answered()
    rig = machine.rig
    run = machine.runs.current
    assert run is not None
    machine.motion.hold(rig.now, machine.state, machine.substate, silent=False)
    machine.run(1.0)
    assert rig.sim.state_text == "Hold:0" and machine.state is GrblState.HOLD
    machine.motion.resume(machine.state)
    assert rig.written.endswith(b"~") and not machine.stops.hold_sent
    assert not run.stream.paused
    machine.run(0.2)
    assert rig.sim.state == "Run"


def test_the_resume_sends_cycle_start_only_when_grbl_is_held_or_a_hold_is_out() -> None:
    machine = Machine(Rig())
    assert machine.state is GrblState.IDLE
    written = len(machine.rig.written)
    machine.motion.resume(machine.state)
    assert len(machine.rig.written) == written  # an idle GRBL: nothing to start
    machine.stops.hold()  # a hold sent, not yet reported
    machine.motion.resume(machine.state)
    assert machine.rig.written.endswith(b"!~") and not machine.stops.hold_sent
