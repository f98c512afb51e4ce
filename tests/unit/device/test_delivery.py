"""EventDelivery: events queued under the controller's lock, delivered in order outside it."""

from __future__ import annotations

import logging
import threading

import pytest

from opencpm.device.controller.delivery import EventDelivery
from opencpm.device.events import DeviceEvent, MessageEvent


def texts(events: list[DeviceEvent]) -> list[tuple[str, str]]:
    return [(e.text, e.machine) for e in events if isinstance(e, MessageEvent)]


def test_events_reach_every_subscriber_in_order_named_after_the_machine() -> None:
    lock = threading.RLock()
    delivery = EventDelivery("ankle", lock)
    first: list[DeviceEvent] = []
    second: list[DeviceEvent] = []
    delivery.subscribe(first.append)
    delivery.subscribe(second.append)
    with lock:
        delivery.emit(MessageEvent(text="one"))
        delivery.emit(MessageEvent(text="two", machine="shoulder"))
    assert first == []  # queued, not delivered, while the lock is held
    delivery.dispatch()
    assert texts(first) == [("one", "ankle"), ("two", "shoulder")]
    assert second == first
    delivery.dispatch()  # nothing queued: nothing delivered twice
    assert len(first) == 2


def test_a_subscriber_runs_outside_the_lock() -> None:
    lock = threading.RLock()
    delivery = EventDelivery("ankle", lock)
    held_elsewhere: list[bool] = []

    def probe(event: DeviceEvent) -> None:
        # Another thread can take the lock while a subscriber runs: the machine's commands are
        # never stalled by a slow subscriber.
        def take_and_release() -> None:
            if lock.acquire(timeout=1.0):
                lock.release()
                held_elsewhere.append(True)

        thread = threading.Thread(target=take_and_release)
        thread.start()
        thread.join()

    delivery.subscribe(probe)
    with lock:
        delivery.emit(MessageEvent(text="x"))
    delivery.dispatch()
    assert held_elsewhere == [True]


def test_a_broken_subscriber_is_logged_and_the_others_still_get_every_event(
    caplog: pytest.LogCaptureFixture,
) -> None:
    delivery = EventDelivery("ankle", threading.RLock())
    seen: list[DeviceEvent] = []

    def broken(event: DeviceEvent) -> None:
        raise RuntimeError("boom")

    delivery.subscribe(broken)
    delivery.subscribe(seen.append)
    delivery.emit(MessageEvent(text="a"))
    delivery.emit(MessageEvent(text="b"))
    with caplog.at_level(logging.ERROR):
        delivery.dispatch()
    assert texts(seen) == [("a", "ankle"), ("b", "ankle")]
    assert caplog.text.count("ankle: event subscriber failed on MessageEvent") == 2


def test_unsubscribe_stops_delivery_and_is_idempotent() -> None:
    delivery = EventDelivery("ankle", threading.RLock())
    seen: list[DeviceEvent] = []
    unsubscribe = delivery.subscribe(seen.append)
    delivery.emit(MessageEvent(text="before"))
    delivery.dispatch()
    unsubscribe()
    unsubscribe()
    delivery.emit(MessageEvent(text="after"))
    delivery.dispatch()
    assert texts(seen) == [("before", "ankle")]
