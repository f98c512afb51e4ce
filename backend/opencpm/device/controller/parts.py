"""The controller's state objects, as one value (Parts), and the one place they are wired
(build_parts): the controller builds its parts with it, and so do the unit tests, so that they
exercise the controller's own wiring. Parts is what the objects that drive several parts at once
(receiving.py for each line, lifecycle.py for the connection and the timers) are given.

Plain value: the parts themselves are the plain objects of this package (not thread-safe,
called under the controller's lock); `emit(event)` queues an event for the controller to
deliver.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from opencpm.motion.geometry import DeviceProfile

from ..events import DeviceEvent
from ..motion_ahead import gate_factory, machine_time_factor
from ..streamer import DEFAULT_RX_SIZE, LineChannel, ProgramStream
from .connection import Connection
from .guards import AllowedBox, Trust
from .jogging import JogBound, JogPump
from .line_commands import LineCommands
from .link import Link
from .polling import StatusPoller
from .reported import Reported
from .running import LineGate, Runs
from .state import MachineState
from .stopping import MotionStops, StopSequence


@dataclass(frozen=True, slots=True, kw_only=True)
class Parts:
    link: Link
    channel: LineChannel
    commands: LineCommands
    poller: StatusPoller
    grbl: Reported
    trust: Trust
    stops: StopSequence
    runs: Runs
    box: AllowedBox
    jogs: JogPump
    motion: MotionStops
    connection: Connection
    state: MachineState
    emit: Callable[[DeviceEvent], None]


def build_parts(
    profile: DeviceProfile,
    *,
    name: str,
    port_url: str,
    write: Callable[[bytes], None],
    clock: Callable[[], float],
    emit: Callable[[DeviceEvent], None],
    poll_interval: float,
    silence_timeout_s: float,
    line_gate: Callable[[ProgramStream], LineGate | None] | None,
    max_motion_ahead_s: float | None,
    on_finished: Callable[[], None],
) -> Parts:
    """The parts of one machine. `write` reaches the port (the link is the only part that calls
    it: every other part writes through the link, which notices a broken port); `clock` is the
    link's monotonic clock; `on_finished` is called when a run ends. With `max_motion_ahead_s`
    every run streams through the time-bounded gate (motion_ahead.py) unless `line_gate` is
    given, and jogs are bounded the same way."""
    # The planned motion GRBL may hold at any moment (docs/safety.md): every run streams
    # through the time-bounded gate unless a caller brings its own.
    time_factor = machine_time_factor(port_url)
    if line_gate is None and max_motion_ahead_s is not None:
        line_gate = gate_factory(profile.grbl, max_motion_ahead_s, time_factor=time_factor)
    link = Link(write, name=name, silence_timeout_s=silence_timeout_s, clock=clock)
    channel = LineChannel(DEFAULT_RX_SIZE)
    poller = StatusPoller(link.write, poll_interval)
    connection = Connection(
        channel,
        link.write,
        poller,
        emit,
        profile.grbl,
        want_buffer_state=max_motion_ahead_s is not None,
    )
    grbl = Reported(emit)  # what GRBL last said
    stops = StopSequence(link.write, poller)
    runs = Runs(
        machine=name,
        channel=channel,
        write=link.write,
        emit=emit,
        settings=profile.grbl,
        max_motion_ahead_s=max_motion_ahead_s,
        gate=line_gate,
        on_finished=on_finished,
    )
    box = AllowedBox(profile)
    jogs = JogPump(
        channel,
        link.write,
        poller,
        grbl.tracker,
        lambda: box.box,
        lambda: link.up,
        (profile.grbl.steps_per_mm_x, profile.grbl.steps_per_mm_y),
        bound=(
            None
            if max_motion_ahead_s is None
            else JogBound(profile.grbl, max_motion_ahead_s, time_factor)
        ),
    )
    return Parts(
        link=link,
        channel=channel,
        commands=LineCommands(channel, link.write),
        poller=poller,
        grbl=grbl,
        trust=Trust(emit),
        stops=stops,
        runs=runs,
        box=box,
        jogs=jogs,
        motion=MotionStops(stops, jogs, runs),
        connection=connection,
        state=MachineState(emit, link, grbl, stops, runs, jogs),
        emit=emit,
    )
