import dataclasses

import numpy as np
import pytest
import torch

from pdr.data.array import load_array
from pdr.data.walk import ArrayGeometry
from pdr.geometry.quaternion import quat_to_matrix
from pdr.sim import BIAS_PRESETS, SensorConfig, evaluate, plan_walk, simulate_walk
from pdr.sim.sensors import EARTH_RATE, MPU9250_ACC_LSB, MPU9250_GYR_LSB

G = 9.81


def _with(cfg, **sensors):
    return dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, **sensors))


def test_rest_readings_in_stance(exact_config):
    walk = simulate_walk(exact_config("rectangle", laps=1), load_array("mimu22bt"), seed=0)
    st = walk.stance
    assert st[: int(walk.rate)].all() and st[-int(walk.rate) :].all()
    assert np.all(walk.gyr[st] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(walk.acc[st], axis=-1), G, rtol=0, atol=1e-12)
    # Level stance: +g along each sensor's image of body z (down for the sensors underneath).
    up_s = np.einsum("kij,j->ki", walk.array.r_sb, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(
        walk.acc[st], np.broadcast_to(G * up_s, walk.acc[st].shape), atol=1e-12
    )


def _rk4_strapdown(t, gyr, acc, p0, v0, r0, g):
    """Integrate single-IMU readings (sensor = body) with RK4 over steps of two samples."""
    g_l = np.array([0.0, 0.0, -g])

    def skew(w):
        return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])

    def f(state, w, a):
        r, v = state[0], state[1]
        return np.array([r @ skew(w), np.diag(r @ a + g_l), np.diag(v)], dtype=object)

    r, v, p = r0.copy(), v0.copy(), p0.copy()
    out = [p.copy()]
    for n in range(0, len(t) - 2, 2):
        h = t[n + 2] - t[n]
        w0, w1, w2 = gyr[n], gyr[n + 1], gyr[n + 2]
        a0, a1, a2 = acc[n], acc[n + 1], acc[n + 2]
        k1r, k1v, k1p = r @ skew(w0), r @ a0 + g_l, v
        r2, v2 = r + 0.5 * h * k1r, v + 0.5 * h * k1v
        k2r, k2v, k2p = r2 @ skew(w1), r2 @ a1 + g_l, v2
        r3, v3 = r + 0.5 * h * k2r, v + 0.5 * h * k2v
        k3r, k3v, k3p = r3 @ skew(w1), r3 @ a1 + g_l, v3
        r4, v4 = r + h * k3r, v + h * k3v
        k4r, k4v, k4p = r4 @ skew(w2), r4 @ a2 + g_l, v4
        r = r + h / 6 * (k1r + 2 * k2r + 2 * k3r + k4r)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        p = p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        u, _, vt = np.linalg.svd(r)
        r = u @ vt
        out.append(p.copy())
    return np.array(out)


def test_strapdown_reproduces_the_lap(exact_config):
    cfg = dataclasses.replace(exact_config("rectangle", laps=1), rate=1000.0)
    walk = simulate_walk(cfg, ArrayGeometry.single(), seed=1)
    r0 = quat_to_matrix(torch.from_numpy(walk.ref_q[0])).numpy()
    p = _rk4_strapdown(walk.t, walk.gyr[:, 0], walk.acc[:, 0], walk.ref_p[0], np.zeros(3), r0, G)
    err = np.linalg.norm(p - walk.ref_p[::2][: len(p)], axis=1)
    assert walk.duration > 10 and err.max() < 0.01


