"""The GRBL 1.1h simulator's parts: settings (the EEPROM), gcode (the parser), planner (motion),
machine (the firmware state machine) and pty (the serial line and the clock).

Import the public names from `opencpm.device.simulator`."""
