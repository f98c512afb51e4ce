"""One line received from GRBL, folded into the controller's parts: who it answers, what it
ends, and what is announced.

- `ok` / `error:N` answer the oldest line in flight (streamer.py's LineChannel): a program line
  (the run, running.py), a jog line (jogging.py), a handshake line (handshake.py) or a line
  command (line_commands.py); an answer nobody waits for (to a line lost in a reset) is
  dropped. Every `error:N` becomes the last error (reported.py).
- `error:N` to a program line starts the stop after an error at once
  (docs/safety.md#stop-after-an-error): lines behind it may already be in GRBL's buffers, so
  `!` goes out whatever the last report said, and the run ends `error`. The drain's `ok`
  completes the run (a report is asked for, to show where it ended).
- A status report answers the poller (polling.py), then reaches the handshake, the stop
  sequence, the run and the jog in that order, and becomes a StatusEvent. Reports that show
  answers lost on the wire (lost_answers.py, docs/faults.md#lost-answers) fail the lines in
  flight; a run among them ends `error`, since nobody can tell its `ok` from an `error:N`.
- `ALARM:N` ends the run (`alarm`, or `emergency stopped` after our emergency stop), forgets
  the jog, ends the stop sequence, and loses the position for the alarms that lose steps
  (docs/safety.md#untrusted-position).
- A banner (GRBL restarted) fails every line in flight and ends whatever was under way. A
  reset nobody asked for (docs/faults.md#unexpected-reset) ends the run for good (`reset`) and
  loses the position if it interrupted motion; the operator's stop ends it `stopped`, an
  emergency stop `emergency stopped`.
- After every line the state is derived again (state.py).

Plain object: not thread-safe, called under the controller's lock, given `now`, writing
through the parts' `write(bytes)`, announcing through `emit(event)`; `on_reset()` tells the
controller a banner came back (a caller of unlock waits for it).
"""

from __future__ import annotations

from collections.abc import Callable

from .. import protocol as p
from ..events import MessageEvent, Outcome
from ..streamer import LineChannel, StreamTag
from .connection import Connection
from .guards import POSITION_LOST_ALARMS
from .handshake import HandshakeLine
from .jogging import JogLine, JogPump
from .line_commands import CommandLine, LineCommands
from .link import Link
from .lost_answers import LostAnswerWatch
from .parts import Parts
from .running import Runs
from .snapshot import status_event

G = p.GrblState


def pump(link: Link, runs: Runs, jogs: JogPump, now: float) -> None:
    """Write what may go now: the run's lines (only with the link up) and the jog's."""
    if link.up:
        runs.pump(now)
    jogs.pump(now)


def fail_in_flight(channel: LineChannel, connection: Connection, jogs: JogPump, why: str) -> None:
    """Every line in flight will never be answered (a reset, a lost link, a lost answer): the
    channel forgets them and whoever waits for one is told `why`."""
    LineCommands.lines_lost(channel.clear(), why)
    connection.lines_lost(why)
    jogs.lines_lost()


