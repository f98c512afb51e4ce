"""The `opencpm` console script.

Each area registers its own subcommands so that the server, motion and device commands live
beside the code they drive:

- `server.py`: serve, migrate, create-user, seed-demo
- `motion.py`: angle, program check | simulate | compile
- `device.py`: simulate (the GRBL simulator on a pseudo-terminal), program run

Handlers import their heavy dependencies lazily so that `opencpm angle` starts instantly.
A handler returns the process exit code.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import device, motion, server


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="opencpm",
        description="OpenCPM: clinic software for CNC rehabilitation machines.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    program = commands.add_parser(
        "program", help="check, simulate, compile or run a G-code program"
    ).add_subparsers(dest="program_command", metavar="ACTION", required=True)

    server.register(commands)
    motion.register(commands, program)
    device.register(commands, program)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
