"""What must be true before a command may move the machine: what the controller trusts (the
position, the firmware's settings) as a small state object, and pure checks on where the
machine is. Each refusal is a DeviceError with a plain message (errors.py) and changes nothing.

- The position (docs/safety.md#untrusted-position): GRBL is open loop, so after a reset that
  interrupted motion, an alarm that loses steps, or a link lost while moving, the reported
  position may be wrong. Runs and going to zero are refused until the operator re-zeroes or
  confirms the position; jogs stay allowed (to jog back to the neutral position).
- The settings (docs/safety.md#settings-mismatch): `$$` differing from the profile means every
  limit check in millimetres may be wrong (steps/mm, travel). Runs, jogs and position reads are
  refused until an operator acknowledges what was seen; a new difference needs a new one.
- Runs and going to zero start only from idle (`require_ready_to_move`); a jog starts from
  idle or joins the jog under way when the jog pump allows it (`require_jog_allowed`).
- A program runs only from the point its limit proof started from, within half a motor step
  (docs/safety.md#program-start): G91 moves and I/J arcs depend on where they start.
- Motion judged by where it starts (a run, go to zero) must start inside the allowed box
  (docs/safety.md#go-to-zero): the box is convex and holds the zero, so a straight line from
  inside it to the zero stays inside.

Plain object: not thread-safe, called under the controller's lock, emitting through
`emit(event)`.
"""

from __future__ import annotations

from collections.abc import Callable

from opencpm.motion import envelope
from opencpm.motion.geometry import Box, DeviceProfile, Side

from ..errors import InvalidState, NotAtProgramStart, PositionUntrusted, SettingsNotAcknowledged
from ..events import ControllerState, DeviceEvent, MessageEvent, SettingDifference
from ..protocol import Position
from .jogging import JogPump

Point = tuple[float, float]

# Alarms after which GRBL's position can no longer be trusted (hard limit, reset in motion,
# homing failures). A soft limit (2) is preceded by a feed hold: the position is kept.
POSITION_LOST_ALARMS = frozenset({1, 3, 6, 7, 8, 9, 10})


class Trust:
    """Whether the position and the firmware's settings may be relied on."""

    def __init__(self, emit: Callable[[DeviceEvent], None]) -> None:
        self._emit = emit
        self.position_trusted = True
        self.untrusted_reason = ""
        self.mismatch: tuple[SettingDifference, ...] = ()
        self.acknowledged = False  # an operator accepted `mismatch` as it is

    def lose_position(self, reason: str, *, announce: bool = True) -> None:
        """The position may be wrong from now on (the first reason is kept)."""
        if not self.position_trusted:
            return
        self.position_trusted, self.untrusted_reason = False, reason
        if announce:
            self._emit(MessageEvent(text=f"position no longer trusted: {reason}", level="warning"))

    def restore_position(self) -> None:
        """Re-zeroed, or confirmed by the operator."""
        self.position_trusted, self.untrusted_reason = True, ""

    def settings_seen(self, mismatch: tuple[SettingDifference, ...]) -> None:
        """What `$$` differed in at connect: an acknowledgement covers what was seen."""
        if mismatch != self.mismatch:
            self.acknowledged = False
        self.mismatch = mismatch

    @property
    def settings_blocked(self) -> bool:
        return bool(self.mismatch) and not self.acknowledged

    def require_settings(self, what: str) -> None:
        if self.settings_blocked:
            raise SettingsNotAcknowledged(
                f"cannot {what}: the firmware's settings differ from the machine profile "
                f"({'; '.join(d.describe() for d in self.mismatch)}); acknowledge them first"
            )

    def require_position(self, what: str) -> None:
        if not self.position_trusted:
            raise PositionUntrusted(
                f"cannot {what}: the position is not trusted ({self.untrusted_reason}); "
                "re-zero or confirm the position first"
            )


