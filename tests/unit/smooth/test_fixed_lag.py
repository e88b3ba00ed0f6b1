"""The fixed-lag smoother (pdr.smooth.fixed_lag): prior, marginalization, windows, interface."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pdr.data.trajectory import concatenate
from pdr.data.walk import to_batch
from pdr.errors import PdrError
from pdr.sim import simulate_preset
from pdr.sim.presets import preset_config
from pdr.sim.simulate import simulate_walk
from pdr.smooth.api import align_gauge, initial_state, smooth_batch
from pdr.smooth.config import OnlineOptions, SmootherConfig
from pdr.smooth.fixed_lag import (
    FixedLagSmoother,
    _nodes,
    marginal_prior,
    window_problem,
)
from pdr.smooth.problem import NodePrior, build_problem
from pdr.smooth.solver import levenberg_marquardt
from pdr.smooth.state import SmootherState


def _config(**online) -> SmootherConfig:
    return dataclasses.replace(SmootherConfig(), online=OnlineOptions(**online))


def _stream(walk, cfg, chunk=25, stop=None):
    """Push ``walk`` (up to sample ``stop``) in chunks; (head rows, final rows, smoother)."""
    fl = FixedLagSmoother(walk.array, walk.gravity(), cfg)
    heads, finals = [], []
    n = walk.n_samples if stop is None else stop
    for i in range(0, n, chunk):
        sl = slice(i, min(i + chunk, n))
        u = fl.push(walk.t[sl], walk.gyr[sl], walk.acc[sl], walk.stance[sl])
        heads += [u.head] if u.head is not None else []
        finals += [u.final] if u.final is not None else []
    if stop is None:
        u = fl.finish()
        heads += [u.head] if u.head is not None else []
        finals += [u.final] if u.final is not None else []
    return (concatenate(heads) if heads else None), (concatenate(finals) if finals else None), fl


@pytest.fixture(scope="module")
def walk():
    return simulate_preset("random", seed=3, duration=6.0)


def _random_state(n_sensors: int, nodes: int, seed: int) -> SmootherState:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    q = r(1, nodes, 4)
    return SmootherState(
        p_l=r(1, nodes, 3), v_l=r(1, nodes, 3), a_l=r(1, nodes, 3), q_lb=q / q.norm(dim=-1,
        keepdim=True), omega_b=r(1, nodes, 3), alpha_b=r(1, nodes, 3),
        b_g=r(1, nodes, n_sensors, 3), b_a=r(1, nodes, n_sensors, 3),
    )  # fmt: skip


def test_node_prior_jacobian_matches_central_differences():
    k = 2
    mean, state = _random_state(k, 1, 0), _random_state(k, 3, 1)
    n = mean.dim
    g = torch.Generator().manual_seed(2)
    r = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=torch.float64))[1]
    prior = NodePrior(mean, r, torch.randn(n, generator=g, dtype=torch.float64))
    _, jac = prior.residual(state)
    eps = 1e-6
    cols = []
    for j in range(n):
        step = torch.zeros(1, 3, n, dtype=torch.float64)
        step[0, 0, j] = eps
        plus = prior.residual(state.retract(step))[0]
        minus = prior.residual(state.retract(-step))[0]
        cols.append((plus - minus) / (2 * eps))
    numeric = torch.stack(cols, -1)
    assert torch.allclose(jac, numeric, atol=1e-7, rtol=1e-6)


def test_marginalizing_at_the_optimum_keeps_the_optimum_of_the_rest(walk):
    """The Schur-complement prior carries exactly what the removed nodes knew (at x*)."""
    cfg = SmootherConfig()
    batch = to_batch([walk], dtype=torch.float64)
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    out = smooth_batch(batch, batch.stance, cfg, gravity=gravity)
    x_star = out.state
    x0 = initial_state(batch, batch.stance > 0.5, gravity)
    q_ref = align_gauge(x0).q_lb[:, 0]
    cut = walk.n_samples // 2
    head = to_batch([walk.select(slice(0, cut + 1))], dtype=torch.float64)
    prior = marginal_prior(build_problem(head, head.stance, gravity, q_ref, cfg),
                           _nodes(x_star, slice(0, cut + 1)))  # fmt: skip
    rest = to_batch([walk.select(slice(cut, None))], dtype=torch.float64)
    problem = window_problem(rest, gravity, q_ref, cfg, prior)
    target = _nodes(x_star, slice(cut, None))
    start = dataclasses.replace(target, p_l=target.p_l + 0.05, v_l=target.v_l - 0.02)
    res = levenberg_marquardt(problem, start, cfg.solver)
    assert (target.p_l - res.state.p_l).abs().max() < 1e-6  # m
    assert (target.b_g - res.state.b_g).abs().max() < 1e-8  # rad/s


def test_a_window_over_the_whole_walk_gives_the_batch_estimate(walk):
    cfg = _config(lag=1e6, lag_unit="seconds", max_lag_s=1e6, max_iterations=2)
    head, final, fl = _stream(walk, cfg)
    assert fl.summary().updates > 3 and fl.summary().status == "converged"
    assert np.array_equal(final.t, walk.t) and np.array_equal(head.t, walk.t)
    batch = to_batch([walk], dtype=torch.float64)
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    x0 = initial_state(batch, batch.stance > 0.5, gravity)
    x0.q_lb[:, 0] = fl.q_ref  # the same roll/pitch reference of the orientation prior
    ref = smooth_batch(batch, batch.stance, cfg, gravity=gravity, initial=x0)
    assert np.abs(final.p_l - ref.state.p_l[0].numpy()).max() < 1e-5  # m
    assert np.abs(final.b_a - ref.state.b_a[0].numpy()).max() < 1e-5  # m/s²
    assert np.allclose(final.std["std_px"], ref.std.p_l[0, :, 0].numpy(), rtol=1e-3, atol=1e-7)


def test_chunking_changes_nothing_and_head_estimates_are_causal(walk):
    cfg = _config(lag=1.0)
    head_1, final_1, _ = _stream(walk, cfg, chunk=7)
    head_all, final_all, _ = _stream(walk, cfg, chunk=walk.n_samples)
    assert np.allclose(final_1.p_l, final_all.p_l, atol=1e-12, rtol=0)
    assert np.allclose(head_1.p_l, head_all.p_l, atol=1e-12, rtol=0)
    # Samples out before sample `stop` came in have the same estimates without the rest.
    stop = int(0.6 * walk.n_samples)
    head_cut, final_cut, _ = _stream(walk, cfg, chunk=7, stop=stop)
    m, f = len(head_cut.t), len(final_cut.t)
    assert 0 < f < m < stop
    assert np.array_equal(head_cut.p_l, head_1.p_l[:m])
    assert np.array_equal(final_cut.p_l, final_1.p_l[:f])


def test_final_estimates_keep_the_batch_accuracy_at_a_lag_of_two_strides(walk):
    from pdr.metrics import evaluate
    from pdr.smooth.api import smooth

    batch_ate = evaluate(walk, smooth([walk])[0].trajectory)["ate_rmse_m"]
    head, final, fl = _stream(walk, _config(lag=2.0))
    assert fl.summary().status == "converged" and fl.summary().updates >= 4
    final_ate = evaluate(walk, final)["ate_rmse_m"]
    assert final_ate <= 1.25 * batch_ate
    assert evaluate(walk, head)["ate_rmse_m"] <= 2.0 * batch_ate


def test_a_long_standstill_keeps_the_window_bounded_and_the_system_determined():
    sim = dataclasses.replace(preset_config("straight", duration=3.0), still_end=25.0)
    walk = simulate_walk(sim, simulate_preset("straight", duration=1.0).array, seed=0)
    cfg = _config(lag=2.0, max_lag_s=3.0)
    fl = FixedLagSmoother(walk.array, walk.gravity(), cfg)
    largest = 0
    finals = []
    for i in range(0, walk.n_samples, 50):
        sl = slice(i, i + 50)
        u = fl.push(walk.t[sl], walk.gyr[sl], walk.acc[sl], walk.stance[sl])
        largest = max(largest, fl._n_window)
        finals += [u.final] if u.final is not None else []
    finals.append(fl.finish().final)
    rate = walk.rate
    assert largest <= (3.0 + 2 * cfg.online.max_interval_s) * rate
    assert fl.summary().status == "converged"
    last = finals[-1]
    assert np.isfinite(last.std["std_px"]).all() and np.isfinite(last.std["std_bg0_x"]).all()
    assert last.std["std_yaw"].max() < 0.1  # rad: the heading prior is carried along


def test_refusals(walk):
    with pytest.raises(PdrError, match="not causal"):
        FixedLagSmoother(walk.array, 9.81, dataclasses.replace(SmootherConfig(),
                                                               time_stamps="regular"))  # fmt: skip
    fl = FixedLagSmoother(walk.array, 9.81)
    fl.push(walk.t[:10], walk.gyr[:10], walk.acc[:10], walk.stance[:10])
    with pytest.raises(PdrError, match="strictly increasing"):
        fl.push(walk.t[5:8], walk.gyr[5:8], walk.acc[5:8], walk.stance[5:8])
    swing = FixedLagSmoother(walk.array, 9.81)
    swing.push(walk.t[:10], walk.gyr[:10], walk.acc[:10], np.zeros(10))
    with pytest.raises(PdrError, match="no stance run"):
        swing.finish()
    with pytest.raises(ValueError, match="lag must be >= 0"):
        OnlineOptions(lag=-1.0)


def _position_nees(walk, traj) -> float:
    """Mean over samples of Σ_axes (error / std)² of the position, truth in the estimate's gauge."""
    from pdr.geometry.quaternion import quat_yaw

    yaw = -float(quat_yaw(torch.as_tensor(walk.ref_q[0])))
    c, s = np.cos(yaw), np.sin(yaw)
    ref = (walk.ref_p - walk.ref_p[0]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    std = np.stack([traj.std[f"std_p{a}"] for a in "xyz"], -1)
    return float(np.mean((((traj.p_l - ref) / std) ** 2).sum(-1)))


@pytest.mark.parametrize("seed", [0, 1])
def test_online_standard_deviations_are_consistent_with_the_errors(seed):
    """NEES of the positions (3 dof): the marginalization does not make the window overconfident.

    The batch smoother's own NEES is 5.2-5.8 on these walks (the default config's noise model
    against the simulator's sensors); the fixed-lag final estimates must not be more confident
    than that (they hold less information), and the NEES stays within 3x its 3 dof.
    """
    from pdr.smooth.api import smooth

    walk = simulate_preset("random", seed=seed, duration=10.0)
    batch = _position_nees(walk, smooth([walk])[0].trajectory)
    head, final, _ = _stream(walk, _config(lag=2.0), chunk=50)
    nees_final, nees_head = _position_nees(walk, final), _position_nees(walk, head)
    assert 1.0 < nees_final <= 1.05 * batch
    assert nees_head <= 1.05 * nees_final and nees_final < 9.0


def test_not_measured_samples_are_left_out_as_in_the_batch_smoother(walk):
    """NaN readings (a sensor for 0.3 s, every sensor for 50 ms) carry no weight online either."""
    from pdr.metrics import evaluate
    from pdr.smooth.api import smooth

    gyr, acc = walk.gyr.copy(), walk.acc.copy()
    k0 = int(2.0 * walk.rate)
    gyr[k0 : k0 + 60, 1] = np.nan
    acc[k0 + 100 : k0 + 110] = np.nan
    holed = dataclasses.replace(walk, gyr=gyr, acc=acc)
    batch_ate = evaluate(holed, smooth([holed])[0].trajectory)["ate_rmse_m"]
    _, final, fl = _stream(holed, _config(lag=2.0))
    assert fl.summary().status == "converged" and np.isfinite(final.p_l).all()
    assert evaluate(holed, final)["ate_rmse_m"] <= 1.25 * batch_ate


@pytest.mark.parametrize(("lag", "unit"), [(0.0, "strides"), (0.5, "strides"), (1.0, "strides"),
                                           (0.7, "seconds")])  # fmt: skip
def test_the_window_tail_is_cut_at_a_resting_sample(walk, lag, unit):
    fl = FixedLagSmoother(walk.array, 9.81, _config(lag=lag, lag_unit=unit))
    n = int(4.0 * walk.rate)
    fl._t, fl._stance, fl._n_window = walk.t[:n], walk.stance[:n].astype(float), n
    cut = fl._cut()
    assert 0 < cut < n and walk.stance[cut]
    if unit == "seconds":  # at or before the lag's time, at the latest such stance sample
        assert walk.t[cut] <= walk.t[n - 1] - lag + 1e-9
        assert not walk.stance[cut + 1 : np.searchsorted(walk.t, walk.t[n - 1] - lag)].any()


def test_a_long_missed_stance_does_not_turn_the_next_zero_velocity_into_outliers(shared_data):
    """koroglu exp35 (real, 30 s): the learned detector misses the stance for 4.8 s and 3.1 s, and
    the real-walk config has a Cauchy loss on the stance. The new samples' start is de-drifted
    at the next stance as the batch start is, so the ZUPTs there are not overruled (before: the
    velocity drifted to 100 m/s, the footprints 400 m off; the batch smoother: 3.4 m)."""
    from pdr.bench.datasets import load_walks, walk_stances
    from pdr.config import load_config
    from pdr.metrics import evaluate
    from pdr.resources import config_path

    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu-detected.yaml"))
    (walk,) = load_walks("koroglu", ["exp35"], shared_data)
    (mask,), _ = walk_stances([walk], "learned", cfg.stance.learned_threshold)
    walk = dataclasses.replace(walk, stance=mask)
    _, final, fl = _stream(walk, cfg, chunk=20)
    assert fl.summary().status == "converged"
    assert np.linalg.norm(final.v_l, axis=-1).max() < 30.0  # m/s (10.4 in the 4.8 s gap)
    assert evaluate(walk, final)["ate_rmse_2d_m"] < 6.0  # m, at the footprints


def test_a_silent_sensor_has_no_biases_and_a_gap_is_named(walk):
    from pdr.data.validate import WalkFormatWarning

    gyr, acc = walk.gyr.copy(), walk.acc.copy()
    gyr[:, 2], acc[:, 2] = np.nan, np.nan  # sensor 2 never measures
    keep = (walk.t < 3.0) | (walk.t > 3.3)  # 0.3 s without samples, in a swing or not
    silent = dataclasses.replace(walk, gyr=gyr, acc=acc).select(keep)
    with pytest.warns(WalkFormatWarning, match="gap"):
        _, final, fl = _stream(silent, _config(lag=1.0))
    assert np.isnan(final.b_g[:, 2]).all() and np.isnan(final.std["std_ba2_x"]).all()
    assert np.isfinite(final.b_g[:, [0, 1, 3]]).all()
    assert fl.summary().details["unobserved_gaps"]
