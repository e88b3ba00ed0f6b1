"""Simulator of foot-mounted IMU-array walks with exact kinematics and a sensor error model.

``simulate_preset("rectangle", laps=10, seed=1)`` is the paper's trial (10 laps of a 3.5 m ×
1.5 m rectangle, MIMU22BT, paper-like biases, 200 Hz). The motion is a C² function of time built
per swing (:mod:`pdr.sim.kinematics`), differentiated analytically; the sensors follow the
paper's eqs (4), (6)-(7) with noise, biases and the other errors of :mod:`pdr.sim.sensors`. The
walk carries the exact reference pose, stance labels (foot exactly still), the true biases and,
as extra columns ``ref_vx``, ``ref_vy``, ``ref_vz``, the exact velocity of the body origin in L.
"""

from pdr.extras import require

require("torch", "pdr.sim (the simulator)")

from pdr.sim.gait import SPEEDS, GaitConfig, gait_for_speed, gait_statistics  # noqa: E402
from pdr.sim.kinematics import Kinematics, Plan, evaluate, make_plan  # noqa: E402
from pdr.sim.paths import PATHS, Footprints, PathConfig, plan_footprints  # noqa: E402
from pdr.sim.presets import default_biases, preset_config, simulate_preset  # noqa: E402
from pdr.sim.sensors import BIAS_PRESETS, BiasConfig, SensorConfig, measure  # noqa: E402
from pdr.sim.simulate import (  # noqa: E402
    VELOCITY_COLUMNS,
    SimConfig,
    config_from_meta,
    plan_walk,
    simulate_walk,
)

__all__ = [
    "BIAS_PRESETS", "PATHS", "SPEEDS", "VELOCITY_COLUMNS", "BiasConfig", "Footprints",
    "GaitConfig", "Kinematics", "PathConfig", "Plan", "SensorConfig", "SimConfig",
    "config_from_meta", "default_biases", "evaluate", "gait_for_speed", "gait_statistics",
    "make_plan", "measure", "plan_footprints", "plan_walk", "preset_config", "simulate_preset",
    "simulate_walk",
]  # fmt: skip
