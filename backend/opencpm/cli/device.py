"""`opencpm` subcommands of this area (see cli/__init__.py)."""

from __future__ import annotations

import argparse


def register(commands: argparse._SubParsersAction, program: argparse._SubParsersAction | None = None) -> None:
    """Add this area's subcommands. Filled in by the area's owner."""
