"""The received-line handling (controller/receiving.py) against the simulator's core: an
`error:N` mid-stream holds at once and ends the run in error, the drain's `ok` completes it, an
alarm or a reset ends it with the outcome that says why (losing the position where it was
interrupted), an answer garbled on the wire fails the lines in flight, and every report is one
StatusEvent carrying the derived state."""

from __future__ import annotations

import pytest
from controller_rig import Rig
from machine_parts import MachineParts

from opencpm.device.controller.line_commands import LineCommands
from opencpm.device.controller.receiving import Receiver
from opencpm.device.controller.stopping import HOLD_TIMEOUT_S
from opencpm.device.events import (
    AlarmEvent,
    ControllerState,
    ErrorEvent,
    MessageEvent,
    Outcome,
    ProgramFinished,
    StatusEvent,
)
from opencpm.device.protocol import Ok, Realtime, parse_line
from opencpm.device.streamer import ProgramStream

S = ControllerState


class Receiving(MachineParts):
    """The parts and a Receiver, with the controller's loop reduced to polling and reading."""

    def __init__(self, rig: Rig | None = None) -> None:
        super().__init__(rig or Rig())
        self.resets = 0
        self.receiver = Receiver(self.parts, on_reset=self._reset_seen)
        self.connect()
        self.poller.request(self.rig.now)
        self.read()

    def _reset_seen(self) -> None:
        self.resets += 1

    def read(self) -> None:
        for message in self.rig.take():
            self.receiver.handle(message, self.rig.now)

    def run(self, seconds: float, step: float = 0.02) -> None:
        end = self.rig.now + seconds
        while self.rig.now < end:
            self.rig.advance(step)
            self.poller.tick(self.rig.now)
            self.stops.tick(self.rig.now)
            self.read()

    def start(self, lines: list[str]) -> None:
        self.runs.start(ProgramStream(lines, preamble=True, label="test"))
        self.runs.pump(self.rig.now)
        self.state.update("running")

    def finished(self) -> ProgramFinished:
        (finished,) = self.of_type(ProgramFinished)
        assert isinstance(finished, ProgramFinished)
        return finished


def test_an_error_mid_stream_holds_at_once_and_ends_the_run_in_error() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600", "G5X1", "G1X-40"])  # G5 (a spline) is not GRBL's
    parts.rig.advance(0.05)
    written = len(parts.rig.written)
    parts.read()  # ok, then error:N for the second line
    (error,) = parts.of_type(ErrorEvent)
    assert error.line == 2 and error.code > 0 and parts.grbl.last_error is error
    assert parts.finished().outcome is Outcome.ERROR
    assert parts.rig.written[written:].startswith(Realtime.FEED_HOLD), "held at once"
    assert parts.stops.error_stop and parts.state.hold_reason == "error on line 2: stopping"
    assert parts.state.current is S.HOLDING
    parts.run(3.0)  # Hold:0, then the reset; its banner ends the stop
    assert Realtime.SOFT_RESET in parts.rig.written and parts.resets == 1
    assert not parts.stops.stopping and parts.state.hold_reason == ""
    assert parts.rig.sim.stats.alarms == 0 and parts.trust.position_trusted
    assert parts.rig.sim.machine_position[0] > -40.0  # the line behind the error never ran
    assert parts.state.current is S.IDLE


def test_the_drain_ok_completes_the_run_and_asks_for_a_report() -> None:
    parts = Receiving()
    parts.start(["G1X-2F600"])
    parts.run(1.0)
    finished = parts.finished()
    assert finished.outcome is Outcome.COMPLETED and finished.lines_ok == 1
    assert parts.state.current is S.IDLE
    assert parts.grbl.tracker.work == pytest.approx((-2.0, 0.0, 0.0))
    statuses = parts.of_type(StatusEvent)
    assert statuses and isinstance(statuses[-1], StatusEvent)
    assert statuses[-1].state is S.IDLE and statuses[-1].work == pytest.approx((-2.0, 0.0))
    running = [e for e in statuses if isinstance(e, StatusEvent) and e.grbl_state == "Run"]
    assert running and all(e.state is S.RUNNING for e in running)


