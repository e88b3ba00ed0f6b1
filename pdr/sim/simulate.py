"""``simulate_walk``: a foot-mounted IMU-array walk with exact reference, labels and biases."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

import pdr
from pdr.config import from_dict, to_dict
from pdr.data.walk import ArrayGeometry, Walk
from pdr.geometry.quaternion import matrix_to_quat
from pdr.sim.gait import GaitConfig, sample_strides
from pdr.sim.kinematics import Plan, evaluate, make_plan
from pdr.sim.paths import PathConfig, plan_footprints
from pdr.sim.sensors import SensorConfig, measure

VELOCITY_COLUMNS = ("ref_vx", "ref_vy", "ref_vz")


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated walk (with the seed and the array geometry).

    Attributes:
        gait: the gait of the instrumented foot.
        path: where it walks.
        sensors: the sensor errors.
        rate: Hz, nominal sample rate (100 to 1000).
        gravity: m/s², local gravity magnitude (``g_L = (0, 0, -gravity)``).
        still_start: s standing still before the first step (to initialise the attitude).
        still_end: s standing still after the last step.
    """

    gait: GaitConfig = field(default_factory=GaitConfig)
    path: PathConfig = field(default_factory=PathConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    rate: float = 200.0
    gravity: float = 9.81
    still_start: float = 1.5
    still_end: float = 1.5

    def __post_init__(self) -> None:
        if not 100.0 <= self.rate <= 1000.0:
            raise ValueError(f"rate must be within 100 to 1000 Hz, got {self.rate}")
        if self.gravity <= 0 or self.still_start <= 0 or self.still_end <= 0:
            raise ValueError("gravity, still_start and still_end must be positive")


def _sample_times(duration: float, rate: float, jitter: float, rng: np.random.Generator):
    t = np.arange(int(np.floor(duration * rate)) + 1) / rate
    if jitter > 0:
        t = t + np.clip(jitter * rng.standard_normal(t.shape), -0.45 / rate, 0.45 / rate)
    return t


def _streams(seed: int) -> list[np.random.Generator]:
    """Independent generators of the trajectory, the gait and the sensor errors."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]


def plan_walk(config: SimConfig, seed: int) -> Plan:
    """The exact motion of a walk (evaluate it at any times with :func:`evaluate`)."""
    rng_path, rng_gait, _ = _streams(seed)
    c = config
    walk_time = None if c.path.duration is None else c.path.duration - c.still_start - c.still_end
    fp = plan_footprints(c.path, c.gait, walk_time, rng_path)
    strides = sample_strides(c.gait, fp.n_strides, rng_gait)
    climb = np.diff(fp.heel_l[:, 2]) != 0
    strides = strides.scaled_pitch(climb, peak=0.6, strike=0.3)  # step-over-step on stairs
    return make_plan(fp, strides, c.gait, c.still_start, c.still_end)


def simulate_walk(config: SimConfig, array: ArrayGeometry, seed: int) -> Walk:
    """Simulate one walk.

    The seed drives three independent streams (trajectory, gait, sensor errors), so walks that
    differ only in their sensor errors share the same motion.

    Args:
        config: the walk.
        array: the IMU array (K sensors) on the foot, its body origin at the heel.
        seed: the random seed (with ``config`` and ``array`` it defines the walk).

    Returns:
        A :class:`Walk` with readings ``gyr``/``acc`` ``(T, K, 3)`` in S_i, ``stance`` labels (True
        exactly where the foot is still), the exact ``ref_p``/``ref_q`` (q^LB) of the body origin,
        the true biases ``bias_g``/``bias_a`` ``(T, K, 3)`` in S_i, the exact velocity in L as
        ``extra`` columns ``ref_vx``, ``ref_vy``, ``ref_vz`` (m/s), and ``meta`` with every
        parameter and the seed (see :func:`config_from_meta`).
    """
    plan = plan_walk(config, seed)
    rng_sens = _streams(seed)[2]
    c = config
    t = _sample_times(plan.duration, c.rate, c.sensors.jitter, rng_sens)
    kin = evaluate(plan, t)
    gyr, acc, bias_g, bias_a = measure(kin, t, array, c.sensors, c.gravity, c.rate, rng_sens)
    if c.sensors.missing > 0:
        miss = rng_sens.random(gyr.shape[:2]) < c.sensors.missing
        gyr[miss] = np.nan
        acc[miss] = np.nan
    q_lb = matrix_to_quat(torch.from_numpy(kin.r_lb)).numpy()
    walk = Walk(
        t=t,
        gyr=gyr,
        acc=acc,
        array=array,
        stance=kin.stance,
        ref_p=kin.p_l,
        ref_q=q_lb,
        bias_g=bias_g,
        bias_a=bias_a,
        meta=_meta(c, array, seed, plan.footprints.n_strides),
        extra=dict(zip(VELOCITY_COLUMNS, kin.v_l.T.copy(), strict=True)),
    )
    if c.sensors.drop > 0:
        walk = walk.select(rng_sens.random(len(t)) >= c.sensors.drop)
    return walk


def _meta(c: SimConfig, array: ArrayGeometry, seed: int, n_strides: int) -> dict:
    return {
        "name": f"sim-{c.path.kind}-seed{seed}",
        "source": "pdr simulator",
        "license": "CC0-1.0",
        "notes": (
            f"Simulated walk ({c.path.kind}, {n_strides} strides) of a foot-mounted "
            f"{array.name} array, body origin at the heel. Exact reference pose of the body "
            "origin, stance = foot exactly still, true biases in the sensor frames; extra "
            "columns ref_vx, ref_vy, ref_vz: exact velocity of the body origin in L (m/s). "
            f"Regenerate with pdr.sim.config_from_meta and simulate_walk (pdr {pdr.__version__})."
        ),
        "gravity": c.gravity,
        "simulator": {"seed": int(seed), "array": array.name, "config": to_dict(c)},
    }


def config_from_meta(meta: dict) -> tuple[SimConfig, int]:
    """The config and seed of a simulated walk's ``meta.json`` (for :func:`simulate_walk`)."""
    sim = meta["simulator"]
    return from_dict(SimConfig, sim["config"], "meta.json simulator.config"), int(sim["seed"])
