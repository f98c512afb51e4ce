"""A connection's life on the controller's parts: the port opened, the handshake done, each turn
of the I/O loop (the timers), and the link lost. The controller's I/O thread owns the port and
calls these under its lock; received lines go to receiving.py.

- Opened: nothing GRBL said before counts (no lines in flight, no position, no request
  outstanding), and the handshake's reset is expected (stopping.py). Established: the settings
  mismatch is known to the Trust first, the position is not trusted when GRBL starts in alarm,
  then the connection is announced (connection.py).
- Each turn (docs/safety.md#controller-not-answering): the status poll (a lost answer is sent
  again, except while a critical alarm leaves GRBL deaf); the silence watch (GRBL not answering
  cancels a jog at once and shows `error`); a hold-to-run jog without keep-alive is cancelled
  (docs/safety.md#hold-to-run-keep-alive); a clean stop whose hold never completed is reset
  anyway; then the run and the jog write what may go.
- Link lost (docs/safety.md#link-loss-and-reconnect): every line in flight fails, the run ends
  `disconnected` for good, the jog and the stop sequence are forgotten, and the position is no
  longer trusted if the machine was moving or held mid-move (a board that lost power with the
  link is back at zero).

Plain object: not thread-safe, called under the controller's lock, given `now`, writing
through the parts' `write(bytes)`, announcing through `emit(event)`.
"""

from __future__ import annotations

from ..events import ControllerState, Disconnected, MessageEvent, Outcome
from ..protocol import GrblState
from .handshake import Firmware, Handshake
from .parts import Parts
from .receiving import fail_in_flight, pump

S = ControllerState
G = GrblState


class Lifecycle:
    """See the module docstring. `jog_keepalive_s` is named in the hold-to-run expiry's
    message."""

    def __init__(
        self,
        parts: Parts,
        *,
        jog_keepalive_s: float,
    ) -> None:
        self._link, self._channel, self._poller = parts.link, parts.channel, parts.poller
        self._grbl, self._trust, self._stops = parts.grbl, parts.trust, parts.stops
        self._runs, self._jogs, self._connection = parts.runs, parts.jogs, parts.connection
        self._state, self._emit = parts.state, parts.emit
        self._jog_keepalive_s = jog_keepalive_s

    # ---- the connection ------------------------------------------------------------------------

    def opening(self) -> None:
        """The port is about to be opened."""
        self._link.opening()
        self._state.set(S.CONNECTING, "connecting")

    def opened(self, port: str, now: float) -> Handshake:
        """The port is open: a new handshake begins (the caller runs it to its end)."""
        self._channel.clear()
        self._grbl.connecting()
        self._poller.reset()
        self._stops.on_connect()
        self._link.opened(now)
        return self._connection.begin(port, now)

    def established(self, firmware: Firmware, port_url: str, now: float) -> None:
        """The handshake is done: GRBL may be commanded."""
        self._trust.settings_seen(firmware.mismatch)
        self._link.established(now)
        self._stops.expected_reset = None
        if self._grbl.state is G.ALARM:
            self._trust.lose_position("the controller started in alarm", announce=False)
        self._connection.established(firmware, port_url)
        self._state.update("connected")

    # ---- each turn of the I/O loop -----------------------------------------------------------

    def tick(self, now: float) -> None:
        if not self._link.up:
            return
        # status polling: one request outstanding; a lost answer is retried after a while
        self._poller.tick(now, retry=not self._grbl.critical_alarm)
        if self._link.silence_changed(now, deaf=self._grbl.critical_alarm):
            silent = self._link.silent
            if silent:
                self._emit(MessageEvent(text="the controller is not answering", level="warning"))
                self._jogs.on_silence(self._grbl.state is G.JOG)
            self._state.update(
                "controller not answering" if silent else "controller answering again"
            )
        if self._jogs.expire(now):
            self._state.hold_reason = (
                f"hold-to-run jog expired: no keep-alive for {self._jog_keepalive_s:g} s"
            )
            self._emit(MessageEvent(text=self._state.hold_reason, level="warning"))
            self._state.update(self._state.hold_reason)
        if self._stops.tick(now):
            self._emit(MessageEvent(text="hold did not complete: resetting", level="warning"))
        pump(self._link, self._runs, self._jogs, now)

    # ---- the end -------------------------------------------------------------------------------

    def link_lost(self, reason: str, now: float) -> None:
        """The connection ended (or failed to start) for `reason`; the port is closed."""
        # Moving, or held mid-move: a board that lost power with the link is back at zero.
        was_moving = self._grbl.moving or self._grbl.state is G.HOLD or self._runs.active
        had_link = self._link.lost(reason)
        fail_in_flight(
            self._channel, self._connection, self._jogs, "the link to the controller was lost"
        )
        self._runs.halt(Outcome.DISCONNECTED, f"link lost: {reason}", now)
        self._jogs.forget()
        self._stops.on_link_lost()
        self._poller.reset()
        if was_moving:
            self._trust.lose_position("the link was lost while the machine was moving")
        self._grbl.link_lost()
        if had_link:
            self._emit(Disconnected(reason=reason))
        self._state.set(S.DISCONNECTED, reason)