def test_lever_arms_between_sensors(exact_config):
    cfg = exact_config("figure8", speed="fast", laps=1)
    geo = load_array("mimu4444")
    walk = simulate_walk(cfg, geo, seed=2)
    kin = evaluate(plan_walk(cfg, seed=2), walk.t)
    f_b = np.einsum("kji,nkj->nki", geo.r_sb, walk.acc)  # R_SBᵀ y_a: specific force in B
    w_b = np.einsum("kji,nkj->nki", geo.r_sb, walk.gyr)
    np.testing.assert_allclose(w_b, np.broadcast_to(kin.omega_b[:, None], w_b.shape), atol=1e-12)
    w, al = kin.omega_b, kin.alpha_b
    for i, j in [(0, 1), (0, 31), (5, 26)]:
        dp = geo.p_b[i] - geo.p_b[j]
        expected = np.cross(al, dp) + np.cross(w, np.cross(w, dp))
        np.testing.assert_allclose(f_b[:, i] - f_b[:, j], expected, atol=1e-10)
    assert np.abs(f_b[:, 0] - f_b[:, 31]).max() > 0.1  # the lever arms matter


def test_earth_rotation_at_rest(exact_config):
    walk = simulate_walk(
        _with(exact_config("straight", length=3.0), latitude_deg=52.2),
        ArrayGeometry.single(),
        seed=0,
    )
    lat = np.deg2rad(52.2)
    w = walk.gyr[walk.stance, 0]
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), EARTH_RATE, rtol=1e-12)
    r_bl = np.swapaxes(quat_to_matrix(torch.from_numpy(walk.ref_q[walk.stance])).numpy(), 1, 2)
    expected = r_bl @ (EARTH_RATE * np.array([0.0, np.cos(lat), np.sin(lat)]))
    np.testing.assert_allclose(w, expected, atol=1e-15)


def test_white_noise_level(exact_config):
    cfg = _with(
        exact_config("straight", length=3.0),
        gyr_noise=SensorConfig.gyr_noise,
        acc_noise=SensorConfig.acc_noise,
    )
    walk = simulate_walk(cfg, load_array("mimu22bt"), seed=0)
    st = walk.stance
    sd_g = np.deg2rad(0.01) * np.sqrt(200.0)
    sd_a = 300e-6 * 9.80665 * np.sqrt(200.0)
    np.testing.assert_allclose(walk.gyr[st].std(axis=0), sd_g, rtol=0.1)
    np.testing.assert_allclose((walk.acc[st] - walk.acc[st].mean(0)).std(axis=0), sd_a, rtol=0.1)


def test_paper_like_biases(exact_config):
    cfg = _with(exact_config("rectangle", laps=10), biases=BIAS_PRESETS["paper-like"])
    walk = simulate_walk(cfg, load_array("mimu22bt"), seed=1)
    bg, ba = walk.bias_g, walk.bias_a
    assert np.abs(bg).max() < np.deg2rad(1.05) and np.abs(ba).max() < 0.32
    assert np.abs(bg).max() > np.deg2rad(0.5) and np.abs(ba).max() > 0.15
    # Different for every sensor and axis, and trending: the change over the walk is large.
    for b in (bg, ba):
        assert len(np.unique(np.round(b[0], 9))) == 12
        assert np.median(np.abs(b[-1] - b[0])) > 0.2 * np.abs(b).max()
    np.testing.assert_allclose(
        walk.gyr - bg,
        simulate_walk(exact_config("rectangle", laps=10), load_array("mimu22bt"), seed=1).gyr,
        atol=1e-15,
    )


def test_calibrated_and_no_biases(exact_config):
    base = exact_config("straight", length=10.0)
    walk = simulate_walk(
        _with(base, biases=BIAS_PRESETS["calibrated"]), ArrayGeometry.single(), seed=0
    )
    assert 0 < np.abs(walk.bias_g).max() < np.deg2rad(0.06)
    assert 0 < np.abs(walk.bias_a).max() < 0.03
    walk = simulate_walk(_with(base, biases=BIAS_PRESETS["none"]), ArrayGeometry.single(), seed=0)
    assert np.all(walk.bias_g == 0) and np.all(walk.bias_a == 0)


