"""The shared PDF toolkit of the reports: one document class with the clinic's header and
footer, a Unicode font, headings, paragraphs, key/value blocks, tables and charts.

    doc = ReportDocument(title="Progress report", subtitle="Ana García · 2026-01-05 – 2026-03-29")
    doc.add_page()
    doc.heading("Pain-free limits")
    doc.figure(figure)  # a matplotlib Figure (see charts.py), embedded as a PNG
    doc.key_values([("Sessions", "24"), ("Completion", "92 %")])
    doc.data_table(["Date", "End"], [["2026-01-05", "completed"]], widths=[40, 30])
    pdf_bytes = doc.finish()

Text is set in DejaVu Sans (the TTF shipped inside matplotlib, so it is there wherever the
app runs, Docker image included): fpdf2's core fonts are Latin-1 only, and patient names,
"°", "–" or "≤" must print as written. The font is embedded as a subset (only the glyphs the
document uses), so a report stays small.

Every page carries the clinic's name and the report title at the top, and "page n of N" with
the moment it was generated at the bottom.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from datetime import UTC, datetime
from functools import cache
from pathlib import Path
from typing import Any

from fpdf import FPDF, FontFace
from fpdf.enums import TableCellFillMode, XPos, YPos

DEFAULT_CLINIC = "OpenCPM clinic"
FONT = "DejaVu"
# Regular and bold only: each face costs its parsing time in every document.
_FONT_FILES = {"": "DejaVuSans.ttf", "B": "DejaVuSans-Bold.ttf"}

INK = (33, 37, 41)
MUTED = (108, 117, 125)
ACCENT = (13, 110, 253)
RULE = (206, 212, 218)
STRIPE = (241, 243, 245)

BODY_SIZE = 10
SMALL_SIZE = 8


@cache
def _font_dir() -> Path:
    import matplotlib  # here, not at start-up (see charts.py)

    return Path(matplotlib.get_data_path()) / "fonts" / "ttf"


def font_path(style: str = "") -> Path:
    """The TTF file of the report font in `style` ("" or "B")."""
    return _font_dir() / _FONT_FILES[style]


def text_or_dash(value: object, suffix: str = "") -> str:
    """A table cell: the value (with its unit), or an en dash when there is none."""
    if value is None or value == "":
        return "–"
    return f"{value}{suffix}"


class ReportDocument(FPDF):
    """An A4 portrait report (mm units) with the clinic header and the page footer."""

    def __init__(
        self,
        *,
        title: str,
        subtitle: str = "",
        clinic: str = DEFAULT_CLINIC,
        generated_at: datetime | None = None,
        landscape: bool = False,
    ) -> None:
        super().__init__(orientation="L" if landscape else "P", unit="mm", format="A4")
        self.report_title = title
        self.report_subtitle = subtitle
        self.clinic = clinic
        self.generated_at = (generated_at or datetime.now(UTC)).astimezone(UTC)
        for style in _FONT_FILES:
            self.add_font(FONT, style, str(font_path(style)))
        self.set_font(FONT, size=BODY_SIZE)
        self.set_text_color(*INK)
        self.set_margins(left=15, top=15, right=15)
        self.set_auto_page_break(auto=True, margin=18)
        self.set_title(title)
        self.set_author(clinic)
        self.set_creator("OpenCPM")
        self.set_creation_date(self.generated_at)
        self.alias_nb_pages()

    # --- page furniture (fpdf2 calls these on every page) -------------------------------------

    def header(self) -> None:
        self.set_font(FONT, "B", 9)
        self.set_text_color(*MUTED)
        self.cell(self.epw / 2, 5, self.clinic, new_x=XPos.RIGHT, new_y=YPos.TOP)
        self.set_font(FONT, "", 9)
        self.cell(
            self.epw / 2, 5, self.report_title, align="R", new_x=XPos.LMARGIN, new_y=YPos.NEXT
        )
        self.set_draw_color(*RULE)
        self.line(self.l_margin, self.get_y() + 1, self.w - self.r_margin, self.get_y() + 1)
        self.ln(4)
        self.set_text_color(*INK)
        self.set_font(FONT, "", BODY_SIZE)

    def footer(self) -> None:
        self.set_y(-12)
        self.set_font(FONT, "", SMALL_SIZE)
        self.set_text_color(*MUTED)
        stamp = self.generated_at.strftime("%Y-%m-%d %H:%M UTC")
        self.cell(self.epw / 2, 5, f"Generated {stamp} by OpenCPM")
        self.cell(self.epw / 2, 5, f"page {self.page_no()} of {{nb}}", align="R")
        self.set_text_color(*INK)

    # --- content ------------------------------------------------------------------------------

    def title_block(self) -> None:
        """The report's title (and subtitle) at the top of the first page."""
        self.set_font(FONT, "B", 16)
        self.multi_cell(0, 8, self.report_title, new_x=XPos.LMARGIN, new_y=YPos.NEXT)
        if self.report_subtitle:
            self.set_font(FONT, "", 11)
            self.set_text_color(*MUTED)
            self.multi_cell(0, 6, self.report_subtitle, new_x=XPos.LMARGIN, new_y=YPos.NEXT)
            self.set_text_color(*INK)
        self.ln(3)
        self.set_font(FONT, "", BODY_SIZE)

    def heading(self, text: str, *, level: int = 1) -> None:
        """A section heading; starts a new page when fewer than ~30 mm are left."""
        if self.get_y() > self.page_break_trigger - 30:
            self.add_page()
        self.ln(2)
        self.set_font(FONT, "B", 13 if level == 1 else 11)
        self.set_text_color(*(ACCENT if level == 1 else INK))
        self.multi_cell(0, 7, text, new_x=XPos.LMARGIN, new_y=YPos.NEXT)
        self.set_text_color(*INK)
        self.set_font(FONT, "", BODY_SIZE)
        self.ln(1)

    def paragraph(self, text: str, *, size: float = BODY_SIZE, muted: bool = False) -> None:
        self.set_font(FONT, "", size)
        if muted:
            self.set_text_color(*MUTED)
        self.multi_cell(0, size * 0.5, text, new_x=XPos.LMARGIN, new_y=YPos.NEXT)
        self.set_text_color(*INK)
        self.set_font(FONT, "", BODY_SIZE)
        self.ln(1.5)

    def key_values(self, pairs: Sequence[tuple[str, str]], *, key_width: float = 50) -> None:
        """Label: value lines (labels in bold), e.g. the patient's details."""
        for key, value in pairs:
            self.set_font(FONT, "B", BODY_SIZE)
            self.cell(key_width, 5.5, key, new_x=XPos.RIGHT, new_y=YPos.TOP)
            self.set_font(FONT, "", BODY_SIZE)
            self.multi_cell(0, 5.5, value or "–", new_x=XPos.LMARGIN, new_y=YPos.NEXT)
        self.ln(1.5)

    def data_table(
        self,
        headings: Sequence[str],
        rows: Sequence[Sequence[Any]],
        *,
        widths: Sequence[float] | None = None,
        align: Sequence[str] | None = None,
        size: float = SMALL_SIZE + 0.5,
        empty: str = "none",
        wrap: bool = True,
    ) -> None:
        """A table with a bold heading row repeated on every page it spans; `widths` are
        relative (scaled to the page); `align` per column ("LEFT"/"L", "RIGHT"/"R", "CENTER").

        `wrap=True`: long cells wrap onto several lines (fpdf2's table). `wrap=False`: one
        line per row, a cell too long for its column ends in "…"; several times faster, for
        long listings (a year of sessions, a session's timeline)."""
        if not rows:
            self.paragraph(empty, muted=True)
            return
        if not wrap:
            self._line_table(headings, rows, widths=widths, align=align, size=size)
            return
        self.set_font(FONT, "", size)
        self.set_draw_color(*RULE)
        with self.table(
            col_widths=tuple(widths) if widths else None,
            text_align=tuple(align) if align else "LEFT",
            headings_style=FontFace(emphasis="BOLD", fill_color=STRIPE),
            cell_fill_color=(250, 250, 251),
            cell_fill_mode=TableCellFillMode.ROWS,
            line_height=size * 0.55,
            first_row_as_headings=True,
            repeat_headings=1,
        ) as grid:
            for line in (headings, *rows):
                cells = grid.row()
                for value in line:
                    cells.cell(text_or_dash(value))
        self.set_font(FONT, "", BODY_SIZE)
        self.ln(3)

    def _fit(self, text: str, width: float) -> str:
        """`text` cut to fit `width` mm (with the cell's margins), ending in "…" if cut."""
        room = width - 2 * self.c_margin
        if self.get_string_width(text) <= room:
            return text
        while text and self.get_string_width(text + "…") > room:
            text = text[: max(0, min(len(text) - 1, int(len(text) * 0.9)))]
        return text + "…"

    def _line_table(
        self,
        headings: Sequence[str],
        rows: Sequence[Sequence[Any]],
        *,
        widths: Sequence[float] | None,
        align: Sequence[str] | None,
        size: float,
    ) -> None:
        relative = list(widths) if widths else [1.0] * len(headings)
        columns = [w * self.epw / sum(relative) for w in relative]
        aligns = [(a or "L")[0].upper() for a in (align or ["L"] * len(headings))]
        height = size * 0.5 + 1.4
        self.set_draw_color(*RULE)

        def heading_row() -> None:
            self.set_font(FONT, "B", size)
            self.set_fill_color(*STRIPE)
            for width, text in zip(columns, headings, strict=True):
                self.cell(width, height, self._fit(text, width), border=1, fill=True)
            self.ln(height)
            self.set_font(FONT, "", size)

        heading_row()
        self.set_fill_color(250, 250, 251)
        for index, row in enumerate(rows):
            if self.get_y() + height > self.page_break_trigger:
                self.add_page()
                heading_row()
                self.set_fill_color(250, 250, 251)
            for width, value, where in zip(columns, row, aligns, strict=True):
                text = self._fit(text_or_dash(value), width)
                self.cell(width, height, text, border=1, align=where, fill=index % 2 == 1)
            self.ln(height)
        self.set_font(FONT, "", BODY_SIZE)
        self.ln(3)

    def figure(self, figure: Any, *, width: float | None = None, dpi: int = 150) -> None:
        """Embed a matplotlib `Figure` as a PNG, `width` mm wide (default: the text width),
        keeping its aspect ratio; a new page first if it would not fit."""
        from .charts import render_png

        png, (inches_w, inches_h) = render_png(figure, dpi=dpi)
        width = width or self.epw
        height = width * inches_h / inches_w
        if self.get_y() + height > self.page_break_trigger:
            self.add_page()
        self.image(io.BytesIO(png), x=self.l_margin + (self.epw - width) / 2, w=width, h=height)
        self.ln(2)

    def finish(self) -> bytes:
        """The PDF file."""
        return bytes(self.output())
