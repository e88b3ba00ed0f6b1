import numpy as np
import pytest
from conftest import gait_walk

from pdr.data import crop, resample
from pdr.data.resample import regular_times
from pdr.data.walk import ArrayGeometry, Walk
from pdr.errors import PdrError


def sine_walk(t, freqs_amps, k=1):
    """gyr/acc channels = sum of sines; acc offset by +9.81 on z."""
    x = sum(a * np.sin(2 * np.pi * f * t + 0.3) for f, a in freqs_amps)
    gyr = np.repeat(x[:, None, None], 3, axis=2).repeat(k, axis=1)
    acc = gyr + np.array([0.0, 0.0, 9.81])
    geo = ArrayGeometry("single", np.zeros((1, 3)), np.eye(3)[None])
    return Walk(t=t, gyr=gyr, acc=acc, array=geo)


def test_crop_inclusive(walk):
    c = crop(walk, 1.0, 2.0)
    assert c.t[0] == 1.0 and c.t[-1] == 2.0 and c.n_samples == 101
    np.testing.assert_array_equal(c.gyr, walk.gyr[100:201])
    np.testing.assert_array_equal(c.extra["speed"], walk.extra["speed"][100:201])
    assert crop(walk, t_end=0.5).n_samples == 51 and crop(walk, 5.0).t[-1] == walk.t[-1]


def test_crop_empty_raises(walk):
    with pytest.raises(PdrError, match=r"leaves 0 sample\(s\)"):
        crop(walk, 10.0, 11.0)


@pytest.mark.parametrize("rate", [50.0, 137.0, 400.0])
def test_sine_keeps_amplitude_and_phase(rate):
    t = np.arange(2000) / 200.0
    w = resample(sine_walk(t, [(2.0, 1.5)]), rate)
    assert w.t[0] == t[0] and w.t[-1] <= t[-1] and t[-1] - w.t[-1] < 1 / rate
    np.testing.assert_allclose(np.diff(w.t), 1 / rate, rtol=0, atol=1e-12)
    truth = 1.5 * np.sin(2 * np.pi * 2.0 * w.t + 0.3)
    inner = (w.t > 0.5) & (w.t < w.t[-1] - 0.5)  # away from the filter's edge transients
    # linear interpolation error ≤ (ω h)² A / 8 = 7.4e-4 at 200 Hz
    np.testing.assert_allclose(w.gyr[inner, 0, 0], truth[inner], atol=7.5e-4)
    np.testing.assert_allclose(w.acc[inner, 0, 2], truth[inner] + 9.81, atol=7.5e-4)


def test_antialias_removes_tone_above_new_nyquist():
    t = np.arange(4000) / 200.0
    walk = sine_walk(t, [(1.0, 1.0), (45.0, 1.0)])  # 45 Hz aliases to 5 Hz at 50 Hz
    inner = slice(50, -50)
    truth = np.sin(2 * np.pi * 1.0 * resample(walk, 50.0).t + 0.3)
    err = resample(walk, 50.0).gyr[inner, 0, 0] - truth[inner]
    alias = resample(walk, 50.0, antialias=False).gyr[inner, 0, 0] - truth[inner]
    assert np.abs(err).max() < 0.01 and np.abs(alias).max() > 0.5


@pytest.mark.parametrize("antialias", [True, False])
def test_irregular_input_times(rng, antialias):
    t = np.cumsum(0.005 * (1 + 0.1 * rng.uniform(-1, 1, 3000)))  # ±10 % jitter
    w = resample(sine_walk(t, [(1.0, 2.0)]), 100.0, antialias=antialias)
    # (ω h_max)² A / 8 = 3.0e-4 per linear interpolation (two of them with the filter)
    bound = 6e-4 if antialias else 3e-4
    inner = slice(10, -10)
    truth = 2 * np.sin(2 * np.pi * w.t + 0.3)
    np.testing.assert_allclose(w.gyr[inner, 0, 1], truth[inner], atol=bound)


def test_labels_quaternions_biases_and_nan(rng):
    walk = gait_walk(rng, n=200)
    walk.gyr[50, 0, 0] = np.nan
    w = resample(walk, 200.0)  # upsample: new samples halfway between the old ones
    assert w.n_samples == 399
    np.testing.assert_array_equal(w.stance[::2], walk.stance)
    np.testing.assert_array_equal(w.extra["step"][::2], walk.extra["step"])
    np.testing.assert_allclose(np.linalg.norm(w.ref_q, axis=1), 1.0, atol=1e-12)
    yaw = 2 * np.arctan2(w.ref_q[:, 3], w.ref_q[:, 0])
    np.testing.assert_allclose(yaw, 0.1 * w.t, atol=1e-12)  # nlerp midpoint = slerp midpoint
    np.testing.assert_allclose(w.bias_a[1::2], (walk.bias_a[:-1] + walk.bias_a[1:]) / 2)
    np.testing.assert_allclose(w.ref_p[:, 0], 0.5 * w.t, atol=1e-12)
    assert np.isnan(w.gyr[99:102, 0, 0]).all() and np.isfinite(w.gyr[[98, 102], 0, 0]).all()
    assert np.isfinite(w.gyr[:, 1]).all()


def test_downsample_nan_stays_local(rng):
    walk = gait_walk(rng)
    walk.acc[300, 1, 2] = np.nan
    w = resample(walk, 40.0)
    missing = np.flatnonzero(np.isnan(w.acc[:, 1, 2]))
    np.testing.assert_array_equal(missing, [120])  # t = 3.0 s
    assert np.isfinite(w.acc[:, 0]).all()


def test_bad_arguments(walk):
    with pytest.raises(ValueError, match="method must be 'linear'"):
        resample(walk, 50.0, method="cubic")
    with pytest.raises(ValueError, match="rate_hz must be positive"):
        resample(walk, 0.0)


def test_regular_times_remove_stamp_jitter_and_keep_gaps(rng):
    n = np.r_[0:300, 303:600]  # three samples dropped after the 300th
    clock = 0.25 + n * 0.005
    stamps = clock + rng.uniform(-1.2e-3, 1.2e-3, len(n))  # host jitter, ±24 % of a period
    fitted = regular_times(stamps)
    assert np.abs(fitted - clock).max() < 1e-4
    assert np.abs(np.diff(fitted)[299] - 0.02) < 1e-5  # the gap stays four periods
    assert np.allclose(regular_times(clock), clock, rtol=0, atol=1e-12)
