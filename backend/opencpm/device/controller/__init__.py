"""One GRBL machine: the `Controller` and the small state objects it is made of.

Callers (the machine manager, the CLI, tests) import from here; the modules are the inside:

    controller.py   the Controller: lock, I/O thread, the public commands (check, then
                    delegate)
    delivery.py     EventDelivery: the events queued under the lock, delivered in order
                    outside it to the subscribers (the one part that takes the lock itself)
    parts.py        Parts: the state objects as one value, for the objects that drive several
                    of them (receiving.py, lifecycle.py); build_parts wires them, for the
                    controller and its unit tests alike
    lifecycle.py    Lifecycle: a connection's life on the parts (the port opened, the
                    handshake done, the timers of each turn, the link lost)
    receiving.py    Receiver: one received line folded into the parts (answers, reports,
                    alarms, resets) and what it announces
    state.py        derive_state (the ControllerState from the parts, a pure function) and
                    MachineState (the state last derived, the hold reason, StateChanged)
    link.py         Link: the link up or not, every write, GRBL gone silent
    polling.py      StatusPoller: one `?` outstanding; the one API for "a report requested
                    after X"
    stopping.py     StopSequence: hold, clean stop, stop after an error, emergency stop
    jogging.py      JogPump (step, hold-to-run, ghost-free cancel) and the clamp along the
                    requested vector
    handshake.py    Handshake: banner (asked for with a reset), `$I`, `$$`, the settings
                    comparison, the first report
    connection.py   Connection: the handshake while one runs, and what the last one learnt
                    (version, planner blocks, RX size, settings), announced as Connected
    line_commands.py LineCommands: the one-line commands sent alone whose caller waits for
                    the answer (`$X`, the work zero)
    guards.py       Trust (the position, the firmware's settings) and the pure checks before
                    motion (from idle or joining a jog, proven start, allowed box)
    reported.py     Reported: what GRBL last said (state, positions, overrides, the deaf
                    state after a critical alarm, the last alarm and error)
    lost_answers.py LostAnswerWatch: answers garbled on the wire, noticed from idle reports
    snapshot.py     ControllerSnapshot, ProgramSnapshot, PositionReport, and the builders
                    of the snapshot, the PositionReport and the StatusEvent from the parts
    running.py      ProgramRun (the run under way: its lines, answers and events), Runs (the
                    machine's run slot and the streams it builds) and the LineGate hook that
                    may hold back lines the byte count would allow

Each module is a plain object (not thread-safe, called under the controller's lock, given
`now`, writing through a `write(bytes)` callable), tested on its own against the simulator's
core (tests/unit/device/test_<module>.py).
"""

from __future__ import annotations

from ..errors import DeviceError
from ..events import LineError
from .controller import FRESH_STATUS_WAIT_S, Controller
from .jogging import JogRequest
from .running import LineGate
from .snapshot import ControllerSnapshot, PositionReport, ProgramSnapshot

__all__ = [
    "FRESH_STATUS_WAIT_S",
    "Controller",
    "ControllerSnapshot",
    "DeviceError",
    "JogRequest",
    "LineError",
    "LineGate",
    "PositionReport",
    "ProgramSnapshot",
]