class Receiver:
    """See the module docstring."""

    def __init__(
        self,
        parts: Parts,
        on_reset: Callable[[], None],
    ) -> None:
        self._link, self._channel, self._poller = parts.link, parts.channel, parts.poller
        self._grbl, self._trust, self._stops = parts.grbl, parts.trust, parts.stops
        self._runs, self._jogs, self._connection = parts.runs, parts.jogs, parts.connection
        self._state, self._emit = parts.state, parts.emit
        self._on_reset = on_reset
        self._lost_answers = LostAnswerWatch(parts.channel)

    def handle(self, message: p.GrblMessage, now: float) -> None:
        """One parsed line from GRBL, received at `now`."""
        self._connection.collect(message)
        if isinstance(message, (p.Ok, p.Error)):
            self._on_answer(message, now)
        elif isinstance(message, p.Status):
            self._on_status(message, now)
        elif isinstance(message, p.Alarm):
            self._on_alarm(message, now)
        elif isinstance(message, p.Banner):
            self._on_banner(now)
        elif isinstance(message, p.Feedback):
            self._grbl.on_feedback(message.text)
            self._emit(MessageEvent(text=message.text, level="feedback"))
        elif isinstance(message, p.Unknown) and message.raw.strip():
            self._emit(
                MessageEvent(
                    text=f"unrecognised line from the controller: {message.raw!r}", level="warning"
                )
            )
        self._state.update()

    def fail_in_flight(self, why: str) -> None:
        fail_in_flight(self._channel, self._connection, self._jogs, why)

    # ---- answers -------------------------------------------------------------------------------

    def _on_answer(self, message: p.Ok | p.Error, now: float) -> None:
        entry = self._channel.answered()
        ok = isinstance(message, p.Ok)
        code = None if isinstance(message, p.Ok) else message.code
        if entry is None:
            return  # a stray answer (e.g. to a line lost in a reset): nothing waits for it
        tag = entry.tag
        if isinstance(tag, StreamTag):
            self._on_stream_answer(tag, ok, code, entry.text, now)
        elif isinstance(tag, JogLine):
            if not ok:
                self._grbl.error(code, entry.text)
            self._jogs.on_answer(tag, ok, now)
        elif isinstance(tag, HandshakeLine):
            if not ok:
                self._grbl.error(code, entry.text)
            self._connection.on_answer(tag, ok, code, now)
        elif isinstance(tag, CommandLine):
            if not ok:
                self._grbl.error(code, entry.text)
            tag.answered(ok, code)

    def _on_stream_answer(
        self, tag: StreamTag, ok: bool, code: int | None, text: str, now: float
    ) -> None:
        answer = self._runs.on_answer(tag, ok, code, now)
        if answer is None:
            return  # a line of a run that has already ended
        if answer.error is not None:
            err = answer.error
            self._grbl.error(err.code, text, line=err.line)
            # Lines after the failed one may already be in GRBL's RX buffer or planner; none
            # of them may ever run. Whatever the last report said (it may be a stale Idle with
            # the planner still moving), complete the clean stop at once: hold, Hold:0, reset.
            self._state.hold_reason = f"error on line {err.line}: stopping"
            self._stops.stop_after_error(now, in_alarm=self._grbl.state is G.ALARM)
            self._runs.finish(Outcome.ERROR, tag.stream.halt_reason, now)
        elif answer.completed:
            self._poller.request(now)
            self._runs.finish(Outcome.COMPLETED, "completed", now)
        else:
            pump(self._link, self._runs, self._jogs, now)

    # ---- reports -------------------------------------------------------------------------------

    def _on_status(self, status: p.Status, now: float) -> None:
        answered = self._poller.on_report()
        asked_at = answered.asked_at
        tracked = self._grbl.on_status(status)
        self._connection.on_report()
        # A clean stop resets only once a report asked for after the hold shows it complete.
        self._stops.on_report(status)
        self._runs.on_status(status, now)
        self._jogs.on_report(status.state is G.JOG, status, now=now)
        if tracked is not None and self._link.up:
            state = self._state.derive()
            self._emit(status_event(state, status, tracked, self._grbl.overrides))
        if asked_at is not None and self._lost_answers.lost(
            status,
            asked_at=asked_at,
            last_line_write=self._link.last_line_write,
            planner_blocks=self._connection.planner_blocks,
            now=now,
        ):
            self._recover_lost_answers(now)
        if self._link.up:
            self._poller.send_queued(now)

    def _recover_lost_answers(self, now: float) -> None:
        count = self._channel.count
        lost_run = any(isinstance(e.tag, StreamTag) for e in self._channel.in_flight())
        self._lost_answers.reset()
        self.fail_in_flight("its answer was lost")
        reason = f"the controller's answer to {count} line(s) was lost on the wire (line noise?)"
        self._emit(MessageEvent(text=reason, level="warning"))
        if lost_run:
            # An `ok` or an `error:N`? Nobody can tell now: the run cannot be called complete.
            self._runs.halt(Outcome.ERROR, reason + "; the run cannot be verified", now)

    # ---- alarms and resets ---------------------------------------------------------------------

    def _on_alarm(self, alarm: p.Alarm, now: float) -> None:
        event = self._grbl.on_alarm(alarm)
        if alarm.code in POSITION_LOST_ALARMS:
            self._trust.lose_position(f"ALARM:{alarm.code}: {alarm.meaning}")
        emergency = self._stops.expected_reset == "emergency"
        outcome = Outcome.EMERGENCY_STOPPED if emergency else Outcome.ALARM
        self._runs.halt(outcome, f"ALARM:{alarm.code}: {alarm.meaning}", now, event)
        self._jogs.drop()
        self._stops.on_alarm()

    def _on_banner(self, now: float) -> None:
        expected = self._stops.on_banner()
        was_moving = self._grbl.moving
        running = self._runs.active
        self.fail_in_flight("the controller reset")
        self._grbl.on_banner()
        self._poller.reset()
        self._jogs.forget()
        self._state.hold_reason = ""
        self._on_reset()
        self._connection.on_banner(now)
        if expected is None and self._link.up:
            # Nobody asked for this reset (power glitch, watchdog, another program): the
            # stream stops for good, and a reset that interrupted motion loses the position.
            self._emit(MessageEvent(text="the controller reset unexpectedly", level="warning"))
            if was_moving or running:
                self._trust.lose_position("the controller reset during motion")
            self._runs.halt(Outcome.RESET, "the controller reset during the run", now)
        elif expected == "stop":
            self._runs.halt(Outcome.STOPPED, "stopped by the operator", now)
        elif expected == "emergency":
            self._runs.halt(Outcome.EMERGENCY_STOPPED, "emergency stop", now)
        if self._link.up:
            self._poller.request(now)
