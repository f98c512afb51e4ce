"""The session report as CSV: UTF-8, a header row, one row per session, produced page by page.

- Encoding: UTF-8 with a byte-order mark, so that a spreadsheet opened by double-click reads
  accented names right (Python: `encoding="utf-8-sig"`; pandas and most tools skip it).
- Cells: numbers as numbers (`12`, `-3.5`, `1798.4`), timestamps ISO 8601 in UTC with their
  offset (`2026-11-02T10:00:01+00:00`), empty for "none / not known".
- Formula neutralisation (`neutralise`): a *text* cell that starts with `=`, `+`, `-`, `@`, a
  tab or a carriage return gets a leading `'`, so a spreadsheet shows it instead of running
  it. Numeric cells are never touched: they come from numeric columns, never from text, so
  a negative angle or id stays a number that sums and sorts.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Iterator
from datetime import UTC, datetime

from .session_rows import Cell, Column

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
_FORMULA_FIRST = frozenset(FORMULA_STARTS)  # each is one character
BOM = "\ufeff"
MEDIA_TYPE = "text/csv"  # Starlette adds "; charset=utf-8"


def neutralise(text: str) -> str:
    """`text` as a spreadsheet must show it (see the module docstring)."""
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def timestamp(value: datetime) -> str:
    # The database's timestamps come back in UTC already (core.db.UtcDateTime).
    utc = value if value.tzinfo is UTC else value.astimezone(UTC)
    return utc.isoformat(timespec="seconds")


def cell_text(value: Cell) -> str | int | float:
    if value is None:
        return ""
    if isinstance(value, datetime):
        return timestamp(value)
    if isinstance(value, str):
        return neutralise(value)
    return value


def csv_chunks(header: list[Column], pages: Iterable[list[list[Cell]]]) -> Iterator[bytes]:
    """The CSV file as byte chunks: the header first, then one chunk per page of rows."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")

    def take() -> bytes:
        text = buffer.getvalue()
        buffer.seek(0)
        buffer.truncate()
        return text.encode("utf-8")

    writer.writerow([column.name for column in header])
    yield (BOM.encode("utf-8")) + take()
    # Only text and timestamp cells need work (the csv module writes numbers as they are and
    # None as an empty cell): converting just those, inline, keeps a large export cheap.
    texts = [i for i, column in enumerate(header) if column.kind == "text"]
    times = [i for i, column in enumerate(header) if column.kind == "datetime"]
    for page in pages:
        for row in page:
            for i in texts:
                value = row[i]
                if value and isinstance(value, str) and value[0] in _FORMULA_FIRST:
                    row[i] = "'" + value  # neutralise(value), without a call per cell
                elif value is not None and not isinstance(value, str):
                    row[i] = cell_text(value)
            for i in times:
                value = row[i]
                if value is not None:
                    row[i] = cell_text(value)
        writer.writerows(page)
        yield take()
