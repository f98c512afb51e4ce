"""Fixtures for the controller against the GRBL simulator over a REAL pseudo-terminal.

- `make_sim(time_factor=20.0, preset="ankle", settings=None)` -> SimulatorHandle (stopped at
  teardown). The controller opens `handle.port` with pyserial exactly like a USB port.
- `make_controller(handle_or_url, **kwargs)` -> a started, connected `Controller` for the
  published ankle profile (closed at teardown), with an `EventLog` attached as `.log`.
- `EventLog`: every event the controller emitted, with `wait_for(predicate, timeout)`.
- `wait_until(predicate, timeout)` (a fixture): poll a condition in the test thread.

Time factors keep the tests fast; the jog-stop test runs at time factor 1 on purpose.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import pytest

from opencpm.device.controller import Controller
from opencpm.device.events import DeviceEvent
from opencpm.device.simulator import start_pty_simulator
from opencpm.motion.geometry import DeviceProfile, published_ankle_profile

E = TypeVar("E", bound=DeviceEvent)


class EventLog:
    """Collects a controller's events (thread-safe) for assertions."""

    def __init__(self) -> None:
        self.events: list[DeviceEvent] = []
        self._cond = threading.Condition()

    def __call__(self, event: DeviceEvent) -> None:
        with self._cond:
            self.events.append(event)
            self._cond.notify_all()

    def of(self, kind: type[E]) -> list[E]:
        with self._cond:
            return [e for e in self.events if isinstance(e, kind)]

    def mark(self) -> int:
        with self._cond:
            return len(self.events)

    def since(self, mark: int, kind: type[E]) -> list[E]:
        with self._cond:
            return [e for e in self.events[mark:] if isinstance(e, kind)]

    def wait_for(self, kind: type[E], predicate: Callable[[E], bool] = lambda e: True,
                 timeout: float = 10.0, since: int = 0) -> E:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for event in self.events[since:]:
                    if isinstance(event, kind) and predicate(event):
                        return event
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    kinds = [type(e).__name__ for e in self.events[since:]][-30:]
                    raise AssertionError(f"no {kind.__name__} within {timeout} s; last events: {kinds}")
                self._cond.wait(remaining)


def wait_until(predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.01) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(interval)


@pytest.fixture(name="wait_until")
def wait_until_fixture() -> Callable[..., Any]:
    return wait_until


@pytest.fixture
def profile() -> DeviceProfile:
    return published_ankle_profile()


@pytest.fixture
def make_sim() -> Iterator[Callable[..., Any]]:
    handles: list[Any] = []

    def make(time_factor: float = 20.0, preset: str = "ankle", settings: dict[int, float] | None = None) -> Any:
        handle = start_pty_simulator(settings, time_factor=time_factor, preset=preset)
        handles.append(handle)
        return handle

    yield make
    for handle in handles:
        handle.stop()


@pytest.fixture
def make_controller(profile: DeviceProfile) -> Iterator[Callable[..., Controller]]:
    controllers: list[Controller] = []

    def make(target: Any, *, connect: bool = True, **kwargs: Any) -> Controller:
        url = target if isinstance(target, str) else target.port
        kwargs.setdefault("poll_hz", 10.0)
        controller = Controller(url, kwargs.pop("profile", profile), **kwargs)
        log = EventLog()
        controller.subscribe(log)
        controller.log = log  # type: ignore[attr-defined]
        controllers.append(controller)
        controller.start()
        if connect:
            assert controller.wait_connected(10.0), controller.snapshot().link_error
        return controller

    yield make
    for controller in controllers:
        controller.close()
