import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pdr.detect.features import (
    FEATURE_NAMES,
    compute_features,
    feature_context,
    normalization_stats,
    normalize,
)

WINDOW = 50


def gait(n=600, seed=0):
    """Body-frame readings of a toy gait: rest, then swinging; z up (+g on z at rest)."""
    rng = np.random.default_rng(seed)
    tau = np.arange(n) / 200.0
    moving = (tau % 1.0) > 0.4
    omega = np.where(moving[:, None], 4 * np.sin(2 * np.pi * tau)[:, None] * [0.2, 1.0, 0.1], 0.0)
    f = np.where(moving[:, None], 6 * np.cos(3 * np.pi * tau)[:, None] * [1.0, 0.3, 0.5], 0.0)
    f = f + [0.0, 0.0, 9.81]
    omega = omega + 0.01 * rng.standard_normal((n, 3))
    f = f + 0.05 * rng.standard_normal((n, 3))
    return omega, f


def test_static_level_sensor_has_zero_specific_force_features():
    n = 80
    gyr = np.zeros((n, 1, 3))
    acc = np.tile([0.0, 0.0, 9.81], (n, 1, 1))
    x = compute_features(gyr, acc, np.eye(3)[None], window=WINDOW, gravity=9.81)
    col = {name: x[:, i] for i, name in enumerate(FEATURE_NAMES)}
    for name in ("acc_norm_minus_g", "acc_vertical", "acc_horizontal", "gyr_vertical"):
        np.testing.assert_allclose(col[name], 0.0, atol=1e-12)
    np.testing.assert_allclose(col["log_gyr_norm"], np.log(1e-3))
    assert np.isnan(x[0, FEATURE_NAMES.index("log_acc_diff")])  # no previous sample


def test_four_identical_sensors_equal_one_sensor():
    omega, f = gait()
    one = compute_features(omega[:, None], f[:, None], np.eye(3)[None], window=WINDOW)
    four = compute_features(
        np.repeat(omega[:, None], 4, axis=1), np.repeat(f[:, None], 4, axis=1),
        np.repeat(np.eye(3)[None], 4, axis=0), window=WINDOW,
    )  # fmt: skip
    np.testing.assert_allclose(four, one, atol=1e-12, equal_nan=True)


def test_sensors_with_different_mountings_equal_body_frame_sensor():
    omega, f = gait()
    r_sb = Rotation.random(4, random_state=1).as_matrix()
    gyr = np.einsum("kij,tj->tki", r_sb, omega)  # y_i = R_SiB x_B
    acc = np.einsum("kij,tj->tki", r_sb, f)
    body = compute_features(omega[:, None], f[:, None], np.eye(3)[None], window=WINDOW)
    np.testing.assert_allclose(
        compute_features(gyr, acc, r_sb, window=WINDOW), body, atol=1e-10, equal_nan=True
    )


@pytest.mark.parametrize("seed", [2, 3])
def test_invariant_to_rotation_of_the_board_in_the_shoe(seed):
    # A board mounted upside down / turned (e.g. z pointing down as pyshoe's IMU) reads R y.
    omega, f = gait()
    rot = Rotation.random(random_state=seed).as_matrix()
    base = compute_features(omega[:, None], f[:, None], np.eye(3)[None], window=WINDOW)
    turned = compute_features(
        (omega @ rot.T)[:, None], (f @ rot.T)[:, None], np.eye(3)[None], window=WINDOW
    )
    np.testing.assert_allclose(turned, base, atol=1e-10, equal_nan=True)


def test_missing_sensor_values_are_left_out():
    omega, f = gait()
    gyr = np.repeat(omega[:, None], 2, axis=1)
    acc = np.repeat(f[:, None], 2, axis=1)
    gyr[100:150, 1, 0] = np.nan  # sensor 1 missed these (one axis = the whole reading)
    acc[120:130, 0] = np.nan
    r_sb = np.repeat(np.eye(3)[None], 2, axis=0)
    one = compute_features(omega[:, None], f[:, None], np.eye(3)[None], window=WINDOW)
    np.testing.assert_allclose(
        compute_features(gyr, acc, r_sb, window=WINDOW), one, atol=1e-12, equal_nan=True
    )


def test_sample_missing_from_every_sensor_gives_nan_then_zero_after_normalization():
    omega, f = gait(n=200)
    gyr, acc = omega[:, None].copy(), f[:, None].copy()
    gyr[60] = np.nan
    x = compute_features(gyr, acc, np.eye(3)[None], window=WINDOW)
    assert np.isnan(x[60, FEATURE_NAMES.index("log_gyr_norm")])
    assert np.isfinite(x[60, FEATURE_NAMES.index("acc_norm_minus_g")])
    z = normalize(x, np.ones(x.shape[1]), np.full(x.shape[1], 2.0))
    assert z.dtype == np.float32 and np.all(np.isfinite(z))
    assert z[60, FEATURE_NAMES.index("log_gyr_norm")] == 0.0


def test_features_are_causal_with_finite_context():
    omega, f = gait()
    full = compute_features(omega[:, None], f[:, None], np.eye(3)[None], window=WINDOW)
    # a prefix does not see the future
    np.testing.assert_allclose(
        compute_features(omega[:300, None], f[:300, None], np.eye(3)[None], window=WINDOW),
        full[:300], equal_nan=True,
    )  # fmt: skip
    # a suffix with feature_context samples of history gives the same rows
    start = 400 - feature_context(WINDOW)
    tail = compute_features(omega[start:, None], f[start:, None], np.eye(3)[None], window=WINDOW)
    np.testing.assert_allclose(tail[400 - start :], full[400:], atol=1e-10)


def test_normalization_stats_leave_nan_out():
    a = np.array([[1.0, np.nan], [3.0, 2.0]])
    b = np.array([[5.0, 2.0]])
    mean, std = normalization_stats([a, b])
    np.testing.assert_allclose(mean, [3.0, 2.0])
    np.testing.assert_allclose(std, [np.sqrt(8 / 3), 1.0])  # zero spread → 1


def test_shape_errors():
    with pytest.raises(ValueError, match="r_sb"):
        compute_features(np.zeros((5, 2, 3)), np.zeros((5, 2, 3)), np.eye(3)[None], window=3)
    with pytest.raises(ValueError, match="alike"):
        compute_features(np.zeros((5, 1, 3)), np.zeros((4, 1, 3)), np.eye(3)[None], window=3)
