"""A connection's life on the parts (controller/lifecycle.py) against the simulator's core: each
turn polls, notices GRBL gone silent (and cancels a jog at once), cancels a hold-to-run jog
without keep-alive and resets a hold that never completes; a lost link ends the run for good
and loses the position only if the machine was moving."""

from __future__ import annotations

from controller_rig import Rig
from machine_parts import MachineParts

from opencpm.device.controller.lifecycle import Lifecycle
from opencpm.device.controller.line_commands import LineCommands
from opencpm.device.controller.receiving import Receiver
from opencpm.device.controller.stopping import HOLD_TIMEOUT_S
from opencpm.device.events import (
    ControllerState,
    Disconnected,
    MessageEvent,
    Outcome,
    ProgramFinished,
)
from opencpm.device.protocol import GrblState, Realtime
from opencpm.device.streamer import ProgramStream

S = ControllerState
KEEPALIVE_S = 0.5


class Living(MachineParts):
    """The parts, a Receiver and a Lifecycle: the controller's I/O loop without port or thread
    (`turn`: read what GRBL sent, then tick, as the loop does)."""

    def __init__(self) -> None:
        super().__init__(Rig())
        self.receiver = Receiver(self.parts, on_reset=lambda: None)
        self.life = Lifecycle(self.parts, jog_keepalive_s=KEEPALIVE_S)
        self.connect()
        self.turn()

    def turn(self) -> None:
        messages = self.rig.take()
        if messages:
            self.link.received(self.rig.now)
        for message in messages:
            self.receiver.handle(message, self.rig.now)
        self.life.tick(self.rig.now)

    def run(self, seconds: float, step: float = 0.02) -> None:
        end = self.rig.now + seconds
        while self.rig.now < end:
            self.rig.advance(step)
            self.turn()

    def warnings(self) -> list[str]:
        return [e.text for e in self.of_type(MessageEvent) if isinstance(e, MessageEvent)]


def test_each_turn_polls_and_a_silent_grbl_cancels_the_jog_at_once() -> None:
    living = Living()
    living.run(1.0)
    assert 8 <= living.rig.written.count(b"?") <= 11  # 10 Hz
    living.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, living.rig.now + 60.0, now=living.rig.now)
    living.state.update("jog")
    living.run(0.3)
    assert living.state.current is S.JOGGING and living.rig.sim.state == "Jog"
    living.rig.sim.stop_answering()
    written = len(living.rig.written)
    living.run(3.2)
    assert "the controller is not answering" in living.warnings()
    assert living.state.current is S.ERROR and living.link.silent
    assert Realtime.JOG_CANCEL in living.rig.written[written:]  # no `ok` to wait for
    assert living.jogs.hold_to_run is None
    living.rig.sim.resume_answering()
    living.run(0.5)
    assert not living.link.silent and living.state.current is not S.ERROR


def test_a_critical_alarm_is_not_silence_and_its_lost_poll_is_not_retried() -> None:
    living = Living()
    living.rig.sim.stop_answering()
    living.turn()  # the last report GRBL wrote
    sent = living.rig.written.count(b"?")
    living.grbl.critical_alarm = True  # GRBL deaf until a soft reset: it answers nothing
    living.run(4.0)
    assert not living.link.silent and "the controller is not answering" not in living.warnings()
    assert living.rig.written.count(b"?") == sent + 1  # one poll, never answered, not retried


def test_a_hold_to_run_jog_without_keep_alive_is_cancelled() -> None:
    living = Living()
    living.jogs.start(
        (0.0, 0.0), (1.0, 0.0), 300.0, living.rig.now + KEEPALIVE_S, now=living.rig.now
    )
    living.run(KEEPALIVE_S + 0.1)
    reason = f"hold-to-run jog expired: no keep-alive for {KEEPALIVE_S:g} s"
    assert living.state.hold_reason == reason and reason in living.warnings()
    living.run(1.0)
    assert living.rig.sim.state == "Idle" and living.state.current is S.IDLE
    assert living.rig.sim.stats.alarms == 0


def test_a_hold_that_never_completes_is_reset_anyway() -> None:
    living = Living()
    living.runs.start(ProgramStream(["G1X-40F600"], preamble=True))
    living.run(0.5)
    living.motion.clean_stop(living.rig.now, "stopped", living.grbl.state, None)
    living.rig.sim.stop_answering()  # no report will show Hold:0
    living.run(HOLD_TIMEOUT_S - 0.5)
    assert Realtime.SOFT_RESET not in living.rig.written
    living.run(1.0)
    assert Realtime.SOFT_RESET in living.rig.written and not living.stops.waiting_for_hold
    assert "hold did not complete: resetting" in living.warnings()


def test_a_link_lost_mid_run_ends_it_for_good_and_loses_the_position() -> None:
    living = Living()
    living.runs.start(ProgramStream(["G1X-40F600"], preamble=True))
    living.run(0.5)
    assert living.grbl.state is GrblState.RUN
    living.life.link_lost("cable pulled", living.rig.now)
    (finished,) = living.of_type(ProgramFinished)
    assert isinstance(finished, ProgramFinished)
    assert finished.outcome is Outcome.DISCONNECTED and finished.reason == "link lost: cable pulled"
    assert not living.trust.position_trusted
    assert living.of_type(Disconnected) and living.state.current is S.DISCONNECTED
    assert living.channel.empty and not living.poller.outstanding and living.grbl.state is None
    living.life.tick(living.rig.now + 1.0)  # no link: the timers do nothing
    assert living.rig.written.count(b"?") == living.rig.sim.stats.status_reports


def test_a_link_lost_at_rest_keeps_the_position_and_fails_the_waiting_command() -> None:
    living = Living()
    future = LineCommands(living.channel, living.link.write).send("$X", "unlock")
    living.life.link_lost("port vanished", living.rig.now)
    assert living.trust.position_trusted and living.of_type(ProgramFinished) == []
    assert future.done() and "the link to the controller was lost" in str(future.exception())
    events = len(living.events)
    living.life.link_lost("again", living.rig.now)  # not up: no second Disconnected
    assert len(living.of_type(Disconnected)) == 1 and len(living.events) == events


def test_a_connection_forgets_what_came_before_and_grbl_starting_in_alarm_is_untrusted() -> None:
    living = Living()
    living.life.link_lost("reconnecting", living.rig.now)
    living.life.opening()
    assert living.state.current is S.CONNECTING and living.link.connecting
    handshake = living.life.opened("sim://m", living.rig.now)
    assert living.stops.expected_reset == "connect" and living.connection.handshake is handshake
    living.grbl.state = GrblState.ALARM
    living.life.established(handshake.firmware, "sim://m", living.rig.now)
    assert living.link.up and living.stops.expected_reset is None
    assert not living.trust.position_trusted and living.state.current is S.ALARM
    assert living.trust.untrusted_reason == "the controller started in alarm"
