"""Fixtures of the simulator tests: exact (error-free) sensors and small walks."""

from __future__ import annotations

import pytest

from pdr.sim import PathConfig, SensorConfig, SimConfig, gait_for_speed

EXACT = SensorConfig(gyr_noise=0.0, acc_noise=0.0, gyr_range=None, acc_range=None)


def _exact_config(kind: str = "rectangle", speed: str = "normal", **path) -> SimConfig:
    """A walk without any sensor error."""
    return SimConfig(gait=gait_for_speed(speed), path=PathConfig(kind=kind, **path), sensors=EXACT)


@pytest.fixture(scope="session")
def exact_config():
    """``exact_config(kind, speed, **path)``: a :class:`SimConfig` without sensor errors."""
    return _exact_config
