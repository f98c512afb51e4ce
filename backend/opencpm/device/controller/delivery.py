"""The controller's events on their way out: queued under the lock, delivered outside it.

Every part announces what happened through `emit(event)` while the controller's lock is held;
nothing may call a subscriber then (a subscriber that sends a command would re-enter the
controller mid-update, one that blocks would stall the machine's I/O). `dispatch()` later
hands the queued events, in order, to every subscriber, with the lock released between events.

Unlike the other parts this one is shared between threads: it is given the controller's lock
and takes it itself, so `subscribe` and `dispatch` may be called from any thread.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable

from ..events import DeviceEvent

_log = logging.getLogger(__name__)

Callback = Callable[[DeviceEvent], None]


class EventDelivery:
    """Queue of one machine's events and its subscribers; see the module docstring."""

    def __init__(self, machine: str, lock: threading.RLock) -> None:
        self._machine = machine
        self._lock = lock
        self._queue: deque[DeviceEvent] = deque()
        self._subscribers: list[Callback] = []

    def emit(self, event: DeviceEvent) -> None:
        """Queue `event`, named after the machine unless it names one (under the lock)."""
        if not event.machine:
            object.__setattr__(event, "machine", self._machine)
        self._queue.append(event)

    def subscribe(self, callback: Callback) -> Callable[[], None]:
        """Add `callback` for every later event; returns the function that removes it."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def dispatch(self) -> None:
        """Deliver the queued events in order, each outside the lock. A subscriber that raises
        is logged and skipped: a broken subscriber must not stop the machine's thread."""
        while True:
            with self._lock:
                if not self._queue:
                    return
                event = self._queue.popleft()
                subscribers = list(self._subscribers)
            for callback in subscribers:
                try:
                    callback(event)
                except Exception:
                    _log.exception(
                        "%s: event subscriber failed on %s", self._machine, type(event).__name__
                    )


__all__ = ["Callback", "EventDelivery"]