def test_saturation_and_quantization(exact_config):
    cfg = _with(
        exact_config("straight", speed="run", length=10.0),
        gyr_range=5.0,
        acc_range=3 * G,
        gyr_lsb=MPU9250_GYR_LSB,
        acc_lsb=MPU9250_ACC_LSB,
    )
    walk = simulate_walk(cfg, load_array("mimu22bt"), seed=0)
    exact = simulate_walk(
        exact_config("straight", speed="run", length=10.0), load_array("mimu22bt"), seed=0
    )
    assert np.abs(walk.gyr).max() == 5.0 and np.abs(walk.acc).max() == 3 * G
    inside = np.abs(exact.gyr) < 5.0 - MPU9250_GYR_LSB
    q = walk.gyr[inside] / MPU9250_GYR_LSB
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)
    assert np.abs(walk.gyr[inside] - exact.gyr[inside]).max() <= 0.5 * MPU9250_GYR_LSB + 1e-12
    qa = walk.acc[np.abs(exact.acc) < 3 * G - 0.01] / MPU9250_ACC_LSB
    np.testing.assert_allclose(qa, np.round(qa), atol=1e-9)


def test_default_ranges_hold_a_run(exact_config):
    walk = simulate_walk(
        dataclasses.replace(
            exact_config("straight", speed="run", length=30.0), sensors=SensorConfig()
        ),
        load_array("mimu22bt"),
        0,
    )
    assert 3 * G < np.abs(walk.acc).max() < 16 * 9.80665
    assert 8.0 < np.abs(walk.gyr).max() < np.deg2rad(2000)


def test_drop_jitter_missing(exact_config):
    base = exact_config("straight", length=10.0)
    full = simulate_walk(base, ArrayGeometry.single(), seed=3)
    dropped = simulate_walk(_with(base, drop=0.1), ArrayGeometry.single(), seed=3)
    keep = np.isin(full.t, dropped.t)
    assert 0.85 < keep.mean() < 0.95 and len(dropped.t) == keep.sum()
    assert np.diff(dropped.t).max() >= 2 / 200 - 1e-12
    np.testing.assert_array_equal(dropped.acc, full.acc[keep])
    np.testing.assert_array_equal(dropped.ref_p, full.ref_p[keep])

    jit = simulate_walk(_with(base, jitter=1e-3), ArrayGeometry.single(), seed=3)
    dev = jit.t - np.arange(len(jit.t)) / 200.0
    assert np.all(np.diff(jit.t) > 0) and 0.7e-3 < dev.std() < 1.1e-3
    assert np.abs(dev).max() <= 0.45 / 200 + 1e-15
    kin = evaluate(plan_walk(base, seed=3), jit.t)
    np.testing.assert_array_equal(jit.ref_p, kin.p_l)

    miss = simulate_walk(_with(base, missing=0.05), load_array("mimu22bt"), seed=3)
    nan = np.isnan(miss.gyr).all(axis=-1)
    assert np.array_equal(nan, np.isnan(miss.acc).all(axis=-1))
    assert np.isnan(miss.gyr).sum() == 3 * nan.sum() and 0.03 < nan.mean() < 0.07


@pytest.mark.parametrize("bad", [dict(drop=1.0), dict(missing=-0.1), dict(jitter=-1.0),
                                 dict(gyr_noise=-0.01), dict(acc_scale=float("nan")),
                                 dict(gyr_range=-1.0), dict(acc_lsb=0.0)])  # fmt: skip
def test_bad_sensor_options(bad):
    with pytest.raises(ValueError):
        SensorConfig(**bad)


def test_scale_factor(exact_config):
    base = exact_config("straight", length=5.0)
    walk = simulate_walk(_with(base, gyr_scale=0.01, acc_scale=0.01), ArrayGeometry.single(), 0)
    exact = simulate_walk(base, ArrayGeometry.single(), 0)
    for y, y0 in ((walk.gyr[:, 0], exact.gyr[:, 0]), (walk.acc[:, 0], exact.acc[:, 0])):
        for a in range(3):
            moving = np.abs(y0[:, a]) > 0.1
            ratio = y[moving, a] / y0[moving, a]
            np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
            assert 0.95 < ratio[0] < 1.05 and ratio[0] != 1.0
