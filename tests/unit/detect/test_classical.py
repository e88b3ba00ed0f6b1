import dataclasses
import warnings

import numpy as np
import pandas as pd
import pytest

from pdr.detect import classical as C

G = 9.81


def random_rotations(rng, k):
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def random_array_walk(rng, n=37, k=3, nan_fraction=0.1):
    """Readings of K sensors in their frames: rest around gravity with noise, some motion."""
    r_sb = random_rotations(rng, k)
    acc_b = np.array([0.3, -0.2, G]) + rng.normal(scale=0.5, size=(n, 3))
    gyr_b = rng.normal(scale=0.3, size=(n, 3))
    acc = np.einsum("kij,tj->tki", r_sb, acc_b) + rng.normal(scale=0.05, size=(n, k, 3))
    gyr = np.einsum("kij,tj->tki", r_sb, gyr_b) + rng.normal(scale=0.01, size=(n, k, 3))
    # unmeasured sensor-samples, never all sensors of one sample
    miss = rng.random((n, k)) < nan_fraction
    miss[:, 0] = False
    acc[miss] = np.nan
    gyr[np.roll(miss, 1, axis=0)] = np.nan
    return gyr, acc, r_sb


# --- slow per-sample transcriptions of the formulas -------------------------------------------


def slow_body_mean(y, r_sb):
    out = np.full((y.shape[0], 3), np.nan)
    for t in range(y.shape[0]):
        vs = [r_sb[i].T @ y[t, i] for i in range(y.shape[1]) if np.all(np.isfinite(y[t, i]))]
        if vs:
            out[t] = np.mean(vs, axis=0)
    return out


