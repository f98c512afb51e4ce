"""The one state the controller shows (ControllerState), derived from its parts, and why the
machine was last held.

`derive_state` is a pure function of the parts, first match wins:

- the link first: connecting, disconnected, or `error` while GRBL is not answering
  (docs/safety.md#controller-not-answering): no report can be believed then;
- then what GRBL last reported: Alarm, Door, Hold;
- a stop under way shows `holding` whatever the reports say: they may still lag behind the hold
  or the reset that was sent (docs/safety.md#clean-stop);
- then Jog, Run or Home as reported;
- then what is ours and GRBL has not reported yet: a run (`holding` when paused) or a jog;
- otherwise idle.

`MachineState` keeps the derived state and the hold reason; a change is announced as one
StateChanged event, a derivation that gives the same state announces nothing.

Plain object: not thread-safe, called under the controller's lock, emitting through
`emit(event)`.
"""

from __future__ import annotations

from collections.abc import Callable

from ..events import ControllerState, DeviceEvent, StateChanged
from ..protocol import GrblState
from .jogging import JogPump
from .link import Link
from .reported import Reported
from .running import Runs
from .stopping import StopSequence

S = ControllerState
G = GrblState


def derive_state(
    link: Link, grbl: Reported, stops: StopSequence, runs: Runs, jogs: JogPump
) -> ControllerState:
    """The state the parts say the machine is in; see the module docstring."""
    if link.connecting:
        return S.CONNECTING
    if not link.up:
        return S.DISCONNECTED
    if link.silent:
        return S.ERROR
    g = grbl.state
    if g is G.ALARM:
        return S.ALARM
    if g is G.DOOR:
        return S.DOOR
    if g is G.HOLD:
        return S.HOLDING
    if stops.stopping:
        return S.HOLDING  # stopping: reports may still lag behind the hold/reset we sent
    if g is G.JOG:
        return S.JOGGING
    if g in (G.RUN, G.HOME):
        return S.RUNNING
    run = runs.current
    if run is not None:
        return S.HOLDING if run.stream.paused else S.RUNNING
    if jogs.active(False):  # a jog of ours GRBL does not report as Jog (yet, or any more)
        return S.JOGGING
    return S.IDLE


class MachineState:
    """The state last derived (`current`) and the reason of the last hold (`hold_reason`,
    empty when nothing holds the machine); see the module docstring."""

    def __init__(
        self,
        emit: Callable[[DeviceEvent], None],
        link: Link,
        grbl: Reported,
        stops: StopSequence,
        runs: Runs,
        jogs: JogPump,
    ) -> None:
        self._emit = emit
        self._parts = (link, grbl, stops, runs, jogs)
        self.current = S.DISCONNECTED
        self.hold_reason = ""

    def derive(self) -> ControllerState:
        """What the parts say now (nothing is changed or announced)."""
        return derive_state(*self._parts)

    def set(self, new: ControllerState, reason: str) -> None:
        """Make `new` the state; announced as StateChanged when it differs."""
        if new is not self.current:
            old, self.current = self.current, new
            self._emit(StateChanged(old=old, new=new, reason=reason))

    def update(self, reason: str = "") -> None:
        """Derive the state again and set it."""
        self.set(self.derive(), reason)
