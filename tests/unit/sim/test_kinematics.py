import numpy as np
import pytest
import torch

from pdr.geometry.quaternion import matrix_to_quat, quat_conj, quat_mul, so3_log
from pdr.sim import evaluate, plan_walk
from pdr.sim.kinematics import euler_rates

PRESETS = ["rectangle", "figure8", "random", "stairs"]


def _body_rate_fd(r: np.ndarray, h: float) -> np.ndarray:
    """ω_B at the middle samples from attitudes 2h apart: log(q(t-h)* q(t+h)) / 2h."""
    q = matrix_to_quat(torch.from_numpy(r))
    return (so3_log(quat_mul(quat_conj(q[:-2]), q[2:])) / (2 * h)).numpy()


def _fd_errors(plan, h):
    """Largest FD-minus-analytic errors of v, a, ω, α (α twice), relative to each peak."""
    t = np.arange(0.0, min(plan.duration, 6.0), h)
    kin = evaluate(plan, t)
    p, w = kin.p_l, kin.omega_b
    w_fd = _body_rate_fd(kin.r_lb, h)
    pairs = [
        (kin.v_l[1:-1], (p[2:] - p[:-2]) / (2 * h)),
        (kin.a_l[1:-1], (p[2:] - 2 * p[1:-1] + p[:-2]) / h**2),
        (w[1:-1], w_fd),
        (kin.alpha_b[1:-1], (w[2:] - w[:-2]) / (2 * h)),
        (kin.alpha_b[2:-2], (w_fd[2:] - w_fd[:-2]) / (2 * h)),  # from the attitude alone
    ]
    return np.array([np.abs(x - y).max() / np.abs(x).max() for x, y in pairs])


@pytest.mark.parametrize("kind", PRESETS)
def test_derivatives_match_finite_differences(kind, exact_config):
    plan = plan_walk(exact_config(kind, speed="fast"), seed=3)
    e1, e2 = _fd_errors(plan, 1e-4), _fd_errors(plan, 5e-5)
    # v and ω: central differences converge at O(h²). a and α: O(h), limited by the jumps of
    # the jerk where a quintic window starts or ends (the motion is C², not C³).
    assert np.all(e1[[0, 2]] < 5e-5) and np.all(e2[[0, 2]] < 0.3 * e1[[0, 2]])
    assert np.all(e1[[1, 3, 4]] < 1e-2) and np.all(e2[[1, 3, 4]] < 0.6 * e1[[1, 3, 4]])


def test_euler_rates_random_angles():
    rng = np.random.default_rng(0)
    e, ed, edd = rng.uniform(-1.2, 1.2, (3, 50, 3))
    h = 1e-5
    angles = lambda s: e + ed * s + 0.5 * edd * s**2  # noqa: E731
    r0, w0, a0 = euler_rates(e, ed, edd)
    rp, wp, _ = euler_rates(angles(h), ed + edd * h, edd)
    rm, wm, _ = euler_rates(angles(-h), ed - edd * h, edd)
    w_fd = _body_rate_fd(
        np.concatenate([rm[:, None], r0[:, None], rp[:, None]], 1).reshape(-1, 3, 3), h
    ).reshape(-1, 3)[::3]
    assert np.abs(w0 - w_fd).max() < 1e-8
    assert np.abs(a0 - (wp - wm) / (2 * h)).max() < 1e-6
    assert np.abs(np.swapaxes(r0, 1, 2) @ r0 - np.eye(3)).max() < 1e-14


def test_stance_is_exactly_still(exact_config):
    plan = plan_walk(exact_config("rectangle", laps=2), seed=5)
    t = np.arange(0.0, plan.duration, 1e-3)
    kin = evaluate(plan, t)
    st = kin.stance
    for arr in (kin.v_l, kin.a_l, kin.omega_b, kin.alpha_b):
        assert np.all(arr[st] == 0.0)
    runs = np.split(np.arange(len(t)), np.flatnonzero(np.diff(st.astype(int))) + 1)
    runs = [r for r in runs if st[r[0]]]
    assert len(runs) == plan.footprints.n_strides + 1
    for r, heel in zip(runs, plan.footprints.heel_l, strict=True):
        assert np.all(kin.p_l[r] == kin.p_l[r[0]]) and np.all(kin.r_lb[r] == kin.r_lb[r[0]])
        np.testing.assert_allclose(kin.p_l[r[0]], heel, atol=1e-12)
    assert np.all(np.abs(kin.v_l[~st]).max(axis=1) + np.abs(kin.omega_b[~st]).max(axis=1) > 0)


def test_acceleration_continuous_and_zero_at_stance_boundaries(exact_config):
    plan = plan_walk(exact_config("figure8", speed="run"), seed=2)
    start, end = plan.swing_start, plan.swing_start + plan.swing_time
    at = evaluate(plan, np.concatenate((start, end)))
    for x in (at.a_l, at.alpha_b, at.v_l, at.omega_b):  # (end = start + T to round-off)
        assert np.abs(x).max() < 1e-8
    norms = []
    for eps in (1e-6, 1e-5):  # just inside every swing
        kin = evaluate(plan, np.concatenate((start + eps, end - eps)))
        norms.append(
            [np.linalg.norm(x, axis=1) for x in (kin.a_l, kin.alpha_b, kin.v_l, kin.omega_b)]
        )
    # a and α vanish linearly at the stance boundaries (finite jerk), v and ω quadratically;
    # (the heel is fixed in the roll onto the flat foot: a = v = 0 there).
    for i, order in enumerate((1, 1, 2, 2)):
        small, big = norms[0][i], norms[1][i]
        moving = small > 0
        assert moving.sum() >= len(start)
        np.testing.assert_allclose(big[moving] / small[moving], 10.0**order, rtol=0.02)
        assert np.all(big[~moving] == 0.0)


@pytest.mark.parametrize("speed", ["slow", "normal", "fast", "run"])
def test_foot_stays_above_the_floor(speed, exact_config):
    plan = plan_walk(exact_config("straight", speed=speed, length=15.0), seed=4)
    kin = evaluate(plan, np.arange(0.0, plan.duration, 2e-3))
    toe = kin.p_l + plan.gait.foot_length * kin.r_lb[:, :, 0]
    assert kin.p_l[:, 2].min() > -1e-12 and toe[:, 2].min() > -1e-12
    assert np.all(np.isclose(toe[kin.stance, 2], 0.0, atol=1e-12))


def test_foot_clears_the_stairs(exact_config):
    cfg = exact_config("stairs", laps=1)
    plan = plan_walk(cfg, seed=0)
    heel = plan.footprints.heel_l
    first = np.flatnonzero(np.diff(heel[:, 2]) > 0)[0] + 1  # first footprint on the stairs
    riser = heel[first, 0] - cfg.path.tread - 0.04  # the heel lands 4 cm behind step 2's riser
    kin = evaluate(plan, np.arange(0.0, plan.duration, 1e-3))
    for f in np.linspace(0.0, 1.0, 6):  # points along the sole from heel to toe
        x, _, z = (kin.p_l + f * plan.gait.foot_length * kin.r_lb[:, :, 0]).T
        step = np.clip(np.floor((x - riser) / cfg.path.tread) + 1, 0, cfg.path.steps)
        assert np.min(z - step * cfg.path.rise) > -1e-9
