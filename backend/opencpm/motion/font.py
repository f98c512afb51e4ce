"""A single-stroke font for the letters and digits the big toe traces (A-Z, 0-9, space).

The toe cannot lift like a plotter's pen: every move between two strokes is traced too. So each
glyph here is ONE continuous polyline (retracing a segment where needed, as in "E" or "Y")
instead of several pen-down strokes joined by invisible jumps. Consecutive glyphs of a word are
joined by one straight connector from the end of a glyph to the start of the next, which reads
like joined-up handwriting.

Glyphs are drawn on a grid 4 units wide and 6 units tall (baseline y = 0, cap height y = 6),
with straight chords for the curves so that the machine traces them with G1 moves only.
`layout` places the glyphs of a word side by side in those units; the movement library scales
and centres the result into the box the patient's limits allow.
"""

from __future__ import annotations

from collections.abc import Sequence

Point = tuple[float, float]

GLYPH_WIDTH = 4.0
GLYPH_HEIGHT = 6.0
# Horizontal distance from one glyph's origin to the next: the glyph plus a gap of 2 units.
ADVANCE = 6.0

_LOOP_O: tuple[Point, ...] = (
    (1, 0), (0, 1), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1), (3, 0), (1, 0),
)  # fmt: skip

GLYPHS: dict[str, tuple[Point, ...]] = {
    "A": ((0, 0), (2, 6), (4, 0), (3, 3), (1, 3)),
    "B": (
        (0, 0), (0, 6), (3, 6), (4, 5), (4, 4), (3, 3), (0, 3), (3, 3), (4, 2), (4, 1),
        (3, 0), (0, 0),
    ),
    "C": ((4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1)),
    "D": ((0, 0), (0, 6), (2, 6), (4, 4), (4, 2), (2, 0), (0, 0)),
    "E": ((4, 6), (0, 6), (0, 3), (3, 3), (0, 3), (0, 0), (4, 0)),
    "F": ((0, 0), (0, 3), (3, 3), (0, 3), (0, 6), (4, 6)),
    "G": ((4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1), (4, 3), (2, 3)),
    "H": ((0, 6), (0, 0), (0, 3), (4, 3), (4, 6), (4, 0)),
    "I": ((1, 6), (3, 6), (2, 6), (2, 0), (1, 0), (3, 0)),
    "J": ((4, 6), (4, 1), (3, 0), (1, 0), (0, 1), (0, 2)),
    "K": ((0, 6), (0, 0), (0, 2), (4, 6), (1, 3), (4, 0)),
    "L": ((0, 6), (0, 0), (4, 0)),
    "M": ((0, 0), (0, 6), (2, 3), (4, 6), (4, 0)),
    "N": ((0, 0), (0, 6), (4, 0), (4, 6)),
    "O": _LOOP_O,
    "P": ((0, 0), (0, 6), (3, 6), (4, 5), (4, 4), (3, 3), (0, 3)),
    # The tail crosses the loop's lower-right chord at its midpoint (3.5, 0.5).
    "Q": (
        (2, 2), (3.5, 0.5), (3, 0), (1, 0), (0, 1), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1),
        (3.5, 0.5), (4, 0),
    ),
    "R": ((0, 0), (0, 6), (3, 6), (4, 5), (4, 4), (3, 3), (0, 3), (2, 3), (4, 0)),
    "S": (
        (0, 1), (1, 0), (3, 0), (4, 1), (4, 2), (3, 3), (1, 3), (0, 4), (0, 5), (1, 6),
        (3, 6), (4, 5),
    ),
    "T": ((2, 0), (2, 6), (0, 6), (4, 6)),
    "U": ((0, 6), (0, 1), (1, 0), (3, 0), (4, 1), (4, 6)),
    "V": ((0, 6), (2, 0), (4, 6)),
    "W": ((0, 6), (1, 0), (2, 4), (3, 0), (4, 6)),
    "X": ((0, 0), (4, 6), (2, 3), (0, 6), (4, 0)),
    "Y": ((0, 6), (2, 3), (4, 6), (2, 3), (2, 0)),
    "Z": ((0, 6), (4, 6), (0, 0), (4, 0)),
    # The digit zero carries a diagonal so that it never reads as the letter O.
    "0": _LOOP_O + ((0, 1), (4, 5)),
    "1": ((1, 5), (2, 6), (2, 0), (1, 0), (3, 0)),
    "2": ((0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (0, 0), (4, 0)),
    "3": (
        (0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (3, 3), (2, 3), (3, 3), (4, 2), (4, 1),
        (3, 0), (1, 0), (0, 1),
    ),
    "4": ((3, 0), (3, 6), (0, 2), (4, 2)),
    "5": ((4, 6), (0, 6), (0, 3), (3, 3), (4, 2), (4, 1), (3, 0), (1, 0), (0, 1)),
    "6": (
        (4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1), (4, 2), (3, 3),
        (1, 3), (0, 2),
    ),
    "7": ((0, 6), (4, 6), (1, 0)),
    "8": (
        (1, 3), (0, 4), (0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (3, 3), (1, 3), (0, 2),
        (0, 1), (1, 0), (3, 0), (4, 1), (4, 2), (3, 3),
    ),
    "9": ((0, 1), (1, 0), (3, 0), (4, 1), (4, 5), (3, 6), (1, 6), (0, 5), (0, 4), (1, 3), (4, 3)),
}  # fmt: skip

SUPPORTED = frozenset(GLYPHS) | {" "}


def unsupported_characters(text: str) -> list[str]:
    """The distinct characters of `text` (upper-cased) the font cannot trace, in order."""
    seen: list[str] = []
    for char in text.upper():
        if char not in SUPPORTED and char not in seen:
            seen.append(char)
    return seen


def layout(text: str) -> list[tuple[str, list[Point]]]:
    """The glyphs of `text` placed side by side, in font units (see the module docstring).

    Returns one (character, polyline) pair per traced character; spaces only advance. Raises
    ValueError naming the characters the font does not have."""
    missing = unsupported_characters(text)
    if missing:
        raise ValueError(missing_message(missing))
    placed: list[tuple[str, list[Point]]] = []
    for index, char in enumerate(text.upper()):
        if char == " ":
            continue
        offset = index * ADVANCE
        placed.append((char, [(offset + x, y) for x, y in GLYPHS[char]]))
    return placed


def bounds(glyphs: Sequence[tuple[str, Sequence[Point]]]) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of laid-out glyphs, in font units."""
    xs = [x for _, points in glyphs for x, _ in points]
    ys = [y for _, points in glyphs for _, y in points]
    return min(xs), max(xs), min(ys), max(ys)


def missing_message(missing: list[str]) -> str:
    shown = ", ".join(repr(c) for c in missing)
    return f"the letter font has no {shown}: use A-Z, 0-9 and spaces"
