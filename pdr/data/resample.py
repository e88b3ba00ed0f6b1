"""Cut a walk in time and resample it onto a uniform time grid.

pdr's estimators use the walk's actual timestamps (the period of every sample), never an assumed
nominal rate, so they need no resampling; :func:`resample` is for consumers that need a uniform
grid (e.g. a learned detector trained at one rate) and for comparing walks of different rates.
:func:`regular_times` fits a steady clock to time stamps that jitter (the smoother's
``time_stamps: regular``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from pdr.data.walk import Walk
from pdr.errors import PdrError

# Anti-alias filter used when downsampling: Butterworth, zero phase (forward-backward).
AA_ORDER = 4
AA_CUTOFF = 0.8  # fraction of the new Nyquist frequency
# Below this fraction of the walk's median rate, resampling counts as downsampling.
DOWNSAMPLE = 0.95


def regular_times(t: np.ndarray) -> np.ndarray:
    """Sampling instants of a steady clock, fitted to time stamps that jitter (s).

    For a sensor sampled by its own steady clock whose time stamps carry the host's jitter
    (the pyshoe walks: periods 3.7-6.2 ms around 5 ms). Each period counts as a whole number of
    median periods, ``n_k = Σ max(1, round(Δt / T_med))`` (a gap of dropped samples stays a
    gap); the result is ``t_0 + T n_k``, the least-squares line through ``(n_k, t_k)``.

    Args:
        t: ``(T,)`` increasing time stamps, s (at least 2).
    """
    dt = np.diff(t)
    steps = np.maximum(np.rint(dt / np.median(dt)), 1.0)
    n = np.concatenate([[0.0], np.cumsum(steps)])
    period, t0 = np.polyfit(n, t, 1)
    return t0 + period * n


def crop(walk: Walk, t_start: float | None = None, t_end: float | None = None) -> Walk:
    """The samples with ``t_start <= t <= t_end`` (either bound None = open), times unchanged.

    Raises:
        PdrError: fewer than 2 samples remain.
    """
    keep = np.ones(walk.n_samples, dtype=bool)
    if t_start is not None:
        keep &= walk.t >= t_start
    if t_end is not None:
        keep &= walk.t <= t_end
    if keep.sum() < 2:
        raise PdrError(
            f"cropping walk {walk.name!r} ({walk.t[0]:.6g} to {walk.t[-1]:.6g} s) to "
            f"[{t_start}, {t_end}] s leaves {int(keep.sum())} sample(s); a walk needs 2"
        )
    return walk.select(keep)


def _lerp(x: np.ndarray, i: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Interpolate linearly between rows ``x[i]`` and ``x[i+1]`` at weight ``w``.

    NaN where a missing sample has a nonzero weight.
    """
    w = w.reshape(-1, *([1] * (x.ndim - 1)))
    return np.where(w == 0, x[i], x[i] + w * (x[i + 1] - x[i]))


