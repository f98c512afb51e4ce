"""OpenCPM: clinic software for CNC passive-motion rehabilitation machines driven by GRBL."""

__version__ = "0.1.0"