def test_an_unexpected_reset_ends_the_run_for_good_and_loses_the_position() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600", "G1X0"])
    parts.run(0.5)
    assert parts.grbl.moving
    parts.rig.sim.spontaneous_reset()
    parts.read()
    assert parts.finished().outcome is Outcome.RESET and parts.resets == 1
    assert not parts.trust.position_trusted
    assert parts.trust.untrusted_reason == "the controller reset during motion"
    warnings = [e.text for e in parts.of_type(MessageEvent) if isinstance(e, MessageEvent)]
    assert "the controller reset unexpectedly" in warnings
    assert parts.channel.empty and parts.poller.outstanding  # a report is asked for at once


def test_the_operators_stop_ends_the_run_stopped_and_keeps_the_position() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600", "G1X0"])
    parts.run(0.5)
    parts.motion.clean_stop(parts.rig.now, "stopped by the operator", parts.grbl.state, None)
    parts.run(2.0)
    assert parts.finished().outcome is Outcome.STOPPED and parts.resets == 1
    assert parts.trust.position_trusted and parts.rig.sim.stats.alarms == 0
    assert parts.of_type(AlarmEvent) == [] and parts.state.current is S.IDLE


def test_an_alarm_after_our_emergency_stop_ends_the_run_emergency_stopped() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600", "G1X0"])
    parts.run(0.5)
    parts.stops.emergency()  # 0x18 in motion: GRBL answers ALARM:3, then its banner
    parts.read()
    (alarm,) = parts.of_type(AlarmEvent)
    assert isinstance(alarm, AlarmEvent) and alarm.code == 3
    finished = parts.finished()
    assert finished.outcome is Outcome.EMERGENCY_STOPPED
    assert finished.alarm == {"code": 3, "message": alarm.meaning}
    assert not parts.trust.position_trusted and parts.state.current is S.ALARM


def test_an_alarm_nobody_caused_ends_the_run_in_alarm() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600"])
    parts.run(0.2)
    parts.receiver.handle(parse_line("ALARM:1"), parts.rig.now)  # a hard limit switch
    assert parts.finished().outcome is Outcome.ALARM
    assert not parts.trust.position_trusted and parts.grbl.critical_alarm
    assert parts.state.current is S.ALARM


def test_an_answer_garbled_on_the_wire_fails_the_run_it_belonged_to() -> None:
    parts = Receiving()
    parts.rig.sim.corrupt_next_line("ok")
    parts.start(["G1X-1F1000"])
    parts.run(3.0)
    finished = parts.finished()
    assert finished.outcome is Outcome.ERROR and "cannot be verified" in finished.reason
    assert parts.channel.empty
    warnings = [e.text for e in parts.of_type(MessageEvent) if isinstance(e, MessageEvent)]
    assert any("was lost on the wire" in text for text in warnings)
    assert any("unrecognised line from the controller" in text for text in warnings)


def test_a_stray_answer_is_dropped_and_feedback_is_kept() -> None:
    parts = Receiving()
    before = list(parts.events)
    parts.receiver.handle(Ok(), parts.rig.now)  # to a line lost in a reset: nobody waits
    assert parts.events == before and parts.channel.empty
    parts.receiver.handle(parse_line("[MSG:Reset to continue]"), parts.rig.now)
    assert parts.grbl.critical_alarm
    (feedback,) = parts.of_type(MessageEvent)
    assert isinstance(feedback, MessageEvent) and feedback.level == "feedback"
    assert parts.link.silence_changed(parts.rig.now + 10.0, deaf=parts.grbl.critical_alarm) is False


def test_a_line_command_error_fails_its_caller_and_is_the_last_error() -> None:
    parts = Receiving()
    future = LineCommands(parts.channel, parts.link.write).send("$X9", "unlock")
    parts.read()
    assert future.done() and future.exception() is not None
    assert parts.grbl.last_error is not None and parts.grbl.last_error.text == "$X9"


def test_a_report_from_before_the_stops_hold_still_shows_holding() -> None:
    parts = Receiving()
    parts.start(["G1X-20F600"])
    parts.run(0.5)
    parts.motion.clean_stop(
        parts.rig.now, "stopped", parts.grbl.state, None, timeout_s=HOLD_TIMEOUT_S
    )
    assert parts.stops.waiting_for_hold and parts.rig.written.endswith(b"!?")
    parts.read()  # a report from before the hold
    assert parts.state.current is S.HOLDING
