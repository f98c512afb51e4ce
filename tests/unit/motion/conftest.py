"""Shared fixtures for the motion library's unit tests: the two default machines and the
directory of G-code fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

from opencpm.motion.geometry import DeviceProfile, default_shoulder_profile, published_ankle_profile

DATA = Path(__file__).parent / "data"


@pytest.fixture
def ankle() -> DeviceProfile:
    return published_ankle_profile()


@pytest.fixture
def shoulder() -> DeviceProfile:
    return default_shoulder_profile()


@pytest.fixture
def data_dir() -> Path:
    return DATA
