"""The controller's state objects wired as the controller wires them, on a rig (controller_rig.py):
no pty, no thread, no lock, no wall clock.

    parts = MachineParts(Rig())
    parts.link, .channel, .poller, .grbl, .trust, .stops, .runs, .jogs, .motion, .connection,
    parts.state                    the controller's parts, writing to the rig's simulator
    parts.parts                    the same, as the Parts value the controller hands on
    parts.events                   every event they emitted, in order
    parts.connect()                the link up, as after a finished handshake
"""

from __future__ import annotations

from controller_rig import Rig

from opencpm.device.controller.connection import Connection
from opencpm.device.controller.guards import Trust, default_allowed_box
from opencpm.device.controller.jogging import JogPump
from opencpm.device.controller.link import Link
from opencpm.device.controller.parts import Parts
from opencpm.device.controller.polling import StatusPoller
from opencpm.device.controller.reported import Reported
from opencpm.device.controller.running import Runs
from opencpm.device.controller.state import MachineState
from opencpm.device.controller.stopping import MotionStops, StopSequence
from opencpm.device.events import DeviceEvent
from opencpm.device.streamer import DEFAULT_RX_SIZE, LineChannel
from opencpm.motion.geometry import published_ankle_profile

PROFILE = published_ankle_profile()
BOX = default_allowed_box(PROFILE)


class MachineParts:
    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.events: list[DeviceEvent] = []
        emit = self.events.append
        self.channel = LineChannel(DEFAULT_RX_SIZE)
        self.link = Link(rig.write, name="m", silence_timeout_s=3.0, clock=lambda: rig.now)
        self.poller = StatusPoller(self.link.write, 0.1)
        self.connection = Connection(self.channel, self.link.write, self.poller, emit, PROFILE.grbl)
        self.grbl = Reported(emit)
        self.trust = Trust(emit)
        self.stops = StopSequence(self.link.write, self.poller)
        self.runs = Runs(
            machine="m",
            channel=self.channel,
            write=self.link.write,
            emit=emit,
            settings=PROFILE.grbl,
            max_motion_ahead_s=None,
            gate=None,
            on_finished=lambda: None,
        )
        self.jogs = JogPump(
            self.channel,
            self.link.write,
            self.poller,
            self.grbl.tracker,
            lambda: BOX,
            lambda: self.link.up,
            (PROFILE.grbl.steps_per_mm_x, PROFILE.grbl.steps_per_mm_y),
        )
        self.motion = MotionStops(self.stops, self.jogs, self.runs)
        self.state = MachineState(emit, self.link, self.grbl, self.stops, self.runs, self.jogs)
        self.parts = Parts(
            link=self.link,
            channel=self.channel,
            poller=self.poller,
            grbl=self.grbl,
            trust=self.trust,
            stops=self.stops,
            runs=self.runs,
            jogs=self.jogs,
            connection=self.connection,
            state=self.state,
            emit=emit,
        )

    def connect(self) -> None:
        self.link.opening()
        self.link.opened(self.rig.now)
        self.link.established(self.rig.now)

    def of_type(self, kind: type) -> list[DeviceEvent]:
        return [e for e in self.events if isinstance(e, kind)]
