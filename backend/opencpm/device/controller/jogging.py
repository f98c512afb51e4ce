"""Jogging: the jog pump (step jogs, hold-to-run with its keep-alive, the ghost-free cancel)
and the pure clamp along the requested vector.

The rules it keeps (docs/grbl.md#jogging, docs/grbl.md#the-ghost-jog):

- Every target is clamped to the allowed box (work coordinates) before a byte is sent, along
  the requested vector: never axis by axis, which would add a move on an axis nobody asked for.
  From outside the box an axis may only approach it (docs/safety.md#jog-clamp). Offsets are
  written truncated to 3 decimals toward the base, so a line never ends beyond its clamp.
- GRBL rounds every target to the nearest whole motor step: a target inside the box but less
  than half a step from its edge could land outside it. Where that rounding could cross the
  edge, the target is moved inward onto the last whole step inside (`on_step_grid`).
- A jog's base is the planned end of the jog under way, else the reported position (the
  controller makes sure that report was requested after the last motion).
- At most one unacknowledged jog line; step jogs queue behind it. A hold-to-run jog sends
  increments of `JOG_DT_S` of motion, the next after the last one's `ok`, and lives only
  while keep-alives arrive (docs/safety.md#hold-to-run-keep-alive).
- With a motion-ahead bound (docs/safety.md#bounded-motion-in-flight) a step jog is cut into
  collinear pieces planned at most `piece_limit_s` long, and a piece goes out only while the
  planned motion GRBL holds, that piece included, stays within the bound (the programs' own
  `MotionAheadGate`, fed with every report's `Bf:`): a 20 mm jog at F300 is 4 s of motion,
  which a dead host must not leave behind. Hold-to-run increments are short enough already
  (GRBL holds at most 16 of them); under a bound below 16 x JOG_DT_S they get shorter.
- 0x85 (jog cancel) goes out only after the in-flight line's `ok`: a cancel does not flush
  GRBL's RX buffer, and a line still in it would run after the cancel, the "ghost jog" of the
  known senders (docs/safety.md#ghost-free-jog-cancel). A cancelled jog stops short of its
  planned end; the jog is over at the first report, requested after the cancel, that no longer
  says Jog.

Plain object: not thread-safe, called under the controller's lock, given `now`, writing through
`write(bytes)`; lines go through the controller's `LineChannel` (character counting).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from opencpm.motion.gcode import format_number
from opencpm.motion.geometry import Box, GrblSettings
from opencpm.motion.split import piece_limit_s, slowest_feed

from ..errors import InvalidState, NotConnected
from ..events import fields_dict
from ..motion_ahead import PLANNER_BLOCKS, MotionAheadGate, predict
from ..protocol import PositionTracker, Realtime, Status
from ..streamer import LineChannel
from .polling import StatusPoller

Point = tuple[float, float]

# Length of one continuous-jog increment, in seconds of motion (docs/grbl.md#jogging).
JOG_DT_S = 0.04


@dataclass(frozen=True, slots=True)
class JogRequest:
    """What a jog command did: the requested and the (clamped) target in work coordinates,
    and the line sent (None when the target equals the position: nothing to do)."""

    requested: Point
    target: Point
    clamped: bool
    line: str | None

    def as_dict(self) -> dict[str, Any]:
        return fields_dict(self)


@dataclass(eq=False, slots=True)
class JogLine:
    """A jog line, queued or in flight (its tag in the LineChannel)."""

    text: str
    base: Point  # where the line starts (the previous line's target)
    target: Point
    gated: int | None = None  # its index in the bound's gate (a step jog's piece), if any


@dataclass(frozen=True, slots=True)
class JogBound:
    """The motion-ahead bound jogs obey: the machine's settings (to plan the pieces), the bound
    (s) and how much faster than the wall clock the machine runs (a simulator)."""

    settings: GrblSettings
    bound_s: float
    time_factor: float = 1.0


@dataclass(slots=True)
class HoldToRun:
    direction: Point  # unit vector
    feed: float  # mm/min, already capped
    deadline: float  # monotonic time: no keep-alive by then -> the jog is cancelled
    released: bool = False


class JogPump:
    """The jog lines of one machine; see the module docstring. `allowed_box()` gives the box
    every target is clamped to; `link_up()` whether lines may be written now."""

    def __init__(
        self,
        channel: LineChannel,
        write: Callable[[bytes], None],
        poller: StatusPoller,
        tracker: PositionTracker,
        allowed_box: Callable[[], Box],
        link_up: Callable[[], bool],
        steps_per_mm: Point,
        bound: JogBound | None = None,
    ) -> None:
        self._bound = bound
        # A hold-to-run increment: GRBL may hold PLANNER_BLOCKS + 1 of them (one unanswered).
        self._jog_dt_s = JOG_DT_S
        if bound is not None:
            self._jog_dt_s = min(JOG_DT_S, bound.bound_s / (PLANNER_BLOCKS + 1))
        self._gate: MotionAheadGate | None = None  # the pieces of step jogs under way
        self._channel = channel
        self._write = write
        self._poller = poller
        self._tracker = tracker
        self._allowed_box = allowed_box
        self._link_up = link_up
        self._steps_per_mm = steps_per_mm
        self.hold_to_run: HoldToRun | None = None
        self._pending: deque[JogLine] = deque()
        self._in_flight: JogLine | None = None
        self.target: Point | None = None  # where the last jog line ends
        self.cancel_pending = False  # 0x85 waits for the in-flight line's `ok`
        self._cancelled = False  # 0x85 sent: stopping short of `target`, until a report
        self._idle_ticket: int | None = None  # the jog ends at a report to this request

    # ---- state -------------------------------------------------------------------------------

    def active(self, grbl_jogging: bool) -> bool:
        """A jog of ours is under way (or GRBL still reports Jog)."""
        return (
            self.hold_to_run is not None
            or bool(self._pending)
            or self._in_flight is not None
            or self._idle_ticket is not None
            or grbl_jogging
        )

    @property
    def stopping(self) -> bool:
        """A cancelled jog has not been seen to stop yet: where the next one starts is unknown."""
        return self.cancel_pending or self._cancelled

    @property
    def line_in_flight(self) -> bool:
        return self._in_flight is not None

    def base_source(self, grbl_jogging: bool) -> str | None:
        """Where the next jog would start from: "planned" (the end of the jog under way),
        "report" (the reported position, which must come from a report requested now), or
        None while a cancelled jog is still stopping short of its planned end (wait)."""
        if self.stopping:
            return None
        return "planned" if self.base_is_planned(grbl_jogging) else "report"

    def require_another(self, *, continuous: bool) -> None:
        """InvalidState unless a jog may be asked for while one is under way: step jogs queue
        behind step jogs; nothing joins a hold-to-run jog or a cancel, and a hold-to-run jog
        waits for the one under way to end."""
        if self.hold_to_run is not None or self.cancel_pending:
            raise InvalidState("a continuous jog is active: release it first")
        if continuous:
            raise InvalidState("wait for the previous jog to finish")

    def base_is_planned(self, grbl_jogging: bool) -> bool:
        """The next jog starts at the planned end of the one under way."""
        return self.target is not None and (
            self._in_flight is not None
            or bool(self._pending)
            or grbl_jogging
            or self._idle_ticket is not None
        )

    def base(self, grbl_jogging: bool) -> Point:
        """Where the next jog starts: the end of the last jog line while one may still be
        moving, else the reported work position."""
        planned = self.target
        if planned is not None and self.base_is_planned(grbl_jogging):
            return planned
        work = self._tracker.work
        if work is None:
            raise NotConnected("no position reported yet")
        return (work[0], work[1])

    # ---- commands ----------------------------------------------------------------------------

    def step(self, base: Point, dx: float, dy: float, feed: float, *, now: float) -> JogRequest:
        """Queue a jog by (dx, dy) from `base`, clamped; sent when no line is in flight."""
        requested = (base[0] + dx, base[1] + dy)
        target = self._clamped(base, requested)
        clamped = abs(target[0] - requested[0]) > 1e-9 or abs(target[1] - requested[1]) > 1e-9
        line = jog_line(base, target, feed)
        if line is not None:
            self._pending.extend(self._pieces(JogLine(line, base, target), feed))
            self.target = target
            self.pump(now)
        return JogRequest(requested, target, clamped, line)

    def _pieces(self, jog: JogLine, feed: float) -> list[JogLine]:
        """`jog` as it goes out: whole without a bound, else in collinear pieces planned at
        most `piece_limit_s` long (each ends where GRBL's 3-decimal offsets put it; the last at
        the jog's own target), each with its planner blocks in the gate."""
        bound = self._bound
        if bound is None:
            return [jog]
        if feed < slowest_feed(bound.settings, bound.bound_s):
            raise InvalidState(
                f"at F{format_number(feed)} one motor step lasts longer than the "
                f"{bound.bound_s:g} s motion-ahead bound: jog at F"
                f"{math.ceil(slowest_feed(bound.settings, bound.bound_s))} or faster"
            )
        (whole,) = predict([_as_g1(jog.target, feed)], bound.settings, jog.base)
        speed = feed / 60.0
        acceleration = min(bound.settings.acceleration_x, bound.settings.acceleration_y)
        limit = 0.8 * piece_limit_s(bound.bound_s, speed, acceleration)
        count = max(1, math.ceil(whole.duration_s / limit))
        pieces: list[JogLine] = []
        start = jog.base
        for k in range(1, count + 1):
            fraction = k / count
            wanted = (
                jog.base[0] + (jog.target[0] - jog.base[0]) * fraction,
                jog.base[1] + (jog.target[1] - jog.base[1]) * fraction,
            )
            end = rounded_target(start, jog.target if k == count else wanted)
            text = jog_line(start, end, feed)
            if text is not None:
                pieces.append(JogLine(text, start, end))
                start = end
        if self._gate is None:
            self._gate = MotionAheadGate([], bound.bound_s, time_factor=bound.time_factor)
        motions = predict([_as_g1(p.target, feed) for p in pieces], bound.settings, jog.base)
        for piece, motion in zip(pieces, motions, strict=True):
            # Planned as one chain from rest to rest: a jog queued behind one still moving
            # runs no slower than that, so its pieces are never taken for shorter.
            piece.gated = len(self._gate.motions)
            self._gate.motions.append(motion)
        return pieces

    def start(
        self, base: Point, direction: Point, feed: float, deadline: float, *, now: float
    ) -> None:
        """Start a hold-to-run jog from `base` along the unit vector `direction`."""
        self.target = base
        self.hold_to_run = HoldToRun(direction, feed, deadline)
        self.pump(now)

    def keep_alive(self, deadline: float) -> None:
        jog = self.hold_to_run
        if jog is None or jog.released:
            raise InvalidState("no hold-to-run jog is active (released, expired or stopped)")
        jog.deadline = deadline

    def expired(self, now: float) -> bool:
        """A hold-to-run jog whose keep-alive did not come in time."""
        jog = self.hold_to_run
        return jog is not None and not jog.released and now > jog.deadline

    def expire(self, now: float) -> bool:
        """Cancel a hold-to-run jog whose keep-alive did not come in time (as if released);
        True when one was."""
        if not self.expired(now):
            return False
        self.cancel(now)
        return True

    def on_silence(self, grbl_jogging: bool) -> None:
        """GRBL stopped answering: a jog nobody can watch is cancelled at once (no answer to
        wait for; a jog line still unanswered gets another 0x85 after its `ok`, if it comes);
        with no jog under way the bookkeeping is dropped."""
        if self.active(grbl_jogging):
            self.cancel_blind()
        else:
            self.drop()

    def pump(self, now: float) -> None:
        """Send the next jog line if none is unacknowledged (docs/grbl.md#the-ghost-jog) and,
        for a step jog's piece, if the bound lets it through."""
        if self._in_flight is not None or self.cancel_pending or not self._link_up():
            return
        jog = self.hold_to_run
        if not self._pending and jog is not None and not jog.released:
            base = self.target or self.base(grbl_jogging=False)
            step = jog.feed / 60.0 * self._jog_dt_s
            wanted = (base[0] + jog.direction[0] * step, base[1] + jog.direction[1] * step)
            target = self._clamped(base, wanted)
            line = jog_line(base, target, jog.feed)
            if line is None:
                return  # at the edge of the allowed box: the machine stops there
            self._pending.append(JogLine(line, base, target))
        if not self._pending:
            return
        tag = self._pending[0]
        if not self._channel.can_send(tag.text):
            return
        gate = self._gate
        if tag.gated is not None and gate is not None:
            if not gate.admits(tag.gated, now):
                return  # GRBL holds enough: the next report lets it through
            gate.on_sent(tag.gated, now)
        self._pending.popleft()
        self._channel.sent(tag.text, tag)
        self._in_flight = tag
        self.target = tag.target
        self._write(tag.text.encode("ascii") + b"\n")

    def cancel(self, now: float) -> None:
        """Stop jogging: no new lines; 0x85 now if no jog line is unacknowledged, else right
        after its `ok` (the ghost-free cancel)."""
        if self.hold_to_run is not None:
            self.hold_to_run.released = True
        self.hold_to_run = None
        self._pending.clear()
        self._gate = None  # 0x85 flushes GRBL's planner: nothing more goes out
        if self._in_flight is not None:
            self.cancel_pending = True
        else:
            self._send_cancel(now)

    def cancel_blind(self) -> None:
        """Cancel with no answer to wait for (the controller is not answering): 0x85 now, and
        again after the in-flight line's `ok` if that ever arrives."""
        self.hold_to_run = None
        self._pending.clear()
        self._gate = None
        self._write(Realtime.JOG_CANCEL)
        self.cancel_pending = self._in_flight is not None

    def drop(self) -> None:
        """Forget the jog bookkeeping (a reset follows, which flushes GRBL anyway)."""
        self.hold_to_run = None
        self._pending.clear()
        self._gate = None
        self.cancel_pending = False
        self._cancelled = False
        self._idle_ticket = None

    def forget(self) -> None:
        """GRBL restarted or the link is gone: nothing of ours is queued, in flight or planned."""
        self.drop()
        self._in_flight = None
        self.target = None

    def lines_lost(self) -> None:
        """The lines in flight were lost (reset, link lost, garbled answers)."""
        self._in_flight = None
        self.cancel_pending = False

    # ---- what GRBL says --------------------------------------------------------------------------

    def on_answer(self, tag: JogLine, ok: bool, now: float) -> None:
        """The `ok` or `error:N` of a jog line."""
        if self._in_flight is tag:
            self._in_flight = None
        if tag.gated is not None and self._gate is not None:
            self._gate.on_answer(tag.gated, ok, now)
        if not ok:
            self._pending.clear()  # relative to the refused line's target
            self._gate = None
            self.hold_to_run = None
            # The refused line moved nothing (at most one is unacknowledged, so it was the
            # last one sent): later jogs start where it would have started.
            self.target = tag.base
        if self.cancel_pending:
            self._send_cancel(now)
            return
        self.pump(now)
        if self._in_flight is None and not self._pending and self.hold_to_run is None:
            # The jog is planned and moving; it is over at the first report asked for after
            # this `ok` that no longer says Jog.
            self._idle_ticket = self._poller.next_ticket()

    def on_report(self, grbl_jogging: bool, status: Status | None = None, *, now: float) -> None:
        """A status report arrived (after the poller took it). `status` feeds the bound's
        gate (its `Bf:` says how much of the pieces sent GRBL has run)."""
        if status is not None and self._gate is not None:
            self._gate.on_status(status, now)
        ticket = self._idle_ticket
        if ticket is not None and self._poller.has_report(ticket) and not grbl_jogging:
            self._idle_ticket = None
            self._cancelled = False
            self.target = None
            self._gate = None  # the jog is over: GRBL holds none of its pieces
        if self.hold_to_run is not None or self._pending:
            self.pump(now)

    def _clamped(self, base: Point, wanted: Point) -> Point:
        """Where a jog line from `base` toward `wanted` is sent: clamped along the vector, then
        kept on whole steps inside the box, as written (3 decimals)."""
        box = self._allowed_box()
        target = rounded_target(base, clamp_jog(box, base, wanted))
        wco = self._tracker.wco
        return on_step_grid(box, base, target, (wco[0], wco[1]), self._steps_per_mm)

    def _send_cancel(self, now: float) -> None:
        self.cancel_pending = False
        self._cancelled = True
        self._write(Realtime.JOG_CANCEL)
        self._idle_ticket = self._poller.request(now, force=True)


# ---- the pure part ----------------------------------------------------------------------------


# GRBL's slowest feed (MINIMUM_FEED_RATE in config.h). A slower one would be written as `F0`
# at 3 decimals (0.0004 -> "0"), which GRBL refuses (error:22): never write a feed that rounds
# to zero where zero is invalid.
MIN_FEED = 1.0  # mm/min


def capped_feed(feed: float, cap: float) -> float:
    """A jog's (or go to zero's) feed in mm/min, capped; InvalidState unless it is a number of
    at least MIN_FEED."""
    if not isinstance(feed, (int, float)) or not math.isfinite(feed) or feed <= 0:
        raise InvalidState("the feed rate must be a positive number (mm/min)")
    if feed < MIN_FEED:
        raise InvalidState(f"the feed rate must be at least {MIN_FEED:g} mm/min (GRBL's minimum)")
    return min(float(feed), cap)


def jog_line(base: Point, target: Point, feed: float) -> str | None:
    """The `$J=` line from `base` to `target` (G91 offsets truncated to 3 decimals), None when
    that moves nothing."""
    dx, dy = trunc3(target[0] - base[0]), trunc3(target[1] - base[1])
    if dx == 0.0 and dy == 0.0:
        return None
    return f"$J=G21G91X{format_number(dx)}Y{format_number(dy)}F{format_number(feed)}"


def trunc3(value: float) -> float:
    """Toward zero at 3 decimals, so a rounded jog never ends beyond its clamped target."""
    return math.trunc(value * 1000.0 + (1e-6 if value > 0 else -1e-6)) / 1000.0


def rounded_target(base: Point, target: Point) -> Point:
    """The point a jog line really reaches: its offsets are written truncated to 3 decimals."""
    return (base[0] + trunc3(target[0] - base[0]), base[1] + trunc3(target[1] - base[1]))


def clamp_jog(box: Box, base: Point, wanted: Point) -> Point:
    """Where a jog from `base` toward `wanted` may end: along the requested vector, scaled
    down to where it would leave the allowed box (never clamped axis by axis, which would add
    a move on an axis nobody asked for).

    From outside the box (e.g. after the limits were narrowed) each axis may only approach the
    box or stay where it is: the region is the box stretched to include `base`, so a move that
    would increase the distance to the box on any axis is scaled to nothing."""
    lows = (min(box.x_min, base[0]), min(box.y_min, base[1]))
    highs = (max(box.x_max, base[0]), max(box.y_max, base[1]))
    scale = 1.0
    for axis in (0, 1):
        delta = wanted[axis] - base[axis]
        if delta > 0:
            scale = min(scale, (highs[axis] - base[axis]) / delta)
        elif delta < 0:
            scale = min(scale, (lows[axis] - base[axis]) / delta)
    scale = max(scale, 0.0)
    return (base[0] + (wanted[0] - base[0]) * scale, base[1] + (wanted[1] - base[1]) * scale)


def _as_g1(target: Point, feed: float) -> str:
    """A jog piece as the G-code move the planner model plans it as (a jog plans like G1)."""
    return f"G21G90G1X{format_number(target[0])}Y{format_number(target[1])}F{format_number(feed)}"


# How far GRBL's machine target may be from the one computed here, in mm: the offset is written
# truncated to 3 decimals (up to 0.001 toward the base), and the position and the work offset
# in reports are rounded to 3 decimals (0.0005 each).
GRID_ERROR_MM = 0.002


def on_step_grid(box: Box, base: Point, target: Point, wco: Point, steps_per_mm: Point) -> Point:
    """`target` (work coordinates, already clamped by `clamp_jog`) kept where GRBL's rounding
    to whole motor steps cannot take it out of the allowed region (the box stretched to include
    `base`, as in `clamp_jog`).

    GRBL converts a target to steps by rounding to the nearest one (`lround`), so a target
    inside the box but within half a step of its edge can land up to half a step beyond it.
    Each axis whose possible landings (the nearest steps, allowing GRID_ERROR_MM for what is
    not known exactly) are not all inside is moved inward, toward the base, onto the last whole
    step inside; an axis that would then move backwards does not move. Other axes, and targets
    safely inside, are returned unchanged, so the vector is kept to within one step."""
    result = list(target)
    lows = (min(box.x_min, base[0]), min(box.y_min, base[1]))
    highs = (max(box.x_max, base[0]), max(box.y_max, base[1]))
    for axis in (0, 1):
        delta = target[axis] - base[axis]
        spm, offset = steps_per_mm[axis], wco[axis]
        if delta == 0.0:
            continue
        slack = GRID_ERROR_MM * spm  # in steps
        # The whole steps inside the region, with a margin when the slack reaches a neighbour.
        margin = max(0, math.ceil(slack + 0.5) - 1)
        first = math.ceil((lows[axis] + offset) * spm - 1e-6) + margin
        last = math.floor((highs[axis] + offset) * spm + 1e-6) - margin
        steps = (target[axis] + offset) * spm
        nearest_low = math.ceil(steps - 0.5 - slack - 1e-9)
        nearest_high = math.floor(steps + 0.5 + slack + 1e-9)
        if first <= nearest_low and nearest_high <= last:
            continue  # every landing GRBL may choose is inside
        step = math.floor(steps + 1e-9) if delta > 0 else math.ceil(steps - 1e-9)
        step = min(max(step, first), last)
        inward = step / spm - offset
        if (inward - base[axis]) * delta <= 0.0 or (inward - target[axis]) * delta > 0.0:
            inward = base[axis]  # no whole step inside, short of the target: this axis stays
        result[axis] = inward
    return rounded_target(base, (result[0], result[1]))
