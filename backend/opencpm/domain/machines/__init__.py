"""Machines: the configured GRBL machines of the clinic (registry rows, managed by admins).

The rows say *which* machines exist and how to reach them; the device manager
(`opencpm.device.manager`) owns the live connections. `service.to_config` is the one bridge
from a row to the device layer's `MachineConfig`.
"""
