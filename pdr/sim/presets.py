"""Named walks: ``simulate_preset("rectangle", laps=10, seed=1)`` is the paper's trial."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pdr.data.array import load_array
from pdr.data.walk import ArrayGeometry, Walk
from pdr.sim.gait import gait_for_speed
from pdr.sim.paths import PATHS, PathConfig
from pdr.sim.sensors import BIAS_PRESETS, SensorConfig
from pdr.sim.simulate import SimConfig, simulate_walk

# In the paper's tight 3.5 m × 1.5 m loop people shorten their strides (10 laps ≈ 2 min).
_RECTANGLE_STRIDE_SCALE = 0.85


def default_biases(preset: str) -> str:
    """The bias preset a path preset uses by default: paper-like for the rectangle trial."""
    return "paper-like" if preset == "rectangle" else "calibrated"


def preset_config(
    preset: str,
    *,
    laps: int | None = None,
    speed: str = "normal",
    biases: str | None = None,
    rate: float = 200.0,
    duration: float | None = None,
    sensors: SensorConfig | None = None,
) -> SimConfig:
    """The :class:`SimConfig` of a named walk.

    Args:
        preset: a path kind: ``rectangle``, ``straight``, ``figure8``, ``random``, ``stairs``.
        laps: laps (closed paths) or flights (stairs); None keeps the default (10 for the
            rectangle, 2 for figure8 and stairs).
        speed: ``slow``, ``normal``, ``fast`` or ``run``.
        biases: ``paper-like``, ``calibrated`` or ``none``; None uses :func:`default_biases`.
        rate: Hz.
        duration: s, about how long the walk should be (overrides ``laps``).
        sensors: further sensor errors (noise, jitter, drops …); its ``biases`` are replaced by
            the ``biases`` preset.
    """
    if preset not in PATHS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PATHS)}")
    bias_name = biases or default_biases(preset)
    if bias_name not in BIAS_PRESETS:
        raise ValueError(f"unknown biases {bias_name!r}; known: {', '.join(BIAS_PRESETS)}")
    default_laps = {"rectangle": 10, "figure8": 2, "stairs": 2}.get(preset, 1)
    path = PathConfig(
        kind=preset,
        laps=default_laps if laps is None else laps,
        duration=duration,
        stride_scale=_RECTANGLE_STRIDE_SCALE if preset == "rectangle" else 1.0,
    )
    sensors = dataclasses.replace(sensors or SensorConfig(), biases=BIAS_PRESETS[bias_name])
    return SimConfig(gait=gait_for_speed(speed), path=path, sensors=sensors, rate=rate)


def simulate_preset(
    preset: str,
    *,
    laps: int | None = None,
    speed: str = "normal",
    biases: str | None = None,
    rate: float = 200.0,
    array: str | Path | ArrayGeometry = "mimu22bt",
    seed: int = 0,
    duration: float | None = None,
    sensors: SensorConfig | None = None,
) -> Walk:
    """Simulate a named walk (see :func:`preset_config`).

    ``array`` is a preset name, an ``array.json`` path or an :class:`ArrayGeometry`.
    """
    cfg = preset_config(
        preset, laps=laps, speed=speed, biases=biases, rate=rate, duration=duration, sensors=sensors
    )
    geo = array if isinstance(array, ArrayGeometry) else load_array(array)
    walk = simulate_walk(cfg, geo, seed)
    walk.meta["name"] = f"sim-{preset}-{speed}-seed{seed}"
    walk.meta["simulator"]["preset"] = {
        "preset": preset,
        "speed": speed,
        "biases": biases or default_biases(preset),
    }
    return walk
