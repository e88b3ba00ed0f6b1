import math
import warnings

import numpy as np
import pytest
import torch

from pdr.data.trajectory import Trajectory
from pdr.data.walk import ArrayGeometry, Walk
from pdr.geometry import matrix_to_quat, quat_mul, quat_to_matrix, so3_exp
from pdr.metrics import align_estimate, align_rigid, armse_2d, bias_rmse, evaluate


def rot(phi) -> np.ndarray:
    return quat_to_matrix(so3_exp(torch.as_tensor(phi, dtype=torch.float64))).numpy()


def rz(yaw: float) -> np.ndarray:
    return rot([0.0, 0.0, yaw])


def test_se2_alignment_recovers_a_rigid_transform_exactly_with_a_sparse_reference():
    rng = np.random.default_rng(0)
    est = rng.normal(size=(50, 3))
    r, t = rz(2.5), np.array([1.0, -2.0, 0.3])
    ref = est @ r.T + t
    ref[::3] = np.nan  # sparse: only some samples have a reference
    al = align_rigid(est, ref, "se2")
    np.testing.assert_allclose(al.r, r, atol=1e-12)
    np.testing.assert_allclose(al.t, t, atol=1e-12)


def test_se2_alignment_without_reference_heights_keeps_z():
    rng = np.random.default_rng(1)
    est = rng.normal(size=(20, 3))
    ref = est @ rz(-1.0).T + [0.5, 0.2, 0.0]
    ref[:, 2] = np.nan
    al = align_rigid(est, ref, "se2")
    np.testing.assert_allclose(al.t, [0.5, 0.2, 0.0], atol=1e-12)


def test_se3_alignment_recovers_a_rigid_transform_exactly():
    rng = np.random.default_rng(2)
    est = rng.normal(size=(30, 3))
    r, t = rot([0.4, -1.2, 2.0]), np.array([0.1, 0.2, -0.3])
    al = align_rigid(est, est @ r.T + t, "se3")
    np.testing.assert_allclose(al.r, r, atol=1e-12)
    np.testing.assert_allclose(al.t, t, atol=1e-12)


def test_alignment_errors():
    est = np.zeros((5, 3))
    with pytest.raises(ValueError, match="unknown alignment"):
        align_rigid(est, est, "sim3")
    ref = np.full((5, 3), np.nan)
    ref[0] = 0
    with pytest.raises(ValueError, match="needs 2 samples"):
        align_rigid(est, ref, "se2")
    ref[:, 2] = np.nan
    ref[:, :2] = 1.0
    with pytest.raises(ValueError, match="3-D reference"):
        align_rigid(est, ref, "se3")


def test_time_offset_search_recovers_a_shift():
    t = np.arange(400) / 100.0
    ref = np.stack([np.cos(t), np.sin(2 * t), 0.1 * t], 1)
    est = np.full_like(ref, np.nan)
    est[3:] = ref[:-3]  # the estimate lags by 3 samples
    est = est @ rz(0.7).T + 1.0
    al = align_estimate(est, ref, "se2", max_shift=5)
    assert al.shift == 3
    np.testing.assert_allclose(al.r, rz(-0.7), atol=1e-12)


def test_armse_on_a_hand_made_case():
    ref = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0]], float)
    # The estimate: the same path turned by 90°, moved, with 0.1 and 0.2 m lateral errors.
    local = np.array([[0, 0, 0], [0.5, 0.1, 0], [1.0, 0, 0], [1.5, 0.2, 0]], float)
    est = local @ rz(math.pi / 2).T + [3.0, 4.0, 1.0]
    expected = (0.1 + 0.2) / math.sqrt(2) / 4
    assert armse_2d(est, ref) == pytest.approx(expected, abs=1e-12)


def test_bias_rmse_per_sensor():
    true = np.zeros((10, 2, 3))
    est = true.copy()
    est[:, 0] += 0.1
    est[:, 1, 0] = 0.3
    np.testing.assert_allclose(bias_rmse(est, true), [0.1, 0.3 / math.sqrt(3)], atol=1e-15)


def truth(n=200):
    t = np.arange(n) / 50.0
    p = np.stack([np.cos(t) - 1, np.sin(t), 0.05 * np.sin(3 * t)], 1)  # a closed-ish arc
    q = matrix_to_quat(torch.from_numpy(np.stack([rot([0.1 * np.sin(s), 0.05, s]) for s in t])))
    return t, p, q.numpy()


def make(t, ref_p, ref_q=None, bias=None) -> Walk:
    n = len(t)
    return Walk(
        t=t, gyr=np.zeros((n, 1, 3)), acc=np.zeros((n, 1, 3)), array=ArrayGeometry.single(),
        ref_p=ref_p, ref_q=ref_q, bias_g=bias, bias_a=bias,
    )  # fmt: skip


