"""Classical zero-velocity (stance) detectors: SHOE (GLRT), ARED, AMVD and MBGTD.

The statistics follow Skog, Händel, Nilsson, Rantakokko, "Zero-velocity detection — an
algorithm evaluation", IEEE TBME 57(11), 2010 (the GLRT, ARE and MV detectors there): for the
window Ω_n of W samples around sample n,

- SHOE (the GLRT):  T_n = 1/W Σ_k ( 1/σ_a² ‖y_a,k − g ȳ_a/‖ȳ_a‖‖² + 1/σ_ω² ‖y_ω,k‖² ),
- ARED (angular rate energy):  T_n = 1/(σ_ω² W) Σ_k ‖y_ω,k‖²,
- AMVD (acceleration moving variance):  T_n = 1/(σ_a² W) Σ_k ‖y_a,k − ȳ_a‖²,

with ȳ_a the mean specific force over the window; the foot is at rest where T_n < γ. MBGTD,
the memory-based graph-theoretic detector, is as pyshoe implements it (Wagstaff, Peretroukhin,
Kelly, IEEE Sensors J. 2020, github.com/utiasSTARS/pyshoe): for every split 0 ≤ a < b < W of
the window, D(a, b) = Σ_{i≤a} Σ_{j≥b} ‖y_a,i − y_a,j‖ / ((b − a)(W − b + 1)), and
T_n = max_{a<b} D(a, b) (m/s²; the normalisation is pyshoe's).

Arrays: the K sensors' readings are rotated into the body frame (R_SBᵀ y) and averaged over the
sensors that measured each sample (a sensor-sample with any NaN axis is left out; lever-arm
effects vanish at rest). The detectors then run on that (T, 3) signal, so K = 1 is the paper.

Window modes (:data:`WindowMode`):

- ``"sliding"`` (pdr's default, as in the paper): one window of W samples per sample, centred
  on it (W//2 samples before); near the ends of the walk the window is shifted inwards so it
  always holds W samples. Samples without a measurement are left out of the window means.
- ``"pyshoe"``: pyshoe's published detectors exactly. SHOE, ARED and AMVD are evaluated over
  non-overlapping blocks of W samples, each block's value given to all its samples, and samples
  after the last whole block get 0. MBGTD uses the forward window starting at each sample; the
  last W − 1 samples get 1. pyshoe's ARED and AMVD are plain means, i.e. the formulas above with
  σ_ω = 1 and σ_a = 1 (see :data:`PYSHOE`).

Only numpy is used, so the kernels also run on small devices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

WindowMode = Literal["sliding", "pyshoe"]
WINDOW_MODES: tuple[str, ...] = ("sliding", "pyshoe")
CLASSICAL_DETECTORS: tuple[str, ...] = ("shoe", "ared", "amvd", "mbgtd")


@dataclass(frozen=True)
class ClassicalConfig:
    """Parameters of one classical detector.

    Attributes:
        threshold: γ; stance where the statistic is below it (units of the statistic).
        window_s: window length in s; a walk of median rate f Hz uses W = round(window_s · f)
            samples (at least 2), so the same config serves 100 Hz and 800 Hz recordings.
        sigma_a: σ_a, accelerometer noise standard deviation, m/s² (SHOE, AMVD).
        sigma_g: σ_ω, gyroscope noise standard deviation, rad/s (SHOE, ARED).
        gravity: g, m/s² (SHOE); a walk's meta.json ``gravity`` wins over it.
        window_mode: ``"sliding"`` or ``"pyshoe"`` (module docstring).
    """

    threshold: float
    window_s: float
    sigma_a: float = 0.01
    sigma_g: float = math.radians(0.1)
    gravity: float = 9.81
    window_mode: WindowMode = "sliding"

    def __post_init__(self):
        if not (self.threshold > 0 and self.window_s > 0):
            raise ValueError(f"threshold and window_s must be positive: {self}")
        if not (self.sigma_a > 0 and self.sigma_g > 0 and self.gravity > 0):
            raise ValueError(f"sigma_a, sigma_g and gravity must be positive: {self}")
        if self.window_mode not in WINDOW_MODES:
            raise ValueError(
                f"window_mode {self.window_mode!r} is not one of {', '.join(WINDOW_MODES)}"
            )

    def window_samples(self, rate_hz: float) -> int:
        """Window length W in samples at ``rate_hz`` (round(window_s · rate), at least 2)."""
        return max(2, round(self.window_s * rate_hz))


#: pdr's defaults: sliding windows and the σ's of the OpenShoe/pyshoe code (σ_a = 0.01 m/s²,
#: σ_ω = 0.1 °/s). Windows (0.025 s = 5 samples at 200 Hz for SHOE and ARED, longer for the
#: accelerometer-only AMVD and MBGTD) and thresholds maximise the mean per-sample F1 against the
#: stance labels of the training split of the pyshoe VICON walks (200 Hz; ``PYSHOE_TRAIN`` in
#: :mod:`pdr.detect.scores`, :func:`pdr.detect.registry.tune_threshold`), rounded.
DEFAULTS: dict[str, ClassicalConfig] = {
    "shoe": ClassicalConfig(threshold=1.6e5, window_s=0.025),
    "ared": ClassicalConfig(threshold=1.2e5, window_s=0.025),
    "amvd": ClassicalConfig(threshold=8.7e3, window_s=0.15),
    "mbgtd": ClassicalConfig(threshold=14.0, window_s=0.1),
}

#: pyshoe's settings for its VICON trials (run_threshold_optimization.py there: W = 5 at 200 Hz
#: for all four, as its grid search ignores the W it is given; σ_a = 0.00098 m/s²,
#: σ_ω = 8.7266463e-5 rad/s, g = 9.8029 m/s²; ARED and AMVD unnormalised). pyshoe tunes γ per
#: trial; these thresholds are the best single ones on the same training split, rounded.
PYSHOE: dict[str, ClassicalConfig] = {
    name: ClassicalConfig(
        threshold=threshold,
        window_s=5 / 200,
        sigma_a=sigma_a,
        sigma_g=sigma_g,
        gravity=9.8029,
        window_mode="pyshoe",
    )
    for name, threshold, sigma_a, sigma_g in [
        ("shoe", 6.8e7, 0.00098, 8.7266463e-5),
        ("ared", 0.48, 1.0, 1.0),
        ("amvd", 0.07, 1.0, 1.0),
        ("mbgtd", 1.08, 1.0, 1.0),
    ]
}


def body_mean(y: np.ndarray, r_sb: np.ndarray) -> np.ndarray:
    """Rotate K sensors' readings into the body frame and average them over the sensors.

    Args:
        y: ``(T, K, 3)`` readings in each sensor frame S_i; NaN = not measured.
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.

    Returns:
        ``(T, 3)`` mean of R_SBᵀ y over the sensors that measured the sample (a sensor-sample
        with any NaN axis is left out); NaN rows where no sensor measured it.
    """
    y = np.asarray(y, dtype=float)
    valid = np.isfinite(y).all(axis=-1)
    n = valid.sum(axis=1)
    n_samples, k = valid.shape
    # Σ_i R_iᵀ y_i as one product: (T, 3K) @ (3K, 3)
    y0 = np.where(valid[..., None], y, 0.0).reshape(n_samples, 3 * k)
    total = y0 @ np.asarray(r_sb, dtype=float).reshape(3 * k, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n[:, None] > 0, total / n[:, None], np.nan)


def _window_starts(n_samples: int, window: int, mode: WindowMode) -> tuple[np.ndarray, np.ndarray]:
    """Start index of each sample's window and whether the sample has one.

    Sliding: centred, shifted inwards at the ends. pyshoe: the sample's block of ``window``;
    samples after the last whole block have none.
    """
    if window < 2:
        raise ValueError(f"window must hold at least 2 samples, got {window}")
    if n_samples < window:
        raise ValueError(f"the walk has {n_samples} samples, fewer than the window ({window})")
    n = np.arange(n_samples)
    if mode == "sliding":
        return np.clip(n - window // 2, 0, n_samples - window), np.ones(n_samples, dtype=bool)
    if mode == "pyshoe":
        start = (n // window) * window
        has = start + window <= n_samples
        return np.where(has, start, 0), has
    raise ValueError(f"window_mode {mode!r} is not one of {', '.join(WINDOW_MODES)}")


def _shifted(x: np.ndarray, window: int) -> list[np.ndarray]:
    """Return the W views ``x[i : i + m]``, i = 0..W−1 (row s of view i: sample i of window s).

    Windows are indexed by their first sample s = 0..m−1, m = T − W + 1. Summing the W views
    evaluates every window at once in O(W·T), without the cancellation of cumulative sums.
    """
    m = len(x) - window + 1
    return [x[i : i + m] for i in range(window)]


def _moments(y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window: count N of measured rows, mean ȳ (m, 3) and Σ‖y − ȳ‖² over those rows."""
    valid = np.isfinite(y).all(axis=-1)
    vs, ys = _shifted(valid, window), _shifted(np.where(valid[:, None], y, 0.0), window)
    n = sum(v.astype(float) for v in vs)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sum(ys) / n[:, None]
    sq_dev = sum(v * ((x - mean) ** 2).sum(axis=1) for v, x in zip(vs, ys, strict=True))
    return n, mean, sq_dev


