"""Device errors: what a controller command raises when it cannot be done.

Every error carries a plain message an operator can read ("The machine is in alarm: unlock it
first"), never a traceback. The API layer maps the whole tree to one JSON error shape; the
classes exist so that callers can tell a refusal (wrong state) from a failure (the link died,
GRBL answered error:N) without parsing messages.
"""

from __future__ import annotations


class DeviceError(Exception):
    """Base of every device-layer error. `str(error)` is the operator-facing message."""

    kind = "device_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotConnected(DeviceError):
    """The controller has no working link to the machine right now."""

    kind = "not_connected"


class InvalidState(DeviceError):
    """The command is not allowed in the machine's current state (e.g. jog while running)."""

    kind = "invalid_state"


class SettingsNotAcknowledged(InvalidState):
    """The firmware's settings differ from the device profile and nobody acknowledged it."""

    kind = "settings_mismatch"


class PositionUntrusted(InvalidState):
    """The position was lost (emergency stop, alarm, reset): unlock and re-zero first."""

    kind = "position_untrusted"


class NotAtProgramStart(InvalidState):
    """A program's limit proof starts at one point (the workpiece zero): the machine is elsewhere.

    G91 moves and G90 I/J arcs depend on where they start, and `motion.envelope.check` counts
    the start point itself, so a program streamed from anywhere else runs unproven moves."""

    kind = "not_at_start"


class StoppedOnError(InvalidState):
    """The program stopped on an error: what GRBL still had buffered must never run."""

    kind = "stopped_on_error"


class ProgramRejected(DeviceError):
    """The program cannot be streamed as given (empty, a line too long for the RX buffer...)."""

    kind = "program_rejected"


class CommandFailed(DeviceError):
    """GRBL rejected a command (`error:N`) or did not answer in time."""

    kind = "command_failed"

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class TransportError(DeviceError):
    """Reading or writing the port failed: the port vanished, was never there, or is busy."""

    kind = "transport_error"