def test_evaluate_of_a_rigidly_moved_truth_has_zero_errors():
    t, p, q = truth()
    r, off = rz(0.5), np.array([2.0, 1.0, -0.5])
    q_move = matrix_to_quat(torch.from_numpy(r)).numpy()
    q_est = quat_mul(torch.from_numpy(q_move).expand(len(t), 4), torch.from_numpy(q)).numpy()
    bias = np.full((len(t), 1, 3), 0.01)
    traj = Trajectory(t=t, p_l=p @ r.T + off, q_lb=q_est, v_l=np.zeros_like(p), b_g=bias, b_a=bias)
    m = evaluate(make(t, p, q, bias), traj)
    assert m["align_yaw_deg"] == pytest.approx(-math.degrees(0.5), abs=1e-9)
    for key in ("ate_rmse_m", "ate_rmse_2d_m", "final_error_m", "armse_2d_m"):
        assert m[key] == pytest.approx(0.0, abs=1e-12), key
    for key in ("roll_rmse_deg", "pitch_rmse_deg", "heading_rmse_deg"):
        assert m[key] == pytest.approx(0.0, abs=1e-9), key
    assert m["bias_g_rmse_rad_s"] == [0.0] and m["bias_a_rmse_m_s2"] == [0.0]
    assert m["distance_m"] == pytest.approx(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T)))
    assert m["loop_closure_m"] == pytest.approx(np.linalg.norm(p[-1] - p[0]))


def test_evaluate_with_a_sparse_reference_uses_only_its_samples():
    t, p, q = truth()
    ref = np.full_like(p, np.nan)
    idx = np.arange(0, len(t), 25)
    ref[idx, :2] = p[idx, :2]  # footprints, no height
    est = p.copy()
    est[np.setdiff1d(np.arange(len(t)), idx)] += 5.0  # errors between footprints do not count
    est[-1, 0] += 0.3  # the last sample is no footprint either
    traj = Trajectory(t=t, p_l=est @ rz(1.0).T, q_lb=q, v_l=np.zeros_like(p))
    m = evaluate(make(t, ref), traj)
    assert m["ate_rmse_2d_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["ate_rmse_m"] is None
    assert m["final_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert "heading_rmse_deg" not in m and "bias_g_rmse_rad_s" not in m


def test_evaluate_without_reference_reports_loop_closure_only():
    t, p, q = truth()
    m = evaluate(make(t, None), Trajectory(t=t, p_l=p, q_lb=q, v_l=np.zeros_like(p)))
    assert "ate_rmse_m" not in m
    assert m["loop_closure_pct"] == pytest.approx(
        100 * np.linalg.norm(p[-1] - p[0]) / m["distance_m"]
    )


def test_evaluate_rejects_a_trajectory_of_another_length():
    t, p, q = truth()
    traj = Trajectory(t=t[:-1], p_l=p[:-1], q_lb=q[:-1], v_l=p[:-1])
    with pytest.raises(ValueError, match="samples"):
        evaluate(make(t, p), traj)


def test_bias_rmse_of_a_dropped_sensor_is_nan_without_a_warning():
    true = np.zeros((10, 2, 3))
    est = np.full((10, 2, 3), 0.1)
    est[:, 1] = np.nan  # a sensor the reader dropped: its biases are not estimated
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = bias_rmse(est, true)
    assert out[0] == pytest.approx(0.1) and math.isnan(out[1])


def test_euler_angles_agree_with_pdr_geometry_rotations():
    from pdr.metrics import euler_zyx, orientation_error

    rng = np.random.default_rng(1)
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    m = quat_to_matrix(torch.from_numpy(q)).numpy()  # the smoother's rotations (torch)
    yaw = np.arctan2(m[:, 1, 0], m[:, 0, 0])
    pitch = -np.arcsin(np.clip(m[:, 2, 0], -1, 1))
    roll = np.arctan2(m[:, 2, 1], m[:, 2, 2])
    np.testing.assert_allclose(euler_zyx(q), np.stack([roll, pitch, yaw], 1), atol=1e-12)
    q_ref = q.copy()
    q_ref[::7] = np.nan
    err = orientation_error(q, q_ref, rz(0.0))
    assert np.isnan(err[::7]).all() and np.abs(np.delete(err, np.s_[::7], 0)).max() < 1e-12


def test_a_zero_quaternion_gives_no_orientation_error_instead_of_failing():
    from pdr.metrics import orientation_error

    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    q_est = q.copy()
    q_est[1] = 0.0
    err = orientation_error(q_est, q, np.eye(3))
    assert np.isnan(err[1]).all() and np.allclose(err[[0, 2]], 0.0)