def _fill_nan(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Columns of ``x (T, n)`` with NaN filled by linear interpolation in t (all-NaN kept)."""
    out = x.copy()
    for j in range(x.shape[1]):
        bad = np.isnan(x[:, j])
        if bad.any() and not bad.all():
            out[bad, j] = np.interp(t[bad], t[~bad], x[~bad, j])
    return out


def _grid(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Uniform times ``t[0] + n / rate_hz`` up to ``t[-1]``."""
    n = int(np.floor((t[-1] - t[0]) * rate_hz * (1 + 1e-12))) + 1
    return t[0] + np.arange(n) / rate_hz


def _weights(t: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left neighbour ``i`` in ``t`` of each ``t_new`` and the weight ``w`` of ``t[i+1]``."""
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    return i, np.clip((t_new - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)


def _sensor(t: np.ndarray, x: np.ndarray, t_new: np.ndarray, sos, fs: float) -> np.ndarray:
    """Resample a ``(T, K, 3)`` sensor block onto ``t_new``.

    With a filter ``sos`` the block is first interpolated onto a uniform grid at ``fs`` (so that
    sampling jitter does not distort the filter), low-passed there, then interpolated.
    """
    from scipy.signal import sosfiltfilt  # here: scipy.signal takes seconds to import

    flat = x.reshape(len(x), -1)
    if sos is not None:
        t_fine = _grid(t, fs)
        i, w = _weights(t, t_fine)
        missing = _lerp(np.isnan(flat).astype(float), i, w) > 0
        pad = min(3 * (2 * len(sos) + 1), len(t_fine) - 1)
        flat = sosfiltfilt(sos, _lerp(_fill_nan(t, flat), i, w), axis=0, padlen=pad)
        flat[missing] = np.nan
        t = t_fine
    i, w = _weights(t, t_new)
    return _lerp(flat, i, w).reshape(len(t_new), *x.shape[1:])


def resample(
    walk: Walk, rate_hz: float, method: Literal["linear"] = "linear", antialias: bool = True
) -> Walk:
    """Resample ``walk`` onto uniform times ``t[0] + n / rate_hz`` up to ``t[-1]``.

    Method ``"linear"``: gyroscope and accelerometer channels are interpolated linearly between
    the two neighbouring samples (actual timestamps); when downsampling (``rate_hz`` below 95 %
    of the median rate) and ``antialias`` is set they are first low-passed with a zero-phase
    Butterworth filter (order 4, run forward and backward with ``sosfiltfilt``, cutoff 0.8 × the
    new Nyquist frequency), applied on a uniform grid at the walk's median rate onto which they
    are first interpolated linearly, so that sampling jitter does not distort the filter. A
    sensor value interpolated from a missing (NaN) sample is missing. Reference positions, true
    biases and numeric float extras are interpolated linearly (no filter); reference
    quaternions by normalised linear interpolation (nlerp, the shorter arc); stance labels and
    integer or non-numeric extras by the nearest sample.

    Estimators use the walk's actual timestamps (per-sample periods) and never an assumed
    nominal rate: resample only where a consumer needs a uniform grid.

    Args:
        walk: the walk.
        rate_hz: the new rate, Hz.
        method: ``"linear"`` (the only method).
        antialias: low-pass the sensor channels before downsampling.

    Returns:
        A new walk with the same array and meta.
    """
    if method != "linear":
        raise ValueError(f"method must be 'linear', not {method!r}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    t = walk.t
    t_new = _grid(t, rate_hz)
    i, w = _weights(t, t_new)
    nearest = i + (w > 0.5)
    from scipy.signal import butter  # here: scipy.signal takes seconds to import

    sos = None
    if antialias and rate_hz < DOWNSAMPLE * walk.rate:
        sos = butter(AA_ORDER, AA_CUTOFF * rate_hz / 2, fs=walk.rate, output="sos")

    def lin(x):
        return None if x is None else _lerp(x, i, w)

    ref_q = None
    if walk.ref_q is not None:
        q0, q1 = walk.ref_q[i], walk.ref_q[i + 1]
        q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
        q = np.where(w[:, None] == 0, q0, q0 + w[:, None] * (q1 - q0))
        ref_q = q / np.linalg.norm(q, axis=1, keepdims=True)
    extra = {}
    for name, v in walk.extra.items():
        v = np.asarray(v)
        extra[name] = _lerp(v, i, w) if np.issubdtype(v.dtype, np.floating) else v[nearest]
    return Walk(
        t=t_new,
        gyr=_sensor(t, walk.gyr, t_new, sos, walk.rate),
        acc=_sensor(t, walk.acc, t_new, sos, walk.rate),
        array=walk.array,
        stance=None if walk.stance is None else walk.stance[nearest],
        ref_p=lin(walk.ref_p),
        ref_q=ref_q,
        bias_g=lin(walk.bias_g),
        bias_a=lin(walk.bias_a),
        meta=dict(walk.meta),
        extra=extra,
    )
