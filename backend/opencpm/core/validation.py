"""Reusable input constraints. Every string the API accepts is bounded in length and free of
NUL and other control characters: PostgreSQL rejects NUL in text, which would otherwise surface
as a 500 instead of a 422 naming the field.

Use as `Annotated[str, StringConstraints(max_length=...), SingleLine]`.
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, Field, Strict

_CONTROL_EXCEPT_WHITESPACE = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
_ANY_CONTROL = re.compile(r"[\x00-\x1f\x7f]")

MAX_DB_INT = 2_147_483_647
"""Largest id a 32-bit INTEGER primary key holds; bigger ids are refused as invalid input."""


def no_control_characters(value: str) -> str:
    if _CONTROL_EXCEPT_WHITESPACE.search(value):
        raise ValueError("must not contain control characters")
    return value


def single_line(value: str) -> str:
    if _ANY_CONTROL.search(value):
        raise ValueError("must be a single line without control characters")
    return value


SingleLine = AfterValidator(single_line)
"""Names, titles, search terms: no newline, tab or other control character."""

FreeText = AfterValidator(no_control_characters)
"""Notes: newlines and tabs allowed, NUL and other control characters not."""

RecordId = Annotated[int, Strict(), Field(ge=1, le=MAX_DB_INT)]
"""A primary-key value in a JSON body: a JSON integer only. Strict, because the lax int
would take `true` as id 1 (and "7" or 7.0 as 7), silently linking the wrong record.
(Paths and query strings arrive as text; they use `Path(ge=1, le=MAX_DB_INT)`/`Query(...)`.)"""
