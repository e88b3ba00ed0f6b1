import dataclasses

import numpy as np
import pytest
import torch

from pdr.data.array import load_array
from pdr.data.walk import ArrayGeometry, Walk, to_batch
from pdr.ekf import EkfConfig, ekf_trajectory, run_ekf
from pdr.ekf.filter import (
    _exp_jl,
    _inject,
    _matrix_to_quat,
    _propagate,
    _stance_model,
    _stance_prediction,
)
from pdr.geometry import matrix_to_quat, quat_to_matrix, quat_yaw, so3_exp, so3_log
from pdr.metrics import armse_2d, evaluate

G = 9.81
G_L = np.array([0.0, 0.0, -G])


def rotation(phi) -> np.ndarray:
    return quat_to_matrix(so3_exp(torch.as_tensor(phi, dtype=torch.float64))).numpy()


def log(r: np.ndarray) -> np.ndarray:
    return so3_log(matrix_to_quat(torch.from_numpy(r))).numpy()


def make_walk(t, omega_b, f_b, array=None, stance=None) -> Walk:
    """Noise-free readings of body rate/specific force (T, 3) for every sensor of the array."""
    array = array or ArrayGeometry.single()
    gyr = np.einsum("kij,tj->tki", array.r_sb, omega_b)
    acc = np.einsum("kij,tj->tki", array.r_sb, f_b)
    return Walk(t=t, gyr=gyr, acc=acc, array=array, stance=stance)


def body_matrix(walk_result, k):
    return quat_to_matrix(torch.from_numpy(walk_result.q_lb[k])).numpy()


@pytest.mark.parametrize("roll, pitch", [(-0.3, 0.2), (3.0, 0.1)])  # z up, z down
@pytest.mark.parametrize("array", ["single", "mimu22bt"])
def test_rest_stays_put_and_attitude_from_gravity_is_exact(roll, pitch, array):
    geo = load_array(array)
    r_lb = rotation([0, pitch, 0]) @ rotation([roll, 0, 0])  # yaw 0
    n = 400
    t = np.arange(n) / 200.0
    walk = make_walk(t, np.zeros((n, 3)), np.tile(r_lb.T @ -G_L, (n, 1)), geo, np.ones(n, bool))
    walk.acc[10:20, -1] = np.nan  # an unmeasured sensor sample is left out
    walk.gyr[30, 0, 1] = np.nan
    tr = ekf_trajectory(walk, walk.stance, gravity=G)
    assert np.abs(tr.p_l).max() < 1e-12
    assert np.abs(tr.v_l).max() < 1e-12
    for k in (0, n - 1):
        np.testing.assert_allclose(body_matrix(tr, k), r_lb, atol=1e-12)
    assert np.abs(tr.b_g).max() < 1e-12 and np.abs(tr.b_a).max() < 1e-12


