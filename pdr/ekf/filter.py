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
batched over the B walks; everything that does not depend on the state (combined readings,
periods, process noise, stance masks, measurement model) is computed before the time loop.

Lever arms: for a compact array the rigid-body terms of eq. (7) are small (MIMU22BT: |p_i| ≈
3 mm, so ω²|p_i| ≈ 0.3 m/s² at 10 rad/s per sensor) and they cancel in the average when the
body origin is the sensors' centroid; :func:`combine_sensors` removes what is left (``p̄ ≠ 0``
when the origin is elsewhere or a sensor missed a sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk, WalkBatch, to_batch
from pdr.detect.registry import stance_mask
from pdr.geometry import matrix_to_quat, quat_mul, quat_to_matrix, skew, so3_exp

# Squared rotation angles (rad²) below which Exp uses its Taylor series (first dropped term
# < 1e-16).
_SMALL_ANGLE2 = 1e-8
_EYE3 = np.eye(3)
_I3 = np.arange(3)
# Row i is vec(skew(e_i)): skew(v) = v @ _SKEW_BASIS, reshaped to 3×3.
_SKEW_BASIS = skew(torch.eye(3, dtype=torch.float64)).reshape(3, 9).numpy()


@dataclass(frozen=True)
class EkfConfig:
    """Noise model and options of the ZUPT-aided EKF (SI units).

    Defaults: the MPU-9250 datasheet densities (2.9e-3 m/s²/√Hz, 1.7e-4 rad/s/√Hz) inflated
    ~12× and ~4× for the model errors of a foot in motion (impacts, vibration, scale factors,
    sampling jitter): at 200 Hz they equal pyshoe's per-sample σ of 0.5 m/s² and 0.5 °/s. ZUPT
    σ 0.01 m/s as in pyshoe. Small bias priors (0.002 rad/s, 0.05 m/s²) and walks: on the
    pyshoe VICON walks (15–100 s) wider ones let the weakly observable gyro bias absorb model
    errors (median 2-D ARMSE 0.057 m at 0.002 rad/s, 0.059 m at 0.005). ZARU is off by default:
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
    gyr_noise: float = 6.2e-4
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


def combine_sensors(batch: WalkBatch, lever_arm: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame angular rate and specific force from the K sensors of the array.

    Each reading is rotated into B (``R_SBᵀ y``) and averaged over the sensors that measured it
    (a sensor sample with any NaN axis is left out). Averaging the rigid-body model (7) over the
    sensors gives ``f̄ = f_B + α × p̄ + ω × (ω × p̄)`` with ``p̄`` the mean position of the
    averaged sensors; with ``lever_arm`` those terms are removed (α from central differences
    of the averaged ω), so ``f_B`` is the specific force at the body origin. The gyro biases
    enter those terms only as a product with the small ``p̄`` and are ignored there. Samples
    that no sensor measured hold the previous sample's values.

    Args:
        batch: B walks; ``gyr``, ``acc``: ``(B, T, K, 3)`` in S_i.
        lever_arm: remove the lever-arm terms of ``p̄``.

    Returns:
        ``omega_m (B, T, 3)`` rad/s and ``f_m (B, T, 3)`` m/s² in B (float64 numpy), biases
        not removed.
    """
    r_sb = batch.r_sb.detach().cpu().numpy().astype(np.float64)
    p_b = batch.p_b.detach().cpu().numpy().astype(np.float64)
    t = batch.t.detach().cpu().numpy().astype(np.float64)
    lengths = batch.lengths.cpu().numpy()
    means = []
    for name in ("gyr", "acc"):
        y = getattr(batch, name).detach().cpu().numpy().astype(np.float64)
        ok = np.isfinite(y).all(-1)  # (B, T, K)
        y_b = np.einsum("kji,btkj->btki", r_sb, np.where(ok[..., None], y, 0.0))
        n = ok.sum(-1)
        mean = y_b.sum(2) / np.maximum(n, 1)[..., None]
        p_bar = np.einsum("btk,ki->bti", ok, p_b) / np.maximum(n, 1)[..., None]
        for b, m in enumerate(lengths):
            valid = np.flatnonzero(n[b, :m] > 0)
            if valid.size == 0:
                raise ValueError(f"walk {b} of the batch has no measured {name} sample")
            # Hold the last measured value (and the first one before it).
            idx = np.maximum.accumulate(np.where(n[b] > 0, np.arange(n.shape[1]), 0))
            idx[: valid[0]] = valid[0]
            mean[b], p_bar[b] = mean[b, idx], p_bar[b, idx]
        means.append((mean, p_bar))
    (omega, _), (f, p_bar) = means
    if lever_arm and np.any(p_b != 0):
        alpha = np.zeros_like(omega)
        for b, m in enumerate(lengths):
            if m > 1:
                alpha[b, :m] = np.gradient(omega[b, :m], t[b, :m], axis=0)
        f = f - np.cross(alpha, p_bar) - np.cross(omega, np.cross(omega, p_bar))
    return omega, f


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