class AllowedBox:
    """The box (work coordinates, mm) every jog target is clamped to and motion judged by where
    it starts must start inside: the default safe box (machine travel ∩ the anatomical caps of
    both sides) unless narrowed (e.g. to a patient's limits), always kept inside the travel.
    `tolerance` (half a motor step) is "the same place" for the checks below."""

    def __init__(self, profile: DeviceProfile) -> None:
        self._travel = profile.travel
        self._default = default_allowed_box(profile)
        self._narrowed: Box | None = None
        self.tolerance = half_step(profile)

    @property
    def box(self) -> Box:
        return self._narrowed or self._default

    def narrow(self, box: Box | None) -> None:
        """Restrict to `box` (kept inside the travel); None: back to the default box."""
        self._narrowed = None if box is None else box.intersect(self._travel)

    def require_at_start(self, work: Position | None, start: Point) -> None:
        """`require_at_start` within this box's tolerance."""
        require_at_start(work, start, self.tolerance)

    def require_inside(self, work: Position | None, what: str) -> None:
        """`require_inside` this box, within its tolerance."""
        require_inside(self.box, work, what, self.tolerance)


def require_ready_to_move(state: ControllerState, trust: Trust, what: str) -> None:
    """A run or go to zero (`what`) starts only from idle, with the firmware's settings
    acknowledged and the position trusted (the caller has checked the link)."""
    if state is not ControllerState.IDLE:
        raise InvalidState(f"cannot {what}: the machine is {state.value}")
    trust.require_settings(what)
    trust.require_position(what)


def require_jog_allowed(
    state: ControllerState, trust: Trust, jogs: JogPump, *, continuous: bool
) -> None:
    """A jog needs the firmware's settings acknowledged, not a trusted position (the operator
    jogs back to neutral to re-zero), and starts from idle or joins the jog under way when the
    jog pump allows it (`JogPump.require_another`; the caller has checked the link)."""
    trust.require_settings("jog")
    if state is ControllerState.JOGGING:
        jogs.require_another(continuous=continuous)
        return
    if state is not ControllerState.IDLE:
        raise InvalidState(f"cannot jog: the machine is {state.value}")


def half_step(profile: DeviceProfile) -> float:
    """Half a motor step in mm: GRBL positions are whole steps, so this is "the same place"."""
    return 0.5 / min(profile.grbl.steps_per_mm_x, profile.grbl.steps_per_mm_y)


def require_at_start(work: Position | None, start: Point, tolerance: float) -> None:
    """Refuse a run unless the machine is where the program's proof started."""
    if work is None:
        raise PositionUntrusted("cannot run a program: no position reported yet")
    if abs(work[0] - start[0]) <= tolerance + 1e-6 and abs(work[1] - start[1]) <= tolerance + 1e-6:
        return
    if abs(start[0]) < 1e-9 and abs(start[1]) < 1e-9:
        origin, remedy = "the workpiece zero", "go to zero first"
    else:
        origin, remedy = f"X{start[0]:.3f} Y{start[1]:.3f}", "move there first"
    raise NotAtProgramStart(
        f"the program was checked from {origin}; the machine is at "
        f"X{work[0]:.3f} Y{work[1]:.3f}: {remedy}"
    )


def require_inside(box: Box, work: Position | None, what: str, tolerance: float) -> None:
    """A program was proven from the workpiece zero, and its first move goes from wherever the
    machine is: refuse to start from outside the allowed box (e.g. after the limits were
    narrowed), where that first move would not be covered by the proof."""
    if work is None:
        raise PositionUntrusted(f"cannot {what}: no position reported yet")
    if not box.contains(work[0], work[1], tolerance=tolerance):
        raise PositionUntrusted(
            f"cannot {what}: the machine is at X{work[0]:.3f} Y{work[1]:.3f}, outside the "
            f"allowed region (X {box.x_min:.1f}..{box.x_max:.1f}, "
            f"Y {box.y_min:.1f}..{box.y_max:.1f} mm); "
            "jog it back inside first"
        )


def default_allowed_box(profile: DeviceProfile) -> Box:
    """The most restrictive safe box: travel ∩ the anatomical caps of both sides."""
    box = profile.travel
    for side in (Side.RIGHT, Side.LEFT):
        box = box.intersect(envelope.allowed_box(profile, side, None))
    return box
