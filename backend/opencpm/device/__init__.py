"""Talks to GRBL 1.1 controllers over serial; knows nothing about patients."""
