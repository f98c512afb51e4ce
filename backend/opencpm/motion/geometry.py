"""Device geometry profiles: what a machine is, mechanically, and how GRBL is set up on it.

A profile is data (a validated pydantic model) so that it can be stored with a machine in the
database, sent to the browser, and compared with the settings the firmware reports at connect.

Coordinates are millimetres relative to the workpiece zero (neutral foot / neutral handle).
Each axis carries one pair of opposite movements; which movement a positive displacement means
is a device setting (the published ankle table: +Y dorsiflexion, +X abduction for a right foot).
For a left foot the X mapping is mirrored (see `AxisMapping.for_side`).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, ClassVar, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MachineKind(StrEnum):
    ANKLE = "ankle"
    SHOULDER = "shoulder"


class Side(StrEnum):
    RIGHT = "right"
    LEFT = "left"


class Axis(StrEnum):
    X = "X"
    Y = "Y"


class Movement(StrEnum):
    """Anatomical movements the 2-DOF machines can produce, one per axis direction."""

    DORSIFLEXION = "dorsiflexion"
    PLANTARFLEXION = "plantarflexion"
    ABDUCTION = "abduction"
    ADDUCTION = "adduction"
    SHOULDER_FLEXION = "shoulder_flexion"
    SHOULDER_EXTENSION = "shoulder_extension"
    SHOULDER_ABDUCTION = "shoulder_abduction"
    SHOULDER_ADDUCTION = "shoulder_adduction"
    ELBOW_FLEXION = "elbow_flexion"
    ELBOW_EXTENSION = "elbow_extension"


Millimetres = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AxisMovements(_Model):
    """The movement a positive and a negative displacement of one axis produce."""

    positive: Movement
    negative: Movement

    @model_validator(mode="after")
    def _distinct(self) -> Self:
        if self.positive == self.negative:
            raise ValueError("an axis must carry two different movements")
        return self


class AxisMapping(_Model):
    """Which axis carries which movements, as configured for a right-side patient."""

    x: AxisMovements
    y: AxisMovements

    @model_validator(mode="after")
    def _four_distinct(self) -> Self:
        shared = {self.x.positive, self.x.negative} & {self.y.positive, self.y.negative}
        if shared:
            names = ", ".join(sorted(m.value for m in shared))
            raise ValueError(f"X and Y cannot carry the same movement ({names})")
        return self

    def for_side(self, side: Side) -> AxisMapping:
        """The mapping for the treated side: a left limb mirrors the X axis."""
        if Side(side) is Side.RIGHT:  # Side(...) so that the text "right" is not mirrored
            return self
        return AxisMapping(
            x=AxisMovements(positive=self.x.negative, negative=self.x.positive), y=self.y
        )

    def axis(self, axis: Axis) -> AxisMovements:
        return self.x if Axis(axis) is Axis.X else self.y

    def locate(self, movement: Movement) -> tuple[Axis, int]:
        """The axis and sign (+1/-1) that produce `movement`; KeyError if neither does."""
        for axis in (Axis.X, Axis.Y):
            movements = self.axis(axis)
            if movements.positive == movement:
                return axis, +1
            if movements.negative == movement:
                return axis, -1
        raise KeyError(movement)

    def movements(self) -> tuple[Movement, ...]:
        return (self.x.positive, self.x.negative, self.y.positive, self.y.negative)


class AxisRange(_Model):
    """Allowed travel of one axis, in mm relative to the workpiece zero."""

    min: Millimetres
    max: Millimetres

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not (self.min <= 0.0 <= self.max):
            raise ValueError("an axis range must contain the workpiece zero (min <= 0 <= max)")
        return self


class Box(_Model):
    """An axis-aligned rectangle in mm: the region a machine may move in."""

    x_min: Millimetres
    x_max: Millimetres
    y_min: Millimetres
    y_max: Millimetres

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.x_min > self.x_max or self.y_min > self.y_max:
            raise ValueError("a box needs min <= max on both axes")
        return self

    def contains(self, x: float, y: float, tolerance: float = 1e-6) -> bool:
        return (
            self.x_min - tolerance <= x <= self.x_max + tolerance
            and self.y_min - tolerance <= y <= self.y_max + tolerance
        )

    def clamp(self, x: float, y: float) -> tuple[float, float]:
        return (min(max(x, self.x_min), self.x_max), min(max(y, self.y_min), self.y_max))

    def intersect(self, other: Box) -> Box:
        """The overlap of two boxes that both contain the workpiece zero."""
        return Box(
            x_min=max(self.x_min, other.x_min),
            x_max=min(self.x_max, other.x_max),
            y_min=max(self.y_min, other.y_min),
            y_max=min(self.y_max, other.y_max),
        )


# $12, the arc tolerance: the most a chord of an arc may deviate from the circle. GRBL ships
# 0.002 mm and accepts any positive value, but one comparable to a radius cuts a circle into a
# handful of chords generated by a small-angle rotation that drifts *outside* the circle
# (a 1 mm radius at $12 = 0.5 overshoots 0.36 mm). Scanning radii from $12/2 to 400 mm, the
# drift never exceeds 2.5 x $12 (worst at radii close to $12). The range below runs from
# 0.1 um (far below a motor step; smaller only multiplies chords) to 0.1 mm (a visible facet
# on a CPM arc). The envelope check proves arcs by GRBL's own chord points anyway, so the
# range is a sanity bound, not what the safety proof rests on.
ARC_TOLERANCE_RANGE_MM = (0.0001, 0.1)


class GrblSettings(_Model):
    """The GRBL settings that shape motion, as the machine is expected to be configured."""

    steps_per_mm_x: Positive = Field(25.0, description="$100")
    steps_per_mm_y: Positive = Field(25.0, description="$101")
    max_rate_x: Positive = Field(1000.0, description="$110, mm/min")
    max_rate_y: Positive = Field(1000.0, description="$111, mm/min")
    acceleration_x: Positive = Field(20.0, description="$120, mm/s^2")
    acceleration_y: Positive = Field(20.0, description="$121, mm/s^2")
    max_travel_x: Positive = Field(100.0, description="$130, mm")
    max_travel_y: Positive = Field(100.0, description="$131, mm")
    junction_deviation: Positive = Field(0.010, description="$11, mm")
    arc_tolerance: float = Field(
        0.002,
        ge=0.0001,
        le=0.1,
        allow_inf_nan=False,
        description="$12, mm (0.0001 to 0.1; see ARC_TOLERANCE_RANGE_MM)",
    )

    # The GRBL setting number each field corresponds to, for comparing with `$$`.
    NUMBERS: ClassVar[tuple[tuple[str, int], ...]] = (
        ("steps_per_mm_x", 100),
        ("steps_per_mm_y", 101),
        ("max_rate_x", 110),
        ("max_rate_y", 111),
        ("acceleration_x", 120),
        ("acceleration_y", 121),
        ("max_travel_x", 130),
        ("max_travel_y", 131),
        ("junction_deviation", 11),
        ("arc_tolerance", 12),
    )

    def as_grbl(self) -> dict[int, float]:
        """The expected value of each GRBL setting number."""
        return {number: float(getattr(self, name)) for name, number in self.NUMBERS}


# The opposite movements one axis of each kind of machine can carry. The shoulder machine's Y
# carriage drives shoulder flexion/extension, or elbow flexion/extension with the elbow
# attachment; its X carriage shoulder abduction/adduction.
MOVEMENT_PAIRS: dict[MachineKind, tuple[frozenset[Movement], ...]] = {
    MachineKind.ANKLE: (
        frozenset({Movement.DORSIFLEXION, Movement.PLANTARFLEXION}),
        frozenset({Movement.ABDUCTION, Movement.ADDUCTION}),
    ),
    MachineKind.SHOULDER: (
        frozenset({Movement.SHOULDER_FLEXION, Movement.SHOULDER_EXTENSION}),
        frozenset({Movement.SHOULDER_ABDUCTION, Movement.SHOULDER_ADDUCTION}),
        frozenset({Movement.ELBOW_FLEXION, Movement.ELBOW_EXTENSION}),
    ),
}


class DeviceProfile(_Model):
    """Everything the motion library needs to know about one machine.

    Its axes must carry movements of its kind, one opposite pair per axis (`MOVEMENT_PAIRS`):
    an ankle machine cannot be set up to produce shoulder flexion, nor dorsiflexion on +Y with
    abduction on -Y."""

    kind: MachineKind
    lever_arm_mm: Positive = Field(
        description="Distance from the joint's axis to the point the carriage pushes (mm)"
    )
    axes: AxisMapping
    travel_x: AxisRange
    travel_y: AxisRange
    grbl: GrblSettings = GrblSettings()

    @model_validator(mode="after")
    def _movements_of_its_kind(self) -> Self:
        pairs = MOVEMENT_PAIRS[MachineKind(self.kind)]
        for name, movements in (("X", self.axes.x), ("Y", self.axes.y)):
            pair = frozenset({movements.positive, movements.negative})
            if pair not in pairs:
                allowed = "; ".join("/".join(sorted(m.value for m in p)) for p in pairs)
                raise ValueError(
                    f"the {self.kind.value} machine's {name} axis cannot carry "
                    f"{movements.positive.value}/{movements.negative.value}: each axis carries "
                    f"one of {allowed}"
                )
        return self

    @property
    def travel(self) -> Box:
        return Box(
            x_min=self.travel_x.min,
            x_max=self.travel_x.max,
            y_min=self.travel_y.min,
            y_max=self.travel_y.max,
        )

    def max_rate(self) -> float:
        """The fastest feed (mm/min) both axes accept: GRBL clamps anything above it."""
        return min(self.grbl.max_rate_x, self.grbl.max_rate_y)


ANKLE_AXES = AxisMapping(
    x=AxisMovements(positive=Movement.ABDUCTION, negative=Movement.ADDUCTION),
    y=AxisMovements(positive=Movement.DORSIFLEXION, negative=Movement.PLANTARFLEXION),
)
SHOULDER_AXES = AxisMapping(
    x=AxisMovements(positive=Movement.SHOULDER_ABDUCTION, negative=Movement.SHOULDER_ADDUCTION),
    y=AxisMovements(positive=Movement.SHOULDER_FLEXION, negative=Movement.SHOULDER_EXTENSION),
)
# With the elbow attachment the Y carriage drives elbow flexion/extension instead.
SHOULDER_ELBOW_AXES = AxisMapping(
    x=AxisMovements(positive=Movement.SHOULDER_ABDUCTION, negative=Movement.SHOULDER_ADDUCTION),
    y=AxisMovements(positive=Movement.ELBOW_FLEXION, negative=Movement.ELBOW_EXTENSION),
)


def published_ankle_profile() -> DeviceProfile:
    """The published ankle machine: L = 260 mm, the reach of its published angle table
    (DF +150, PF -220, AB +130, AD -190 mm) and its published GRBL settings."""
    return DeviceProfile(
        kind=MachineKind.ANKLE,
        lever_arm_mm=260.0,
        axes=ANKLE_AXES,
        travel_x=AxisRange(min=-190.0, max=130.0),
        travel_y=AxisRange(min=-220.0, max=150.0),
        grbl=GrblSettings(),
    )


def default_shoulder_profile() -> DeviceProfile:
    """The shoulder machine: the same X-Y table stood vertically with a handle.

    The papers give no lever arm for it; 500 mm (shoulder to handle, arm extended) is a
    working default that each clinic sets for its own machine and patient."""
    return DeviceProfile(
        kind=MachineKind.SHOULDER,
        lever_arm_mm=500.0,
        axes=SHOULDER_AXES,
        travel_x=AxisRange(min=-150.0, max=150.0),
        travel_y=AxisRange(min=-150.0, max=150.0),
        grbl=GrblSettings(),
    )


def default_profile(kind: MachineKind) -> DeviceProfile:
    return published_ankle_profile() if kind is MachineKind.ANKLE else default_shoulder_profile()
