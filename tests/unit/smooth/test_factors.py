"""Every factor's torch.func Jacobian equals a central difference through ⊕ (check_jacobians)."""

from __future__ import annotations

import functools

import pytest
import torch

from pdr.data.walk import to_batch
from pdr.geometry.quaternion import quat_mul, quat_normalize, so3_exp, so3_log
from pdr.smooth.config import SmootherConfig, StanceModel
from pdr.smooth.problem import Factor, VarRef, build_problem, check_jacobians
from pdr.smooth.state import SmootherState

DT = torch.float64


def _random_state(n: int, k: int, gen: torch.Generator, angle: float) -> SmootherState:
    """Random state whose orientations are rotations by ``angle`` (about random axes), and
    whose relative rotations between nodes sweep from tiny to large."""

    def rnd(*shape, scale=1.0):
        return scale * torch.randn(*shape, generator=gen, dtype=DT)

    axis = rnd(1, n, 3)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    q = so3_exp(axis * angle)
    rel = rnd(1, n, 3)
    rel = rel / rel.norm(dim=-1, keepdim=True) * torch.logspace(-8, 0.4, n, dtype=DT)[None, :, None]
    # every second node is its predecessor turned by a relative rotation (tiny .. 2.5 rad)
    q[:, 1::2] = quat_normalize(quat_mul(q[:, 0::2], so3_exp(rel[:, 1::2])))
    return SmootherState(
        p_l=rnd(1, n, 3),
        v_l=rnd(1, n, 3),
        a_l=rnd(1, n, 3, scale=5.0),
        q_lb=q,
        omega_b=rnd(1, n, 3, scale=3.0),
        alpha_b=rnd(1, n, 3, scale=20.0),
        b_g=rnd(1, n, k, 3, scale=0.01),
        b_a=rnd(1, n, k, 3, scale=0.1),
    )


@pytest.mark.parametrize("angle", [1e-9, 1.0, torch.pi - 1e-6])
@pytest.mark.parametrize("height", ["zero", "equal"])
def test_jacobians_match_central_differences(truth, array, angle, height):
    walk, _ = truth(array, n_steps=1, stance_len=4, swing_len=6)
    batch = to_batch([walk])
    n = walk.n_samples
    x = _random_state(n, array.n_sensors, torch.Generator().manual_seed(3), angle)
    cfg = SmootherConfig(stance=StanceModel(height=height))
    problem = build_problem(batch, batch.stance, torch.tensor([9.81], dtype=DT), x.q_lb[:, 0], cfg)
    checks = check_jacobians(problem, x, eps=1e-6, rtol=1e-6)
    assert [c.name for c in checks] == [f.name for f in problem.factors]
    failed = [str(c) for c in checks if not c.ok]
    assert not failed, failed


def _yaw_rate_factor(b: int, n: int, fn=None) -> Factor:
    """The example factor of check_jacobians' docstring (the whitened yaw rate)."""

    def yaw_rate(omega_b, sigma):
        return omega_b[..., 2:] / sigma

    return Factor(
        name="yaw_rate",
        fn=fn or functools.partial(yaw_rate, sigma=0.1),
        variables=(VarRef("omega_b"),),
        data=(),
        weight=torch.ones(b * n, 1, dtype=DT),
        span="node",
        linear=True,
    )


def test_check_jacobians_passes_the_docstring_example_and_fails_a_wrong_jacobian():
    x = _random_state(8, 2, torch.Generator().manual_seed(4), 1.0)
    (check,) = check_jacobians(_yaw_rate_factor(1, 8), x)
    assert check.ok and check.name == "yaw_rate" and check.max_error < 1e-8
    # a residual that hides part of its dependence from autograd: torch.func's Jacobian
    # misses it, the finite differences see it
    hidden = _yaw_rate_factor(1, 8, fn=lambda w: (w[..., 2:] + w[..., :1].detach() ** 2) / 0.1)
    (check,) = check_jacobians(hidden, x)
    assert not check.ok and check.max_error > 1.0 and "FAILED" in str(check)
    # a q_lb factor: the differences are taken through the rotation's ⊕, not additively
    tilt = Factor(
        name="tilt",
        fn=lambda q: so3_log(q)[..., :2],
        variables=(VarRef("q_lb"),),
        data=(),
        weight=torch.ones(8, 2, dtype=DT),
        span="node",
    )
    assert check_jacobians(tilt, x)[0].ok


def test_linear_factor_jacobians_are_state_independent(truth, array):
    walk, state = truth(array, n_steps=1, stance_len=4, swing_len=6)
    batch = to_batch([walk])
    problem = build_problem(
        batch, batch.stance, torch.tensor([9.81], dtype=DT), state.q_lb[:, 0], SmootherConfig()
    )
    other = _random_state(walk.n_samples, array.n_sensors, torch.Generator().manual_seed(5), 1.0)
    for i, f in enumerate(problem.factors):
        for part in problem._parts[i] if f.linear else []:
            _, j1 = problem._jacobian(i, f, state, part)
            problem._jac_cache.clear()
            _, j2 = problem._jacobian(i, f, other, part)
            assert torch.allclose(j1, j2, atol=1e-12), f.name