def test_constant_rotation_about_z_integrates_heading_exactly_with_irregular_dt():
    rng = np.random.default_rng(0)
    dt = 0.005 * (1 + 0.3 * rng.uniform(-1, 1, 999))
    dt[500] = 0.08  # a gap
    t = np.concatenate([[0.0], np.cumsum(dt)])
    n, w = t.size, 1.3
    walk = make_walk(t, np.tile([0, 0, w], (n, 1)), np.tile([0, 0, G], (n, 1)))
    tr = ekf_trajectory(walk, np.zeros(n, bool), gravity=G)
    yaw = quat_yaw(torch.from_numpy(tr.q_lb)).numpy()
    err = (yaw - w * t + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() < 1e-10
    assert np.abs(tr.p_l).max() < 1e-10


def test_lever_arm_terms_of_an_off_centre_array_are_removed():
    base = load_array("mimu22bt")
    geo = ArrayGeometry("offset", base.p_b + [0.02, -0.01, 0.005], base.r_sb)
    n, w = 400, np.array([0.0, 0.0, 2.0])
    t = np.arange(n) / 200.0
    walk = make_walk(t, np.tile(w, (n, 1)), np.zeros((n, 3)), geo)
    # Each accelerometer feels gravity plus the centripetal term of its own position.
    f_i = np.array([0, 0, G]) + np.cross(w, np.cross(w, geo.p_b))  # (K, 3)
    walk.acc = np.tile(np.einsum("kij,kj->ki", geo.r_sb, f_i), (n, 1, 1))
    stance = np.zeros(n, bool)
    corrected = ekf_trajectory(walk, stance, gravity=G)
    plain = ekf_trajectory(walk, stance, gravity=G, config=EkfConfig(lever_arm=False))
    assert np.abs(corrected.p_l).max() < 1e-10
    assert np.abs(plain.p_l).max() > 1e-3


def translation_walk(r_lb: np.ndarray, strides: int = 4, stance_n: int = 80, swing_n: int = 120):
    """Strides of pure translation; truth from the filter's own discrete kinematics."""
    dt = 1 / 200.0
    j = np.arange(swing_n)
    pulse = np.sin(2 * np.pi * j / swing_n)[:, None] * [8.0, -3.0, 2.0]  # Σ = 0: v back to 0
    a = np.concatenate(
        [np.zeros((stance_n, 3))] + [np.r_[pulse, np.zeros((stance_n, 3))]] * strides
    )
    still = np.ones(stance_n, bool)
    stance = np.concatenate([still] + [np.r_[~np.ones(swing_n, bool), still]] * strides)
    p, v = np.zeros_like(a), np.zeros_like(a)
    for k in range(len(a) - 1):
        p[k + 1] = p[k] + dt * v[k] + 0.5 * dt * dt * a[k]
        v[k + 1] = v[k] + dt * a[k]
    f_b = (a - G_L) @ r_lb  # rows R_lbᵀ (a − g)
    t = np.arange(len(a)) * dt
    return make_walk(t, np.zeros_like(a), f_b, load_array("mimu22bt"), stance), p


def test_pure_translation_with_zupts_is_exact():
    r_lb = rotation([0, 0.1, 0]) @ rotation([3.0, 0, 0])
    walk, p_true = translation_walk(r_lb)
    tr = ekf_trajectory(walk, walk.stance, gravity=G)
    np.testing.assert_allclose(tr.p_l, p_true, atol=1e-9)
    assert np.abs(tr.v_l[walk.stance]).max() < 1e-12
    assert np.linalg.norm(p_true[-1]) > 1.0


def test_batch_of_unequal_walks_equals_single_runs():
    walk_a, _ = translation_walk(np.eye(3), strides=3)
    walk_b, _ = translation_walk(rotation([0.1, -0.2, 0.3]), strides=2)
    walk_b.gyr = walk_b.gyr + 0.01  # some rotation and a gyro bias to estimate
    stance = [walk_a.stance, walk_b.stance]
    batch = to_batch([walk_a, walk_b])
    st = torch.zeros(batch.t.shape, dtype=torch.bool)
    for i, s in enumerate(stance):
        st[i, : len(s)] = torch.from_numpy(s)
    res = run_ekf(batch, st, gravity=G)
    for i, w in enumerate((walk_a, walk_b)):
        one = run_ekf(to_batch([w]), torch.from_numpy(w.stance)[None], gravity=G)
        m = w.n_samples
        for name in ("p_l", "v_l", "q_lb", "b_g", "b_a", "std_p", "std_yaw", "a_l", "omega_b"):
            np.testing.assert_allclose(
                getattr(res, name)[i, :m].numpy(), getattr(one, name)[0].numpy(), atol=1e-12
            )


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 3.0, np.pi - 1e-6])
def test_exp_matches_the_quaternion_library_and_its_left_jacobian_finite_differences(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    phi = (angle * axis)[None]
    exp, j_l = _exp_jl(phi)
    np.testing.assert_allclose(exp[0], rotation(phi[0]), atol=1e-14)
    jac = np.empty((3, 3))
    for j in range(3):
        e = np.zeros((1, 3))
        e[0, j] = 1e-6
        plus, minus = _exp_jl(phi + e)[0][0], _exp_jl(phi - e)[0][0]
        jac[:, j] = (log(plus @ exp[0].T) - log(minus @ exp[0].T)) / 2e-6  # Exp(J_l ε) Exp(φ)
    np.testing.assert_allclose(j_l[0], jac, atol=1e-8)


def error_state(x0, r0, x1, r1) -> np.ndarray:
    """(x1, r1) ⊖ (x0, r0) in the filter's error state (δp, δv, δθ, δb_g, δb_a)."""
    d = x1 - x0
    return np.concatenate([d[:, 0:6], log(r1 @ r0.transpose(0, 2, 1)), d[:, 6:12]], axis=1)


def test_propagation_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(1, 12)) * np.repeat([1.0, 0.5, 0.05, 0.2], 3)
    r = rotation(rng.normal(size=3))[None]
    omega, f = rng.normal(size=(1, 3)) * 3, rng.normal(size=(1, 3)) * 5
    dt = np.array([[0.02]])
    fmat = np.eye(15)[None].copy()
    x1, r1 = _propagate(x, r, omega, f, dt, G_L, fmat)
    jac = np.empty((15, 15))
    h = 1e-6
    for j in range(15):
        e = np.zeros((1, 15))
        e[0, j] = h
        outs = []
        for s in (1, -1):
            xp, rp = _inject(x, r, s * e)
            scratch = np.eye(15)[None].copy()
            outs.append(error_state(x1, r1, *_propagate(xp, rp, omega, f, dt, G_L, scratch)))
        jac[:, j] = (outs[0] - outs[1])[0] / (2 * h)
    np.testing.assert_allclose(fmat[0], jac, atol=1e-8)


