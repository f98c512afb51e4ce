"""One GRBL machine: connection, status polling, program runs, stops, jogs — and typed events.

Public surface (everything else is private; the machine manager, the API and the WebSocket use
only this):

    Controller(port_url, profile, *, baud=115200, name="machine", poll_hz=10.0, reconnect=True,
               jog_feed_cap=300.0, silence_timeout_s=3.0, jog_keepalive_s=0.5,
               line_gate=None,      line_gate(stream) -> LineGate | None, for every run
               max_motion_ahead_s=None)  the time-bounded streamer (motion_ahead.py): every
                                    program is cut for it and streamed within it; the
                                    machine manager and `opencpm program run` turn it on
    start()                    connect in the background; keeps reconnecting with back-off
    close()                    stop a run cleanly, stop the I/O thread, close the port
                               (idempotent)
    subscribe(callback) -> unsubscribe()   callback(DeviceEvent), run on the controller's
                               thread: keep it quick and do not wait in it for commands
    snapshot() -> ControllerSnapshot       consistent copy of the state; `.as_dict()` JSON-able
    wait_connected(timeout) -> bool ; wait_for_program(timeout) -> ProgramFinished | None
    run_program(lines, line_numbers=None, trace=None, label="", *, send_and_wait=False,
                start=(0.0, 0.0), max_feed_override=100)
    hold(reason=None) ; resume() ; stop() ; emergency_stop()
    wait_stopped(timeout) -> bool          until a stop under way has reset the machine
    unlock() ; set_work_zero() ; confirm_position() ; go_to_zero(feed) ; feed_override(percent)
    acknowledge_settings()
    fresh_position(timeout) -> PositionReport   the position from a report requested now
    jog_step(dx, dy, feed) -> JogRequest ; jog_start(dir_x, dir_y, feed) ; jog_continue()
    jog_release()
    set_allowed_box(box | None) ; allowed_box()

The commands are listed once, in device/commands.py. Every method is thread-safe. A command
not allowed in the current state raises a `DeviceError` subclass (errors.py) with a plain
message and changes nothing. Commands that need GRBL's answer (unlock, set_work_zero) block the
caller until it arrives (a few ms), except when called from an event callback, where they
return without waiting.

How it works. One I/O thread per machine reads the port, hands each line to the receiver
(receiving.py), and runs the timers and the connect handshake; the parts it drives are plain
objects called under one lock (the package docstring lists them). This class owns the lock,
the thread, the events and the checks. Commands from other threads write to the port directly
under the same lock, so a hold or an emergency stop goes out at once. Events are queued under
the lock and delivered by the I/O thread, in order, outside the lock (delivery.py).

The safety rules this class keeps across its parts, each with where it is enforced and the test
that shows it: docs/safety.md#link-loss-and-reconnect, docs/safety.md#fresh-status-reports,
docs/safety.md#clean-stop, docs/safety.md#stop-after-an-error,
docs/safety.md#untrusted-position, docs/safety.md#settings-mismatch,
docs/safety.md#ghost-free-jog-cancel, docs/safety.md#controller-not-answering and
docs/safety.md#shutdown; the sender bugs they prevent: docs/grbl.md#sender-bugs-these-rules-prevent.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from opencpm.motion.geometry import Box, DeviceProfile
from opencpm.motion.split import check_bound

from .. import protocol as p
from ..errors import (
    CommandFailed,
    InvalidState,
    NotConnected,
    PositionUntrusted,
    StoppedOnError,
    TransportError,
)
from ..events import (
    ControllerState,
    MessageEvent,
    Outcome,
    ProgramFinished,
    Reconnecting,
)
from ..streamer import ProgramStream
from ..transport import DEFAULT_BAUD, Transport
from .delivery import Callback, EventDelivery
from .guards import require_jog_allowed, require_ready_to_move
from .handshake import RESET_BANNER_WAIT_S
from .jogging import JogRequest, capped_feed
from .lifecycle import Lifecycle
from .line_commands import LineCommands
from .parts import build_parts
from .receiving import Receiver, pump
from .running import LineGate
from .snapshot import ControllerSnapshot, PositionReport, controller_snapshot, position_report

S = ControllerState
G = p.GrblState

DEFAULT_JOG_FEED_CAP = 300.0  # mm/min: manual moves with a patient on the machine stay slow
# A hold-to-run jog lives only while its keep-alives (jog_continue, every 250 ms from the
# browser) arrive: a lost release message must not leave the machine jogging (heartbeats keep
# the control lease, not the jog). Two missed keep-alives end it.
JOG_KEEPALIVE_S = 0.5
SILENCE_TIMEOUT_S = 3.0  # no byte for this long while polling: "controller not answering"
CLOSE_JOG_WAIT_S = 0.5  # close(): how long to wait for the in-flight jog line's `ok`
JOG_STOP_WAIT_S = 2.0  # a jog requested while the last one is being cancelled waits this long
FRESH_STATUS_WAIT_S = 1.0  # run / go to zero: how long to wait for a report requested now
CLOSE_STOP_WAIT_S = 5.0  # close(): how long a clean stop of a run may take (decelerate + reset)
BACKOFF_S = (0.2, 0.5, 1.0, 2.0, 5.0)

_T = TypeVar("_T")


class Controller:
    """One GRBL machine behind one port. See the module docstring for the public surface."""

    def __init__(
        self,
        port_url: str,
        profile: DeviceProfile,
        *,
        baud: int = DEFAULT_BAUD,
        name: str = "machine",
        poll_hz: float = 10.0,
        reconnect: bool = True,
        jog_feed_cap: float = DEFAULT_JOG_FEED_CAP,
        silence_timeout_s: float = SILENCE_TIMEOUT_S,
        jog_keepalive_s: float = JOG_KEEPALIVE_S,
        line_gate: Callable[[ProgramStream], LineGate | None] | None = None,
        max_motion_ahead_s: float | None = None,
    ) -> None:
        if not 1.0 <= poll_hz <= 20.0:
            raise ValueError("poll_hz must be between 1 and 20 (GRBL: no more than 5-10 Hz)")
        self.name = name
        self.port_url = port_url
        self.profile = profile
        self.reconnect = reconnect
        self.poll_interval = 1.0 / poll_hz
        self.jog_feed_cap = min(jog_feed_cap, profile.max_rate())
        self.silence_timeout_s = silence_timeout_s
        if not 0.1 <= jog_keepalive_s <= 2.0:
            raise ValueError("jog_keepalive_s must be between 0.1 and 2 seconds")
        self.jog_keepalive_s = jog_keepalive_s
        self.max_motion_ahead_s = (
            None if max_motion_ahead_s is None else check_bound(max_motion_ahead_s)
        )
        self._transport = Transport(port_url, baud)
        self._lock = threading.RLock()
        self._delivery = EventDelivery(name, self._lock)
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._connected_event = threading.Event()
        self._program_done = threading.Condition(self._lock)
        self._banner_seen = threading.Event()  # for unlock(): its reset's banner came back

        parts = build_parts(
            profile,
            name=name,
            port_url=port_url,
            write=self._transport.write,
            clock=time.monotonic,
            emit=self._delivery.emit,
            poll_interval=self.poll_interval,
            silence_timeout_s=silence_timeout_s,
            line_gate=line_gate,
            max_motion_ahead_s=self.max_motion_ahead_s,
            on_finished=self._program_done.notify_all,
        )
        self._parts = parts
        self._link, self._channel, self._commands = parts.link, parts.channel, parts.commands
        self._poller, self._connection, self._grbl = parts.poller, parts.connection, parts.grbl
        self._trust, self._stops, self._runs = parts.trust, parts.stops, parts.runs
        self._box, self._jogs, self._motion = parts.box, parts.jogs, parts.motion
        self._state = parts.state
        self._receiver = Receiver(parts, on_reset=self._banner_seen.set)
        self._lifecycle = Lifecycle(parts, jog_keepalive_s=jog_keepalive_s)

    # =========================================================================================
    # lifecycle and observation
    # =========================================================================================

    def start(self) -> None:
        """Start the I/O thread; it connects and keeps reconnecting until `close()`."""
        with self._lock:
            if self._thread is not None:
                return
            self._closing.clear()
            self._thread = threading.Thread(
                target=self._main, name=f"grbl-{self.name}", daemon=True
            )
            self._state.set(S.CONNECTING, "starting")
        self._thread.start()

    def close(self) -> None:
        """Stop the I/O thread and release the port. Nothing is left to move unattended: a run
        is stopped cleanly and a jog cancelled the ghost-free way (`MotionStops.close` and
        `MotionStops.halt_unanswered_jog`: which bytes, in which order). A stop of a run, or one
        already under way (e.g. after Ctrl-C), is waited for up to CLOSE_STOP_WAIT_S, the jog
        line's `ok` up to CLOSE_JOG_WAIT_S; the run ends with outcome `stopped`."""
        with self._lock:
            now = time.monotonic()
            wait_for_jog = self._motion.close(
                now,
                self._grbl.state,
                self._grbl.substate,
                link_up=self._link.up,
                stuck=self._state.current in (S.ALARM, S.CONNECTING),
                # The reset fallback (no Hold:0 in time) must still fit in the wait.
                timeout_s=CLOSE_STOP_WAIT_S - 1.0,
            )
            if wait_for_jog is not None and self._stops.stopping:
                self._state.update("stopping")
            self._runs.halt(Outcome.STOPPED, "the controller was closed", now)
        if wait_for_jog:
            if self._waits_allowed() and self._thread_alive():
                self._wait_for(
                    lambda: True if not self._jogs.cancel_pending or not self._link.up else None,
                    CLOSE_JOG_WAIT_S,
                )
            with self._lock:
                if self._motion.halt_unanswered_jog(link_up=self._link.up):
                    self._trust.lose_position(
                        "the controller was closed while a jog line was unanswered"
                    )
        if self._waits_allowed():
            self.wait_stopped(CLOSE_STOP_WAIT_S)
        self._closing.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        with self._lock:
            self._transport.close()
            self._thread = None
            self._link.up = False
            self._state.set(S.DISCONNECTED, "closed")
        self._delivery.dispatch()

    def wait_stopped(self, timeout: float) -> bool:
        """Block until a clean stop or an emergency stop under way has finished (the hold
        reached Hold:0 and the reset's banner came back: nothing left in the planner). True at
        once when no stop is under way; False after `timeout` or when the link is gone."""

        def stopped() -> bool | None:
            if not self._stops.stopping:
                return True
            return False if not self._link.up or not self._thread_alive() else None

        return self._wait_for(stopped, timeout, interval=0.01) or False

    def __enter__(self) -> Controller:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def simulator(self) -> Any:
        """The simulator behind a sim:// URL (None for real ports)."""
        return self._transport.simulator

    def subscribe(self, callback: Callback) -> Callable[[], None]:
        """callback(event) for every later event, on the controller's thread (delivery.py)."""
        return self._delivery.subscribe(callback)

    def wait_connected(self, timeout: float) -> bool:
        """True once connected; False after `timeout`, or as soon as a controller without
        `reconnect` has given up (see `snapshot().link_error` for why)."""
        deadline = time.monotonic() + timeout
        while not self._connected_event.wait(min(0.05, max(0.0, deadline - time.monotonic()))):
            thread = self._thread
            if time.monotonic() >= deadline or thread is None or not thread.is_alive():
                return self._connected_event.is_set()
        return True

    def wait_for_program(self, timeout: float) -> ProgramFinished | None:
        """Block until the current (or last) run has finished; its ProgramFinished event."""
        deadline = time.monotonic() + timeout
        with self._program_done:
            while self._runs.active:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._program_done.wait(remaining)
            return self._runs.last

    def snapshot(self) -> ControllerSnapshot:
        with self._lock:
            return controller_snapshot(
                self._parts, name=self.name, port=self.port_url, now=time.monotonic()
            )

    # =========================================================================================
    # commands
    # =========================================================================================

    def run_program(
        self,
        lines: Sequence[str],
        line_numbers: Sequence[int] | None = None,
        trace: Sequence[Any] | None = None,
        label: str = "",
        *,
        send_and_wait: bool = False,
        start: tuple[float, float] = (0.0, 0.0),
        max_feed_override: int = 100,
    ) -> None:
        """Stream a validated program (cleaned lines, e.g. `Toolpath.lines`). Returns at once;
        follow it with Progress / ProgramFinished events or `wait_for_program`.

        `start` is the point (work coordinates, mm) the program's limit proof started from:
        the workpiece zero for everything `motion.envelope.check` proves. A program is only
        streamed from there (within half a motor step): its first move, its G91 moves and its
        I/J arcs all depend on where it starts (NotAtProgramStart otherwise).

        `max_feed_override` (100-200 %): how far the feed override may raise this program's
        feeds. Its proof checked the feeds as written, against the patient's and the
        machine's feed caps; only the caller knows the headroom below those caps. Slowing
        down (10-100 %) is always allowed."""
        if not isinstance(max_feed_override, int) or not 100 <= max_feed_override <= 200:
            raise InvalidState("max_feed_override must be a whole percentage from 100 to 200")
        stream = self._runs.program_stream(
            lines, line_numbers, trace, label=label, send_and_wait=send_and_wait, start=start
        )
        self._require_fresh_position("run a program")
        with self._lock:
            self._require_ready_to_move("run a program")
            self._box.require_at_start(self._grbl.tracker.work, start)
            self._box.require_inside(self._grbl.tracker.work, "run a program")
            stream.check_fits(self._channel.rx_size)
            self._start_run_locked(stream, max_feed_override)
        self._dispatch_if_idle_thread()

    def go_to_zero(self, feed: float) -> None:
        """Move in a straight line to the workpiece zero at `feed`, capped to the jog feed cap
        (an unscripted move, often with the patient on the machine: as slow as a jog).

        Only from inside the allowed box: the box is convex and holds the zero, so the
        straight line stays inside it. From outside, jog back in first (jogs toward the box
        are allowed)."""
        feed = capped_feed(feed, self.jog_feed_cap)
        self._require_fresh_position("go to zero")
        with self._lock:
            self._require_ready_to_move("go to zero")
            self._box.require_inside(self._grbl.tracker.work, "go to zero")
            self._start_run_locked(self._runs.go_to_zero_stream(self._grbl.tracker.work, feed))
        self._dispatch_if_idle_thread()

    def hold(self, reason: str | None = None) -> None:
        """Feed hold: decelerate and keep the position. While jogging: cancel the jog. A report
        saying Run with nothing of ours under way is refreshed first (`MotionStops.stale_run`);
        which bytes go out is `MotionStops.hold`."""
        with self._lock:
            self._require_connected()
            stale_run = self._motion.stale_run(self._grbl.state)
        if stale_run and self._waits_allowed():
            self._wait_fresh_status(FRESH_STATUS_WAIT_S)
        with self._lock:
            self._require_connected()
            moving = self._motion_active_locked()
            if self._state.current not in (S.RUNNING, S.JOGGING, S.HOLDING) and not moving:
                raise InvalidState(f"nothing to hold: the machine is {self._state.current.value}")
            self._state.hold_reason = reason or "operator hold"
            self._motion.hold(
                time.monotonic(), self._grbl.state, self._grbl.substate, silent=self._link.silent
            )
            self._delivery.emit(
                MessageEvent(text=f"hold: {self._state.hold_reason}", level="warning")
            )
            self._poll_now_locked()
            self._state.update(self._state.hold_reason)
        self._dispatch_if_idle_thread()

    def _motion_active_locked(self) -> bool:
        """A run or a jog is under way, or the last report said the machine moves."""
        return self._motion.under_way(self._grbl.state, self._grbl.substate)

    def resume(self) -> None:
        """Resume after a hold (`~`); lines held back by the hold are sent again."""
        with self._lock:
            self._require_connected()
            if self._stops.error_stop:
                raise StoppedOnError("the program stopped on an error; only stop is possible")
            if self._state.current is not S.HOLDING and self._state.current is not S.DOOR:
                raise InvalidState(f"nothing to resume: the machine is {self._state.current.value}")
            if self._stops.busy:
                raise InvalidState("the machine is stopping")
            self._motion.resume(self._grbl.state)
            self._state.hold_reason = ""
            self._poll_now_locked()
            self._pump_locked()
            self._state.update("resumed")
        self._dispatch_if_idle_thread()

    def stop(self) -> None:
        """Clean stop: hold, wait for Hold:0, soft reset. The position is kept, no alarm.
        Returns at once; the run ends with outcome `stopped`."""
        with self._lock:
            self._require_connected()
            if self._state.current in (S.ALARM, S.CONNECTING):
                raise InvalidState(
                    f"cannot stop cleanly in {self._state.current.value}: "
                    "use unlock or emergency stop"
                )
            if self._stops.waiting_for_hold or self._stops.expected_reset == "stop":
                return  # a clean stop is already under way (e.g. the one after an error)
            # The I/O thread finishes it; without Hold:0 in HOLD_TIMEOUT_S it resets anyway.
            self._motion.clean_stop(
                time.monotonic(), "stopped by the operator", self._grbl.state, self._grbl.substate
            )
            self._state.update("stopping")
        self._dispatch_if_idle_thread()

    def emergency_stop(self) -> None:
        """Immediate soft reset (0x18). In motion GRBL answers ALARM:3 and the position is
        lost: unlock and re-zero (or confirm the position) before running again."""
        with self._lock:
            self._require_connected()
            self._motion.emergency_stop(time.monotonic())
            self._delivery.emit(MessageEvent(text="emergency stop", level="warning"))
            self._state.update("emergency stop")
        self._dispatch_if_idle_thread()

    def unlock(self) -> None:
        """Clear an alarm (`$X`; after a critical alarm a soft reset first)."""
        with self._lock:
            self._require_connected()
            if self._state.current in (S.RUNNING, S.JOGGING):
                raise InvalidState(f"cannot unlock while {self._state.current.value}: stop first")
            critical = self._grbl.critical_alarm
            if critical:
                self._banner_seen.clear()
                self._stops.soft_reset("unlock")
        if critical and self._waits_allowed():
            if not self._banner_seen.wait(RESET_BANNER_WAIT_S):
                raise CommandFailed("the controller did not restart after the reset")
        self._command("$X", "unlock")
        with self._lock:
            self._grbl.unlocked()
            self._state.update("unlocked")
        self._dispatch_if_idle_thread()
        self._wait_fresh_status()

    def set_work_zero(self) -> None:
        """Make the current position the workpiece zero (`G10 L20 P1 X0 Y0`, sent alone and
        acknowledged). This is the operator's re-zero: the position is trusted again."""
        if self._waits_allowed():
            self._wait_fresh_status(FRESH_STATUS_WAIT_S)  # not refused on a report from mid-move
        with self._lock:
            self._require_connected()
            if self._state.current is not S.IDLE:
                raise InvalidState(
                    f"set the zero only while idle (the machine is {self._state.current.value})"
                )
        self._command("G10L20P1X0Y0", "set work zero")
        with self._lock:
            self._trust.restore_position()
            self._jogs.target = None  # a base in the old coordinates
            self._delivery.emit(MessageEvent(text="work zero set at the current position"))
        self._dispatch_if_idle_thread()
        self._wait_fresh_status()

    def confirm_position(self) -> None:
        """The operator confirms the machine is where the controller thinks it is."""
        with self._lock:
            self._require_connected()
            if self._state.current is S.ALARM:
                raise InvalidState("unlock the machine first")
            self._trust.restore_position()
            self._delivery.emit(MessageEvent(text="position confirmed by the operator"))
        self._dispatch_if_idle_thread()

    def acknowledge_settings(self) -> None:
        """Accept the firmware's settings although they differ from the profile."""
        with self._lock:
            self._trust.acknowledged = True
            if self._trust.mismatch:
                self._delivery.emit(
                    MessageEvent(text="firmware settings mismatch acknowledged", level="warning")
                )
        self._dispatch_if_idle_thread()

    def feed_override(self, percent: int) -> None:
        """Set GRBL's feed override (10-200 %) with realtime bytes: reset to 100 %, then
        +-10 % and +-1 % steps. Above 100 % only up to the running program's
        `max_feed_override` (100 % when nothing runs: the next run resets it anyway; jogs
        ignore overrides in GRBL)."""
        if not isinstance(percent, int) or not 10 <= percent <= 200:
            raise InvalidState("the feed override must be a whole percentage from 10 to 200")
        with self._lock:
            self._require_connected()
            self._runs.set_feed_override(percent)
            self._poll_now_locked()

    def fresh_position(self, timeout: float = FRESH_STATUS_WAIT_S) -> PositionReport:
        """The position from a status report requested now, never from the last one (which may
        predate the end of a jog or a run): what a caller records as a measurement (e.g. a
        patient's pain-free limit at the jogged position) must be where the machine is.

        Refused (nothing is returned that could be wrong): NotConnected without a link;
        SettingsNotAcknowledged while the firmware's steps/mm may differ from the profile (the
        millimetres would be wrong); PositionUntrusted after an alarm, a reset in motion or a
        lost link until the operator re-zeroes or confirms, and when no report came within
        `timeout`; InvalidState from an event callback (the report it needs is read by the
        thread that runs the callback). `moving` tells whether the machine was still moving
        when it reported: judge that before recording the position."""
        if not self._waits_allowed():
            raise InvalidState(
                "cannot read a fresh position from an event callback: it needs a status "
                "report, which the callback's thread has to read"
            )
        with self._lock:
            self._require_connected()
            self._trust.require_settings("read the position")
        reported = self._wait_fresh_status(timeout)
        with self._lock:
            self._require_connected()
            if not reported:
                raise PositionUntrusted("cannot read the position: the machine did not report it")
            self._trust.require_position("read the position")
            return position_report(self._grbl, self._state.current, self._motion_active_locked())

    # ---- jogging ---------------------------------------------------------------------------

    def allowed_box(self) -> Box:
        """The box (work coordinates, mm) every jog target is clamped to."""
        with self._lock:
            return self._box.box

    def set_allowed_box(self, box: Box | None) -> None:
        """Restrict jogs to `box` (e.g. a patient's limits); None: the default safe box
        (machine travel ∩ anatomical caps of both sides). Always kept inside the travel."""
        with self._lock:
            self._box.narrow(box)

    def jog_step(self, dx: float, dy: float, feed: float) -> JogRequest:
        """Jog by (dx, dy) mm at `feed` mm/min (capped), clamped to the allowed box. Right
        after a jog was cancelled (released, held) it first waits, up to JOG_STOP_WAIT_S, for
        that one to stop: only then is it known where this one starts."""
        if not (math.isfinite(dx) and math.isfinite(dy)):
            raise InvalidState("the jog distance must be a finite number")
        feed = capped_feed(feed, self.jog_feed_cap)
        self._confirm_jog_base()
        with self._lock:
            self._require_jog_allowed(continuous=False)
            self._state.hold_reason = ""
            base = self._jogs.base(self._grbl.state is G.JOG)
            request = self._jogs.step(base, dx, dy, feed, now=time.monotonic())
            if request.line is not None:
                self._state.update("jog")
        self._dispatch_if_idle_thread()
        return request

    def jog_start(self, dir_x: float, dir_y: float, feed: float) -> None:
        """Hold-to-run jog in direction (dir_x, dir_y) until `jog_release()` (or the edge of
        the allowed box): short increments, one unacknowledged line at a time. Keep it alive
        with `jog_continue()` at least every `jog_keepalive_s` (0.5 s): without one it is
        cancelled as if released."""
        norm = math.hypot(dir_x, dir_y) if math.isfinite(dir_x) and math.isfinite(dir_y) else 0.0
        if norm == 0.0:
            raise InvalidState("the jog direction must be a non-zero vector")
        feed = capped_feed(feed, self.jog_feed_cap)
        self._confirm_jog_base()
        with self._lock:
            self._require_jog_allowed(continuous=True)
            self._state.hold_reason = ""
            now = time.monotonic()
            self._jogs.start(
                self._jogs.base(self._grbl.state is G.JOG),
                (dir_x / norm, dir_y / norm),
                feed,
                now + self.jog_keepalive_s,
                now=now,
            )
            self._state.update("jog")
        self._dispatch_if_idle_thread()

    def jog_continue(self) -> None:
        """Keep a hold-to-run jog going for another `jog_keepalive_s` (the button is still
        held). InvalidState when no hold-to-run jog is active (it was released or expired)."""
        with self._lock:
            self._jogs.keep_alive(time.monotonic() + self.jog_keepalive_s)

    def jog_release(self) -> None:
        """End a hold-to-run (or any) jog: 0x85 after the last jog line's `ok`. Idempotent."""
        with self._lock:
            if self._motion.jogging(self._grbl.state):
                self._jogs.cancel(time.monotonic())
        self._dispatch_if_idle_thread()

    # =========================================================================================
    # command helpers (under the lock unless noted)
    # =========================================================================================

    def _require_connected(self) -> None:
        self._link.require(self._state.current.value)

    def _require_ready_to_move(self, what: str) -> None:
        self._require_connected()
        require_ready_to_move(self._state.current, self._trust, what)

    def _require_jog_allowed(self, *, continuous: bool) -> None:
        self._require_connected()
        require_jog_allowed(self._state.current, self._trust, self._jogs, continuous=continuous)

    def _waits_allowed(self) -> bool:
        return threading.current_thread() is not self._thread

    def _command(self, text: str, what: str) -> None:
        """Send one line alone and wait for its answer (line_commands.py)."""
        with self._lock:
            self._require_connected()
            future = self._commands.send(text, what)
        if self._waits_allowed():
            LineCommands.wait(future, what)

    def _wait_for(
        self, check: Callable[[], _T | None], timeout: float, *, interval: float = 0.005
    ) -> _T | None:
        """Wait, from a caller's thread, until `check()` (run under the lock) gives an answer
        other than None, and return it; None after `timeout`. Every wait of a command (for a
        fresh report, a stop, a jog cancel) is this one loop."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                answer = check()
            if answer is not None or time.monotonic() >= deadline:
                return answer
            time.sleep(interval)

    def _thread_alive(self) -> bool:
        thread = self._thread
        return thread is not None and thread.is_alive()

    def _wait_fresh_status(self, timeout: float = 1.0) -> bool:
        """Wait for a report requested now (polling.py: the one API for "a report requested
        after X"): after a command that changes what reports say (new zero, unlock) the
        caller's next snapshot shows the new state, and a command judging the position judges
        it from where the machine is. True when that report arrived within `timeout`."""
        with self._lock:
            if not self._link.up:
                return False
            wanted = self._poller.request(time.monotonic(), force=True)
        if not self._waits_allowed():
            return False

        def reported() -> bool | None:
            if self._poller.has_report(wanted):
                return True
            return False if not self._link.up else None

        return self._wait_for(reported, timeout) or False

    def _require_fresh_position(self, what: str) -> None:
        """Motion that is judged by where the machine is (a run from its proven start, go to
        zero from inside the box) is judged from a report requested now: the last one may
        predate the end of the previous move. A run that ended at X5 can leave a report that
        still says X0 (and "Run"), and a program proven from X0 would then be streamed from X5.
        Without a link there is nothing to ask: the caller's own checks refuse then."""
        with self._lock:
            if not self._link.up:
                return
        if not self._waits_allowed():
            raise InvalidState(
                f"cannot {what} from an event callback: the position must be "
                "confirmed by a fresh status report first"
            )
        if not self._wait_fresh_status(FRESH_STATUS_WAIT_S):
            raise PositionUntrusted(f"cannot {what}: the machine did not report its position")

    def _poll_now_locked(self) -> None:
        """Hurry the next status report (polling.py): what a command changed shows at once."""
        self._poller.request(time.monotonic())

    def _start_run_locked(self, stream: ProgramStream, max_feed_override: int = 100) -> None:
        self._state.hold_reason = ""
        self._stops.error_stop = False
        self._runs.start(stream, max_feed_override)
        self._state.update(f"running {stream.label or 'program'}")
        self._pump_locked()

    # ---- jog internals ---------------------------------------------------------------------

    def _confirm_jog_base(self) -> None:
        """Jog lines are relative (G91) and clamped from their base: when the base is the
        reported position (no jog under way), it must come from a report requested now —
        right after a run the last one may still show where the run started, and a jog to the
        edge of the box would end beyond it by the difference."""

        def base() -> str | None:
            # A cancelled jog stops short of its planned end: wait until it has stopped (a
            # fraction of a second) to know where the next one starts.
            if not self._link.up or self._runs.active:
                return "refused"  # by the caller's own checks
            return self._jogs.base_source(self._grbl.state is G.JOG)

        found = self._wait_for(base, JOG_STOP_WAIT_S if self._waits_allowed() else 0.0)
        if found is None:
            raise InvalidState("the previous jog is still stopping: try again in a moment")
        if found == "report":
            self._require_fresh_position("jog")

    # ---- events ----------------------------------------------------------------------------

    def _dispatch_if_idle_thread(self) -> None:
        """Events from commands are delivered by the I/O thread; without one (not started,
        or closed) deliver them here so that nothing is lost."""
        if self._thread is None or self._thread is threading.current_thread():
            self._delivery.dispatch()

    # =========================================================================================
    # the I/O thread
    # =========================================================================================

    def _main(self) -> None:
        attempt = 0
        while not self._closing.is_set():
            try:
                self._connect()
                attempt = 0
                self._serve()
            except (TransportError, NotConnected, CommandFailed) as error:
                self._on_link_lost(str(error))
            except Exception as error:  # never let the thread die silently
                self._on_link_lost(f"internal error: {error!r}")
            self._delivery.dispatch()
            if self._closing.is_set() or not self.reconnect:
                break
            delay = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
            attempt += 1
            with self._lock:
                self._delivery.emit(Reconnecting(attempt=attempt, delay_s=delay))
            self._delivery.dispatch()
            if self._closing.wait(delay):
                break
        with self._lock:
            self._link.connecting = False
            self._state.set(S.DISCONNECTED, "closed" if self._closing.is_set() else "gave up")
        self._delivery.dispatch()

    def _read_and_handle(self) -> None:
        lines = self._transport.read_lines()
        now = time.monotonic()
        with self._lock:
            if lines:
                self._link.received(now)
            for text in lines:
                self._receiver.handle(p.parse_line(text), now)
            self._link.raise_if_broken()

    def _connect(self) -> None:
        """Open the port and run the handshake (handshake.py) until GRBL may be commanded."""
        with self._lock:
            self._lifecycle.opening()
            self._transport.open()
            handshake = self._lifecycle.opened(self._transport.resolved_port, time.monotonic())
        self._delivery.dispatch()
        try:
            while not handshake.done:
                if self._closing.is_set():
                    raise CommandFailed("the controller was closed while connecting")
                self._read_and_handle()
                with self._lock:
                    handshake.tick(time.monotonic())
                self._delivery.dispatch()
        finally:
            with self._lock:
                self._connection.end()
        with self._lock:
            self._lifecycle.established(handshake.firmware, self.port_url, time.monotonic())
        self._connected_event.set()
        self._delivery.dispatch()

    def _serve(self) -> None:
        while not self._closing.is_set():
            self._read_and_handle()
            with self._lock:
                self._lifecycle.tick(time.monotonic())
            self._delivery.dispatch()

    def _pump_locked(self) -> None:
        pump(self._link, self._runs, self._jogs, time.monotonic())

    def _on_link_lost(self, reason: str) -> None:
        with self._lock:
            self._transport.disconnect()
            self._connected_event.clear()
            self._lifecycle.link_lost(reason, time.monotonic())


__all__ = ["FRESH_STATUS_WAIT_S", "Controller"]