def slow_window(n, n_samples, w, mode):
    """Indices of sample n's window, or None (pyshoe: after the last whole block)."""
    if mode == "sliding":
        lo = min(max(n - w // 2, 0), n_samples - w)
        return list(range(lo, lo + w))
    lo = (n // w) * w
    return list(range(lo, lo + w)) if lo + w <= n_samples else None


def measured(y, idx):
    return [k for k in idx if np.all(np.isfinite(y[k]))]


def slow_shoe(gyr, acc, r_sb, w, sigma_a, sigma_g, g, mode):
    ya, yg = slow_body_mean(acc, r_sb), slow_body_mean(gyr, r_sb)
    out = np.zeros(len(ya))
    for n in range(len(ya)):
        idx = slow_window(n, len(ya), w, mode)
        if idx is None:
            continue
        ka, kg = measured(ya, idx), measured(yg, idx)
        mean_a = np.mean(ya[ka], axis=0)
        u = g * mean_a / np.linalg.norm(mean_a)
        out[n] = (
            sum(np.sum((ya[k] - u) ** 2) for k in ka) / len(ka) / sigma_a**2
            + sum(np.sum(yg[k] ** 2) for k in kg) / len(kg) / sigma_g**2
        )
    return out


def slow_ared(gyr, r_sb, w, sigma_g, mode):
    yg = slow_body_mean(gyr, r_sb)
    out = np.zeros(len(yg))
    for n in range(len(yg)):
        idx = slow_window(n, len(yg), w, mode)
        if idx is not None:
            kg = measured(yg, idx)
            out[n] = sum(np.sum(yg[k] ** 2) for k in kg) / (sigma_g**2 * len(kg))
    return out


def slow_amvd(acc, r_sb, w, sigma_a, mode):
    ya = slow_body_mean(acc, r_sb)
    out = np.zeros(len(ya))
    for n in range(len(ya)):
        idx = slow_window(n, len(ya), w, mode)
        if idx is not None:
            ka = measured(ya, idx)
            mean_a = np.mean(ya[ka], axis=0)
            out[n] = sum(np.sum((ya[k] - mean_a) ** 2) for k in ka) / (sigma_a**2 * len(ka))
    return out


def slow_mbgtd(acc, r_sb, w, mode):
    ya = slow_body_mean(acc, r_sb)
    n_samples = len(ya)
    out = np.ones(n_samples)
    for n in range(n_samples):
        if mode == "pyshoe":
            if n > n_samples - w:
                continue
            lo = n
        else:
            lo = min(max(n - w // 2, 0), n_samples - w)
        win = ya[lo : lo + w]
        best = 0.0
        for a in range(w - 1):
            for b in range(a + 1, w):
                d = sum(np.linalg.norm(win[i] - win[j]) for i in range(a + 1) for j in range(b, w))
                best = max(best, d / ((b - a) * (w - b + 1)))
        out[n] = best
    return out


MODES = ["sliding", "pyshoe"]
WINDOWS = [2, 4, 5]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("w", WINDOWS)
def test_shoe_equals_slow_loop(mode, w):
    gyr, acc, r_sb = random_array_walk(np.random.default_rng(w))
    fast = C.shoe(gyr, acc, r_sb, window=w, sigma_a=0.1, sigma_g=0.02, gravity=G, mode=mode)
    slow = slow_shoe(gyr, acc, r_sb, w, 0.1, 0.02, G, mode)
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("w", WINDOWS)
def test_ared_equals_slow_loop(mode, w):
    gyr, _, r_sb = random_array_walk(np.random.default_rng(10 + w))
    fast = C.ared(gyr, r_sb, window=w, sigma_g=0.02, mode=mode)
    np.testing.assert_allclose(fast, slow_ared(gyr, r_sb, w, 0.02, mode), rtol=1e-10)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("w", WINDOWS)
def test_amvd_equals_slow_loop(mode, w):
    _, acc, r_sb = random_array_walk(np.random.default_rng(20 + w))
    fast = C.amvd(acc, r_sb, window=w, sigma_a=0.1, mode=mode)
    np.testing.assert_allclose(fast, slow_amvd(acc, r_sb, w, 0.1, mode), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("w", WINDOWS)
def test_mbgtd_equals_slow_loop(mode, w):
    _, acc, r_sb = random_array_walk(np.random.default_rng(30 + w))
    fast = C.mbgtd(acc, r_sb, window=w, mode=mode)
    np.testing.assert_allclose(fast, slow_mbgtd(acc, r_sb, w, mode), rtol=1e-12)


def test_array_equals_single_sensor_on_the_body_signal():
    """K rotated sensors reading one body signal give the single-IMU statistic of that signal."""
    rng = np.random.default_rng(5)
    gyr, acc, r_sb = random_array_walk(rng, n=50, k=4, nan_fraction=0.2)
    gyr_b, acc_b = C.body_mean(gyr, r_sb), C.body_mean(acc, r_sb)
    eye = np.eye(3)[None]
    kw = dict(window=5, sigma_a=0.1, sigma_g=0.02, gravity=G)
    np.testing.assert_allclose(
        C.shoe(gyr, acc, r_sb, **kw), C.shoe(gyr_b[:, None], acc_b[:, None], eye, **kw)
    )
    # noise-free sensors: the body mean is the body signal exactly
    acc_b = np.array([0.0, 0.0, G]) + rng.normal(size=(50, 3))
    acc = np.einsum("kij,tj->tki", r_sb, acc_b)
    np.testing.assert_allclose(C.body_mean(acc, r_sb), acc_b, atol=1e-12)


def test_unmeasured_rows_are_left_out_of_the_window():
    rng = np.random.default_rng(6)
    gyr, acc, r_sb = random_array_walk(rng, n=30, k=1, nan_fraction=0.0)
    acc[10], gyr[12] = np.nan, np.nan
    kw = dict(window=4, sigma_a=0.1, sigma_g=0.02, gravity=G, mode="sliding")
    stat = C.shoe(gyr, acc, r_sb, **kw)
    np.testing.assert_allclose(stat, slow_shoe(gyr, acc, r_sb, 4, 0.1, 0.02, G, "sliding"))
    assert np.isfinite(stat).all()
    # MBGTD: a window holding an unmeasured sample is NaN, i.e. never stance
    m = C.mbgtd(acc, r_sb, window=4)
    assert np.isnan(m[9:13]).all() and np.isfinite(m[:9]).all() and np.isfinite(m[13:]).all()


def test_statistics_at_rest_are_small_and_in_motion_large():
    rng = np.random.default_rng(7)
    n = 400
    acc = np.tile([0.0, 0.0, -G], (n, 1))[:, None] + rng.normal(scale=0.01, size=(n, 1, 3))
    gyr = rng.normal(scale=0.002, size=(n, 1, 3))
    acc[200:300] += rng.normal(scale=3.0, size=(100, 1, 3))
    gyr[200:300] += rng.normal(scale=2.0, size=(100, 1, 3))
    for name, cfg in C.DEFAULTS.items():
        w = cfg.window_samples(200.0)
        stat = C.classical_statistic(name, gyr, acc, np.eye(3)[None], cfg, window=w, gravity=G)
        stance = stat < cfg.threshold
        assert stance[:170].all() and stance[330:].all(), name
        assert not stance[200:300].any(), name


def test_window_too_long_or_too_short():
    gyr, acc, r_sb = random_array_walk(np.random.default_rng(8), n=4)
    with pytest.raises(ValueError, match="fewer than the window"):
        C.ared(gyr, r_sb, window=5, sigma_g=1.0)
    with pytest.raises(ValueError, match="at least 2"):
        C.amvd(acc, r_sb, window=1, sigma_a=1.0)


def test_config_window_from_duration_and_validation():
    cfg = C.ClassicalConfig(threshold=1.0, window_s=0.025)
    assert cfg.window_samples(200.0) == 5 and cfg.window_samples(800.0) == 20
    assert cfg.window_samples(40.0) == 2
    with pytest.raises(ValueError, match="window_mode"):
        dataclasses.replace(cfg, window_mode="blocks")
    with pytest.raises(ValueError, match="positive"):
        dataclasses.replace(cfg, threshold=0.0)
    with pytest.raises(ValueError, match="unknown classical detector"):
        C.classical_statistic("glrt", None, None, None, cfg, window=5, gravity=G)


def test_pyshoe_mode_reproduces_every_pyshoe_walk(shared_data):
    """pyshoe's zv_* outputs at each trial's own thresholds (≥ 99 % per walk; in fact all)."""
    from pdr.data import read_walk

    dirs = sorted(p for p in (shared_data / "pyshoe_vicon").iterdir() if p.is_dir())
    assert len(dirs) == 38
    agreement = {name: [] for name in C.CLASSICAL_DETECTORS}
    for d in dirs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # irregular sampling notes of the loader
            walk = read_walk(d)
        zv = pd.read_csv(d / "zv_labels.csv")
        for name in C.CLASSICAL_DETECTORS:
            cfg = C.PYSHOE[name]
            stat = C.classical_statistic(
                name, walk.gyr, walk.acc, walk.array.r_sb, cfg,
                window=cfg.window_samples(walk.rate), gravity=walk.gravity(cfg.gravity),
            )  # fmt: skip
            stance = stat < walk.meta["source_thresholds"][name]
            agreement[name].append(np.mean(stance == zv[f"zv_{name}"].to_numpy().astype(bool)))
    for name, a in agreement.items():
        assert min(a) >= 0.99, (name, min(a))


def test_long_walks_keep_full_precision():
    """An hour-long 100 Hz walk of vigorous motion, then rest: its last windows are exact."""
    rng = np.random.default_rng(9)
    n, w = 360_000, 5
    acc = np.array([0.0, 0.0, G]) + rng.normal(scale=20.0, size=(n, 1, 3))
    gyr = rng.normal(scale=5.0, size=(n, 1, 3))
    acc[-40:] = np.array([0.0, 0.0, G]) + rng.normal(scale=1e-3, size=(40, 1, 3))
    gyr[-40:] = rng.normal(scale=1e-4, size=(40, 1, 3))
    eye = np.eye(3)[None]
    kw = dict(window=w, sigma_a=1e-3, sigma_g=1e-4, gravity=G)
    tail = slice(n - 30 + w, n - w)
    np.testing.assert_allclose(
        C.shoe(gyr, acc, eye, **kw)[tail],
        slow_shoe(gyr[-30:], acc[-30:], eye, w, 1e-3, 1e-4, G, "sliding")[w:-w],
        rtol=1e-9,
    )
    np.testing.assert_allclose(
        C.amvd(acc, eye, window=w, sigma_a=1e-3)[tail],
        slow_amvd(acc[-30:], eye, w, 1e-3, "sliding")[w:-w],
        rtol=1e-9,
    )
