"""The smoother on walks generated with its own discrete model (noise off)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pdr.data.walk import to_batch
from pdr.smooth.api import smooth, smooth_batch
from pdr.smooth.blocktri import SubBlocks
from pdr.smooth.config import (
    DynamicsNoise,
    Prior,
    Robust,
    SmootherConfig,
    SolverOptions,
    StanceModel,
)
from pdr.smooth.problem import Linearization, build_problem
from pdr.smooth.solver import NielsenDamping, Status, levenberg_marquardt
from pdr.smooth.state import SmootherState
from pdr.smooth.uncertainty import marginals, system_factor

DT = torch.float64
G = 9.81

# Noise off: the a/α increments (the only non-zero process noise of the truth) cost nothing,
# the bias priors do not pull, the first tilt is left to the data.
EXACT = SmootherConfig(
    dynamics=DynamicsNoise(density_a=1e8, density_alpha=1e8),
    prior=Prior(sigma_tilt=10.0, sigma_bias_gyr=1e3, sigma_bias_acc=1e3),
    solver=SolverOptions(max_iterations=25),
)


def _perturbed(state: SmootherState, seed: int, scale: float = 1e-2) -> SmootherState:
    gen = torch.Generator().manual_seed(seed)
    b, n = state.p_l.shape[:2]
    delta = scale * torch.randn(b, n, state.dim, generator=gen, dtype=DT)
    delta[:, 0, 9:12] = 0.0  # the first roll/pitch is the prior's reference
    return state.retract(delta)


def _pad(states: list[SmootherState], n: int) -> SmootherState:
    def pad(x):
        return torch.cat([x, x[:, -1:].expand(1, n - x.shape[1], *x.shape[2:])], dim=1)

    names = [f.name for f in dataclasses.fields(SmootherState)]
    return SmootherState(**{k: torch.cat([pad(getattr(s, k)) for s in states]) for k in names})


def _solve(walks, initial, config=EXACT):
    batch = to_batch(walks)
    gravity = torch.full((len(walks),), G, dtype=DT)
    return smooth_batch(batch, batch.stance, config, gravity=gravity, initial=initial)


def test_noise_free_walk_is_recovered(truth, array):
    walk, state = truth(array, n_steps=2, stance_len=20, swing_len=40, drop=(45, 46, 80))
    out = _solve([walk], _perturbed(state, 0))
    assert out.status == [Status.CONVERGED]
    assert (out.state.p_l - state.p_l).abs().max() < 1e-6
    assert (out.state.b_g - state.b_g).abs().max() < 1e-6
    assert (out.state.b_a - state.b_a).abs().max() < 1e-5
    assert out.cost_history[0][-1] < 1e-6 * out.cost_history[0][0]


def test_batch_equals_one_at_a_time(truth, array):
    w1, s1 = truth(array, n_steps=1, stance_len=20, swing_len=40, seed=1)
    w2, s2 = truth(array, n_steps=2, stance_len=20, swing_len=30, seed=2)
    x1, x2 = _perturbed(s1, 1), _perturbed(s2, 2)
    n = max(w1.n_samples, w2.n_samples)
    both = _solve([w1, w2], _pad([x1, x2], n))
    for i, (w, x) in enumerate([(w1, x1), (w2, x2)]):
        one = _solve([w], x)
        m = w.n_samples
        assert both.status[i] == one.status[0] == Status.CONVERGED
        for name in ("p_l", "q_lb", "b_g", "b_a", "alpha_b"):
            a, b = getattr(both.state, name)[i, :m], getattr(one.state, name)[0]
            assert torch.allclose(a, b, rtol=0, atol=1e-9), name
        assert torch.allclose(both.std.p_l[i, :m], one.std.p_l[0], rtol=1e-7, atol=0)


def test_nan_measurements_drop_out(truth, array):
    walk, state = truth(array, n_steps=1, stance_len=20, swing_len=40, seed=3)
    rng = np.random.default_rng(0)
    gone = np.zeros(walk.gyr.shape, dtype=bool)
    gone[rng.random(walk.gyr.shape) < 0.05] = True
    if array.n_sensors > 1:
        gone[30:60, -1] = True  # the last sensor misses a stretch
    nan_walk = dataclasses.replace(
        walk, gyr=np.where(gone, np.nan, walk.gyr), acc=np.where(gone, np.nan, walk.acc)
    )
    x0 = _perturbed(state, 3)
    # K = 1: a lone missing gyro sample leaves ω free where jerk costs nothing: keep it finite
    cfg = EXACT if array.n_sensors > 1 else dataclasses.replace(EXACT, dynamics=DynamicsNoise())
    out = _solve([nan_walk], x0, cfg)
    # Reference: finite garbage in those rows, the rows removed by hand (weight 0).
    junk = dataclasses.replace(
        walk, gyr=np.where(gone, 1e3, walk.gyr), acc=np.where(gone, -1e3, walk.acc)
    )
    batch = to_batch([junk])
    problem = build_problem(batch, batch.stance, torch.tensor([G], dtype=DT), x0.q_lb[:, 0], cfg)
    keep = torch.as_tensor(~gone, dtype=DT).reshape(-1, 3)
    problem.factors = [
        dataclasses.replace(f, weight=f.weight * keep)
        if f.name in ("gyroscope", "accelerometer")
        else f
        for f in problem.factors
    ]
    ref = levenberg_marquardt(problem, x0, cfg.solver)
    assert out.status == [Status.CONVERGED] and torch.isfinite(out.state.p_l).all()
    assert torch.allclose(out.state.p_l, ref.state.p_l, rtol=0, atol=1e-9)
    assert torch.allclose(out.state.b_a, ref.state.b_a, rtol=0, atol=1e-9)
    if array.n_sensors > 1:  # the other sensors carry the estimate through the gap
        assert (out.state.p_l - state.p_l).abs().max() < 1e-6


def test_soft_stance_scales_pseudo_measurements(truth):
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=5, swing_len=5)
    batch = to_batch([walk])
    moving = dataclasses.replace(state, v_l=state.v_l + 1.0)
    costs = []
    for p in (1.0, 0.25):
        stance = batch.stance * p
        problem = build_problem(
            batch, stance, torch.tensor([G], dtype=DT), state.q_lb[:, 0], SmootherConfig()
        )
        zv = [f for f in problem.factors if f.name == "zero_velocity"]
        costs.append(
            sum(
                0.5 * float(((f.fn(*problem._values(f, moving)) * f.weight) ** 2).sum()) for f in zv
            )
        )
    assert costs[1] == pytest.approx(0.25 * costs[0], rel=1e-12)


def test_zero_angular_rate_switch(truth):
    # stance.angular_rate false drops eq 10 altogether; the cost then ignores a spinning stance
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=5, swing_len=5)
    batch = to_batch([walk])
    spinning = dataclasses.replace(state, omega_b=state.omega_b + 1.0)
    costs = {}
    for on in (True, False):
        cfg = SmootherConfig(stance=StanceModel(angular_rate=on))
        problem = build_problem(
            batch, batch.stance, torch.tensor([G], dtype=DT), state.q_lb[:, 0], cfg
        )
        names = [f.name for f in problem.factors]
        assert ("zero_angular_rate" in names) == on
        costs[on] = float(problem.cost(spinning)[0] - problem.cost(state)[0])
    assert costs[True] > costs[False] > 0


def test_linear_solver_and_threads_do_not_change_the_result(truth):
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=20, swing_len=30, seed=6)
    x0 = _perturbed(state, 6)
    before = torch.get_num_threads()
    outs = {}
    for method, threads in (("cr", 1), ("seq", 0)):
        solver = SolverOptions(linear_solver=method, num_threads=threads)
        outs[method] = _solve([walk], x0, SmootherConfig(solver=solver))
        assert torch.get_num_threads() == before
    cr, seq = outs["cr"], outs["seq"]
    assert cr.status == seq.status == [Status.CONVERGED]  # (not the iteration counts: round-off)
    for name in ("p_l", "q_lb", "b_g", "b_a"):
        a, b = getattr(cr.state, name), getattr(seq.state, name)
        assert torch.allclose(a, b, rtol=0, atol=1e-9), name
    # two elimination orders of an H with a condition number of ~1e9: measured 4e-9 (p), 1e-8
    # (b_a) relative; the bound of test_batch_equals_one_at_a_time
    for name in ("p_l", "yaw", "b_g", "b_a"):
        a, b = getattr(cr.std, name), getattr(seq.std, name)
        assert torch.allclose(a, b, rtol=1e-7, atol=0), name


def test_rejected_step_rebuilds_the_factored_system(truth):
    # "seq" factors H in place; after an iteration without an accepted step (here a non-finite
    # trial cost, forced once) H is rebuilt at the same state: same path as "cr".
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=20, swing_len=30, seed=7)
    batch = to_batch([walk])
    x0 = _perturbed(state, 7)
    runs = {}
    for method in ("cr", "seq"):
        problem = build_problem(
            batch, batch.stance, torch.tensor([G], dtype=DT), x0.q_lb[:, 0], EXACT
        )
        cost, calls = problem.cost, []

        def spoiled(trial, cost=cost, calls=calls):
            calls.append(1)
            return torch.full_like(cost(trial), float("inf")) if len(calls) == 2 else cost(trial)

        problem.cost = spoiled
        accepted = []
        options = dataclasses.replace(EXACT.solver, linear_solver=method)
        res = levenberg_marquardt(
            problem, x0, options, lambda i, a=accepted: a.append(bool(i.accepted))
        )
        assert accepted[:3] == [True, False, True] and res.status == [Status.CONVERGED]
        # converged with a tiny damping: the last factor is kept for the marginals, and they
        # equal those of the system rebuilt at the returned state
        assert res.linearization is None and res.last_factor is not None
        kept = marginals(res.last_factor, res.state)
        fresh = marginals(system_factor(problem.linearize(res.state), method), res.state)
        for name in ("p_l", "yaw", "b_g", "b_a"):
            a, b = getattr(kept, name), getattr(fresh, name)
            assert torch.allclose(a, b, rtol=1e-6, atol=0), name
        runs[method] = res
    for name in ("p_l", "q_lb", "b_a"):  # (not the iteration counts: round-off)
        a, b = getattr(runs["cr"].state, name), getattr(runs["seq"].state, name)
        assert torch.allclose(a, b, rtol=0, atol=1e-9), name


def test_robust_loss_down_weights_an_outlier(truth, array):
    walk, state = truth(array, n_steps=1, stance_len=20, swing_len=40, seed=4)
    bad = walk.acc.copy()
    bad[10, 0] += 30.0  # one wild accelerometer sample of sensor 0 during stance
    bad_walk = dataclasses.replace(walk, acc=bad)
    x0 = _perturbed(state, 4)
    errors = {}
    for loss in ("none", "huber", "cauchy"):
        out = _solve([bad_walk], x0, SmootherConfig(robust=Robust(loss=loss, scale=3.0)))
        assert out.status[0] != Status.FAILED
        errors[loss] = float((out.state.p_l - state.p_l).abs().max())
    # Cauchy's influence redescends: the outlier is all but ignored. Huber's is bounded at c σ;
    # with one sensor nothing contradicts the outlier but the (cheap) jerk, with four the
    # other sensors do.
    assert errors["cauchy"] < 0.05 * errors["none"], errors
    assert errors["huber"] < (0.05 if array.n_sensors > 1 else 0.7) * errors["none"], errors


def test_robust_stance_down_weights_a_false_stance(truth):
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=2, stance_len=20, swing_len=40, seed=6)
    wrong = walk.stance.copy()
    wrong[30:40] = True  # the middle of the first swing called stance: the foot moves there
    speed = float(state.v_l[0, 30:40].norm(dim=-1).min())
    assert speed > 0.05, speed
    bad_walk = dataclasses.replace(walk, stance=wrong)
    x0 = _perturbed(state, 6)
    errors, counts = {}, {}
    for target in ("sensors", "stance"):
        config = SmootherConfig(robust=Robust(loss="cauchy", scale=3.0, apply_to=target))
        out = _solve([bad_walk], x0, config)
        assert out.status[0] != Status.FAILED
        errors[target] = float((out.state.p_l - state.p_l).abs().max())
        counts[target] = {name: c[0].tolist() for name, c in out.robust.items()}
    # the zero-velocity residuals of the moving samples are many sigmas: Cauchy on the stance
    # pseudo-measurements all but drops them, Cauchy on the sensors cannot
    assert errors["stance"] < 0.05 * errors["sensors"], errors
    # and the report counts exactly those 10 samples as overruled (weight < 0.1)
    assert counts["stance"]["zero_velocity"] == [int(wrong.sum()), 10, 10], counts
    assert set(counts["sensors"]) == {"gyroscope", "accelerometer"}, counts
    assert counts["sensors"]["gyroscope"][0] == walk.n_samples, counts


def test_regular_time_stamps_undo_stamp_jitter(truth):
    from pdr.data.resample import regular_times
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=2, stance_len=20, swing_len=40, seed=7)
    jitter = np.random.default_rng(7).uniform(-2e-3, 2e-3, walk.n_samples)  # periods 10 ms
    stamped = dataclasses.replace(walk, t=walk.t + jitter)
    x0 = _perturbed(state, 7)
    errors = {}
    for name, w in (("actual", stamped), ("regular", dataclasses.replace(
            stamped, t=regular_times(stamped.t)))):  # fmt: skip
        out = _solve([w], x0)
        assert out.status == [Status.CONVERGED]
        errors[name] = float((out.state.p_l - state.p_l).abs().max())
    # the stamps' jitter is a model error with actual periods; the fitted clock removes it up
    # to its own fit error (period and offset from 140 jittered stamps)
    assert errors["regular"] < 0.02 * errors["actual"], errors
    assert errors["regular"] < 1e-4, errors
    # smooth(): the option regularizes the periods, the results keep the walk's stamps
    cfg = dataclasses.replace(EXACT, time_stamps="regular")
    (res,) = smooth([stamped], config=cfg)
    (ref,) = smooth([dataclasses.replace(stamped, t=regular_times(stamped.t))], config=EXACT)
    assert np.array_equal(res.trajectory.t, stamped.t)
    assert np.allclose(res.trajectory.p_l, ref.trajectory.p_l, rtol=0, atol=1e-9)


def test_non_finite_start_fails_without_touching_the_others(truth):
    from pdr.data.walk import ArrayGeometry

    arr = ArrayGeometry.single()
    w1, s1 = truth(arr, n_steps=1, stance_len=20, swing_len=30, seed=5)
    x_bad = dataclasses.replace(s1, a_l=s1.a_l.clone())
    x_bad.a_l[0, 7] = float("nan")
    out = _solve([w1, w1], _pad([_perturbed(s1, 5), x_bad], w1.n_samples))
    assert out.status == [Status.CONVERGED, Status.FAILED]
    assert torch.isfinite(out.state.p_l[0]).all()
    assert (out.state.p_l[0] - s1.p_l[0]).abs().max() < 1e-6


def test_marginals_match_the_dense_inverse(truth):
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=6, swing_len=8)
    out = _solve([walk], state, SmootherConfig(solver=SolverOptions(max_iterations=3)))
    batch = to_batch([walk])
    problem = build_problem(  # the same prior reference as smooth_batch: the initial q_0
        batch, batch.stance, torch.tensor([G], dtype=DT), state.q_lb[:, 0], SmootherConfig()
    )
    lin = problem.linearize(out.state)
    n, d = lin.diag.shape[1], lin.diag.shape[-1]
    h = torch.zeros(n * d, n * d, dtype=DT)
    for k in range(n):
        h[k * d : (k + 1) * d, k * d : (k + 1) * d] = lin.diag[0, k]
    for k in range(n - 1):
        h[(k + 1) * d : (k + 2) * d, k * d : (k + 1) * d] = lin.sub.dense()[0, k]
        h[k * d : (k + 1) * d, (k + 1) * d : (k + 2) * d] = lin.sub.dense()[0, k].T
    cov = torch.linalg.inv(h).reshape(n, d, n, d).diagonal(dim1=0, dim2=2).permute(2, 0, 1)
    std_p = cov[:, 0:3, 0:3].diagonal(dim1=-2, dim2=-1).sqrt()
    assert torch.allclose(out.std.p_l[0], std_p, rtol=1e-6)
    std_bg = cov[:, 18:21, 18:21].diagonal(dim1=-2, dim2=-1).sqrt()
    assert torch.allclose(out.std.b_g[0, :, 0], std_bg, rtol=1e-6)
    assert (out.std.yaw[0] > 0).all() and torch.isfinite(out.std.yaw).all()


def test_float32_runs_the_same_code():
    from pdr.sim import simulate_preset

    walk = simulate_preset("straight", duration=3.0, seed=3)  # noisy: the cost is not ~0
    ref = smooth([walk], config=SmootherConfig())[0]
    low = smooth([walk], config=SmootherConfig(), dtype=torch.float32)[0]
    assert low.status == Status.CONVERGED and ref.status == Status.CONVERGED
    assert np.isfinite(low.trajectory.p_l).all()
    assert np.abs(low.trajectory.p_l - ref.trajectory.p_l).max() < 1e-3


def test_unconverged_run_returns_the_system_at_its_state(truth):
    # no last factor to reuse after max_iterations: the result carries the system at its state
    from pdr.data.walk import ArrayGeometry

    walk, state = truth(ArrayGeometry.single(), n_steps=1, stance_len=20, swing_len=30, seed=7)
    batch = to_batch([walk])
    x0 = _perturbed(state, 7)
    problem = build_problem(batch, batch.stance, torch.tensor([G], dtype=DT), x0.q_lb[:, 0], EXACT)
    options = dataclasses.replace(EXACT.solver, max_iterations=1)
    res = levenberg_marquardt(problem, x0, options)
    assert res.status == [Status.MAX_ITERATIONS] and res.last_factor is None
    fresh = problem.linearize(res.state)
    assert torch.equal(res.linearization.diag, fresh.diag)
    assert torch.equal(res.linearization.grad, fresh.grad)


def test_nielsen_damping_follows_its_rule():
    options = SolverOptions(initial_damping=1e-3)
    damping = NielsenDamping.start(options, torch.zeros(5, dtype=DT))
    damping.nu = torch.tensor([2.0, 2.0, 2.0, 4.0, 8.0], dtype=DT)
    rho = torch.tensor([1.0, 0.5, 1e-9, -1.0, -1.0], dtype=DT)
    accepted = torch.tensor([True, True, True, False, False])
    running = torch.tensor([True, True, True, True, False])
    damping.update(rho, accepted, running)
    # accepted: ×1/3 at ρ = 1, ×1 at ρ = ½, ×2 as ρ → 0, ν back to 2; rejected: ×ν, ν doubles;
    # a walk no longer running keeps both
    expected = torch.tensor([1e-3 / 3, 1e-3, 2e-3, 4e-3, 1e-3], dtype=DT)
    assert torch.allclose(damping.lam, expected, rtol=1e-8, atol=0)
    assert damping.nu.tolist() == [2.0, 2.0, 2.0, 8.0, 8.0]
    lin = Linearization(
        cost=torch.ones(1, dtype=DT),
        diag=torch.diag(torch.tensor([4.0, 1e-9], dtype=DT))[None, None],
        sub=SubBlocks.of(torch.zeros(1, 0, 2, 2, dtype=DT)),
        grad=torch.zeros(1, 1, 2, dtype=DT),
    )
    assert damping.matrix(lin).tolist() == [[[4.0, options.min_diagonal]]]
    identity = NielsenDamping.start(SolverOptions(damping="identity"), torch.zeros(1, dtype=DT))
    assert identity.matrix(lin).tolist() == [[[1.0, 1.0]]]
