"""The controller's wiring (controller/parts.py, build_parts) on the simulator's core: every part
writes through the link (a failing port is noticed, whichever part wrote), the jog pump clamps
to the allowed box as narrowed, and the motion-ahead bound reaches the runs, the jogs and the
handshake."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from controller_rig import Rig
from machine_parts import PROFILE, MachineParts

from opencpm.device.controller.parts import Parts, build_parts
from opencpm.device.errors import NotConnected, TransportError
from opencpm.device.events import DeviceEvent
from opencpm.motion.geometry import Box


def wired(
    rig: Rig,
    *,
    write: Callable[[bytes], None] | None = None,
    max_motion_ahead_s: float | None = None,
) -> Parts:
    events: list[DeviceEvent] = []
    return build_parts(
        PROFILE,
        name="m",
        port_url="sim://m",
        write=write or rig.write,
        clock=lambda: rig.now,
        emit=events.append,
        poll_interval=0.1,
        silence_timeout_s=3.0,
        line_gate=None,
        max_motion_ahead_s=max_motion_ahead_s,
        on_finished=lambda: None,
    )


def test_every_part_writes_through_the_link() -> None:
    rig = Rig()
    plugged = True

    def port_write(data: bytes) -> None:
        if not plugged:
            raise TransportError("the cable was pulled")
        rig.write(data)

    parts = wired(rig, write=port_write)
    parts.link.opening()
    parts.link.opened(rig.now)
    parts.link.established(rig.now)
    plugged = False
    writes = [
        lambda: parts.poller.request(rig.now, force=True),
        parts.stops.hold,
        lambda: parts.commands.send("$X", "unlock"),
        lambda: parts.jogs.cancel_blind(),
    ]
    for write in writes:
        with pytest.raises(NotConnected, match="the cable was pulled"):
            write()
        with pytest.raises(TransportError, match="the cable was pulled"):
            parts.link.raise_if_broken()  # the I/O loop ends the connection


def test_jogs_are_clamped_to_the_box_as_narrowed() -> None:
    parts = MachineParts(Rig())
    parts.connect()
    wide = parts.jogs.step((0.0, 0.0), 500.0, 0.0, 300.0, now=parts.rig.now)
    assert wide.clamped and wide.target[0] == pytest.approx(parts.box.box.x_max, abs=0.01)
    parts.jogs.drop()
    parts.box.narrow(Box(x_min=-5.0, x_max=5.0, y_min=-5.0, y_max=5.0))
    narrow = parts.jogs.step((0.0, 0.0), 500.0, 0.0, 300.0, now=parts.rig.now)
    assert narrow.clamped and narrow.target[0] == pytest.approx(5.0, abs=0.01)
    assert wide.target[0] > 5.0


def test_the_motion_ahead_bound_reaches_runs_jogs_and_the_handshake() -> None:
    for bound, gated in ((None, False), (0.5, True)):
        rig = Rig()
        parts = wired(rig, max_motion_ahead_s=bound)
        run = parts.runs.start(parts.runs.go_to_zero_stream((-10.0, 0.0), 300.0))
        assert (run.gate is not None) is gated
        assert (parts.jogs._bound is not None) is gated
        assert parts.connection._want_buffer_state is gated
