"""Inertial sensor model of a rigid IMU array: paper eqs (4), (6)-(7) plus sensor errors.

Gyroscope i (eq 4): ``y_g = (1 + s_g) ⊙ R_SB (ω_B + R_BL ω_ie) + b_g + e_g``.
Accelerometer i (eqs 6-7): ``y_a = (1 + s_a) ⊙ R_SB (R_BL (a_L - g_L) + α_B × p_i +
ω_B × (ω_B × p_i)) + b_a + e_a`` with ``g_L = (0, 0, -g)``: at rest and level it reads +g on the
axis that points up (specific force).

Errors per sensor and axis: white noise (``σ = density·√rate``), bias = constant + linear trend
+ random walk (eqs 5 and 8), scale factor, then quantization and saturation. ``ω_ie`` is the
Earth's rotation, ``Ω (0, cos φ, sin φ)`` at latitude φ in an L with x east, y north, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from pdr.data.walk import ArrayGeometry
from pdr.geometry.quaternion import skew
from pdr.sim.kinematics import Kinematics

EARTH_RATE = 7.292115e-5  # rad/s, sidereal rotation rate of the Earth
STANDARD_G = 9.80665  # m/s², the g of datasheet ranges (±16 g)


@dataclass(frozen=True)
class BiasConfig:
    """Bias of every sensor and axis: ``b(t) = b0 + (b1 - b0) (t - t0)/(t_end - t0) + rw(t)``.

    ``b0 ~ U(-start, start)`` and the change over the walk ``b1 - b0 ~ U(-trend, trend)``, drawn
    independently per sensor and axis; ``rw`` is a random walk (eqs 5, 8) of density ``rw`` per
    √s, starting at 0.

    Attributes:
        gyr_start: rad/s. gyr_trend: rad/s. gyr_rw: rad/s/√s.
        acc_start: m/s². acc_trend: m/s². acc_rw: m/s²/√s.
    """

    gyr_start: float = 0.0
    gyr_trend: float = 0.0
    gyr_rw: float = 0.0
    acc_start: float = 0.0
    acc_trend: float = 0.0
    acc_rw: float = 0.0


BIAS_PRESETS: dict[str, BiasConfig] = {
    # Fig. 5 of the paper: large artificial biases, slowly varying along a linear trend.
    "paper-like": BiasConfig(
        gyr_start=np.deg2rad(0.5), gyr_trend=np.deg2rad(0.5), gyr_rw=2e-5,
        acc_start=0.15, acc_trend=0.15, acc_rw=2e-4,
    ),
    # After a calibration (Tedaldi et al.): small constant residual + bias instability.
    "calibrated": BiasConfig(
        gyr_start=np.deg2rad(0.05), gyr_rw=2e-5, acc_start=0.02, acc_rw=2e-4,
    ),
    "none": BiasConfig(),
}  # fmt: skip


@dataclass(frozen=True)
class SensorConfig:
    """Errors of every sensor of the array (defaults: an MPU-9250-class part).

    Attributes:
        biases: the bias model.
        gyr_noise: rad/s/√Hz white-noise density (0.01 °/s/√Hz).
        acc_noise: m/s²/√Hz white-noise density (300 µg/√Hz).
        gyr_scale, acc_scale: standard deviation of the scale-factor error (unitless).
        gyr_lsb: rad/s quantization step, or None (no quantization).
        acc_lsb: m/s² quantization step, or None.
        gyr_range: rad/s saturation (±2000 °/s), or None.
        acc_range: m/s² saturation (±16 g), or None.
        clipped_sensors: the sensors that saturate at ``gyr_range``/``acc_range``; None: all
            (e.g. ``(1,)`` with ``acc_range = 2 g``: one low-range part in the array).
        jitter: s, standard deviation of the sampling instants around the nominal grid
            (truncated at ±0.45 sample periods so that ``t`` stays increasing); ``t`` records
            the true instants.
        drop: probability that a sample (row) is lost: the walk then has gaps in ``t``.
        missing: probability that one sensor misses one sample (its row values are NaN).
        latitude_deg: latitude for the Earth's rotation in the gyroscopes, or None (no rotation).
    """

    biases: BiasConfig = field(default_factory=BiasConfig)
    gyr_noise: float = float(np.deg2rad(0.01))
    acc_noise: float = 300e-6 * STANDARD_G
    gyr_scale: float = 0.0
    acc_scale: float = 0.0
    gyr_lsb: float | None = None
    acc_lsb: float | None = None
    gyr_range: float | None = float(np.deg2rad(2000.0))
    acc_range: float | None = 16.0 * STANDARD_G
    clipped_sensors: tuple[int, ...] | None = None
    jitter: float = 0.0
    drop: float = 0.0
    missing: float = 0.0
    latitude_deg: float | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "missing"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1)")
        for name in ("gyr_noise", "acc_noise", "gyr_scale", "acc_scale", "jitter"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gyr_lsb", "acc_lsb", "gyr_range", "acc_range"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise ValueError(f"{name} must be > 0 or None, got {value}")


# The MPU-9250's 16-bit steps at its ±2000 °/s and ±16 g ranges.
MPU9250_GYR_LSB = float(np.deg2rad(2000.0) / 32768)
MPU9250_ACC_LSB = 16.0 * STANDARD_G / 32768


def _bias(
    t: np.ndarray, k: int, start: float, trend: float, rw: float, rng: np.random.Generator
) -> np.ndarray:
    """``(N, K, 3)`` biases: constant + linear trend over the walk + random walk."""
    b0 = rng.uniform(-start, start, (k * 3, 1))
    db = rng.uniform(-trend, trend, (k * 3, 1))
    frac = (t - t[0]) / max(t[-1] - t[0], 1e-12)
    steps = rng.standard_normal((k * 3, len(t)))  # (K·3, N): cumsum along contiguous rows
    steps *= rw * np.sqrt(np.diff(t, prepend=t[0]))
    b = np.cumsum(steps, axis=1, out=steps)
    b += b0 + db * frac
    return b.T.reshape(len(t), k, 3)


def _finish(
    y: np.ndarray, lsb: float | None, rng_: float | None, sensors: tuple[int, ...] | None
) -> np.ndarray:
    """Quantize ``y (N, K, 3)``, then saturate ``sensors`` (None: all) at ``±rng_``."""
    if lsb is not None:
        y = lsb * np.round(y / lsb)
    if rng_ is not None:
        which = slice(None) if sensors is None else list(sensors)
        y[:, which] = np.clip(y[:, which], -rng_, rng_)
    return y


def measure(
    kin: Kinematics,
    t: np.ndarray,
    array: ArrayGeometry,
    cfg: SensorConfig,
    gravity: float,
    rate: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Readings of every sensor of ``array`` moving with ``kin``.

    Args:
        kin: the true motion at the N sample times ``t``.
        t: ``(N,)`` s sample times.
        array: K sensors: lever arms ``p_b`` and rotations ``r_sb``.
        cfg: the sensor errors.
        gravity: m/s², magnitude of ``g_L = (0, 0, -gravity)``.
        rate: Hz, nominal sample rate (sets the per-sample noise σ = density·√rate).
        rng: source of every random error.

    Returns:
        ``gyr (N, K, 3)`` rad/s, ``acc (N, K, 3)`` m/s², true biases ``bias_g``, ``bias_a``
        ``(N, K, 3)``, all in the sensor frames S_i.
    """
    k = array.n_sensors
    r_bl = np.swapaxes(kin.r_lb, 1, 2)
    omega = kin.omega_b
    if cfg.latitude_deg is not None:
        lat = np.deg2rad(cfg.latitude_deg)
        omega = omega + r_bl @ (EARTH_RATE * np.array([0.0, np.cos(lat), np.sin(lat)]))
    f_b = np.einsum("nij,nj->ni", r_bl, kin.a_l - np.array([0.0, 0.0, -gravity]))
    # Eq (7): α × p_i + ω × (ω × p_i) = ([α]× + [ω]×²) p_i, one 3×3 matrix per sample.
    w = skew(torch.from_numpy(kin.omega_b))
    lever = (skew(torch.from_numpy(kin.alpha_b)) + w @ w).numpy()
    # Per sensor y_i = R_SB,i x (+ R_SB,i L p_i for the lever term) as one matrix product each.
    r_all = array.r_sb.reshape(k * 3, 3).T  # (3, 3K): x @ r_all = (R_SB,i x)_i
    lever_all = np.einsum("kij,kl->jlki", array.r_sb, array.p_b).reshape(9, k * 3)
    gyr = (omega @ r_all).reshape(-1, k, 3)
    acc = (f_b @ r_all + lever.reshape(-1, 9) @ lever_all).reshape(-1, k, 3)
    b = cfg.biases
    bias_g = _bias(t, k, b.gyr_start, b.gyr_trend, b.gyr_rw, rng)
    bias_a = _bias(t, k, b.acc_start, b.acc_trend, b.acc_rw, rng)
    sq = np.sqrt(rate)
    gyr = (
        gyr * (1.0 + cfg.gyr_scale * rng.standard_normal((k, 3)))
        + bias_g
        + cfg.gyr_noise * sq * rng.standard_normal(gyr.shape)
    )
    acc = (
        acc * (1.0 + cfg.acc_scale * rng.standard_normal((k, 3)))
        + bias_a
        + cfg.acc_noise * sq * rng.standard_normal(acc.shape)
    )
    clip = cfg.clipped_sensors
    return _finish(gyr, cfg.gyr_lsb, cfg.gyr_range, clip), \
        _finish(acc, cfg.acc_lsb, cfg.acc_range, clip), bias_g, bias_a  # fmt: skip
