"""The controller's state objects, as one value: what the objects that drive several parts at
once (receiving.py for each line, lifecycle.py for the connection and the timers) are given,
wired once by the controller.

Plain value: the parts themselves are the plain objects of this package (not thread-safe,
called under the controller's lock); `emit(event)` queues an event for the controller to
deliver.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..events import DeviceEvent
from ..streamer import LineChannel
from .connection import Connection
from .guards import Trust
from .jogging import JogPump
from .link import Link
from .polling import StatusPoller
from .reported import Reported
from .running import Runs
from .state import MachineState
from .stopping import StopSequence


@dataclass(frozen=True, slots=True, kw_only=True)
class Parts:
    link: Link
    channel: LineChannel
    poller: StatusPoller
    grbl: Reported
    trust: Trust
    stops: StopSequence
    runs: Runs
    jogs: JogPump
    connection: Connection
    state: MachineState
    emit: Callable[[DeviceEvent], None]
