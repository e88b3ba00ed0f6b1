"""Gait of one foot: per-speed parameters, per-stride variability, and gait statistics.

One *stride* of the simulated (instrumented) foot is a swing followed by a stance. In the stance
the foot is exactly still (foot flat). The swing is split by its phase ``s`` in [0, 1]:

- ``[0, toe_off]``: heel-off, the foot rolls about the ball of the foot (the toe pivot, at
  ``foot_length`` ahead of the heel) while its pitch rises;
- ``toe_off``: the toe leaves the ground; the pitch keeps rising to its peak (the *toe-off
  pitch*, plantar flexion, toes down, positive about body y) at ``pitch_peak``;
- ``[toe_off, heel_strike]``: the foot flies to the next footprint, turns (heading changes happen
  here only), lifts, rolls a little and swings its pitch to toes-up (``heel_strike_pitch``);
- ``heel_strike``: the heel lands and stays put; ``[heel_strike, 1]``: the foot rolls flat about
  the heel.

The stance fraction is the fraction of the gait cycle with the foot still, which is shorter than
the biomechanical stance phase (it excludes heel-off and the roll onto the flat foot).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, get_args

import numpy as np
import torch

from pdr.data.walk import Walk
from pdr.geometry.quaternion import quat_to_matrix

Speed = Literal["slow", "normal", "fast", "run"]
SPEEDS: tuple[str, ...] = get_args(Speed)


@dataclass(frozen=True)
class GaitConfig:
    """Mean gait parameters and their stride-to-stride variability.

    Attributes:
        cycle: s, mean stride duration (one full gait cycle of the foot).
        stance_fraction: mean fraction of the cycle with the foot still.
        stride: m, mean stride length (footprint to footprint of the same foot).
        toe_off_pitch_deg: mean peak plantar-flexion pitch (toes down), reached just after toe-off.
        heel_strike_pitch_deg: mean toes-up pitch when the heel lands.
        lift: m, mean extra lift of the flying foot on top of the heel rise of the roll over the
            toe (sets the clearance together with the toe-off pitch).
        foot_length: m, from the heel (body origin) to the toe pivot (ball of the foot).
        toe_off: swing phase at which the toe leaves the ground.
        pitch_peak: swing phase of the peak pitch (after ``toe_off``).
        heel_strike: swing phase at which the heel lands.
        cycle_cv: coefficient of variation of the cycle duration.
        stance_sd: standard deviation of the stance fraction.
        stride_cv: coefficient of variation of the stride length.
        pitch_sd_deg: standard deviation of the toe-off and heel-strike pitches, degrees.
        lift_sd: m, standard deviation of the lift.
        roll_sd_deg: standard deviation of the roll (inversion) excursion in the swing, degrees.
        lateral_sd: m, standard deviation of the sideways excursion of the flying foot.
        toe_out_deg: angle of the foot's heading to the right of the walking direction, degrees
            (the instrumented foot is a right foot).
        yaw_sd_deg: standard deviation of the foot's heading from footprint to footprint.
    """

    cycle: float = 1.12
    stance_fraction: float = 0.42
    stride: float = 1.25
    toe_off_pitch_deg: float = 38.0
    heel_strike_pitch_deg: float = 18.0
    lift: float = 0.045
    foot_length: float = 0.15
    toe_off: float = 0.16
    pitch_peak: float = 0.26
    heel_strike: float = 0.9
    cycle_cv: float = 0.02
    stance_sd: float = 0.012
    stride_cv: float = 0.025
    pitch_sd_deg: float = 2.5
    lift_sd: float = 0.005
    roll_sd_deg: float = 3.0
    lateral_sd: float = 0.01
    toe_out_deg: float = 6.0
    yaw_sd_deg: float = 2.0

    def __post_init__(self) -> None:
        if not 0 < self.toe_off < self.pitch_peak < self.heel_strike < 1:
            raise ValueError("need 0 < toe_off < pitch_peak < heel_strike < 1")
        if not 0 < self.stance_fraction < 1 or self.cycle <= 0 or self.stride <= 0:
            raise ValueError("need cycle > 0, stride > 0 and 0 < stance_fraction < 1")


_SPEED_GAITS: dict[str, GaitConfig] = {
    "slow": GaitConfig(cycle=1.20, stance_fraction=0.47, stride=1.08, toe_off_pitch_deg=33.0,
                       heel_strike_pitch_deg=15.0, lift=0.04),
    "normal": GaitConfig(),
    "fast": GaitConfig(cycle=1.02, stance_fraction=0.37, stride=1.40, toe_off_pitch_deg=44.0,
                       heel_strike_pitch_deg=21.0, lift=0.05),
    "run": GaitConfig(cycle=0.72, stance_fraction=0.25, stride=2.0, toe_off_pitch_deg=50.0,
                      heel_strike_pitch_deg=12.0, lift=0.09, toe_off=0.12, pitch_peak=0.2,
                      heel_strike=0.9, stance_sd=0.01),
}  # fmt: skip


def gait_for_speed(speed: Speed) -> GaitConfig:
    """The gait preset of a speed: ``slow``, ``normal``, ``fast`` or ``run``."""
    if speed not in _SPEED_GAITS:
        raise ValueError(f"unknown speed {speed!r}; known: {', '.join(SPEEDS)}")
    return _SPEED_GAITS[speed]


@dataclass(frozen=True)
class Strides:
    """Per-stride gait parameters of n strides (arrays of shape ``(n,)``; angles in rad).

    Stride k is the swing from footprint k to k+1 and the stance on footprint k+1.
    """

    cycle: np.ndarray
    stance_fraction: np.ndarray
    pitch_peak: np.ndarray
    pitch_strike: np.ndarray
    lift: np.ndarray
    roll: np.ndarray
    lateral: np.ndarray

    @property
    def swing(self) -> np.ndarray:
        """Swing durations in s."""
        return (1.0 - self.stance_fraction) * self.cycle

    def scaled_pitch(self, where: np.ndarray, peak: float, strike: float) -> Strides:
        """These strides with the pitches of strides ``where`` scaled by ``peak``/``strike``."""
        return replace(
            self,
            pitch_peak=np.where(where, peak * self.pitch_peak, self.pitch_peak),
            pitch_strike=np.where(where, strike * self.pitch_strike, self.pitch_strike),
        )


def sample_strides(gait: GaitConfig, n: int, rng: np.random.Generator) -> Strides:
    """Draw the parameters of ``n`` strides around the means of ``gait``."""
    z = rng.standard_normal((6, n))
    sd = np.deg2rad(gait.pitch_sd_deg)
    # Truncation at ±3σ keeps every stride physical (positive durations, pitch signs kept).
    z = np.clip(z, -3.0, 3.0)
    return Strides(
        cycle=gait.cycle * (1.0 + gait.cycle_cv * z[0]),
        stance_fraction=gait.stance_fraction + gait.stance_sd * z[1],
        pitch_peak=np.deg2rad(gait.toe_off_pitch_deg) + sd * z[2],
        pitch_strike=np.deg2rad(gait.heel_strike_pitch_deg) + sd * z[3],
        lift=np.maximum(gait.lift + gait.lift_sd * z[4], 0.5 * gait.lift),
        roll=np.deg2rad(gait.roll_sd_deg) * z[5],
        lateral=gait.lateral_sd * rng.standard_normal(n).clip(-3.0, 3.0),
    )


def gait_statistics(walk: Walk) -> dict[str, np.ndarray]:
    """Per-stride statistics of a walk with reference pose and stance labels.

    A stride runs from the end of one stance run to the end of the next; the first and last
    stance runs (standing still) count only as the ends of strides.

    Returns:
        ``stride`` (m, horizontal distance between consecutive stance positions), ``rise`` (m,
        height change), ``clearance`` (m, highest point of the body origin in the swing above the
        higher of the two stance heights), ``cycle`` (s), ``stance_fraction`` (still time of the
        stride's stance over its cycle; NaN for the last stride), ``toe_off_pitch_deg`` (the
        largest pitch in the swing) and ``heel_strike_pitch_deg`` (minus the smallest pitch),
        each of shape ``(n_strides,)``.
    """
    st = np.asarray(walk.stance, dtype=bool)
    edges = np.flatnonzero(np.diff(st.astype(np.int8)))
    starts = edges[st[edges + 1]] + 1  # first sample of each stance run after the first
    ends = edges[~st[edges + 1]]  # last sample of each stance run before the last
    t, p = walk.t, walk.ref_p
    r = quat_to_matrix(torch.from_numpy(walk.ref_q)).numpy()
    pitch = np.rad2deg(np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0)))
    n = len(starts)
    out = {k: np.full(n, np.nan) for k in (
        "stride", "rise", "clearance", "cycle", "stance_fraction", "toe_off_pitch_deg",
        "heel_strike_pitch_deg")}  # fmt: skip
    for i in range(n):
        a, b = ends[i], starts[i]
        out["stride"][i] = np.hypot(*(p[b, :2] - p[a, :2]))
        out["rise"][i] = p[b, 2] - p[a, 2]
        out["clearance"][i] = p[a:b, 2].max() - max(p[a, 2], p[b, 2])
        out["toe_off_pitch_deg"][i] = pitch[a:b].max()
        out["heel_strike_pitch_deg"][i] = -pitch[a:b].min()
        if i + 1 < n:
            out["cycle"][i] = t[ends[i + 1]] - t[ends[i]]
            out["stance_fraction"][i] = (t[ends[i + 1]] - t[starts[i]]) / out["cycle"][i]
    return out