def _initial_attitude(
    f_m: np.ndarray, t: np.ndarray, stance: np.ndarray, lengths: np.ndarray, window: float
) -> np.ndarray:
    """``R_lb (B, 3, 3)`` with roll/pitch from the mean specific force at rest and yaw 0.

    At rest ``f_B = R_BL (0, 0, g)``; for ``R_lb = R_y(pitch) R_x(roll)`` this gives
    ``roll = atan2(f_y, f_z)``, ``pitch = atan2(−f_x, √(f_y² + f_z²))``.
    """
    rp = np.zeros((f_m.shape[0], 3))
    for b, m in enumerate(lengths):
        if stance[b, 0]:
            moving = np.flatnonzero(~stance[b, :m])
            end = moving[0] if moving.size else m
        else:
            end = max(1, int(np.searchsorted(t[b, :m], t[b, 0] + window)))
        fx, fy, fz = f_m[b, :end].mean(0)
        rp[b] = np.arctan2(fy, fz), np.arctan2(-fx, np.hypot(fy, fz)), 0.0
    rp_t = torch.from_numpy(rp)
    zeros = torch.zeros_like(rp_t[:, :1])
    q_roll = so3_exp(torch.cat((rp_t[:, :1], zeros, zeros), -1))
    q_pitch = so3_exp(torch.cat((zeros, rp_t[:, 1:2], zeros), -1))
    return quat_to_matrix(quat_mul(q_pitch, q_roll)).numpy()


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


