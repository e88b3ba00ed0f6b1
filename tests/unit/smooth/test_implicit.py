"""The implicit gradient of the smoother's optimum against finite differences of re-solves."""

import dataclasses

import numpy as np
import pytest
import torch

from pdr.config import load_config
from pdr.data.walk import to_batch
from pdr.detect import stance_mask
from pdr.resources import config_path
from pdr.sim import simulate_preset
from pdr.smooth.api import align_gauge, initial_state
from pdr.smooth.config import SmootherConfig
from pdr.smooth.implicit import stance_weight_gradient
from pdr.smooth.problem import build_problem
from pdr.smooth.solver import levenberg_marquardt


def _config(height: str) -> SmootherConfig:
    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu.yaml"))
    tight = dataclasses.replace(cfg.solver, max_iterations=60, ftol=1e-14, xtol=1e-14, gtol=1e-14)
    return dataclasses.replace(
        cfg, solver=tight, stance=dataclasses.replace(cfg.stance, height=height)
    )


@pytest.fixture(scope="module")
def soft_walk():
    walk = simulate_preset("straight", duration=3.0, seed=4, array="single", rate=100.0)
    rng = np.random.default_rng(0)
    w = np.clip(0.9 * walk.stance + 0.05 + 0.05 * rng.standard_normal(walk.n_samples), 0.01, 1)
    return walk, w


def _solve(walk, w, cfg, x0, q_ref):
    """The converged state and its problem for weights ``w`` from the fixed start ``x0``."""
    batch = to_batch([walk], stance=[w], dtype=torch.float64)
    weights = batch.stance.to(batch.t) * batch.mask
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    problem = build_problem(batch, weights, gravity, q_ref, cfg)
    return problem, weights, levenberg_marquardt(problem, x0, cfg.solver).state


def _loss(p: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """A smooth loss of the positions: squared distance to a reference, m²."""
    return ((p - ref) ** 2).sum(-1).mean()


@pytest.mark.parametrize("height", ["equal", "zero"])
def test_the_implicit_gradient_matches_finite_differences_of_re_solved_optima(soft_walk, height):
    walk, w = soft_walk
    cfg = _config(height)
    batch = to_batch([walk], stance=[w], dtype=torch.float64)
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    x0 = initial_state(batch, stance_mask(batch.stance.to(batch.t)), gravity)
    q_ref = align_gauge(x0).q_lb[:, 0]
    problem, weights, state = _solve(walk, w, cfg, x0, q_ref)
    ref = torch.from_numpy(walk.ref_p)[None]
    p = state.p_l.detach().clone().requires_grad_(True)
    _loss(p, ref).backward()
    grad = stance_weight_gradient(problem, state, weights, p.grad)[0].numpy()
    assert np.isfinite(grad).all() and np.abs(grad).max() > 0
    rng = np.random.default_rng(1)
    for _ in range(2):  # directional derivatives along random directions
        d = rng.standard_normal(walk.n_samples)
        h = 1e-4
        lp = _loss(_solve(walk, w + h * d, cfg, state, q_ref)[2].p_l, ref)
        lm = _loss(_solve(walk, w - h * d, cfg, state, q_ref)[2].p_l, ref)
        fd = float(lp - lm) / (2 * h)
        # Gauss-Newton for the Hessian: exact up to the residual-curvature terms, small here
        assert np.dot(grad, d) == pytest.approx(fd, rel=0.02)


def test_a_robust_loss_is_refused(soft_walk):
    walk, w = soft_walk
    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu-detected.yaml"))
    batch = to_batch([walk], stance=[w], dtype=torch.float64)
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    x0 = initial_state(batch, stance_mask(batch.stance.to(batch.t)), gravity)
    problem = build_problem(
        batch, batch.stance.to(batch.t), gravity, align_gauge(x0).q_lb[:, 0], cfg
    )
    with pytest.raises(ValueError, match="robust loss off"):
        stance_weight_gradient(problem, x0, batch.stance, torch.zeros_like(x0.p_l))


def test_the_jacobian_product_is_the_transpose_of_the_gradient_scatter():
    """Σ_factors Σ_rows (J v)·(w² r) = v · Jᵀ W² r, for every factor of a 4-IMU problem."""
    walk = simulate_preset("straight", duration=1.0, seed=1)  # MIMU22BT: per-sensor factors
    cfg = _config("equal")
    batch = to_batch([walk], dtype=torch.float64)
    stance = batch.stance.to(batch.t) * batch.mask
    gravity = torch.tensor([walk.gravity()], dtype=torch.float64)
    x0 = initial_state(batch, stance_mask(stance), gravity)
    problem = build_problem(batch, stance, gravity, align_gauge(x0).q_lb[:, 0], cfg)
    lin = problem.linearize(x0)
    v = torch.from_numpy(np.random.default_rng(2).standard_normal(lin.grad.shape))
    total = torch.zeros((), dtype=torch.float64)
    for i, f in enumerate(problem.factors):
        r, jv = problem.jacobian_product(i, x0, v)
        total = total + (jv * f.weight**2 * r).sum()
    expected = (v * lin.grad).sum()
    assert float(total) == pytest.approx(float(expected), rel=1e-9)
