"""Per-sample input features of the learned stance detector (numpy only: no torch here).

The same functions feed training (``training/``) and inference (``pdr.detect.onnx_detector``),
so the network sees identical inputs in both. Shapes: T samples, K sensors.

Every sensor's readings are rotated into the body frame B (``omega_b = R_SB^T y_gyr``) and
averaged over the sensors that measured the sample (NaN left out;
:func:`pdr.detect.classical.body_mean`, shared with the classical detectors), so the features do
not depend on K. (Lever-arm terms of the specific force are not removed: on a small board they
are far below the stance/swing contrast.) Every feature is then a norm, a difference norm or a
projection onto the gravity direction estimated over a trailing window: the features are
invariant to any fixed rotation of the body frame, i.e. to how the board sits in the shoe and
which of its axes points up (pyshoe's IMU reads -9.8 m/s² on z at rest, the MIMU22BT +9.8): no
rotation augmentation is needed.

Feature ``i`` at sample ``t`` uses the fused readings of samples ``t - window + 1 .. t`` only
(causal, finite context ``window - 1`` samples, see :func:`feature_context`), which is what lets
the streaming detector reproduce whole-sequence features from a carried tail of raw samples.
"""

from __future__ import annotations

import numpy as np

from pdr.detect.classical import body_mean

FEATURE_NAMES: tuple[str, ...] = (
    "log_gyr_norm",  # log(|omega| + EPS_GYR), |omega| in rad/s
    "acc_norm_minus_g",  # |f| - g, m/s²
    "log_gyr_diff",  # log(|omega_t - omega_{t-1}| + EPS_GYR)
    "log_acc_diff",  # log(|f_t - f_{t-1}| + EPS_ACC)
    "acc_vertical",  # f . u - g, u = unit mean of f over the window ("up"), m/s²
    "acc_horizontal",  # |f - (f . u) u|, m/s²
    "gyr_vertical",  # omega . u, rad/s (turn rate about the estimated vertical)
    "log_gyr_horizontal",  # log(|omega x u| + EPS_GYR)
)
"""Names of the feature channels, in order (the model card lists them)."""

EPS_GYR = 1e-3
"""rad/s: floor of the logarithm of gyroscope magnitudes (below a MEMS gyro's noise)."""
EPS_ACC = 1e-2
"""m/s²: floor of the logarithm of accelerometer magnitudes."""


def feature_context(window: int) -> int:
    """Return how many past raw samples a feature row depends on (beyond the current one)."""
    return max(window - 1, 1)


def _trailing_mean(x: np.ndarray, window: int) -> np.ndarray:
    """NaN-aware mean of rows ``t - window + 1 .. t`` of ``x (T, 3)`` (fewer at the start)."""
    valid = np.all(np.isfinite(x), axis=1)
    s = np.cumsum(np.where(valid[:, None], x, 0.0), axis=0)
    n = np.cumsum(valid.astype(np.float64))
    s_prev = np.zeros_like(s)
    n_prev = np.zeros_like(n)
    s_prev[window:] = s[:-window]
    n_prev[window:] = n[:-window]
    count = n - n_prev
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] > 0, (s - s_prev) / count[:, None], np.nan)


def compute_features(
    gyr: np.ndarray, acc: np.ndarray, r_sb: np.ndarray, *, window: int, gravity: float = 9.81
) -> np.ndarray:
    """Compute the raw (unnormalized) features of :data:`FEATURE_NAMES`.

    Args:
        gyr: ``(T, K, 3)`` rad/s in S_i (NaN = not measured).
        acc: ``(T, K, 3)`` m/s² specific force in S_i (NaN = not measured).
        r_sb: ``(K, 3, 3)`` R^{S_i B}.
        window: samples of the trailing window that estimates the gravity direction.
        gravity: local gravity magnitude g, m/s².

    Returns:
        ``(T, C)`` float64, C = ``len(FEATURE_NAMES)``; NaN where the inputs were missing
        (:func:`normalize` turns NaN into the training mean).

    """
    if window < 1:
        raise ValueError(f"window must be >= 1 sample, got {window}")
    gyr, acc = np.asarray(gyr, dtype=np.float64), np.asarray(acc, dtype=np.float64)
    if gyr.ndim != 3 or gyr.shape[2] != 3 or acc.shape != gyr.shape:
        raise ValueError(f"gyr and acc must be (T, K, 3) alike, got {gyr.shape} and {acc.shape}")
    if np.shape(r_sb) != (gyr.shape[1], 3, 3):
        raise ValueError(f"r_sb must be (K, 3, 3) = {(gyr.shape[1], 3, 3)}, got {np.shape(r_sb)}")
    omega, f = body_mean(gyr, r_sb), body_mean(acc, r_sb)
    n = omega.shape[0]
    d_omega = np.full((n, 3), np.nan)
    d_f = np.full((n, 3), np.nan)
    d_omega[1:] = omega[1:] - omega[:-1]
    d_f[1:] = f[1:] - f[:-1]
    up = _trailing_mean(f, window)
    with np.errstate(invalid="ignore", divide="ignore"):
        up = up / np.linalg.norm(up, axis=1, keepdims=True)
    f_up = np.sum(f * up, axis=1)
    w_up = np.sum(omega * up, axis=1)
    feats = [
        np.log(np.linalg.norm(omega, axis=1) + EPS_GYR),
        np.linalg.norm(f, axis=1) - gravity,
        np.log(np.linalg.norm(d_omega, axis=1) + EPS_GYR),
        np.log(np.linalg.norm(d_f, axis=1) + EPS_ACC),
        f_up - gravity,
        np.linalg.norm(f - f_up[:, None] * up, axis=1),
        w_up,
        np.log(np.linalg.norm(np.cross(omega, up), axis=1) + EPS_GYR),
    ]
    return np.stack(feats, axis=1)


def normalize(features: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Standardize ``features (T, C)`` with per-channel ``mean``/``std``; NaN → 0; float32."""
    z = (np.asarray(features, dtype=np.float64) - np.asarray(mean)) / np.asarray(std)
    return np.nan_to_num(z, nan=0.0).astype(np.float32)


def normalization_stats(features: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std over the rows of several ``(T_i, C)`` arrays (NaN left out)."""
    x = np.concatenate(features, axis=0)
    mean = np.nanmean(x, axis=0)
    std = np.nanstd(x, axis=0)
    return mean, np.where(std > 0, std, 1.0)
