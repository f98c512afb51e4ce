"""The controller's state (controller/state.py): derived from the parts, first match wins (the
link, then what GRBL reported, a stop under way over the reports, then a run or a jog of ours
GRBL has not reported), checked over every combination; and on the simulator's core, a clean
stop shows `holding` while the last report still says Run."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from controller_rig import Rig
from machine_parts import MachineParts

from opencpm.device.controller.state import derive_state
from opencpm.device.events import ControllerState, StateChanged
from opencpm.device.protocol import GrblState
from opencpm.device.streamer import ProgramStream

S = ControllerState
G = GrblState
LINKS = ("connecting", "down", "silent", "up")
RUNS = ("none", "running", "paused")


def parts_with(run: str, jogging: bool) -> MachineParts:
    parts = MachineParts(Rig())
    parts.connect()
    if run != "none":
        parts.runs.start(ProgramStream(["G1X-5F600"], preamble=True))
        parts.runs.pump(parts.rig.now)
        assert parts.runs.current is not None
        parts.runs.current.stream.paused = run == "paused"
    if jogging:
        parts.jogs.start((0.0, 0.0), (1.0, 0.0), 300.0, parts.rig.now + 0.5, now=parts.rig.now)
    return parts


def expected(link: str, grbl: G | None, stopping: bool, run: str, jogging: bool) -> S:
    """The rules of the module docstring, as a table read top to bottom."""
    table = [
        (link == "connecting", S.CONNECTING),
        (link == "down", S.DISCONNECTED),
        (link == "silent", S.ERROR),
        (grbl is G.ALARM, S.ALARM),
        (grbl is G.DOOR, S.DOOR),
        (grbl is G.HOLD, S.HOLDING),
        (stopping, S.HOLDING),
        (grbl is G.JOG, S.JOGGING),
        (grbl in (G.RUN, G.HOME), S.RUNNING),
        (run == "paused", S.HOLDING),
        (run == "running", S.RUNNING),
        (jogging, S.JOGGING),
    ]
    return next((state for matches, state in table if matches), S.IDLE)


@pytest.mark.parametrize(("run", "jogging"), list(itertools.product(RUNS, (False, True))))
def test_every_combination_of_the_parts_gives_the_first_matching_rule(
    run: str, jogging: bool
) -> None:
    parts = parts_with(run, jogging)
    seen = set()
    for link, grbl, stopping in itertools.product(LINKS, [None, *G], (False, True)):
        parts.link.connecting = link == "connecting"
        parts.link.up = link in ("silent", "up")
        parts.link.silent = link == "silent"
        parts.grbl.state = grbl
        parts.stops.expected_reset = "stop" if stopping else None
        assert parts.stops.stopping is stopping
        state = derive_state(parts.link, parts.grbl, parts.stops, parts.runs, parts.jogs)
        assert state is expected(link, grbl, stopping, run, jogging), (link, grbl, stopping)
        seen.add(state)
    assert {S.CONNECTING, S.DISCONNECTED, S.ERROR, S.ALARM, S.DOOR, S.HOLDING} <= seen
    assert (S.IDLE in seen) is (run == "none" and not jogging)


def test_a_clean_stop_shows_holding_while_the_last_report_still_says_run() -> None:
    parts = parts_with("running", jogging=False)
    rig = parts.rig
    rig.advance(0.5)
    rig.write(b"?")
    (moving,) = rig.reports()
    parts.grbl.on_status(moving)
    assert moving.state is G.RUN and parts.state.derive() is S.RUNNING
    parts.motion.clean_stop(rig.now, "stopped by the operator", G.RUN, None)
    assert parts.runs.current is None and parts.grbl.state is G.RUN  # the report lags
    assert parts.state.derive() is S.HOLDING


def test_a_change_is_announced_once_and_the_same_state_not_at_all() -> None:
    parts = MachineParts(Rig())
    assert parts.state.current is S.DISCONNECTED and parts.state.hold_reason == ""
    parts.state.update("nothing changed")
    assert parts.of_type(StateChanged) == []
    parts.connect()
    parts.grbl.state = G.IDLE
    parts.state.update("connected")
    parts.state.update("again")
    parts.state.set(S.IDLE, "set to the same")
    (changed,) = parts.of_type(StateChanged)
    assert (changed.old, changed.new, changed.reason) == (S.DISCONNECTED, S.IDLE, "connected")
    assert parts.state.current is S.IDLE


def test_the_parts_value_is_one_set_of_objects_that_cannot_be_swapped() -> None:
    parts = MachineParts(Rig())
    assert parts.parts.state is parts.state and parts.parts.link is parts.link
    with pytest.raises(dataclasses.FrozenInstanceError):
        parts.parts.link = parts.link  # type: ignore[misc]