def test_stance_measurement_jacobian_matches_finite_differences():
    cfg = EkfConfig(zaru=True, zero_height=True)
    h_mat, r_meas = _stance_model(cfg)
    assert h_mat.shape == (7, 15) and r_meas.shape == (7, 7)
    rng = np.random.default_rng(2)
    x, r, omega = rng.normal(size=(1, 12)), rotation([0.3, 0.2, 0.1])[None], rng.normal(size=(1, 3))
    jac = np.empty((7, 15))
    for j in range(15):
        e = np.zeros((1, 15))
        e[0, j] = 1e-6
        plus = _stance_prediction(_inject(x, r, e)[0], omega, cfg)
        minus = _stance_prediction(_inject(x, r, -e)[0], omega, cfg)
        jac[:, j] = (plus - minus)[0] / 2e-6
    np.testing.assert_allclose(h_mat, jac, atol=1e-9)


def test_zaru_estimates_a_common_gyro_bias_in_each_sensor_frame():
    geo = load_array("mimu22bt")
    n = 1000
    b_b = np.array([0.004, -0.006, 0.003])
    walk = make_walk(np.arange(n) / 200.0, np.tile(b_b, (n, 1)), np.tile([0, 0, G], (n, 1)), geo)
    cfg = EkfConfig(zaru=True, zaru_std=0.002)
    tr = ekf_trajectory(walk, np.ones(n, bool), gravity=G, config=cfg)
    np.testing.assert_allclose(tr.b_g[-1], geo.r_sb @ b_b, atol=1e-5)
    expected = {f"std_b{s}{i}_{a}" for s in "ga" for i in range(4) for a in "xyz"}
    assert expected | {"std_px", "std_py", "std_pz", "std_yaw"} == set(tr.std)
    assert tr.std["std_bg0_x"][-1] < tr.std["std_bg0_x"][0]


@pytest.mark.parametrize(
    "change", [{"zupt_std": 0.0}, {"acc_noise": -1.0}, {"init_window": 0.0}, {"gyr_noise": np.nan}]
)
def test_config_rejects_bad_values(change):
    with pytest.raises(ValueError, match=next(iter(change))):
        EkfConfig(**change)


def test_stance_of_wrong_length_is_rejected():
    walk, _ = translation_walk(np.eye(3), strides=1)
    with pytest.raises(ValueError, match="stance"):
        ekf_trajectory(walk, walk.stance[:-1])
    with pytest.raises(ValueError, match="stance has shape"):
        run_ekf(to_batch([walk]), torch.from_numpy(walk.stance), gravity=G)


def test_stance_probabilities_are_thresholded_at_one_half():
    walk, _ = translation_walk(np.eye(3), strides=1)
    batch = to_batch([walk])
    mask = torch.from_numpy(walk.stance)[None]
    prob = torch.where(mask, 0.7, 0.2).double()
    a, b = run_ekf(batch, mask, gravity=G), run_ekf(batch, prob, gravity=G)
    assert torch.equal(a.p_l, b.p_l)


@pytest.mark.filterwarnings("ignore:.*irregular sampling")
def test_pyshoe_walk_matches_the_source_ekf_error(shared_data):
    from pdr.data import read_walk

    walk = read_walk(shared_data / "pyshoe_vicon" / "2017-11-22-11-49-03")
    tr = ekf_trajectory(walk, walk.stance)
    err = armse_2d(tr.p_l, walk.ref_p)
    # pyshoe's own EKF with per-trial optimised thresholds reached 0.027 m on this walk.
    assert err < 1.5 * walk.meta["source_best_error_m"]


def test_simulated_walk_gives_a_plausible_trajectory():
    sim = pytest.importorskip("pdr.sim")
    walk = sim.simulate_preset("rectangle", laps=1, seed=0)
    tr = ekf_trajectory(walk, walk.stance)
    m = evaluate(walk, tr)
    assert m["ate_rmse_m"] < 0.05
    assert m["heading_rmse_deg"] < 2.0
    assert m["loop_closure_pct"] < 2.0


