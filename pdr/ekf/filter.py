"""ZUPT-aided strapdown error-state EKF for a foot-mounted IMU array (OpenShoe / pyshoe style).

The K sensors of the array are first combined into one body-frame angular rate and specific
force (:func:`combine_sensors`); a 15-state error-state Kalman filter then integrates them and
corrects the drift with zero-velocity (ZUPT), optional zero-angular-rate (ZARU) and optional
zero-height pseudo-measurements in stance, the measurement models (9)–(11) of the paper.

State (nominal): position ``p_l``, velocity ``v_l``, orientation ``R_lb``, body-frame gyro and
accelerometer biases ``b_g``, ``b_a``. Error state (15): ``δp, δv, δθ, δb_g, δb_a`` with the
attitude error in L: ``R_lb(true) = Exp(δθ) R_lb``.

Mechanization over the actual sample periods ``dt_k = t[k+1] − t[k]`` (gaps included), with the
paper's discrete kinematics (section IV-D) and the readings of sample k held over the step::

    ω = ω_m,k − b_g,   f = f_m,k − b_a,   f_mid = f + dt/2 ω × f   (R(t + dt/2) f to 2nd order)
    a_l = R_lb f_mid + g_l,   g_l = (0, 0, −g)
    p ← p + dt v + dt²/2 a_l,   v ← v + dt a_l,   R_lb ← R_lb Exp(dt ω)

(``f_B = R_BL (a_L − g_L)``, L z up.) The error covariance is propagated with the exact
Jacobian of this discrete map. The per-step work is a few dozen fixed-size numpy operations
batched over the B walks (:class:`_Filter`); everything that does not depend on the state
(combined readings, periods, process noise, stance masks, measurement model) is computed before
the time loop.

Two drivers share those steps: :func:`run_ekf` / :func:`ekf_trajectory` run whole walks, and
:class:`EkfStream` runs one walk online, chunk by chunk (``pdr stream --method ekf``), with the
same arithmetic: after its start-up it gives the batch filter's estimates of the walk that starts
at its first stance sample. The module imports numpy only: :func:`run_ekf` imports torch for its
tensor outputs, :func:`combine_sensors` takes a batch of tensors; the online filter,
:func:`combine_readings` and :func:`ekf_trajectory` run without torch.

Lever arms: for a compact array the rigid-body terms of eq. (7) are small (MIMU22BT: |p_i| ≈
3 mm, so ω²|p_i| ≈ 0.3 m/s² at 10 rad/s per sensor) and they cancel in the average when the
body origin is the sensors' centroid; :func:`combine_readings` removes what is left (``p̄ ≠ 0``
when the origin is elsewhere or a sensor missed a sample).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pdr.data.trajectory import Trajectory
from pdr.data.walk import ArrayGeometry, Walk
from pdr.detect.registry import stance_mask
from pdr.errors import PdrError
from pdr.stream.estimator import OnlineSummary, OnlineUpdate

if TYPE_CHECKING:
    import torch

    from pdr.data.walk import WalkBatch

# Squared rotation angles (rad²) below which Exp uses its Taylor series (first dropped term
# < 1e-16).
_SMALL_ANGLE2 = 1e-8
_EYE3 = np.eye(3)
_I3 = np.arange(3)
_DIAG = np.arange(15)
# Row i is vec(skew(e_i)): skew(v) = v @ _SKEW_BASIS, reshaped to 3×3.
_SKEW_BASIS = np.array(
    [[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]],
    dtype=np.float64,
)
# Covariance entries recorded per sample, gathered in one indexing operation: the position
# variances and the θθ, b_g b_g and b_a b_a blocks.
_REC_R = np.concatenate([_I3] + [np.repeat(o + _I3, 3) for o in (6, 9, 12)])
_REC_C = np.concatenate([_I3] + [np.tile(o + _I3, 3) for o in (6, 9, 12)])


@dataclass(frozen=True)
class EkfConfig:
    """Noise model and options of the ZUPT-aided EKF (SI units).

    Defaults: the MPU-9250 datasheet densities (2.9e-3 m/s²/√Hz, 1.7e-4 rad/s/√Hz) inflated
    ~12× and ~15× for the model errors of a foot in motion (impacts, vibration, scale factors,
    sampling jitter): at 200 Hz 0.5 m/s² (pyshoe's per-sample σ) and 2.0 °/s (pyshoe: 0.5 °/s;
    4× that was better on the 30 pyshoe training walks with the per-trial labels and with the
    learned detector's stance, docs/tuning.md). ZUPT σ 0.01 m/s as in pyshoe. Small bias
    priors (0.002 rad/s, 0.05 m/s²) and walks: on the pyshoe VICON walks (15–100 s) wider ones
    let the weakly observable gyro bias absorb model errors (median 2-D ARMSE 0.057 m at 0.002
    rad/s, 0.059 m at 0.005, with the gyro noise before 2026-12-25). ZARU is off by default:
    stance labels of real walks include the foot's roll-over, which ZARU would turn into bias.

    Attributes:
        acc_noise: m/s²/√Hz, white-noise density of the (combined) specific force; the velocity
            process noise per step is ``acc_noise² dt``.
        gyr_noise: rad/s/√Hz, white-noise density of the (combined) angular rate.
        acc_bias_walk: m/s²/√s, random-walk density of the body-frame accelerometer bias.
        gyr_bias_walk: rad/s/√s, random-walk density of the body-frame gyro bias.
        zupt_std: m/s, σ of the zero-velocity pseudo-measurement (9).
        zaru: whether to apply the zero-angular-rate update (10) in stance.
        zaru_std: rad/s, its σ (stance is not perfectly still: the foot rolls a little).
        zero_height: whether to apply the zero-height update (11) in stance (flat floor).
        zero_height_std: m, its σ.
        pos0_std: m, prior σ of the initial position (0 by convention).
        vel0_std: m/s, prior σ of the initial velocity (0).
        tilt0_std: rad, prior σ of the initial roll and pitch (from gravity).
        yaw0_std: rad, prior σ of the initial heading (0 by convention).
        acc_bias0_std: m/s², prior σ of the initial accelerometer bias (0).
        gyr_bias0_std: rad/s, prior σ of the initial gyro bias (0).
        init_window: s, the initial roll/pitch comes from the mean specific force over the first
            stance phase when the walk starts in stance, else over its first ``init_window``.
        lever_arm: remove the rigid-body terms ``α × p̄ + ω × (ω × p̄)`` of the mean sensor
            position ``p̄`` from the averaged specific force (α from central differences of ω);
            zero for a single IMU or an array centred on the body origin.
    """

    acc_noise: float = 0.035
    gyr_noise: float = 2.5e-3
    acc_bias_walk: float = 1e-4
    gyr_bias_walk: float = 1e-5
    zupt_std: float = 0.01
    zaru: bool = False
    zaru_std: float = 0.05
    zero_height: bool = False
    zero_height_std: float = 0.01
    pos0_std: float = 1e-3
    vel0_std: float = 1e-2
    tilt0_std: float = 0.02
    yaw0_std: float = 1e-3
    acc_bias0_std: float = 0.05
    gyr_bias0_std: float = 0.002
    init_window: float = 0.5
    lever_arm: bool = True

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not isinstance(value, bool) and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"EkfConfig.{name} must be a finite number >= 0, got {value!r}")
        for name in ("zupt_std", "zaru_std", "zero_height_std", "init_window"):
            if getattr(self, name) <= 0:
                raise ValueError(f"EkfConfig.{name} must be > 0, got {getattr(self, name)!r}")


@dataclass
class EkfResult:
    """Filtered estimates, tensors in the batch's dtype and device (B walks, T samples).

    Attributes:
        p_l: ``(B, T, 3)`` m, position of the body origin in L.
        v_l: ``(B, T, 3)`` m/s, velocity in L.
        q_lb: ``(B, T, 4)`` orientation q^LB, scalar first.
        omega_b: ``(B, T, 3)`` rad/s, bias-corrected body angular rate ``ω_m − b_g``.
        a_l: ``(B, T, 3)`` m/s², bias-corrected acceleration in L with gravity removed,
            ``R_lb (f_m − b_a) + g_l``.
        b_g: ``(B, T, 3)`` rad/s, estimated body-frame gyro bias.
        b_a: ``(B, T, 3)`` m/s², estimated body-frame accelerometer bias.
        std_p: ``(B, T, 3)`` m, marginal σ of the position.
        std_yaw: ``(B, T)`` rad, marginal σ of the heading about L's z axis.
        cov_b_g: ``(B, T, 3, 3)`` (rad/s)², covariance of ``b_g``.
        cov_b_a: ``(B, T, 3, 3)`` (m/s²)², covariance of ``b_a``.
    """

    p_l: torch.Tensor
    v_l: torch.Tensor
    q_lb: torch.Tensor
    omega_b: torch.Tensor
    a_l: torch.Tensor
    b_g: torch.Tensor
    b_a: torch.Tensor
    std_p: torch.Tensor
    std_yaw: torch.Tensor
    cov_b_g: torch.Tensor
    cov_b_a: torch.Tensor


# ---- combining the sensors (numpy; shared by the batch and the online filter) -----------------


def _body_mean(
    y: np.ndarray, r_sb: np.ndarray, p_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Readings ``y (..., K, 3)`` in S_i rotated into B (``R_SBᵀ y``), averaged over the sensors.

    A sensor sample with any NaN axis is left out. Returns the mean ``(..., 3)``, the number of
    sensors averaged ``(...)`` (0: none measured; the mean is then 0) and their mean position
    ``p̄ (..., 3)`` m in B.
    """
    ok = np.isfinite(y).all(-1)
    y_b = np.einsum("kji,...kj->...ki", r_sb, np.where(ok[..., None], y, 0.0))
    n = ok.sum(-1)
    div = np.maximum(n, 1)[..., None]
    return y_b.sum(-2) / div, n, np.einsum("...k,ki->...i", ok, p_b) / div


def _hold(values: np.ndarray, measured: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
    """``values (T, ...)`` with each unmeasured sample holding the previous measured one's.

    Samples before the first measured one take ``last`` (the value carried from before), or
    where it is None the first measured sample's (there must be one).
    """
    idx = np.maximum.accumulate(np.where(measured, np.arange(len(measured)), -1))
    if last is not None:
        return np.concatenate([last[None], values])[idx + 1]
    return values[np.where(idx < 0, np.flatnonzero(measured)[0], idx)]


def _rate_derivative(t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(T, 3)`` time derivative of ``w (T, 3)`` at the times ``t (T,)`` s.

    Second-order central differences for unequal steps inside (``np.gradient``'s), one-sided
    first differences at both ends, 0 for a single sample. Each value depends on its two
    neighbours only, so a window of the walk gives its inner values exactly.
    """
    out = np.zeros_like(w)
    if len(t) < 2:
        return out
    dt = np.diff(t)[:, None]
    out[0] = (w[1] - w[0]) / dt[0]
    out[-1] = (w[-1] - w[-2]) / dt[-1]
    if len(t) > 2:
        d1, d2 = dt[:-1], dt[1:]
        out[1:-1] = (
            (-d2 / (d1 * (d1 + d2))) * w[:-2]
            + ((d2 - d1) / (d1 * d2)) * w[1:-1]
            + (d1 / (d2 * (d1 + d2))) * w[2:]
        )
    return out


def _lever_arm_free(
    f: np.ndarray, omega: np.ndarray, alpha: np.ndarray, p_bar: np.ndarray
) -> np.ndarray:
    """The specific force at the body origin: ``f̄ − α × p̄ − ω × (ω × p̄)`` (rows)."""
    return f - np.cross(alpha, p_bar) - np.cross(omega, np.cross(omega, p_bar))


def combine_readings(
    t: np.ndarray,
    gyr: np.ndarray,
    acc: np.ndarray,
    array: ArrayGeometry,
    lengths: np.ndarray | None = None,
    lever_arm: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame angular rate and specific force from the K sensors of the array (numpy).

    Each reading is rotated into B (``R_SBᵀ y``) and averaged over the sensors that measured it
    (a sensor sample with any NaN axis is left out). Averaging the rigid-body model (7) over the
    sensors gives ``f̄ = f_B + α × p̄ + ω × (ω × p̄)`` with ``p̄`` the mean position of the
    averaged sensors; with ``lever_arm`` those terms are removed (α from central differences
    of the averaged ω), so ``f_B`` is the specific force at the body origin. The gyro biases
    enter those terms only as a product with the small ``p̄`` and are ignored there. Samples
    that no sensor measured hold the previous sample's values (the first measured one's before
    it).

    Args:
        t: ``(B, T)`` s.
        gyr: ``(B, T, K, 3)`` rad/s in S_i (NaN = not measured).
        acc: ``(B, T, K, 3)`` m/s² in S_i.
        array: the geometry (``p_b``, ``r_sb``).
        lengths: ``(B,)`` real samples per walk (the rest is padding); None: all T.
        lever_arm: remove the lever-arm terms of ``p̄``.

    Returns:
        ``omega_m (B, T, 3)`` rad/s and ``f_m (B, T, 3)`` m/s² in B (float64), biases not
        removed.
    """
    r_sb = np.asarray(array.r_sb, dtype=np.float64)
    p_b = np.asarray(array.p_b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    lengths = np.full(t.shape[0], t.shape[1]) if lengths is None else np.asarray(lengths)
    means = []
    for name, y in (("gyr", gyr), ("acc", acc)):
        mean, n, p_bar = _body_mean(np.asarray(y, dtype=np.float64), r_sb, p_b)
        for b, m in enumerate(lengths):
            if not (n[b, :m] > 0).any():
                raise ValueError(f"walk {b} of the batch has no measured {name} sample")
            held = _hold(np.concatenate([mean[b], p_bar[b]], axis=1), n[b] > 0)
            mean[b], p_bar[b] = held[:, :3], held[:, 3:]
        means.append((mean, p_bar))
    (omega, _), (f, p_bar) = means
    if lever_arm and np.any(p_b != 0):
        alpha = np.zeros_like(omega)
        for b, m in enumerate(lengths):
            alpha[b, :m] = _rate_derivative(t[b, :m], omega[b, :m])
        f = _lever_arm_free(f, omega, alpha, p_bar)
    return omega, f


def combine_sensors(batch: WalkBatch, lever_arm: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """:func:`combine_readings` of a :class:`~pdr.data.walk.WalkBatch` (tensors in, numpy out).

    Args:
        batch: B walks; ``gyr``, ``acc``: ``(B, T, K, 3)`` in S_i.
        lever_arm: remove the lever-arm terms of ``p̄``.

    Returns:
        ``omega_m (B, T, 3)`` rad/s and ``f_m (B, T, 3)`` m/s² in B (float64 numpy), biases
        not removed.
    """

    def np_(x):
        return x.detach().cpu().numpy().astype(np.float64)

    geo = ArrayGeometry("batch", np_(batch.p_b), np_(batch.r_sb))
    return combine_readings(np_(batch.t), np_(batch.gyr), np_(batch.acc), geo,
                            batch.lengths.cpu().numpy(), lever_arm)  # fmt: skip


# ---- rotations (numpy twins of pdr.geometry, which is torch) ----------------------------------


def _exp_jl(phi: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """``Exp(phi)`` and (if ``jacobian``) the left Jacobian ``J_l(phi)`` of SO(3), ``(B, 3, 3)``.

    ``Exp = I + a K + c K²`` (Rodrigues, a numpy twin of ``quat_to_matrix(so3_exp(phi))`` for
    the time loop, where per-step torch calls would cost more than the filter itself) and
    ``J_l = I + c K + d K²``, with ``K = [phi]×``, θ = |phi|, ``a = sin θ/θ``,
    ``c = (1 − cos θ)/θ²``, ``d = (1 − a)/θ²``; ``Exp(phi + ε) ≈ Exp(J_l ε) Exp(phi)``.
    """
    th2 = np.einsum("bi,bi->b", phi, phi)
    k = _skew(phi)
    if th2.min() > _SMALL_ANGLE2:
        th = np.sqrt(th2)
        a = np.sin(th) / th
        c = (1.0 - np.cos(th)) / th2
        d = (1.0 - a) / th2
    else:  # Taylor series near θ = 0
        small = th2 < _SMALL_ANGLE2
        th2s = np.where(small, 1.0, th2)
        th = np.sqrt(th2s)
        a = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / th)
        c = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / th2s)
        d = np.where(small, 1.0 / 6.0 - th2 / 120.0, (1.0 - a) / th2s)
    k2 = k @ k
    c = c[:, None, None]
    exp = _EYE3 + a[:, None, None] * k + c * k2
    return exp, (_EYE3 + c * k + d[:, None, None] * k2) if jacobian else None


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``(..., 3, 3)`` of ``v (..., 3)``: ``_skew(a) @ b == a × b``."""
    return (v @ _SKEW_BASIS).reshape(*v.shape[:-1], 3, 3)


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` (scalar first, ``w >= 0``) of rotations ``(..., 3, 3)``.

    Shepperd's method, as :func:`pdr.geometry.matrix_to_quat`.
    """
    m = r
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    d21, d02, d10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    s01, s02, s12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    cands = np.stack(
        (
            np.stack((1 + tr, d21, d02, d10), -1),
            np.stack((d21, 1 + 2 * m[..., 0, 0] - tr, s01, s02), -1),
            np.stack((d02, s01, 1 + 2 * m[..., 1, 1] - tr, s12), -1),
            np.stack((d10, s02, s12, 1 + 2 * m[..., 2, 2] - tr), -1),
        ),
        axis=-2,
    )
    best = np.stack((tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]), -1).argmax(-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _tilt(f_mean: np.ndarray) -> np.ndarray:
    """``R_lb (B, 3, 3)`` with roll/pitch from the mean specific force at rest and yaw 0.

    At rest ``f_B = R_BL (0, 0, g)``; for ``R_lb = R_y(pitch) R_x(roll)`` this gives
    ``roll = atan2(f_y, f_z)``, ``pitch = atan2(−f_x, √(f_y² + f_z²))``.
    """
    fx, fy, fz = f_mean[:, 0], f_mean[:, 1], f_mean[:, 2]
    roll, pitch = np.arctan2(fy, fz), np.arctan2(-fx, np.hypot(fy, fz))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    zero = np.zeros_like(cr)
    rows = ((cp, sp * sr, sp * cr), (zero, cr, -sr), (-sp, cp * sr, cp * cr))
    return np.stack([np.stack(row, -1) for row in rows], -2)


def _initial_attitude(
    f_m: np.ndarray, t: np.ndarray, stance: np.ndarray, lengths: np.ndarray, window: float
) -> np.ndarray:
    """``R_lb (B, 3, 3)`` from the mean specific force at rest (:func:`_tilt`), yaw 0.

    The mean is over the first stance phase where the walk starts in stance, else over its
    first ``window`` seconds.
    """
    f_mean = np.zeros((f_m.shape[0], 3))
    for b, m in enumerate(lengths):
        if stance[b, 0]:
            moving = np.flatnonzero(~stance[b, :m])
            end = moving[0] if moving.size else m
        else:
            end = max(1, int(np.searchsorted(t[b, :m], t[b, 0] + window)))
        f_mean[b] = f_m[b, :end].mean(0)
    return _tilt(f_mean)


# ---- the filter's model and steps --------------------------------------------------------------


def _process_noise(cfg: EkfConfig) -> np.ndarray:
    """``(15,)`` continuous-time process noise densities² of the error state (× dt per step)."""
    return np.repeat(
        [0.0, cfg.acc_noise**2, cfg.gyr_noise**2, cfg.gyr_bias_walk**2, cfg.acc_bias_walk**2], 3
    )


def _prior_std(cfg: EkfConfig) -> np.ndarray:
    """``(15,)`` prior σ of the error state ``(δp, δv, δθ, δb_g, δb_a)`` at the first sample."""
    return np.repeat(
        [cfg.pos0_std, cfg.vel0_std, cfg.tilt0_std, cfg.tilt0_std, cfg.yaw0_std]
        + [cfg.gyr_bias0_std] * 3
        + [cfg.acc_bias0_std] * 3,
        [3, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1],
    )


def _stance_model(cfg: EkfConfig) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian ``H (m, 15)`` and noise covariance ``(m, m)`` of the stance pseudo-measurements.

    Rows: zero velocity (9) ``v_l = 0``; with ``cfg.zaru`` zero angular rate (10)
    ``ω_m − b_g = 0``; with ``cfg.zero_height`` zero height (11) ``p_z = 0``.
    """
    eye = np.eye(15)
    rows, var = [eye[3:6]], [cfg.zupt_std**2] * 3
    if cfg.zaru:
        rows.append(-eye[9:12])
        var += [cfg.zaru_std**2] * 3
    if cfg.zero_height:
        rows.append(eye[2:3])
        var.append(cfg.zero_height_std**2)
    return np.vstack(rows), np.diag(var)


def _stance_prediction(x: np.ndarray, omega_m: np.ndarray, cfg: EkfConfig) -> np.ndarray:
    """Predicted pseudo-measurements ``h(x) (B, m)``, rows as in :func:`_stance_model`."""
    parts = [x[:, 3:6]]
    if cfg.zaru:
        parts.append(omega_m - x[:, 6:9])
    if cfg.zero_height:
        parts.append(x[:, 2:3])
    return np.concatenate(parts, axis=1)


def _inject(x: np.ndarray, rot: np.ndarray, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The state ``x ⊕ dx``: ``p, v, b_g, b_a`` add, ``R_lb ← Exp(δθ) R_lb``.

    Args:
        x: ``(B, 12)`` nominal ``(p_l, v_l, b_g, b_a)``.
        rot: ``(B, 3, 3)`` R_lb.
        dx: ``(B, 15)`` error state ``(δp, δv, δθ, δb_g, δb_a)``.
    """
    x = x + np.concatenate((dx[:, 0:6], dx[:, 9:15]), axis=1)
    return x, _exp_jl(dx[:, 6:9], jacobian=False)[0] @ rot


def _propagate(
    x: np.ndarray,
    rot: np.ndarray,
    omega_m: np.ndarray,
    f_m: np.ndarray,
    dt: np.ndarray,
    g_l: np.ndarray,
    fmat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One strapdown step over ``dt`` with the readings held, and its exact error Jacobian.

    ``ω = ω_m − b_g``, ``f = f_m − b_a``; the specific force at mid-interval
    ``f_mid = f + dt/2 ω × f`` (``R(t + dt/2) f`` to second order) gives ``a_l = R f_mid + g_l``;
    ``p ← p + dt v + dt²/2 a_l``, ``v ← v + dt a_l``, ``R ← R Exp(dt ω)``. The Jacobian of this
    map in the error state (``R_true = Exp(δθ) R``) is written into ``fmat`` (whose other
    entries stay those of the identity):
    ``∂δa/∂δθ = −[R f_mid]×``, ``∂δa/∂δb_g = dt/2 R [f]×``, ``∂δa/∂δb_a = −R (I + dt/2 [ω]×)``,
    ``∂δv'/∂· = dt ∂δa/∂·``, ``∂δp'/∂· = dt²/2 ∂δa/∂·``, ``∂δp'/∂δv = dt I``,
    ``∂δθ'/∂δb_g = −dt R J_l(dt ω)``.

    Args:
        x: ``(B, 12)`` nominal ``(p_l, v_l, b_g, b_a)``.
        rot: ``(B, 3, 3)`` R_lb.
        omega_m: ``(B, 3)`` rad/s, combined body-frame angular rate.
        f_m: ``(B, 3)`` m/s², combined body-frame specific force.
        dt: ``(B, 1)`` s.
        g_l: ``(3,)`` m/s², gravity in L.
        fmat: ``(B, 15, 15)``, overwritten with the transition matrix F.

    Returns:
        The propagated ``x`` and ``rot``.
    """
    w_b = omega_m - x[:, 6:9]
    f_b = f_m - x[:, 9:12]
    k_w, k_f = _skew(np.stack((w_b, f_b), axis=1)).transpose(1, 0, 2, 3)
    f_mid = f_b + 0.5 * dt * (k_w @ f_b[..., None])[..., 0]
    f_l = (rot @ f_mid[..., None])[..., 0]
    a_l = f_l + g_l
    e, j_l = _exp_jl(w_b * dt)
    dt3 = dt[..., None]
    rdt = rot * dt3
    # Rows of ∂δv' for (δθ, δb_g, δb_a); those of ∂δp' are dt/2 times them.
    v_row = np.concatenate(
        (_skew(f_l * -dt), 0.5 * dt3 * (rdt @ k_f), -(rdt + 0.5 * dt3 * (rdt @ k_w))), axis=2
    )
    fmat[:, 3:6, 6:15] = v_row
    fmat[:, 0:3, 6:15] = 0.5 * dt3 * v_row
    fmat[:, _I3, _I3 + 3] = dt
    fmat[:, 6:9, 9:12] = -(rdt @ j_l)
    p = x[:, 0:3] + dt * (x[:, 3:6] + 0.5 * dt * a_l)
    v = x[:, 3:6] + dt * a_l
    return np.concatenate((p, v, x[:, 6:12]), axis=1), rot @ e


class _Filter:
    """The filter's state for B walks and its two steps: the one code of every driver.

    :func:`run_ekf` (B walks, whole) and :class:`EkfStream` (one walk, online) call
    :meth:`update` at a sample, :meth:`record` to read its estimate, :meth:`propagate` to the
    next sample.
    """

    def __init__(self, rot0: np.ndarray, gravity: float, cfg: EkfConfig):
        n_b = rot0.shape[0]
        self.cfg = cfg
        self.g_l = np.array([0.0, 0.0, -gravity])
        self.q = _process_noise(cfg)
        self.h, self.r_meas = _stance_model(cfg)
        # Nominal state x = (p_l, v_l, b_g, b_a), zero at the start, and R_lb.
        self.x = np.zeros((n_b, 12))
        self.rot = rot0
        self.cov = np.broadcast_to(np.diag(_prior_std(cfg) ** 2), (n_b, 15, 15)).copy()
        self.fmat = np.broadcast_to(np.eye(15), (n_b, 15, 15)).copy()

    def update(self, omega_m: np.ndarray, weight: np.ndarray) -> None:
        """The stance pseudo-measurements at the current sample, of weights ``(B,)`` (0: none).

        Noise ``R / w``: ``S = w H P Hᵀ + R``, ``Kᵀ = w S⁻¹ H P``; ``omega_m (B, 3)`` rad/s.
        """
        y = -_stance_prediction(self.x, omega_m, self.cfg)  # innovation 0 − h(x̂)
        hp = self.h @ self.cov  # (B, m, 15)
        w = weight[:, None, None]
        gain_t = w * np.linalg.solve(w * (hp @ self.h.T) + self.r_meas, hp)  # Kᵀ = w S⁻¹ H P
        self.x, self.rot = _inject(self.x, self.rot, (y[:, None, :] @ gain_t)[:, 0])
        cov = self.cov - hp.transpose(0, 2, 1) @ gain_t
        self.cov = 0.5 * (cov + cov.transpose(0, 2, 1))

    def propagate(self, omega_m: np.ndarray, f_m: np.ndarray, dt: np.ndarray) -> None:
        """To the next sample: readings ``(B, 3)`` held over ``dt (B, 1)`` s."""
        self.x, self.rot = _propagate(self.x, self.rot, omega_m, f_m, dt, self.g_l, self.fmat)
        cov = self.fmat @ self.cov @ self.fmat.transpose(0, 2, 1)
        cov[:, _DIAG, _DIAG] += dt * self.q
        self.cov = cov

    def record(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current estimate: ``x (B, 12)``, ``R_lb (B, 3, 3)``, covariance entries (B, 30)."""
        return self.x, self.rot, self.cov[:, _REC_R, _REC_C]


def _weights(stance: np.ndarray, real: np.ndarray, soft: bool) -> np.ndarray:
    """Stance weights ``(B, T)`` in [0, 1] (0 on padding): see :func:`run_ekf` ``stance``."""
    if soft and np.issubdtype(stance.dtype, np.floating):
        return np.where(real, np.clip(np.nan_to_num(stance.astype(np.float64)), 0.0, 1.0), 0.0)
    mask = stance_mask(stance) if np.issubdtype(stance.dtype, np.floating) else stance.astype(bool)
    return (mask & real).astype(np.float64)


def _filter_walks(
    t: np.ndarray,
    omega_m: np.ndarray,
    f_m: np.ndarray,
    weight: np.ndarray,
    lengths: np.ndarray,
    gravity: float,
    cfg: EkfConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter over B whole walks: ``x (B, T, 12)``, ``R_lb (B, T, 3, 3)``, cov (B, T, 30)."""
    n_b, n_t = t.shape
    filt = _Filter(_initial_attitude(f_m, t, stance_mask(weight), lengths, cfg.init_window),
                   gravity, cfg)  # fmt: skip
    dts = np.diff(t, axis=1)[..., None]  # (B, T-1, 1), 0 on padding
    any_zv = (weight > 0).any(0)
    out_x = np.empty((n_b, n_t, 12))
    out_r = np.empty((n_b, n_t, 3, 3))
    out_cov = np.empty((n_b, n_t, _REC_R.size))
    for k in range(n_t):
        if any_zv[k]:
            filt.update(omega_m[:, k], weight[:, k])
        out_x[:, k], out_r[:, k], out_cov[:, k] = filt.record()
        if k == n_t - 1:
            break
        filt.propagate(omega_m[:, k], f_m[:, k], dts[:, k])
    return out_x, out_r, out_cov


def _marginals(
    rot: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """σ of the position ``(..., 3)`` m and heading ``(...)`` rad, and the bias covariances.

    Args:
        rot: ``(..., 3, 3)`` R_lb.
        cov: ``(..., 30)`` the recorded covariance entries (:meth:`_Filter.record`).

    Returns:
        ``std_p``, ``std_yaw``, ``cov_b_g (..., 3, 3)`` (rad/s)², ``cov_b_a`` (m/s²)², body frame.
    """
    lead = cov.shape[:-1]
    cov_th, cov_bg, cov_ba = (cov[..., 3 + 9 * j : 12 + 9 * j].reshape(*lead, 3, 3)
                              for j in range(3))  # fmt: skip
    # Heading σ: yaw = atan2(R21, R11), so δyaw = δθ_z − R31 (R11 δθ_x + R21 δθ_y)/(R11² + R21²)
    # to first order in the L-frame attitude error δθ.
    r11, r21, r31 = rot[..., 0, 0], rot[..., 1, 0], rot[..., 2, 0]
    c2 = np.maximum(r11 * r11 + r21 * r21, 1e-12)
    jac = np.stack((-r31 * r11 / c2, -r31 * r21 / c2, np.ones_like(r11)), -1)
    var_yaw = np.einsum("...i,...ij,...j->...", jac, cov_th, jac)
    std_p = np.sqrt(np.maximum(cov[..., :3], 0))
    return std_p, np.sqrt(np.maximum(var_yaw, 0)), cov_bg, cov_ba


def run_ekf(
    batch: WalkBatch,
    stance: torch.Tensor,
    gravity: float = 9.81,
    config: EkfConfig | None = None,
    soft: bool = False,
) -> EkfResult:
    """Run the ZUPT-aided error-state EKF on B walks at once (tensors in and out).

    A stance pseudo-measurement of weight ``w`` has the noise covariance ``R / w``: the update
    is ``S = w H P Hᵀ + R``, ``Kᵀ = w S⁻¹ H P`` (``w = 1`` the usual one, ``w = 0`` none), the
    same as :mod:`pdr.ekf.differentiable`.

    Args:
        batch: B walks of one array, ``(B, T, K, 3)`` readings in S_i; padding is ignored.
        stance: ``(B, T)`` bool, True where the foot is at rest (pseudo-measurements applied);
            a floating tensor (probabilities) is thresholded at 0.5, or with ``soft`` clipped to
            [0, 1] and used as the weights ``w``.
        gravity: m/s², local gravity magnitude (pass the walk's meta.json ``gravity``).
        config: noise model and options; None uses the :class:`EkfConfig` defaults.
        soft: use floating ``stance`` as weights instead of thresholding it.

    Returns:
        The filtered estimates at every sample (padding holds the last real sample's values).
    """
    import torch

    cfg = config or EkfConfig()
    omega_m, f_m = combine_sensors(batch, cfg.lever_arm)
    t = batch.t.detach().cpu().numpy().astype(np.float64)
    lengths = batch.lengths.cpu().numpy()
    n_b, n_t = t.shape
    if tuple(stance.shape) != (n_b, n_t):
        raise ValueError(f"stance has shape {tuple(stance.shape)}, the batch {(n_b, n_t)}")
    real = np.arange(n_t)[None, :] < lengths[:, None]
    weight = _weights(stance.detach().cpu().numpy(), real, soft)
    out_x, out_r, out_cov = _filter_walks(t, omega_m, f_m, weight, lengths, gravity, cfg)
    std_p, std_yaw, cov_bg, cov_ba = _marginals(out_r, out_cov)
    out_bg, out_ba = out_x[..., 6:9], out_x[..., 9:12]
    omega_b = omega_m - out_bg
    f_b = f_m - out_ba
    dts = np.diff(t, axis=1)[..., None]
    f_mid = f_b + 0.5 * np.pad(dts, ((0, 0), (0, 1), (0, 0))) * np.cross(omega_b, f_b)
    a_l = np.einsum("btij,btj->bti", out_r, f_mid) + np.array([0.0, 0.0, -gravity])

    def tt(x):
        return torch.as_tensor(np.ascontiguousarray(x), dtype=batch.t.dtype, device=batch.t.device)

    return EkfResult(
        p_l=tt(out_x[..., 0:3]), v_l=tt(out_x[..., 3:6]), q_lb=tt(_matrix_to_quat(out_r)),
        omega_b=tt(omega_b), a_l=tt(a_l), b_g=tt(out_bg), b_a=tt(out_ba), std_p=tt(std_p),
        std_yaw=tt(std_yaw), cov_b_g=tt(cov_bg), cov_b_a=tt(cov_ba),
    )  # fmt: skip


def _trajectory(
    t: np.ndarray,
    x: np.ndarray,
    rot: np.ndarray,
    cov: np.ndarray,
    r_sb: np.ndarray,
    stance: np.ndarray,
) -> Trajectory:
    """Filter records of one walk (``x (T, 12)``, ``rot (T, 3, 3)``, ``cov (T, 30)``) as rows.

    Biases mapped to each sensor frame, ``b_S,i = R_SB,i b_B``, with the marginal σ columns
    ``std_px..z``, ``std_yaw``, ``std_bg{i}_x..z``, ``std_ba{i}_x..z``; ``stance (T,)`` bool.
    """
    std_p, std_yaw, cov_bg, cov_ba = _marginals(rot, cov)
    std = {f"std_p{a}": std_p[:, j].copy() for j, a in enumerate("xyz")}
    std["std_yaw"] = std_yaw
    biases = {}
    for name, b, cov_b in (("g", x[:, 6:9], cov_bg), ("a", x[:, 9:12], cov_ba)):
        biases[name] = np.einsum("kij,tj->tki", r_sb, b)
        var = np.einsum("kij,tjl,kil->tki", r_sb, cov_b, r_sb)
        for i in range(r_sb.shape[0]):
            for j, a in enumerate("xyz"):
                std[f"std_b{name}{i}_{a}"] = np.sqrt(np.maximum(var[:, i, j], 0))
    return Trajectory(
        t=np.array(t, dtype=np.float64), p_l=x[:, 0:3].copy(), q_lb=_matrix_to_quat(rot),
        v_l=x[:, 3:6].copy(), b_g=biases["g"], b_a=biases["a"], stance=np.asarray(stance, bool),
        std=std,
    )  # fmt: skip


def ekf_trajectory(
    walk: Walk,
    stance: np.ndarray,
    gravity: float | None = None,
    config: EkfConfig | None = None,
    soft: bool = False,
) -> Trajectory:
    """Run the EKF on one walk and return its :class:`Trajectory` (``pdr smooth --method ekf``).

    The same filter as :func:`run_ekf` (numpy only, no torch).

    Args:
        walk: the walk (K sensors).
        stance: ``(T,)`` bool stance mask, or with ``soft`` stance weights in [0, 1] (the
            trajectory's ``stance`` column is then ``weight > 0.5``).
        soft: ``stance`` holds weights (:func:`run_ekf` ``soft``).
        gravity: m/s²; None uses the walk's meta.json ``gravity`` (default 9.81).
        config: EKF options; None uses the defaults.

    Returns:
        The trajectory with biases mapped to each sensor frame, ``b_S,i = R_SB,i b_B``, and the
        marginal σ columns ``std_px..z``, ``std_yaw``, ``std_bg{i}_x..z``, ``std_ba{i}_x..z``.
    """
    cfg = config or EkfConfig()
    weight = np.asarray(stance, dtype=np.float64 if soft else bool)
    if weight.shape != (walk.n_samples,):
        raise ValueError(f"stance has shape {weight.shape}, the walk has {walk.n_samples} samples")
    g = walk.gravity() if gravity is None else gravity
    t = np.asarray(walk.t, dtype=np.float64)[None]
    omega_m, f_m = combine_readings(t, walk.gyr[None], walk.acc[None], walk.array,
                                    lever_arm=cfg.lever_arm)  # fmt: skip
    w = _weights(weight[None], np.ones(t.shape, bool), soft)
    out_x, out_r, out_cov = _filter_walks(t, omega_m, f_m, w, np.array([walk.n_samples]), g, cfg)
    mask = stance_mask(weight) if soft else weight
    return _trajectory(t[0], out_x[0], out_r[0], out_cov[0], walk.array.r_sb, mask)


# ---- the online filter ------------------------------------------------------------------------


class EkfStream:
    """The EKF of one walk online: an :class:`~pdr.stream.estimator.OnlineEstimator`.

    ``pdr stream --method ekf``. A filter never revises its past, so every estimate is final
    when it is out: each :class:`~pdr.stream.estimator.OnlineUpdate` has the same rows as
    ``head`` and ``final``, one per sample pushed (after the start-up), with the trajectory
    format's ``std_*`` columns as :func:`ekf_trajectory` writes them.

    Start-up, causal (only samples pushed so far): samples before the first stance sample
    (weight > 0.5, with a gyro and an accelerometer reading) get no estimate; from it on the
    samples are held until the first stance phase ends (its first moving sample arrives, or
    :meth:`finish`), the mean specific force over that phase gives the initial roll and pitch
    (as :func:`run_ekf` does for a walk that starts in stance), and the filter runs over the
    held samples; from then on each sample's row is out when the sample is pushed. The readings
    of sample k enter the step k → k+1; the lever-arm term's angular acceleration at k is the
    central difference of the rates at k − 1 and k + 1, so it is computed when k + 1 arrives,
    still before any row needs it. The rows equal those of :func:`run_ekf` on the walk that
    starts at the first stance sample (to float rounding), whatever the chunking.

    Stance weights ``w`` in [0, 1] weight the pseudo-measurements (noise ``R / w``, as
    :func:`run_ekf` with ``soft``); a 0/1 mask gives the usual filter. The driver thresholds a
    detector's probability unless the stance is meant to be soft.

    Args:
        array: the array geometry (K sensors).
        gravity: m/s², local gravity magnitude.
        config: noise model and options; None uses the :class:`EkfConfig` defaults.
    """

    def __init__(
        self, array: ArrayGeometry, gravity: float = 9.81, config: EkfConfig | None = None
    ):
        self.cfg = config or EkfConfig()
        self.array = array
        self.gravity = float(gravity)
        self._r_sb = np.asarray(array.r_sb, dtype=np.float64)
        self._p_b = np.asarray(array.p_b, dtype=np.float64)
        self._lever = self.cfg.lever_arm and bool(np.any(self._p_b != 0))
        self._filter: _Filter | None = None
        self._last_t = -np.inf
        # Start-up: the readings (combined, not held) since the first stance sample.
        self._held: list[tuple[np.ndarray, ...]] = []
        # Carried once started: the times and (held) rates of the last two samples (for the
        # central difference), the held force and p̄ of the last one (its step is next).
        self._tail_t, self._tail_w = np.zeros(0), np.zeros((0, 3))
        self._pend_fp = np.zeros((0, 6))
        self._n_in = self._n_out = self._before = self._updates = 0
        self._start_t: float | None = None
        self._failed_t: float | None = None

    def push(
        self, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, stance: np.ndarray
    ) -> OnlineUpdate:
        """Add samples (see :class:`~pdr.stream.estimator.OnlineEstimator`); returns their rows.

        Raises:
            PdrError: times not strictly increasing (also across chunks).
            ValueError: arrays of the wrong shapes.
        """
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        n, k = len(t), self.array.n_sensors
        gyr = np.asarray(gyr, dtype=np.float64)
        acc = np.asarray(acc, dtype=np.float64)
        stance = np.asarray(stance, dtype=np.float64).reshape(-1)
        if gyr.shape != (n, k, 3) or acc.shape != (n, k, 3) or stance.shape != (n,):
            raise ValueError(f"t (n,), gyr and acc (n, {k}, 3), stance (n,) expected; got "
                             f"{t.shape}, {gyr.shape}, {acc.shape}, {stance.shape}")  # fmt: skip
        if n == 0:
            return OnlineUpdate()
        if not (t[0] > self._last_t and np.all(np.diff(t) > 0)):
            raise PdrError("sample times must be strictly increasing, also across chunks")
        self._last_t = float(t[-1])
        self._n_in += n
        w = np.clip(np.nan_to_num(stance), 0.0, 1.0)
        omega, n_g, _ = _body_mean(gyr, self._r_sb, self._p_b)
        f, n_a, p_bar = _body_mean(acc, self._r_sb, self._p_b)
        chunk = (t, omega, n_g > 0, np.concatenate([f, p_bar], axis=1), n_a > 0, w)
        if self._filter is not None:
            return self._rows(*self._steady(chunk))
        if not self._held:
            start = np.flatnonzero(stance_mask(w) & chunk[2] & chunk[4])
            if not len(start):
                self._before += n
                return OnlineUpdate()
            self._before += int(start[0])
            chunk = tuple(a[start[0] :] for a in chunk)
        self._held.append(chunk)
        # the chunks held before held no moving sample (else the filter would have started)
        return self._start() if (~stance_mask(chunk[5])).any() else OnlineUpdate()

    def finish(self) -> OnlineUpdate:
        """End of input: a start-up still waiting for its stance phase to end runs now.

        Raises:
            PdrError: no stance sample came at all (the filter cannot start).
        """
        if self._filter is None:
            if self._held:
                return self._start()
            if self._n_in:
                raise PdrError(
                    f"no stance sample in {self._n_in} samples: the EKF starts at the first "
                    "stance phase (check the detector or its threshold)"
                )
        return OnlineUpdate()

    def summary(self) -> OnlineSummary:
        """``filtered`` (``failed`` once an estimate is not finite); updates: stance updates.

        Details: ``samples`` pushed, ``estimated`` rows out, ``before_start`` samples before the
        first stance sample (no estimate), ``start_t`` s (the first estimated sample's time),
        ``failed_at_t`` s (the first non-finite estimate's, or None).
        """
        details = {"samples": self._n_in, "estimated": self._n_out,
                   "before_start": self._before, "start_t": self._start_t,
                   "failed_at_t": self._failed_t}  # fmt: skip
        status = "filtered" if self._failed_t is None else "failed"
        return OnlineSummary(status=status, updates=self._updates, details=details)

    # ---- inside -------------------------------------------------------------------------------

    def _start(self) -> OnlineUpdate:
        """The initial tilt from the first stance phase, then the filter over the held samples."""
        t, omega, g_ok, fp, a_ok, w = (np.concatenate(a) for a in zip(*self._held, strict=True))
        self._held = []
        omega, fp = _hold(omega, g_ok), _hold(fp, a_ok)
        f = fp[:, :3]
        if self._lever:
            f = _lever_arm_free(f, omega, _rate_derivative(t, omega), fp[:, 3:])
        moving = np.flatnonzero(~stance_mask(w))
        end = moving[0] if len(moving) else len(t)
        self._filter = _Filter(_tilt(f[:end].mean(0)[None]), self.gravity, self.cfg)
        self._start_t = float(t[0])
        return self._rows(t, omega, fp, w)

    def _steady(self, chunk: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """A chunk's readings, unmeasured ones held from before (the filter runs)."""
        t, omega, g_ok, fp, a_ok, w = chunk
        return t, _hold(omega, g_ok, self._tail_w[-1]), _hold(fp, a_ok, self._pend_fp[-1]), w

    def _rows(
        self, t: np.ndarray, omega: np.ndarray, fp: np.ndarray, w: np.ndarray
    ) -> OnlineUpdate:
        """Run the filter over new samples (held readings ``fp`` = force, p̄); their rows."""
        n, c = len(t), len(self._tail_t)
        big_t = np.concatenate([self._tail_t, t])
        big_w = np.concatenate([self._tail_w, omega])
        forces = np.concatenate([self._pend_fp[:, :3], fp[:, :3]])
        p_bar = np.concatenate([self._pend_fp[:, 3:], fp[:, 3:]])
        o = c - len(self._pend_fp)  # big_t index of forces[0]
        m = len(forces) - 1  # the samples whose successor is in: their step can run
        f_step = forces[:m]
        if self._lever:
            alpha = _rate_derivative(big_t, big_w)[o : o + m]
            f_step = _lever_arm_free(f_step, big_w[o : o + m], alpha, p_bar[:m])
        dt = np.diff(big_t[o:])[:, None]
        first = n - m  # 1 at the very first sample (no step into it), else 0
        out_x = np.empty((n, 12))
        out_r = np.empty((n, 3, 3))
        out_cov = np.empty((n, _REC_R.size))
        filt = self._filter
        for j in range(n):
            if j >= first:
                i = j - first
                filt.propagate(big_w[o + i : o + i + 1], f_step[i : i + 1], dt[i : i + 1])
            if w[j] > 0:
                filt.update(omega[j : j + 1], w[j : j + 1])
                self._updates += 1
            x, rot, cov = filt.record()
            out_x[j], out_r[j], out_cov[j] = x[0], rot[0], cov[0]
        self._tail_t, self._tail_w = big_t[-2:], big_w[-2:]
        self._pend_fp = fp[-1:]
        self._n_out += n
        bad = ~np.isfinite(out_x).all(1)
        if bad.any() and self._failed_t is None:
            self._failed_t = float(t[np.flatnonzero(bad)[0]])
        rows = _trajectory(t, out_x, out_r, out_cov, self._r_sb, stance_mask(w))
        return OnlineUpdate(head=rows, final=rows)
