"""The program run (controller/running.py) against the simulator's core: the feed override is
reset before the first line, every program line gets one Progress event, the drain dwell's
`ok` completes the run, an error is reported with its source line, and a LineGate can hold
back what the byte count would allow."""

from __future__ import annotations

import pytest
from controller_rig import Rig

from opencpm.device.controller.running import ProgramRun, Runs, feed_override_bytes
from opencpm.device.errors import InvalidState, ProgramRejected
from opencpm.device.events import DeviceEvent, Outcome, ProgramFinished, Progress
from opencpm.device.protocol import Error, Ok, Realtime, Status
from opencpm.device.streamer import Answer, LineChannel, ProgramStream, StreamTag
from opencpm.motion.geometry import published_ankle_profile

SETTINGS = published_ankle_profile().grbl


class Runner:
    """A program run on a rig, with the controller's line handling reduced to what it needs."""

    def __init__(self, rig: Rig, lines: list[str], gate: object | None = None) -> None:
        self.rig = rig
        self.channel = LineChannel()
        self.events: list[DeviceEvent] = []
        self.answers: list[Answer] = []
        self.stream = ProgramStream(lines, preamble=True, label="test")
        self.run = ProgramRun(
            self.stream,
            machine="m",
            channel=self.channel,
            write=rig.write,
            emit=self.events.append,
            gate=gate,  # type: ignore[arg-type]
        )
        self.run.begin()

    def step(self, dt: float = 0.01) -> None:
        self.rig.advance(dt)
        for message in self.rig.take():
            if isinstance(message, (Ok, Error)):
                entry = self.channel.answered()
                assert entry is not None and isinstance(entry.tag, StreamTag)
                ok, code = isinstance(message, Ok), getattr(message, "code", None)
                if self.run.finished:  # the controller keeps only the stream's counts then
                    self.stream.on_answer(entry.tag, ok, code)
                    continue
                answer = self.run.on_answer(entry.tag, ok, code, self.rig.now)
                self.answers.append(answer)
                if answer.error is not None:
                    self.run.finish(Outcome.ERROR, self.stream.halt_reason, self.rig.now)
                elif answer.completed:
                    self.run.finish(Outcome.COMPLETED, "completed", self.rig.now)
            elif isinstance(message, Status):
                self.run.on_status(message, self.rig.now)
        if not self.run.finished:
            self.run.pump(self.rig.now)

    def finish(self, limit: float = 30.0) -> ProgramFinished:
        end = self.rig.now + limit
        while not self.run.finished:
            assert self.rig.now < end, "the run did not finish"
            self.step()
        finished = self.events[-1]
        assert isinstance(finished, ProgramFinished)
        return finished


def test_a_run_resets_the_override_then_streams_and_completes_at_the_drain() -> None:
    rig = Rig()
    rig.sim.feed(b"\x91\x91")  # 120 % left over from a previous run
    runner = Runner(rig, ["G1X-5F600", "G1Y-5", "G1X0Y0"])
    assert rig.written.startswith(Realtime.FEED_OVR_RESET)
    assert rig.sim.planner.feed_override == 100
    finished = runner.finish()
    assert finished.outcome is Outcome.COMPLETED
    assert (finished.lines_sent, finished.lines_acked, finished.lines_ok) == (3, 3, 3)
    progress = [e.lines_acked for e in runner.events if isinstance(e, Progress)]
    assert progress == [0, 1, 2, 3]  # once per program line, in order
    assert rig.sim.state == "Idle" and rig.sim.planner.empty  # the drain `ok` came at rest
    assert bytes(rig.written).count(b"G17G21G90G94") == 1 and bytes(rig.written).endswith(b"G4P0\n")


def test_an_error_names_the_source_line_and_sends_nothing_more() -> None:
    rig = Rig()
    lines = ["G1X-1F600", "G1X-2 G99", "G1X-3", "G1X-4"]
    runner = Runner(rig, lines)
    finished = runner.finish()
    assert finished.outcome is Outcome.ERROR
    (error,) = finished.errors
    assert (error.line, error.code) == (2, 20)
    assert "error:20 on line 2" in finished.reason
    # Lines already in GRBL's buffer behind the failed one were sent (character counting);
    # nothing was sent after the error was read.
    sent_after = runner.stream.lines_sent
    runner.run.pump(rig.now)
    assert runner.stream.lines_sent == sent_after


class OneLineAtATime:
    """A gate that admits a program line only when every earlier one is answered, and records
    what it was told."""

    def __init__(self) -> None:
        self.sent: list[int] = []
        self.answered: list[int] = []
        self.reports = 0

    def admits(self, index: int, now: float) -> bool:
        return len(self.answered) == len(self.sent)

    def on_sent(self, index: int, now: float) -> None:
        self.sent.append(index)

    def on_answer(self, index: int, ok: bool, now: float) -> None:
        self.answered.append(index)

    def on_status(self, status: Status, now: float) -> None:
        self.reports += 1