def _mean_sq_norm(y: np.ndarray, window: int) -> np.ndarray:
    """Per window: mean of ‖y‖² over the measured rows (NaN where none)."""
    valid = np.isfinite(y).all(axis=-1)
    sq = np.where(valid, (np.nan_to_num(y) ** 2).sum(axis=1), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sum(_shifted(sq, window)) / sum(v.astype(float) for v in _shifted(valid, window))


def _per_sample(per_window: np.ndarray, start: np.ndarray, has: np.ndarray, fill: float):
    """Give each sample its window's value, ``fill`` where it has none."""
    return np.where(has, per_window[start], fill)


def shoe(
    gyr: np.ndarray,
    acc: np.ndarray,
    r_sb: np.ndarray,
    *,
    window: int,
    sigma_a: float,
    sigma_g: float,
    gravity: float,
    mode: WindowMode = "sliding",
) -> np.ndarray:
    """SHOE, the GLRT zero-velocity statistic (Skog et al. 2010, GLRT).

    T_n = 1/σ_a² · mean_k ‖y_a,k − g ȳ_a/‖ȳ_a‖‖² + 1/σ_ω² · mean_k ‖y_ω,k‖², computed from
    Σ‖y_a − g ȳ_a/‖ȳ_a‖‖² = Σ‖y_a − ȳ_a‖² + N (‖ȳ_a‖ − g)².

    Args:
        gyr: ``(T, K, 3)`` rad/s, gyroscopes in S_i (NaN = not measured).
        acc: ``(T, K, 3)`` m/s², specific force in S_i.
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.
        window: W, samples.
        sigma_a: σ_a, m/s².
        sigma_g: σ_ω, rad/s.
        gravity: g, m/s².
        mode: ``"sliding"`` or ``"pyshoe"``.

    Returns:
        ``(T,)`` statistic (dimensionless); NaN where a window holds no measurement.
    """
    y_a, y_g = body_mean(acc, r_sb), body_mean(gyr, r_sb)
    start, has = _window_starts(len(y_a), window, mode)
    n, mean_a, sq_dev = _moments(y_a, window)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc_term = sq_dev / n + (np.linalg.norm(mean_a, axis=1) - gravity) ** 2
    stat = acc_term / sigma_a**2 + _mean_sq_norm(y_g, window) / sigma_g**2
    return _per_sample(stat, start, has, 0.0)


def ared(
    gyr: np.ndarray, r_sb: np.ndarray, *, window: int, sigma_g: float, mode: WindowMode = "sliding"
) -> np.ndarray:
    """ARED, the angular rate energy statistic (Skog et al. 2010, ARE).

    T_n = 1/σ_ω² · mean_k ‖y_ω,k‖² (σ_ω = 1 gives pyshoe's plain mean, rad²/s²).

    Args:
        gyr: ``(T, K, 3)`` rad/s, gyroscopes in S_i (NaN = not measured).
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.
        window: W, samples.
        sigma_g: σ_ω, rad/s.
        mode: ``"sliding"`` or ``"pyshoe"``.

    Returns:
        ``(T,)`` statistic; NaN where a window holds no measurement.
    """
    y_g = body_mean(gyr, r_sb)
    start, has = _window_starts(len(y_g), window, mode)
    return _per_sample(_mean_sq_norm(y_g, window) / sigma_g**2, start, has, 0.0)


def amvd(
    acc: np.ndarray, r_sb: np.ndarray, *, window: int, sigma_a: float, mode: WindowMode = "sliding"
) -> np.ndarray:
    """AMVD, the acceleration moving variance statistic (Skog et al. 2010, MV).

    T_n = 1/σ_a² · mean_k ‖y_a,k − ȳ_a‖² (σ_a = 1 gives pyshoe's plain mean, m²/s⁴).

    Args:
        acc: ``(T, K, 3)`` m/s², specific force in S_i (NaN = not measured).
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.
        window: W, samples.
        sigma_a: σ_a, m/s².
        mode: ``"sliding"`` or ``"pyshoe"``.

    Returns:
        ``(T,)`` statistic; NaN where a window holds no measurement.
    """
    y_a = body_mean(acc, r_sb)
    start, has = _window_starts(len(y_a), window, mode)
    n, _, sq_dev = _moments(y_a, window)
    with np.errstate(invalid="ignore", divide="ignore"):
        return _per_sample(sq_dev / n / sigma_a**2, start, has, 0.0)


def mbgtd(
    acc: np.ndarray, r_sb: np.ndarray, *, window: int, mode: WindowMode = "sliding"
) -> np.ndarray:
    """MBGTD, the memory-based graph-theoretic statistic as in pyshoe (module docstring).

    T_n = max_{0≤a<b<W} Σ_{i≤a} Σ_{j≥b} ‖y_a,i − y_a,j‖ / ((b − a)(W − b + 1)) over the window's
    samples i, j = 0..W−1. The sums over i ≤ a are accumulated split by split, so the cost is
    O(W²) vector operations over the walk.

    Args:
        acc: ``(T, K, 3)`` m/s², specific force in S_i (NaN = not measured).
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.
        window: W, samples.
        mode: ``"sliding"`` (centred window) or ``"pyshoe"`` (forward window; the last W − 1
            samples get 1, as pyshoe).

    Returns:
        ``(T,)`` statistic, m/s²; NaN where a window holds an unmeasured sample.
    """
    y = body_mean(acc, r_sb)
    n_samples, w = len(y), window
    start, has = _window_starts(n_samples, w, mode)
    if mode == "pyshoe":
        start = np.minimum(np.arange(n_samples), n_samples - w)
        has = np.arange(n_samples) <= n_samples - w
    m = n_samples - w + 1  # number of distinct windows, indexed by their first sample
    comps = [np.ascontiguousarray(y[:, c]) for c in range(3)]

    def dist(i: int, j: int) -> np.ndarray:
        """‖y[s+i] − y[s+j]‖ for every window start s."""
        return np.sqrt(sum((x[i : i + m] - x[j : j + m]) ** 2 for x in comps))

    acc_rows = [np.zeros(m) for _ in range(w)]  # Σ_{i≤a} dist(i, j), per column j
    best = np.zeros(m)
    for a in range(w - 1):
        for j in range(a + 1, w):
            acc_rows[j] += dist(a, j)
        tail = np.zeros(m)
        for b in range(w - 1, a, -1):  # Σ_{j≥b}, accumulated from the right
            tail += acc_rows[b]
            best = np.maximum(best, tail / ((b - a) * (w - b + 1)))  # NaN propagates
    return _per_sample(best, start, has, 1.0)


_KERNELS = {
    "shoe": lambda gyr, acc, r_sb, w, c, g: shoe(
        gyr,
        acc,
        r_sb,
        window=w,
        sigma_a=c.sigma_a,
        sigma_g=c.sigma_g,
        gravity=g,
        mode=c.window_mode,
    ),
    "ared": lambda gyr, acc, r_sb, w, c, g: ared(
        gyr, r_sb, window=w, sigma_g=c.sigma_g, mode=c.window_mode
    ),
    "amvd": lambda gyr, acc, r_sb, w, c, g: amvd(
        acc, r_sb, window=w, sigma_a=c.sigma_a, mode=c.window_mode
    ),
    "mbgtd": lambda gyr, acc, r_sb, w, c, g: mbgtd(acc, r_sb, window=w, mode=c.window_mode),
}


def classical_statistic(
    detector: str,
    gyr: np.ndarray,
    acc: np.ndarray,
    r_sb: np.ndarray,
    config: ClassicalConfig,
    *,
    window: int,
    gravity: float,
) -> np.ndarray:
    """Compute the statistic of a classical detector by name, with the σ's of ``config``.

    Args:
        detector: one of :data:`CLASSICAL_DETECTORS`.
        gyr: ``(T, K, 3)`` rad/s in S_i.
        acc: ``(T, K, 3)`` m/s² in S_i.
        r_sb: ``(K, 3, 3)`` rotations R^{S_i B}.
        config: the detector's σ's and window mode.
        window: W, samples (e.g. ``config.window_samples(rate)``).
        gravity: g, m/s² (SHOE).

    Returns:
        ``(T,)`` statistic; stance where it is below ``config.threshold``.
    """
    if detector not in _KERNELS:
        raise ValueError(
            f"unknown classical detector {detector!r}; known: {', '.join(CLASSICAL_DETECTORS)}"
        )
    return _KERNELS[detector](gyr, acc, r_sb, window, config, gravity)
