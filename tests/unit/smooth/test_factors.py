"""Every factor's torch.func Jacobian equals a central difference taken through ⊕."""

from __future__ import annotations

import pytest
import torch

from pdr.data.walk import to_batch
from pdr.geometry.quaternion import quat_mul, quat_normalize, so3_exp
from pdr.smooth.config import SmootherConfig, StanceModel
from pdr.smooth.problem import build_problem
from pdr.smooth.state import SmootherState, perturb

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
    h = 1e-6
    for i, f in enumerate(problem.factors):
        _, jac = problem._jacobian(i, f, x)
        vals = problem._values(f, x)
        cols = []
        for s, ref in enumerate(f.variables):
            for j in range(3):
                e = torch.zeros(3, dtype=DT)
                e[j] = h
                plus, minus = list(vals), list(vals)
                plus[s] = perturb(ref.name, vals[s], e)
                minus[s] = perturb(ref.name, vals[s], -e)
                cols.append((f.fn(*plus, *f.data) - f.fn(*minus, *f.data)) / (2 * h))
        fd = torch.stack(cols, -1)
        scale = jac.abs().max().clamp(min=1.0)
        assert torch.allclose(jac, fd, rtol=0.0, atol=1e-6 * scale), f.name
        assert torch.isfinite(jac).all(), f.name


def test_linear_factor_jacobians_are_state_independent(truth, array):
    walk, state = truth(array, n_steps=1, stance_len=4, swing_len=6)
    batch = to_batch([walk])
    problem = build_problem(
        batch, batch.stance, torch.tensor([9.81], dtype=DT), state.q_lb[:, 0], SmootherConfig()
    )
    other = _random_state(walk.n_samples, array.n_sensors, torch.Generator().manual_seed(5), 1.0)
    for i, f in enumerate(problem.factors):
        if f.linear:
            _, j1 = problem._jacobian(i, f, state)
            problem._jac_cache.clear()
            _, j2 = problem._jacobian(i, f, other)
            assert torch.allclose(j1, j2, atol=1e-12), f.name