def test_result_tensors_follow_the_batch_dtype():
    walk, _ = translation_walk(np.eye(3), strides=1)
    batch = to_batch([walk], dtype=torch.float32)
    res = run_ekf(batch, torch.from_numpy(walk.stance)[None], gravity=G)
    shapes = {f.name: getattr(res, f.name).shape for f in dataclasses.fields(res)}
    n = walk.n_samples
    assert shapes["p_l"] == (1, n, 3) and shapes["q_lb"] == (1, n, 4)
    assert shapes["std_yaw"] == (1, n) and shapes["cov_b_g"] == (1, n, 3, 3)
    assert all(getattr(res, f.name).dtype == torch.float32 for f in dataclasses.fields(res))


# ---- the online filter (EkfStream) ------------------------------------------------------------


def stream_rows(walk, stance, chunk, config=None, array=None):
    """EkfStream fed ``walk`` in chunks of ``chunk`` samples: its head rows and its final rows."""
    from pdr.ekf.filter import EkfStream

    est = EkfStream(array or walk.array, G, config)
    heads, finals = [], []
    for i in range(0, walk.n_samples, chunk):
        sl = slice(i, i + chunk)
        upd = est.push(walk.t[sl], walk.gyr[sl], walk.acc[sl], stance[sl])
        heads.append(upd.head)
        finals.append(upd.final)
    upd = est.finish()
    heads.append(upd.head)
    finals.append(upd.final)
    assert all(h is f for h, f in zip(heads, finals, strict=True))  # a filter: head == final
    return [h for h in heads if h is not None], est


def concat_rows(rows):
    cat = {
        n: np.concatenate([getattr(r, n) for r in rows])
        for n in ("t", "p_l", "q_lb", "v_l", "b_g", "b_a", "stance")
    }
    cat["std"] = {k: np.concatenate([r.std[k] for r in rows]) for k in rows[0].std}
    return cat


def assert_rows_equal(rows, traj, atol):
    for name in ("t", "p_l", "q_lb", "v_l", "b_g", "b_a"):
        np.testing.assert_allclose(rows[name], getattr(traj, name), rtol=0, atol=atol, err_msg=name)
    np.testing.assert_array_equal(rows["stance"], traj.stance)
    assert list(rows["std"]) == list(traj.std)
    for k, v in traj.std.items():
        np.testing.assert_allclose(rows["std"][k], v, rtol=0, atol=atol, err_msg=k)


@pytest.fixture(scope="module")
def moving_start_walk():
    """A simulated walk that starts in swing, off-centre array (lever arms), missed samples."""
    sim = pytest.importorskip("pdr.sim")
    walk = sim.simulate_preset("straight", duration=6.0, seed=1)
    base = walk.array
    walk.array = ArrayGeometry("offset", base.p_b + [0.02, -0.01, 0.005], base.r_sb)
    first_swing = np.flatnonzero(~walk.stance)[0]
    walk = walk.select(slice(first_swing + 25, None))
    walk.gyr[200:203, :] = np.nan  # no sensor measured: held
    walk.acc[400, 1:] = np.nan  # one sensor left: p̄ off the origin
    assert not walk.stance[0]
    return walk


@pytest.mark.parametrize("chunk", [1, 37, 10_000])
def test_stream_equals_the_batch_filter_after_its_start_whatever_the_chunking(
    moving_start_walk, chunk
):
    walk = moving_start_walk
    k0 = int(np.flatnonzero(walk.stance)[0])  # the start-up point: the first stance sample
    ref = ekf_trajectory(walk.select(slice(k0, None)), walk.stance[k0:], gravity=G)
    rows, est = stream_rows(walk, walk.stance.astype(float), chunk)
    assert_rows_equal(concat_rows(rows), ref, atol=1e-9)
    s = est.summary()
    assert s.status == "filtered" and s.details["before_start"] == k0
    assert s.details["estimated"] == walk.n_samples - k0 and s.updates == walk.stance[k0:].sum()
    if chunk == 1:  # once started, each sample's row is out when the sample is pushed
        first_moving = k0 + int(np.flatnonzero(~walk.stance[k0:])[0])
        assert [len(r.t) for r in rows[1:]] == [1] * (walk.n_samples - first_moving - 1)


def test_stream_chunking_changes_nothing_and_soft_weights_follow_run_ekf(moving_start_walk):
    walk = moving_start_walk
    weight = np.where(walk.stance, 0.9, 0.1)
    weight[np.flatnonzero(walk.stance)[3]] = 0.6  # some weights in between
    one = concat_rows(stream_rows(walk, weight, 1)[0])
    many = concat_rows(stream_rows(walk, weight, 53)[0])
    for name in ("p_l", "q_lb", "b_a"):
        np.testing.assert_array_equal(one[name], many[name])
    k0 = int(np.flatnonzero(weight > 0.5)[0])
    cut = walk.select(slice(k0, None))
    ref = ekf_trajectory(cut, weight[k0:], gravity=G, soft=True)
    assert_rows_equal(one, ref, atol=1e-9)