def test_a_gate_holds_back_lines_the_byte_count_would_allow() -> None:
    rig = Rig()
    gate = OneLineAtATime()
    runner = Runner(rig, [f"G1X-{i}F1000" for i in range(1, 11)], gate)
    runner.run.pump(rig.now)
    assert runner.stream.lines_sent == 1  # ten short lines fit in 128 bytes; the gate said one
    rig.write(b"?")
    finished = runner.finish()
    assert finished.outcome is Outcome.COMPLETED
    assert gate.sent == list(range(10)) and gate.answered == list(range(10))
    assert gate.reports == 1
    # At most one program line unanswered (plus the modal preamble before the first).
    assert runner.channel.max_bytes_in_flight <= len("G17G21G90G94\n") + len("G1X-10F1000\n")


def test_a_paused_run_sends_nothing() -> None:
    rig = Rig()
    runner = Runner(rig, ["G1X-1F600", "G1X-2"])
    runner.stream.paused = True
    runner.run.pump(rig.now)
    assert runner.stream.lines_sent == 0 and runner.run.started is None
    runner.stream.paused = False
    assert runner.finish().outcome is Outcome.COMPLETED


def test_the_snapshot_and_the_finish_time_follow_the_clock() -> None:
    rig = Rig()
    runner = Runner(rig, ["G1X-10F600"])
    runner.step()
    snap = runner.run.snapshot(rig.now + 0.5)
    assert snap.label == "test" and snap.lines_sent == 1 and snap.elapsed_s >= 0.5
    finished = runner.finish()
    assert finished.wall_s == pytest.approx(rig.now - (runner.run.started or 0.0), abs=1e-3)


@pytest.mark.parametrize(
    "percent, expected",
    [
        (100, b"\x90"),
        (80, b"\x90\x92\x92"),
        (123, b"\x90\x91\x91\x93\x93\x93"),
        (10, b"\x90" + b"\x92" * 9),
    ],
)
def test_feed_override_bytes(percent: int, expected: bytes) -> None:
    assert feed_override_bytes(percent) == expected
    rig = Rig()
    rig.sim.feed(feed_override_bytes(percent))
    assert rig.sim.planner.feed_override == percent


def test_feed_override_bytes_refuse_out_of_range() -> None:
    for bad in (9, 201):
        with pytest.raises(ValueError):
            feed_override_bytes(bad)


# ---- Runs: the machine's run slot ----------------------------------------------------------


class Slot:
    """A Runs slot on a rig, read the way the controller reads answers."""

    def __init__(self, rig: Rig, bound_s: float | None = None, gate: object | None = None) -> None:
        self.rig = rig
        self.channel = LineChannel()
        self.events: list[DeviceEvent] = []
        self.endings = 0
        self.runs = Runs(
            machine="m",
            channel=self.channel,
            write=rig.write,
            emit=self.events.append,
            settings=SETTINGS,
            max_motion_ahead_s=bound_s,
            gate=None if gate is None else (lambda stream: gate),  # type: ignore[arg-type,return-value]
            on_finished=self._ended,
        )

    def _ended(self) -> None:
        self.endings += 1

    def step(self, dt: float = 0.01) -> None:
        self.rig.advance(dt)
        for message in self.rig.take():
            if isinstance(message, (Ok, Error)):
                entry = self.channel.answered()
                assert entry is not None and isinstance(entry.tag, StreamTag)
                ok, code = isinstance(message, Ok), getattr(message, "code", None)
                answer = self.runs.on_answer(entry.tag, ok, code, self.rig.now)
                if answer is not None and answer.completed:
                    self.runs.finish(Outcome.COMPLETED, "completed", self.rig.now)
        self.runs.pump(self.rig.now)


def test_the_slot_holds_one_run_and_keeps_how_the_last_one_ended() -> None:
    rig = Rig()
    slot = Slot(rig)
    assert slot.runs.current is None and not slot.runs.active and slot.runs.last is None
    assert slot.runs.feed_override_ceiling() == 100 and slot.runs.snapshot(rig.now) is None
    stream = slot.runs.program_stream(
        ["G1X-2F600", "G1X0"], [7, 8], None, label="p", send_and_wait=False, start=(0.0, 0.0)
    )
    run = slot.runs.start(stream, max_feed_override=130)
    assert slot.runs.current is run and slot.runs.feed_override_ceiling() == 130
    slot.runs.pump(rig.now)
    while slot.runs.active:
        assert rig.now < 20.0, "the run did not finish"
        slot.step()
    assert slot.endings == 1
    last = slot.runs.last
    assert last is not None and last.outcome is Outcome.COMPLETED and last.lines_ok == 2
    assert slot.runs.feed_override_ceiling() == 100  # nothing runs: no headroom
    slot.runs.halt(Outcome.STOPPED, "nothing to halt", rig.now)  # no run: nothing happens
    assert slot.endings == 1 and slot.runs.last is last


