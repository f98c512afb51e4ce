"""Charts of the PDF reports, drawn with matplotlib (Agg, no display, no pyplot state).

- `new_figure(width_in, height_in)` → a `Figure` with the reports' style, ready to draw on;
- `render_png(figure, dpi)` → the PNG bytes and the figure's size in inches (what
  `pdf_kit.ReportDocument.figure` embeds);
- `time_series`, `weekly_bars`: the two chart shapes the reports share.

matplotlib wants a writable configuration directory for its font cache: the package's
`__init__` settles `MPLCONFIGDIR` before any module of it imports matplotlib. matplotlib
itself is imported by the first chart, not with this module: with numpy it is most of a
second of the server's start-up, which only a PDF download needs (the first one pays it).
Rendering is serialised by a lock: matplotlib's font cache and text layout are not
thread-safe, and endpoints run in a thread pool.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Sequence
from datetime import date, datetime
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

_RENDER_LOCK = threading.Lock()

PALETTE = ("#0d6efd", "#dc3545", "#198754", "#fd7e14", "#6f42c1", "#20c997", "#6c757d")
FONT_SIZE = 8


def new_figure(width_in: float = 7.0, height_in: float = 2.6) -> Figure:
    """A figure in the reports' style (DejaVu Sans, small type, light grid)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in))
    # Fixed margins: a layout engine would cost more than drawing the chart.
    figure.subplots_adjust(left=0.09, right=0.985, bottom=0.14, top=0.88)
    FigureCanvasAgg(figure)
    return figure


def style_axes(axes: object, *, title: str = "", ylabel: str = "") -> None:
    from matplotlib.axes import Axes

    assert isinstance(axes, Axes)
    if title:
        axes.set_title(title, fontsize=FONT_SIZE + 1, loc="left")
    if ylabel:
        axes.set_ylabel(ylabel, fontsize=FONT_SIZE)
    axes.tick_params(labelsize=FONT_SIZE - 1)
    axes.grid(True, color="#dee2e6", linewidth=0.6)
    axes.set_axisbelow(True)
    for side in ("top", "right"):
        axes.spines[side].set_visible(False)


def date_axis(axes: object) -> None:
    """Concise date ticks on the x axis."""
    from matplotlib.axes import Axes
    from matplotlib.dates import AutoDateLocator, ConciseDateFormatter

    assert isinstance(axes, Axes)
    locator = AutoDateLocator(minticks=3, maxticks=8)  # type: ignore[no-untyped-call]
    axes.xaxis.set_major_locator(locator)
    axes.xaxis.set_major_formatter(ConciseDateFormatter(locator))  # type: ignore[no-untyped-call]


def render_png(figure: Figure, *, dpi: int = 150) -> tuple[bytes, tuple[float, float]]:
    """The figure as PNG bytes, and its size in inches."""
    buffer = io.BytesIO()
    with _RENDER_LOCK:
        figure.savefig(buffer, format="png", dpi=dpi)
    width, height = figure.get_size_inches()
    return buffer.getvalue(), (float(width), float(height))


def empty_note(axes: object, text: str) -> None:
    """Write `text` in the middle of an empty chart (no data in the period)."""
    from matplotlib.axes import Axes

    assert isinstance(axes, Axes)
    axes.text(0.5, 0.5, text, transform=axes.transAxes, ha="center", va="center", color="#6c757d")


def time_series(
    series: Sequence[tuple[str, Sequence[datetime], Sequence[float]]],
    *,
    title: str,
    ylabel: str,
    step: bool = False,
    ylim: tuple[float, float] | None = None,
    empty: str = "no data in this period",
    height_in: float = 2.6,
) -> Figure:
    """Lines with markers, one per (label, times, values) series; a step line (`step`) for
    values that hold until the next one (limits in force)."""
    figure = new_figure(height_in=height_in)
    axes = figure.add_subplot()
    style_axes(axes, title=title, ylabel=ylabel)
    drawn = 0
    for index, (label, times, values) in enumerate(series):
        if not times:
            continue
        colour = PALETTE[index % len(PALETTE)]
        x: Any = list(times)  # matplotlib's stubs want arrays
        y: Any = list(values)
        if step:
            axes.step(x, y, where="post", color=colour, linewidth=1.4, label=label)
            axes.plot(x, y, "o", color=colour, markersize=3)
        else:
            axes.plot(x, y, "o-", color=colour, linewidth=1.2, markersize=3, label=label)
        drawn += 1
    if drawn:
        date_axis(axes)
        axes.legend(fontsize=FONT_SIZE - 1, frameon=False, loc="best")
    else:
        empty_note(axes, empty)
        axes.set_xticks([])
    if ylim is not None:
        axes.set_ylim(*ylim)
    return figure


def weekly_bars(
    weeks: Sequence[date],
    bars: Sequence[tuple[str, Sequence[float]]],
    *,
    title: str,
    ylabel: str,
    line: tuple[str, Sequence[float]] | None = None,
    empty: str = "no data in this period",
    height_in: float = 2.6,
) -> Figure:
    """Side-by-side bars per week (e.g. done, completed), with an optional line on top
    (e.g. prescribed)."""
    figure = new_figure(height_in=height_in)
    axes = figure.add_subplot()
    style_axes(axes, title=title, ylabel=ylabel)
    if not weeks:
        empty_note(axes, empty)
        axes.set_xticks([])
        return figure
    positions = list(range(len(weeks)))
    width = 0.8 / max(1, len(bars))
    for index, (label, values) in enumerate(bars):
        offset = (index - (len(bars) - 1) / 2) * width
        axes.bar(
            [p + offset for p in positions],
            values,
            width=width,
            color=PALETTE[index % len(PALETTE)],
            label=label,
        )
    if line is not None:
        label, values = line
        axes.step(
            [p - 0.5 for p in positions] + [positions[-1] + 0.5],
            [*values, values[-1]],
            where="post",
            color="#212529",
            linewidth=1.2,
            linestyle="--",
            label=label,
        )
    every = max(1, len(weeks) // 12)
    axes.set_xticks(positions[::every], [w.strftime("%d %b") for w in weeks[::every]])
    axes.set_xlim(-0.6, len(weeks) - 0.4)
    axes.set_ylim(0, max(1.0, axes.get_ylim()[1]) * 1.25)  # room for the legend
    axes.legend(fontsize=FONT_SIZE - 1, frameon=False, loc="upper left", ncols=len(bars) + 1)
    return figure
