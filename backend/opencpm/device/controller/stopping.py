"""The stop sequences: hold, clean stop, stop after an error, emergency stop, and what each soft
reset was for.

GRBL's rules (docs/grbl.md#feed-hold-resume-and-soft-reset) and the ones this module keeps:

- `!` holds: GRBL decelerates (`Hold:1`) and then stays suspended (`Hold:0`) until `~`. While
  it decelerates it still reads and plans lines; once stopped it reads none.
- A soft reset (0x18) flushes the RX buffer and the planner. While the steppers turn it raises
  ALARM:3 and the position is lost; at rest (`Hold:0`, `Idle`) it keeps the position and raises
  no alarm. So the clean stop (docs/safety.md#clean-stop) is `!`, then a report *requested
  after the hold* (polling.py: a report to an earlier `?` may show the machine before the
  hold) that shows it stopped, then 0x18. A hold that never completes is reset anyway after
  its timeout: stopping beats keeping the position.
- After `error:N` mid-stream (docs/safety.md#stop-after-an-error) lines behind the failed one
  may already be in GRBL's buffers: the same sequence runs at once, `!` also in Idle (GRBL then
  holds before starting what it buffered), and a resume is refused meanwhile.
- The emergency stop (docs/safety.md#emergency-stop) is 0x18 at once.
- Every soft reset records why it was sent (`expected_reset`): the banner that follows tells
  an operator's stop from a reset nobody asked for (a power glitch), which loses the position.

`MotionStops` applies them to what is under way (docs/safety.md#clean-stop): the operator's
hold and its resume, clean stop and emergency stop, and the stop before the port closes
(`close`, then `halt_unanswered_jog` if the jog cancel's `ok` never came), each deciding from
the run (running.py), the jog (jogging.py) and the last report whether GRBL may be moving:
- Lines of ours in GRBL's buffer start moving even if the last report said Idle, and with a
  LineGate every line sent may be answered while its blocks still wait in the planner (the
  last report, from while the run waited at the gate, said Idle). So once a run or a jog has
  sent a line, GRBL may be moving: the hold goes out, and the clean stop holds before it
  resets (a reset in motion is ALARM:3 and loses the position).
- A hold during a jog is the ghost-free jog cancel; while GRBL is not answering every stop byte
  goes out at once, without waiting for an answer (docs/faults.md#controller-silent).

Plain objects: not thread-safe, called under the controller's lock, given `now`, writing
through `write(bytes)`; the controller checks that a command is allowed, then delegates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from ..errors import NotConnected
from ..events import Outcome
from ..protocol import GrblState, Realtime, Status, grbl_moving
from .jogging import JogPump
from .polling import StatusPoller
from .running import Runs

HOLD_TIMEOUT_S = 15.0  # a clean stop that never reaches Hold:0 falls back to a reset

# Why a soft reset was sent: the operator's clean stop, an emergency stop (or a fallback that
# may interrupt motion), clearing a critical alarm before `$X`, or the connect handshake.
ResetReason = Literal["stop", "emergency", "unlock", "connect"]


class StopSequence:
    """Holds and soft resets, and the clean stop between them; see the module docstring."""

    def __init__(self, write: Callable[[bytes], None], poller: StatusPoller) -> None:
        self._write = write
        self._poller = poller
        self.hold_sent = False  # a `!` went out and no `~` or reset since (reports may lag)
        self.expected_reset: ResetReason | None = None
        self.error_stop = False  # the clean stop after a mid-stream error is under way
        self._hold_ticket: int | None = None  # reset once a report to this request is at rest
        self._deadline = 0.0

    # ---- state -------------------------------------------------------------------------------

    @property
    def waiting_for_hold(self) -> bool:
        """A clean stop has held and waits for a report showing the machine at rest."""
        return self._hold_ticket is not None

    @property
    def stopping(self) -> bool:
        """A clean or emergency stop is under way (until its reset's banner)."""
        return self._hold_ticket is not None or self.expected_reset in ("stop", "emergency")

    @property
    def busy(self) -> bool:
        """A stop is under way or a reset has been sent (for whatever reason)."""
        return self._hold_ticket is not None or self.expected_reset is not None

    # ---- the bytes -----------------------------------------------------------------------------

    def hold(self) -> None:
        """`!`: a feed hold (during a jog GRBL takes it as a jog cancel)."""
        self.hold_sent = True
        self._write(Realtime.FEED_HOLD)

    def cycle_start(self) -> None:
        """`~`: resume after a hold."""
        self._write(Realtime.CYCLE_START)
        self.hold_sent = False

    def soft_reset(self, why: ResetReason) -> None:
        """0x18, remembering why (the banner that answers it is expected)."""
        self.expected_reset = why
        self.hold_sent = False
        self._write(Realtime.SOFT_RESET)

    # ---- sequences -----------------------------------------------------------------------------

    def clean_stop(self, now: float, *, moving: bool, held: bool, timeout_s: float) -> None:
        """Stop keeping the position. `moving`: GRBL may be moving or about to (lines in its
        buffer, a hold already sent); then hold (unless `held`: GRBL already holds) and reset
        once a report requested after the hold shows it at rest, or after `timeout_s`.
        Otherwise reset at once."""
        if not moving:
            self.soft_reset("stop")
            return
        if not held:
            self.hold()
        self._hold_ticket = self._poller.request(now, force=True)
        self._deadline = now + timeout_s

    def stop_after_error(self, now: float, *, in_alarm: bool) -> None:
        """The clean stop after `error:N` mid-stream, whatever the last report said; no `!` in
        Alarm (GRBL is locked: nothing runs, and the reset still clears the buffers)."""
        self.error_stop = True
        if not in_alarm:
            self.hold()
        self._hold_ticket = self._poller.request(now, force=True)
        self._deadline = now + HOLD_TIMEOUT_S

    def emergency(self) -> None:
        """0x18 now: in motion GRBL raises ALARM:3 and the position is lost."""
        self._hold_ticket = None
        self.soft_reset("emergency")

    def halt_unanswered(self) -> None:
        """`!` then 0x18 without waiting for anything: a line that may still be in GRBL's
        buffer must never run (the position is lost if it was moving)."""
        self.hold()
        self.soft_reset("emergency")

    # ---- what GRBL says --------------------------------------------------------------------------

    def on_report(self, status: Status) -> None:
        """A clean stop resets once a report requested after its hold shows the machine at
        rest: held, door closed or idle (a reset then keeps the position); in any other
        state at rest (Alarm, Check...) there is nothing left to stop."""
        ticket = self._hold_ticket
        if ticket is None or not self._poller.has_report(ticket) or status.moving:
            return
        self._hold_ticket = None
        if status.state in (GrblState.HOLD, GrblState.DOOR, GrblState.IDLE):
            self.soft_reset("stop")

    def tick(self, now: float) -> bool:
        """True when a hold did not complete in time: the reset was sent anyway."""
        if self._hold_ticket is None or now <= self._deadline:
            return False
        self._hold_ticket = None
        self.soft_reset("emergency")
        return True

    def on_alarm(self) -> None:
        """GRBL is in alarm: nothing holds any more, the stop after an error is over."""
        self.hold_sent = False
        self._hold_ticket = None
        self.error_stop = False

    def on_banner(self) -> ResetReason | None:
        """GRBL restarted: the sequence under way is over. Returns why the reset was sent
        (None: nobody asked for it)."""
        expected, self.expected_reset = self.expected_reset, None
        self._hold_ticket = None
        self.error_stop = False
        return expected

    def on_connect(self) -> None:
        """A new connection: its handshake may reset GRBL."""
        self.expected_reset = "connect"
        self.hold_sent = False

    def on_link_lost(self) -> None:
        self._hold_ticket = None
        self.error_stop = False
        self.expected_reset = None


class MotionStops:
    """The stops applied to the run and the jog under way; see the module docstring."""

    def __init__(self, stops: StopSequence, jogs: JogPump, runs: Runs) -> None:
        self.stops = stops
        self._jogs = jogs
        self._runs = runs

    def jogging(self, state: GrblState | None) -> bool:
        return self._jogs.active(state is GrblState.JOG)

    def under_way(self, state: GrblState | None, substate: int | None) -> bool:
        """A run or a jog of ours is under way, or the last report said GRBL moves."""
        return self._runs.active or self.jogging(state) or grbl_moving(state, substate)

    def may_be_moving(self, state: GrblState | None, substate: int | None) -> bool:
        """GRBL may be moving or about to: the last report said so, a hold is out (reports may
        lag behind it), a jog is under way, or the run under way has sent a line."""
        run = self._runs.current
        return (
            grbl_moving(state, substate)
            or self.stops.hold_sent
            or self.jogging(state)
            or (run is not None and run.started is not None)
        )

    def stale_run(self, state: GrblState | None) -> bool:
        """The last report says Run with no run or jog of ours: it is one from before the last
        run ended, and a `!` sent to an idle GRBL would suspend it in Hold:0 until someone
        stops it. The caller asks for a fresh report before `hold` (where waiting is possible;
        elsewhere holding is the safe side)."""
        return state is GrblState.RUN and not self.jogging(state) and not self._runs.active

    def hold(
        self, now: float, state: GrblState | None, substate: int | None, *, silent: bool
    ) -> None:
        """The operator's hold: cancel a jog, pause the run (and hold GRBL once it may be
        moving), or hold a motion the last report shows. `silent`: GRBL is not answering."""
        jogging = self.jogging(state)
        run = self._runs.current
        if run is not None:
            run.stream.paused = True
        if silent and self.under_way(state, substate):
            # Our bytes may still reach GRBL: `!` (during a jog GRBL takes it as a jog cancel),
            # then 0x85 at once, and again after the in-flight jog line's `ok` if it comes.
            self.stops.hold()
            if jogging:
                self._jogs.cancel_blind()
        elif jogging:
            self._jogs.cancel(now)
        elif run is not None:
            # Lines in GRBL's buffer start moving even if the last report said Idle: a hold
            # keeps them from starting (Hold:0) until resume or stop.
            if state in (GrblState.RUN, GrblState.HOLD) or run.started is not None:
                self.stops.hold()
        elif state is GrblState.RUN:
            self.stops.hold()

    def resume(self, state: GrblState | None) -> None:
        """After the operator's hold: `~` when GRBL is held (or at the door) or a hold of ours
        is out, and the paused run may send its lines again (the caller pumps it)."""
        if state in (GrblState.HOLD, GrblState.DOOR) or self.stops.hold_sent:
            self.stops.cycle_start()
        if (run := self._runs.current) is not None:
            run.stream.paused = False

    def clean_stop(
        self,
        now: float,
        reason: str,
        state: GrblState | None,
        substate: int | None,
        *,
        timeout_s: float = HOLD_TIMEOUT_S,
    ) -> None:
        """End the run as `stopped`, forget the jog, then hold and reset once a report shows
        GRBL at rest (at once when nothing may be moving)."""
        moving = self.may_be_moving(state, substate)
        self._runs.halt(Outcome.STOPPED, reason, now)
        self._jogs.drop()
        self.stops.clean_stop(now, moving=moving, held=state is GrblState.HOLD, timeout_s=timeout_s)

    def emergency_stop(self, now: float) -> None:
        """End the run as `emergency stopped`, forget the jog, reset now."""
        self._runs.halt(Outcome.EMERGENCY_STOPPED, "emergency stop", now)
        self._jogs.drop()
        self.stops.emergency()

    def before_close(
        self,
        now: float,
        state: GrblState | None,
        substate: int | None,
        *,
        stuck: bool,
        timeout_s: float,
    ) -> bool:
        """Leave nothing moving before the port closes: the ghost-free jog cancel, or the clean
        stop of a run (only a hold when `stuck`, in alarm or connecting, where a reset could
        not complete; nothing when a stop is already under way: the caller waits for it).
        True when the jog cancel still waits for the in-flight line's `ok`."""
        if self.jogging(state):
            self._jogs.cancel(now)
            return self._jogs.cancel_pending
        if state is GrblState.RUN or self._runs.active:
            if self.stops.busy:
                return False
            if stuck:
                self.stops.hold()
                return False
            self.clean_stop(now, "the controller was closed", state, substate, timeout_s=timeout_s)
        return False

    def close(
        self,
        now: float,
        state: GrblState | None,
        substate: int | None,
        *,
        link_up: bool,
        stuck: bool,
        timeout_s: float,
    ) -> bool | None:
        """`before_close` while the link is up: True when the jog cancel waits for its `ok`;
        None when nothing could be sent (no link, or the port failed on the way)."""
        if not link_up:
            return None
        try:
            return self.before_close(now, state, substate, stuck=stuck, timeout_s=timeout_s)
        except NotConnected:
            return None

    def halt_unanswered_jog(self, *, link_up: bool) -> bool:
        """After `close` and a wait for the in-flight jog line's `ok`: if the cancel still waits
        for it, `!` then 0x18 so that the line never runs. True when they went out (the position
        is then lost, as after any reset in motion)."""
        if not self._jogs.cancel_pending or not link_up:
            return False
        try:
            self.stops.halt_unanswered()
        except NotConnected:
            return False
        return True