def test_the_feed_override_goes_above_100_only_within_the_runs_proven_headroom() -> None:
    rig = Rig()
    slot = Slot(rig)
    with pytest.raises(InvalidState, match="up to 100 %"):
        slot.runs.set_feed_override(101)  # nothing runs
    assert rig.written == b""
    slot.runs.set_feed_override(50)  # slowing down is always allowed
    assert rig.written == feed_override_bytes(50) and rig.sim.planner.feed_override == 50
    stream = slot.runs.program_stream(
        ["G1X-2F600"], None, None, label="p", send_and_wait=False, start=(0.0, 0.0)
    )
    slot.runs.start(stream, max_feed_override=130)
    written = len(rig.written)
    with pytest.raises(InvalidState, match="up to 130 %"):
        slot.runs.set_feed_override(131)
    assert len(rig.written) == written
    slot.runs.set_feed_override(130)
    assert rig.written.endswith(feed_override_bytes(130)) and rig.sim.planner.feed_override == 130


def test_a_halted_run_sends_nothing_more_and_its_late_answers_only_count() -> None:
    rig = Rig()
    slot = Slot(rig)
    stream = slot.runs.program_stream(
        [f"G1X-{i}F600" for i in range(1, 6)],
        None,
        None,
        label="p",
        send_and_wait=False,
        start=(0.0, 0.0),
    )
    slot.runs.start(stream)
    slot.runs.pump(rig.now)
    sent = stream.lines_sent
    assert sent > 1
    slot.runs.halt(Outcome.STOPPED, "stopped by the operator", rig.now)
    assert not slot.runs.active and slot.endings == 1
    last = slot.runs.last
    assert last is not None and last.outcome is Outcome.STOPPED and last.lines_acked == 0
    for _ in range(100):
        slot.step()
    assert stream.lines_sent == sent  # halted: nothing more went out
    assert stream.lines_acked == sent  # the answers still reached the stream's counts
    assert slot.endings == 1 and not any(
        isinstance(e, Progress) and e.lines_acked > 0 for e in slot.events
    )


def test_an_empty_program_is_rejected_before_anything_is_sent() -> None:
    rig = Rig()
    slot = Slot(rig)
    with pytest.raises(ProgramRejected):
        slot.runs.program_stream([], None, None, label="", send_and_wait=False, start=(0, 0))
    assert rig.written == b""


def test_with_a_bound_a_long_program_move_and_the_move_to_zero_are_cut() -> None:
    rig = Rig()
    unbounded, bounded = Slot(rig), Slot(rig, bound_s=1.0)
    line = ["G1X-40F300"]  # 8 s at 5 mm/s
    one = unbounded.runs.program_stream(
        line, None, None, label="", send_and_wait=False, start=(0, 0)
    )
    cut = bounded.runs.program_stream(line, None, None, label="", send_and_wait=False, start=(0, 0))
    assert one.lines_total == 1 and cut.lines_total > 1
    assert unbounded.runs.go_to_zero_stream((-40.0, 0.0), 300.0).lines_total == 1
    zero = bounded.runs.go_to_zero_stream((-40.0, 0.0), 300.0)
    assert zero.label == "go to zero" and zero.lines_total > 1 and zero.start == (-40.0, 0.0)


def test_the_move_to_zero_starts_from_the_reported_work_position() -> None:
    slot = Slot(Rig())
    assert slot.runs.go_to_zero_stream((-40.0, 5.0, 2.0), 300.0).start == (-40.0, 5.0)
    assert slot.runs.go_to_zero_stream(None, 300.0).start == (0.0, 0.0)  # nothing reported


def test_with_a_bound_a_move_to_zero_too_slow_to_cut_is_refused() -> None:
    rig = Rig()
    slot = Slot(rig, bound_s=0.2)
    # 1 mm/min: one motor step (1/25 mm) lasts 2.4 s, longer than the 0.2 s bound.
    with pytest.raises(InvalidState, match="cannot go to zero at F1"):
        slot.runs.go_to_zero_stream((-1.0, 0.0), 1.0)
    assert rig.written == b""


def test_every_run_gets_its_own_gate() -> None:
    rig = Rig()
    gate = OneLineAtATime()
    slot = Slot(rig, gate=gate)
    stream = slot.runs.program_stream(
        ["G1X-1F1000", "G1X-2"], None, None, label="", send_and_wait=False, start=(0, 0)
    )
    run = slot.runs.start(stream)
    assert run.gate is gate
    slot.runs.pump(rig.now)
    assert gate.sent == [0] and stream.lines_sent == 1