def test_stream_of_a_walk_all_in_stance_starts_at_its_end_and_equals_the_batch_filter():
    r_lb = rotation([0.2, -0.1, 0])
    n = 300
    t = np.arange(n) / 200.0
    walk = make_walk(t, np.zeros((n, 3)), np.tile(r_lb.T @ -G_L, (n, 1)), load_array("mimu22bt"),
                     np.ones(n, bool))  # fmt: skip
    rows, _ = stream_rows(walk, np.ones(n), 50)
    assert len(rows) == 1  # held until the end of the input: the stance phase never ended
    assert_rows_equal(concat_rows(rows), ekf_trajectory(walk, walk.stance, gravity=G), 1e-12)


def test_stream_without_stance_and_with_bad_times_is_refused():
    from pdr.ekf.filter import EkfStream
    from pdr.errors import PdrError

    walk, _ = translation_walk(np.eye(3), strides=1)
    est = EkfStream(walk.array, G)
    upd = est.push(walk.t[:50], walk.gyr[:50], walk.acc[:50], np.zeros(50))
    assert upd.head is None and upd.final is None
    with pytest.raises(PdrError, match="no stance sample in 50 samples"):
        est.finish()
    est = EkfStream(walk.array, G)
    est.push(walk.t[:5], walk.gyr[:5], walk.acc[:5], np.ones(5))
    with pytest.raises(PdrError, match="strictly increasing"):
        est.push(walk.t[4:6], walk.gyr[4:6], walk.acc[4:6], np.ones(2))


def test_ekf_trajectory_equals_run_ekf_on_a_batch(moving_start_walk):
    walk = moving_start_walk
    tr = ekf_trajectory(walk, walk.stance, gravity=G)
    res = run_ekf(to_batch([walk]), torch.from_numpy(walk.stance)[None], gravity=G)
    np.testing.assert_array_equal(tr.p_l, res.p_l[0].numpy())
    np.testing.assert_array_equal(tr.q_lb, res.q_lb[0].numpy())
    np.testing.assert_array_equal(tr.std["std_yaw"], res.std_yaw[0].numpy())
    b_g = np.einsum("kij,tj->tki", walk.array.r_sb, res.b_g[0].numpy())
    np.testing.assert_allclose(tr.b_g, b_g, rtol=0, atol=1e-15)


def test_the_numpy_filter_imports_and_runs_without_torch(tmp_path):
    import subprocess
    import sys

    walk, _ = translation_walk(np.eye(3), strides=1)
    np.savez(tmp_path / "w.npz", t=walk.t, gyr=walk.gyr, acc=walk.acc, stance=walk.stance)
    script = f"""
import sys
sys.modules["torch"] = None  # import torch raises ImportError
import numpy as np
from pdr.data.array import load_array
from pdr.data.walk import Walk
from pdr.ekf.filter import EkfStream, ekf_trajectory
d = np.load({str(tmp_path / "w.npz")!r})
walk = Walk(t=d["t"], gyr=d["gyr"], acc=d["acc"], array=load_array("mimu22bt"))
est = EkfStream(walk.array, 9.81)
rows = est.push(d["t"], d["gyr"], d["acc"], d["stance"].astype(float)).head
ref = ekf_trajectory(walk, d["stance"], gravity=9.81)
assert np.array_equal(rows.p_l, ref.p_l), "stream != batch"
print("ok", [m for m in sys.modules if m.split(".")[0] == "torch" and sys.modules[m]])
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["ok", "[]"]


def test_numpy_matrix_to_quat_is_the_torch_one_in_every_branch():
    # random rotations, and near-half turns about x, y, z (Shepperd's other three branches)
    rng = np.random.default_rng(4)
    phi = rng.normal(size=(200, 3))
    for axis in range(3):
        half = np.zeros((20, 3))
        half[:, axis] = np.pi - rng.uniform(0, 0.1, 20)
        half += rng.normal(scale=0.05, size=(20, 3))
        phi = np.concatenate((phi, half))
    r = quat_to_matrix(so3_exp(torch.from_numpy(phi))).numpy()
    q_np, q_torch = _matrix_to_quat(r), matrix_to_quat(torch.from_numpy(r)).numpy()
    np.testing.assert_allclose(q_np, q_torch, atol=1e-12)
    assert (q_np[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q_np, axis=-1), 1.0, atol=1e-12)
