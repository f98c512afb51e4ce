"""How GRBL 1.1 traces an arc, shared by the envelope check, the compiler and the planner.

GRBL never moves along a circle: `mc_arc` (motion_control.c) cuts an arc into straight chords
whose count comes from the `$12` arc tolerance, and generates their end points with a
small-angle rotation (corrected exactly every `N_ARC_CORRECTION` chords). The planner then
rounds every chord point to whole motor steps. So the machine reaches these points, not the
true circle, and a proof that a program stays inside a box has to look at them:

- with a large `$12` (comparable to the radius) the rotation approximation drifts *outside*
  the circle (0.36 mm for $12 = 0.5 on a 1 mm radius); `GrblSettings` bounds `$12`, and the
  envelope checks the generated points anyway, so the bound is a sanity rule, not the proof;
- rounding to steps may carry a chord point up to half a step (0.02 mm at 25 steps/mm) beyond
  the circle; `reached_positions` gives the positions in steps, taking *both* neighbours when
  a coordinate is so close to a half step that the firmware's 32-bit floats could round it
  either way.

`arc_points` works in double precision; the firmware's floats differ by far less than the
half-step margin judged by `reached_positions`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from opencpm.motion.toolpath import Arc, Point

N_ARC_CORRECTION = 12  # GRBL config.h
# A coordinate within this many steps of a half step may round either way on the board.
ROUNDING_DOUBT_STEPS = 1e-3


def arc_points(arc: Arc, arc_tolerance: float) -> list[Point]:
    """The end points of the chords GRBL's `mc_arc` traces for `arc`, in order; the last one is
    the arc's end point. Same formula and same rotation arithmetic as the firmware (in double
    instead of single precision)."""
    x0, y0 = arc.start
    cx, cy = arc.center
    off_x, off_y = cx - x0, cy - y0  # the I, J offsets
    r0, r1 = -off_x, -off_y  # radius vector from the centre to the current point
    travel = arc.sweep  # the one implementation of mc_arc's angular travel
    radius = math.hypot(off_x, off_y)
    chord_limit = arc_tolerance * (2 * radius - arc_tolerance)
    # A radius below half the tolerance gives sqrt(<0) = NaN on the firmware: no segmentation.
    segments = 0
    if chord_limit > 0:
        segments = math.floor(abs(0.5 * travel * radius) / math.sqrt(chord_limit))
    points: list[Point] = []
    if segments > 0:
        theta = travel / segments
        # Third-order small-angle rotation, as mc_arc computes it.
        cos_t = 2.0 - theta * theta
        sin_t = theta * 0.16666667 * (cos_t + 4.0)
        cos_t *= 0.5
        count = 0
        append = points.append
        for i in range(1, segments):
            if count < N_ARC_CORRECTION:
                r_i = r0 * sin_t + r1 * cos_t
                r0 = r0 * cos_t - r1 * sin_t
                r1 = r_i
                count += 1
            else:  # exact correction from the initial radius vector
                cos_i = math.cos(i * theta)
                sin_i = math.sin(i * theta)
                r0 = -off_x * cos_i + off_y * sin_i
                r1 = -off_x * sin_i - off_y * cos_i
                count = 0
            append((cx + r0, cy + r1))
    points.append(arc.end)
    return points


def arc_segment_count(arc: Arc, arc_tolerance: float) -> int:
    """How many straight lines GRBL's `mc_arc` turns `arc` into (at least 1)."""
    return len(arc_points(arc, arc_tolerance))


def reached_positions(
    points: Iterable[Point], steps_per_mm_x: float, steps_per_mm_y: float
) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of `points` once rounded to whole steps as the planner
    rounds them (nearest, halves away from zero), counting both neighbours of a coordinate
    that lies within ROUNDING_DOUBT_STEPS of a half step."""
    x_min = y_min = math.inf
    x_max = y_max = -math.inf
    floor = math.floor
    doubt = ROUNDING_DOUBT_STEPS
    for x, y in points:
        sx = x * steps_per_mm_x
        sy = y * steps_per_mm_y
        lo_x, hi_x = floor(sx - doubt + 0.5), floor(sx + doubt + 0.5)
        lo_y, hi_y = floor(sy - doubt + 0.5), floor(sy + doubt + 0.5)
        if lo_x < x_min:
            x_min = lo_x
        if hi_x > x_max:
            x_max = hi_x
        if lo_y < y_min:
            y_min = lo_y
        if hi_y > y_max:
            y_max = hi_y
    return (x_min / steps_per_mm_x, x_max / steps_per_mm_x,
            y_min / steps_per_mm_y, y_max / steps_per_mm_y)  # fmt: skip
