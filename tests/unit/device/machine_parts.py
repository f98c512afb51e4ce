"""The controller's state objects on a rig (controller_rig.py), wired by the controller's own
factory (parts.build_parts): no pty, no thread, no lock, no wall clock.

    parts = MachineParts(Rig())
    parts.link, .channel, .poller, .grbl, .trust, .stops, .runs, .jogs, .motion, .connection,
    parts.state, .box, .commands   the controller's parts, writing to the rig's simulator
    parts.parts                    the same, as the Parts value the controller hands on
    parts.events                   every event they emitted, in order
    parts.connect()                the link up, as after a finished handshake
"""

from __future__ import annotations

from controller_rig import Rig

from opencpm.device.controller.guards import default_allowed_box
from opencpm.device.controller.parts import build_parts
from opencpm.device.events import DeviceEvent
from opencpm.motion.geometry import published_ankle_profile

PROFILE = published_ankle_profile()
BOX = default_allowed_box(PROFILE)


class MachineParts:
    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.events: list[DeviceEvent] = []
        self.parts = build_parts(
            PROFILE,
            name="m",
            port_url="sim://m",
            write=rig.write,
            clock=lambda: rig.now,
            emit=self.events.append,
            poll_interval=0.1,
            silence_timeout_s=3.0,
            line_gate=None,
            max_motion_ahead_s=None,
            on_finished=lambda: None,
        )
        parts = self.parts
        self.link, self.channel, self.commands = parts.link, parts.channel, parts.commands
        self.poller, self.connection, self.grbl = parts.poller, parts.connection, parts.grbl
        self.trust, self.stops, self.runs = parts.trust, parts.stops, parts.runs
        self.box, self.jogs, self.motion = parts.box, parts.jogs, parts.motion
        self.state = parts.state

    def connect(self) -> None:
        self.link.opening()
        self.link.opened(self.rig.now)
        self.link.established(self.rig.now)

    def of_type(self, kind: type) -> list[DeviceEvent]:
        return [e for e in self.events if isinstance(e, kind)]