def run_ekf(
    batch: WalkBatch,
    stance: torch.Tensor,
    gravity: float = 9.81,
    config: EkfConfig | None = None,
    soft: bool = False,
) -> EkfResult:
    """Run the ZUPT-aided error-state EKF on B walks at once.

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
    cfg = config or EkfConfig()
    omega_m, f_m = combine_sensors(batch, cfg.lever_arm)
    t = batch.t.detach().cpu().numpy().astype(np.float64)
    lengths = batch.lengths.cpu().numpy()
    n_b, n_t = t.shape
    if tuple(stance.shape) != (n_b, n_t):
        raise ValueError(f"stance has shape {tuple(stance.shape)}, the batch {(n_b, n_t)}")
    st = stance.detach().cpu().numpy()
    real = np.arange(n_t)[None, :] < lengths[:, None]
    if soft and np.issubdtype(st.dtype, np.floating):
        weight = np.where(real, np.clip(np.nan_to_num(st.astype(np.float64)), 0.0, 1.0), 0.0)
    else:
        weight = ((stance_mask(st) if np.issubdtype(st.dtype, np.floating) else st.astype(bool))
                  & real).astype(np.float64)  # fmt: skip
    zv = stance_mask(weight)
    dts = np.diff(t, axis=1)[..., None]  # (B, T-1, 1), 0 on padding
    g_l = np.array([0.0, 0.0, -gravity])

    # State-independent pieces: process noise per step, the stance measurement model.
    q_k = dts * _process_noise(cfg)  # (B, T-1, 15)
    h, r_meas = _stance_model(cfg)
    any_zv = (weight > 0).any(0)
    w_f = weight[..., None, None]

    # Nominal state x = (p_l, v_l, b_g, b_a), zero at the start, and R_lb.
    x = np.zeros((n_b, 12))
    rot = _initial_attitude(f_m, t, zv, lengths, cfg.init_window)
    cov = np.broadcast_to(np.diag(_prior_std(cfg) ** 2), (n_b, 15, 15)).copy()
    fmat = np.broadcast_to(np.eye(15), (n_b, 15, 15)).copy()
    diag = np.arange(15)
    # Covariance entries recorded per step, gathered in one indexing operation: the position
    # variances and the θθ, b_g b_g and b_a b_a blocks.
    rec_r = np.concatenate([_I3] + [np.repeat(o + _I3, 3) for o in (6, 9, 12)])
    rec_c = np.concatenate([_I3] + [np.tile(o + _I3, 3) for o in (6, 9, 12)])

    out_x = np.empty((n_b, n_t, 12))
    out_r = np.empty((n_b, n_t, 3, 3))
    out_cov = np.empty((n_b, n_t, rec_r.size))
    for k in range(n_t):
        if any_zv[k]:
            y = -_stance_prediction(x, omega_m[:, k], cfg)  # innovation 0 − h(x̂)
            hp = h @ cov  # (B, m, 15)
            w = w_f[:, k]
            gain_t = w * np.linalg.solve(w * (hp @ h.T) + r_meas, hp)  # Kᵀ = w S⁻¹ H P
            x, rot = _inject(x, rot, (y[:, None, :] @ gain_t)[:, 0])
            cov = cov - hp.transpose(0, 2, 1) @ gain_t
            cov = 0.5 * (cov + cov.transpose(0, 2, 1))
        out_x[:, k] = x
        out_r[:, k] = rot
        out_cov[:, k] = cov[:, rec_r, rec_c]
        if k == n_t - 1:
            break
        x, rot = _propagate(x, rot, omega_m[:, k], f_m[:, k], dts[:, k], g_l, fmat)
        cov = fmat @ cov @ fmat.transpose(0, 2, 1)
        cov[:, diag, diag] += q_k[:, k]

    out_p, out_v, out_bg, out_ba = (out_x[..., i : i + 3] for i in (0, 3, 6, 9))
    out_var_p = out_cov[..., :3]
    out_cov_th, out_cov_bg, out_cov_ba = (
        out_cov[..., 3 + 9 * j : 12 + 9 * j].reshape(n_b, n_t, 3, 3) for j in range(3)
    )

    # Heading σ: yaw = atan2(R21, R11), so δyaw = δθ_z − R31 (R11 δθ_x + R21 δθ_y)/(R11² + R21²)
    # to first order in the L-frame attitude error δθ.
    r11, r21, r31 = out_r[..., 0, 0], out_r[..., 1, 0], out_r[..., 2, 0]
    c2 = np.maximum(r11 * r11 + r21 * r21, 1e-12)
    jac = np.stack((-r31 * r11 / c2, -r31 * r21 / c2, np.ones_like(r11)), -1)
    var_yaw = np.einsum("bti,btij,btj->bt", jac, out_cov_th, jac)
    omega_b = omega_m - out_bg
    f_b = f_m - out_ba
    f_mid = f_b + 0.5 * np.pad(dts, ((0, 0), (0, 1), (0, 0))) * np.cross(omega_b, f_b)
    a_l_out = np.einsum("btij,btj->bti", out_r, f_mid) + g_l

    def tt(x):
        return torch.as_tensor(x, dtype=batch.t.dtype, device=batch.t.device)

    return EkfResult(
        p_l=tt(out_p), v_l=tt(out_v), q_lb=tt(matrix_to_quat(torch.from_numpy(out_r)).numpy()),
        omega_b=tt(omega_b), a_l=tt(a_l_out), b_g=tt(out_bg), b_a=tt(out_ba),
        std_p=tt(np.sqrt(np.maximum(out_var_p, 0))), std_yaw=tt(np.sqrt(np.maximum(var_yaw, 0))),
        cov_b_g=tt(out_cov_bg), cov_b_a=tt(out_cov_ba),
    )  # fmt: skip


def ekf_trajectory(
    walk: Walk,
    stance: np.ndarray,
    gravity: float | None = None,
    config: EkfConfig | None = None,
    soft: bool = False,
) -> Trajectory:
    """Run the EKF on one walk and return its :class:`Trajectory` (``pdr smooth --method ekf``).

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
    weight = np.asarray(stance, dtype=np.float64 if soft else bool)
    if weight.shape != (walk.n_samples,):
        raise ValueError(f"stance has shape {weight.shape}, the walk has {walk.n_samples} samples")
    stance = stance_mask(weight) if soft else weight
    g = walk.gravity() if gravity is None else gravity
    res = run_ekf(to_batch([walk]), torch.from_numpy(weight)[None], g, config, soft=soft)
    r_sb = walk.array.r_sb
    std = {f"std_p{a}": res.std_p[0, :, j].numpy() for j, a in enumerate("xyz")}
    std["std_yaw"] = res.std_yaw[0].numpy()
    biases = {}
    for name, b, cov in (("g", res.b_g, res.cov_b_g), ("a", res.b_a, res.cov_b_a)):
        biases[name] = np.einsum("kij,tj->tki", r_sb, b[0].numpy())
        var = np.einsum("kij,tjl,kil->tki", r_sb, cov[0].numpy(), r_sb)
        for i in range(walk.n_sensors):
            for j, a in enumerate("xyz"):
                std[f"std_b{name}{i}_{a}"] = np.sqrt(np.maximum(var[:, i, j], 0))
    return Trajectory(
        t=walk.t.copy(), p_l=res.p_l[0].numpy(), q_lb=res.q_lb[0].numpy(),
        v_l=res.v_l[0].numpy(), b_g=biases["g"], b_a=biases["a"], stance=stance, std=std,
    )  # fmt: skip
