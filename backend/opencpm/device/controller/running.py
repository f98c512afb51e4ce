"""The program run under way: what it streams, what each answer means for it, the events it
produces, and the hook that bounds what may be sent beyond the byte count.

- Every run starts by resetting the feed override to 100 % (0x90): GRBL keeps an override
  from one run to the next, and a program proven at 100 % must not run at 200 %. The override
  goes above 100 % only within the headroom the caller proved (`max_feed_override`;
  docs/safety.md#feed-override-headroom).
- Lines go through `ProgramStream` (streamer.py: character counting, the modal preamble, the
  closing drain dwell whose `ok` marks the end of the motion).
- A `LineGate` may hold back program lines that the byte count would allow: the hook for
  bounding the motion GRBL holds in its planner (docs/safety.md#bounded-motion-in-flight).
  It sees every line sent and answered and every status report of the run, with `now`; the
  controller re-pumps the run on every turn of its I/O loop, so a gate that closes on time
  reopens by itself.

`Runs` is the machine's slot for them: at most one run under way, how the last one ended, the
streams it builds (a program cut for the motion-ahead bound, the straight move to zero) and the
gate each run gets.

Plain objects: not thread-safe, called under the controller's lock, given `now`, writing
through `write(bytes)` and emitting events through `emit(event)`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from opencpm.motion.gcode import format_number
from opencpm.motion.geometry import GrblSettings
from opencpm.motion.split import SplitError, split_move

from ..errors import InvalidState, ProgramRejected
from ..events import AlarmEvent, DeviceEvent, Outcome, ProgramFinished, Progress, jsonable
from ..motion_ahead import bounded_program
from ..protocol import Realtime, Status
from ..streamer import Answer, LineChannel, ProgramStream, StreamTag
from .snapshot import ProgramSnapshot

Point = tuple[float, float]


class LineGate(Protocol):
    """Decides, besides GRBL's RX byte count, whether the next program line may go now. Every
    call is made under the controller's lock with `now` in monotonic seconds; `index` is the
    0-based index of the program line (the modal preamble and the drain dwell are not program
    lines and are never held back)."""

    def admits(self, index: int, now: float) -> bool:
        """May program line `index` be written to GRBL now?"""
        ...

    def on_sent(self, index: int, now: float) -> None:
        """Program line `index` is written now (right after `admits` said yes)."""
        ...

    def on_answer(self, index: int, ok: bool, now: float) -> None:
        """GRBL answered program line `index` (`ok` or `error:N`)."""
        ...

    def on_status(self, status: Status, now: float) -> None:
        """A status report arrived while the run was under way (`Bf:` tells the free planner
        blocks when `$10` asks for it)."""
        ...


class ProgramRun:
    """One program run, from its first byte to its ProgramFinished event."""

    def __init__(
        self,
        stream: ProgramStream,
        *,
        machine: str,
        channel: LineChannel,
        write: Callable[[bytes], None],
        emit: Callable[[DeviceEvent], None],
        max_feed_override: int = 100,
        gate: LineGate | None = None,
    ) -> None:
        self.stream = stream
        self.machine = machine
        self.max_feed_override = max_feed_override  # the feed headroom its proof allows, %
        self.gate = gate
        self.started: float | None = None  # when its first line went out
        self.finished = False
        self._channel = channel
        self._write = write
        self._emit = emit

    def begin(self) -> None:
        """Reset the feed override to 100 % and announce the run (nothing sent yet)."""
        self._write(Realtime.FEED_OVR_RESET)
        self._emit(
            Progress(
                label=self.stream.label,
                lines_acked=0,
                lines_total=self.stream.lines_total,
                source_line=None,
            )
        )

    def pump(self, now: float) -> None:
        """Write every line that may go now (byte count, then the gate)."""
        sent = self.stream.pump(self._channel, None if self.gate is None else self._admit(now))
        if not sent:
            return
        if self.started is None:
            self.started = now
        self._write(b"".join(line.text.encode("ascii") + b"\n" for line in sent))

    def _admit(self, now: float) -> Callable[[int], bool]:
        gate = self.gate
        assert gate is not None

        def admit(index: int) -> bool:
            # Asked last, once the line fits: admitted means sent, in this same call, so the
            # gate counts it before it decides on the next line.
            if not gate.admits(index, now):
                return False
            gate.on_sent(index, now)
            return True

        return admit

    def on_answer(self, tag: StreamTag, ok: bool, code: int | None, now: float) -> Answer:
        """An `ok` or `error:N` for one of this run's lines; a Progress event per program
        line. The caller acts on `error` (the stop after an error) and `completed`."""
        answer = self.stream.on_answer(tag, ok, code)
        if self.gate is not None and answer.index >= 0:
            self.gate.on_answer(answer.index, ok, now)
        if answer.index >= 0 and answer.error is None:
            acked, total, source, trace = self.stream.progress()
            self._emit(
                Progress(
                    label=self.stream.label,
                    lines_acked=acked,
                    lines_total=total,
                    source_line=source,
                    trace=jsonable(trace),
                )
            )
        return answer

    def on_status(self, status: Status, now: float) -> None:
        if self.gate is not None:
            self.gate.on_status(status, now)

    def halt(
        self, outcome: Outcome, reason: str, now: float, alarm: AlarmEvent | None = None
    ) -> ProgramFinished:
        """Stop sending for good and end the run."""
        self.stream.halt(reason)
        return self.finish(outcome, reason, now, alarm)

    def finish(
        self, outcome: Outcome, reason: str, now: float, alarm: AlarmEvent | None = None
    ) -> ProgramFinished:
        """End the run with `outcome`: the ProgramFinished event (emitted and returned)."""
        self.finished = True
        s = self.stream
        finished = ProgramFinished(
            machine=self.machine,
            label=s.label,
            outcome=outcome,
            lines_total=s.lines_total,
            lines_sent=s.lines_sent,
            lines_acked=s.lines_acked,
            lines_ok=s.lines_ok,
            wall_s=round(0.0 if self.started is None else now - self.started, 4),
            errors=tuple(s.errors),
            alarm=None if alarm is None else {"code": alarm.code, "message": alarm.meaning},
            reason=reason,
        )
        self._emit(finished)
        return finished

    def snapshot(self, now: float) -> ProgramSnapshot:
        acked, total, source, trace = self.stream.progress()
        return ProgramSnapshot(
            label=self.stream.label,
            lines_total=total,
            lines_sent=self.stream.lines_sent,
            lines_acked=acked,
            source_line=source,
            trace=trace,
            send_and_wait=self.stream.send_and_wait,
            paused=self.stream.paused,
            halted=self.stream.halted,
            halt_reason=self.stream.halt_reason,
            elapsed_s=0.0 if self.started is None else now - self.started,
        )


class Runs:
    """The program runs of one machine: the one under way (`current`, at most one) and how the
    last one ended (`last`). `gate(stream)` makes each run's LineGate (None: the byte count
    alone); `max_motion_ahead_s` (None: unbounded) is the bound every stream is cut for;
    `on_finished()` is called, under the lock, whenever a run ends."""

    def __init__(
        self,
        *,
        machine: str,
        channel: LineChannel,
        write: Callable[[bytes], None],
        emit: Callable[[DeviceEvent], None],
        settings: GrblSettings,
        max_motion_ahead_s: float | None,
        gate: Callable[[ProgramStream], LineGate | None] | None,
        on_finished: Callable[[], None],
    ) -> None:
        self._machine = machine
        self._channel = channel
        self._write = write
        self._emit = emit
        self._settings = settings
        self._bound_s = max_motion_ahead_s
        self._gate = gate
        self._on_finished = on_finished
        self._run: ProgramRun | None = None
        self.last: ProgramFinished | None = None

    @property
    def current(self) -> ProgramRun | None:
        """The run under way (started, not finished), if any."""
        run = self._run
        return run if run is not None and not run.finished else None

    @property
    def active(self) -> bool:
        return self.current is not None

    # ---- the streams -----------------------------------------------------------------------

    def program_stream(
        self,
        lines: Sequence[str],
        line_numbers: Sequence[int] | None,
        trace: Sequence[Any] | None,
        *,
        label: str,
        send_and_wait: bool,
        start: Point,
    ) -> ProgramStream:
        """The stream of a validated program from `start`; ProgramRejected when it has no
        lines, or a move too slow to cut for the bound."""
        if self._bound_s is not None:
            # Whatever the caller brings, no line may give GRBL more than the bound at once
            # (a program from compile_and_prove is already cut and comes back as it is).
            lines, line_numbers, trace = bounded_program(
                lines, line_numbers, trace, self._settings, self._bound_s, start
            )
        stream = ProgramStream(
            list(lines),
            line_numbers,
            trace,
            send_and_wait=send_and_wait,
            label=label,
            preamble=True,
            start=(float(start[0]), float(start[1])),
        )
        if stream.lines_total == 0:
            raise ProgramRejected("the program has no lines to send")
        return stream

    def go_to_zero_stream(self, work: Sequence[float] | None, feed: float) -> ProgramStream:
        """The straight move from `work` (the reported work position; None: taken as the zero)
        to the workpiece zero at `feed` (already capped), cut for the bound; InvalidState when
        a single motor step at that feed outlasts it."""
        start = (0.0, 0.0) if work is None else (work[0], work[1])
        lines = [f"G21G90G1X0Y0F{format_number(feed)}"]
        if self._bound_s is not None:
            # One move of up to ~40 s at a jog's feed: cut for the motion-ahead bound.
            try:
                lines = split_move(lines[0], start, self._settings, self._bound_s)
            except SplitError as error:
                raise InvalidState(
                    f"cannot go to zero at F{format_number(feed)}: {error}"
                ) from None
        return ProgramStream(lines, label="go to zero", preamble=True, start=start)

    # ---- the run ---------------------------------------------------------------------------

    def start(self, stream: ProgramStream, max_feed_override: int = 100) -> ProgramRun:
        """Begin a run of `stream` (the feed override reset, its first Progress); the caller
        pumps it."""
        run = self._run = ProgramRun(
            stream,
            machine=self._machine,
            channel=self._channel,
            write=self._write,
            emit=self._emit,
            max_feed_override=max_feed_override,
            gate=None if self._gate is None else self._gate(stream),
        )
        run.begin()
        return run

    def pump(self, now: float) -> None:
        if (run := self.current) is not None:
            run.pump(now)

    def on_answer(self, tag: StreamTag, ok: bool, code: int | None, now: float) -> Answer | None:
        """The answer to a stream line; None when its run has already ended (only the stream's
        counts follow it then)."""
        run = self.current
        if run is None or run.stream is not tag.stream:
            tag.stream.on_answer(tag, ok, code)
            return None
        return run.on_answer(tag, ok, code, now)

    def on_status(self, status: Status, now: float) -> None:
        if (run := self.current) is not None:
            run.on_status(status, now)

    def halt(
        self, outcome: Outcome, reason: str, now: float, alarm: AlarmEvent | None = None
    ) -> None:
        """End the run under way (if any) with `outcome`; nothing more of it is sent."""
        if (run := self.current) is not None:
            self._ended(run.halt(outcome, reason, now, alarm))

    def finish(self, outcome: Outcome, reason: str, now: float) -> None:
        """End the run under way (if any) with `outcome` after its last answer."""
        if (run := self.current) is not None:
            self._ended(run.finish(outcome, reason, now))

    def feed_override_ceiling(self) -> int:
        """How far the feed override may go now: the run's proven headroom, else 100 %."""
        run = self.current
        return run.max_feed_override if run is not None else 100

    def set_feed_override(self, percent: int) -> None:
        """Write the realtime bytes that set GRBL's feed override to `percent`
        (`feed_override_bytes`); InvalidState above `feed_override_ceiling`, with nothing
        written: faster than that was not proven."""
        ceiling = self.feed_override_ceiling()
        if percent > ceiling:
            raise InvalidState(
                f"the feed override can go up to {ceiling} % here: faster than that was not "
                "proven against the patient's and the machine's feed limits"
            )
        self._write(feed_override_bytes(percent))

    def snapshot(self, now: float) -> ProgramSnapshot | None:
        run = self.current
        return None if run is None else run.snapshot(now)

    def _ended(self, finished: ProgramFinished) -> None:
        self.last = finished
        self._on_finished()


def feed_override_bytes(percent: int) -> bytes:
    """The realtime bytes that set GRBL's feed override to `percent` (10-200): reset to 100 %
    (0x90), then ±10 % and ±1 % steps."""
    if not 10 <= percent <= 200:
        raise ValueError("the feed override is 10 to 200 %")
    delta = percent - 100
    tens, ones = divmod(abs(delta), 10)
    ten = Realtime.FEED_OVR_PLUS_10 if delta > 0 else Realtime.FEED_OVR_MINUS_10
    one = Realtime.FEED_OVR_PLUS_1 if delta > 0 else Realtime.FEED_OVR_MINUS_1
    return Realtime.FEED_OVR_RESET + ten * tens + one * ones
