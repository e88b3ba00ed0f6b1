"""The assembled Gauss-Newton blocks equal the dense JᵀWJ and JᵀWr of the whole problem."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.func import jacfwd

from pdr.data.walk import to_batch
from pdr.geometry.quaternion import quat_mul, quat_normalize, quat_to_matrix, so3_exp
from pdr.smooth.blocktri import SubBlocks
from pdr.smooth.config import Robust, SmootherConfig, SolverOptions, StanceModel
from pdr.smooth.problem import (
    Factor,
    Problem,
    VarRef,
    _ScaledIdentities,
    _sub_part,
    build_problem,
    check_jacobians,
)
from pdr.smooth.state import SmootherState


def _dense(problem: Problem, x: SmootherState) -> tuple[torch.Tensor, ...]:
    """Dense ``JᵀWJ`` ``(B, N, n, B, N, n)``, ``JᵀWr`` ``(B, N, n)`` and ``Wr`` by torch.func.

    W: the row weights and IRLS weights at ``x`` (the linearization's).
    """
    weights = []
    for f in problem.factors:
        r = f.fn(*problem._values(f, x), *f.data)
        weights.append(problem._blocks(f, r, f.weight)[0])

    def residuals(delta):
        moved = x.retract(delta)
        parts = [
            f.fn(*problem._values(f, moved), *f.data) * w
            for f, w in zip(problem.factors, weights, strict=True)
        ]
        return torch.cat([p.flatten() for p in parts])

    b, num, n = x.p_l.shape[0], x.p_l.shape[1], x.dim
    delta = torch.zeros(b, num, n, dtype=torch.float64)
    r = residuals(delta)
    jac = jacfwd(residuals)(delta).reshape(len(r), -1)
    return (jac.T @ jac).reshape(b, num, n, b, num, n), (jac.T @ r).reshape(b, num, n), r


def _check(lin, h: torch.Tensor, grad: torch.Tensor, mask: torch.Tensor) -> None:
    """Blocks and gradient of ``lin`` equal the dense ones (identity on padded nodes)."""
    b, num, n = grad.shape
    scale = float(h.abs().max())
    eye = torch.eye(n, dtype=torch.float64)
    sub = lin.sub.dense()
    for w in range(b):
        for k in range(num):
            if mask[w, k]:
                want = h[w, k, :, w, k]
                assert torch.allclose(lin.diag[w, k], want, rtol=0, atol=1e-10 * scale), (w, k)
            else:
                assert torch.equal(lin.diag[w, k], eye), (w, k)
            if k + 1 < num:
                want = h[w, k + 1, :, w, k]
                assert torch.allclose(sub[w, k], want, rtol=0, atol=1e-10 * scale), (w, k)
    gmax = float(grad.abs().max())
    assert torch.allclose(lin.grad, grad, rtol=0, atol=1e-10 * gmax)


def _off_optimum(state: SmootherState, seed: int) -> SmootherState:
    gen = torch.Generator().manual_seed(seed)
    noise = 0.1 * torch.randn(*state.p_l.shape[:2], state.dim, generator=gen, dtype=torch.float64)
    x = state.retract(noise)  # off the optimum: every factor has a residual
    x.q_lb = quat_normalize(quat_mul(x.q_lb, so3_exp(0.3 * noise[..., 9:12])))
    return x


def test_blocks_equal_the_dense_normal_equations(truth, array):
    walk, state = truth(array, n_steps=1, stance_len=4, swing_len=6)
    batch = to_batch([walk])
    x = _off_optimum(state, 1)
    g = torch.tensor([9.81], dtype=torch.float64)
    problem = build_problem(batch, batch.stance, g, x.q_lb[:, 0], SmootherConfig())
    problem.linearize(x)  # the constant system is built here, reused below
    lin = problem.linearize(x)
    h, grad, r = _dense(problem, x)
    assert torch.allclose(lin.cost, 0.5 * r.square().sum()[None], rtol=1e-12)
    _check(lin, h, grad, batch.mask)
    num = lin.diag.shape[1]
    apart = (torch.arange(num)[:, None] - torch.arange(num)).abs().gt(1)
    far = h[0, :, :, 0].abs().amax((1, 3)) * apart  # (N, N): largest entry of block (k, l)
    assert float(far.max()) == 0.0  # block-tridiagonal


@pytest.mark.parametrize(
    ("robust", "chunk"), [("none", 200_000), ("huber", 200_000), ("none", 5), ("huber", 13)]
)
def test_padded_batch_with_missing_readings_equals_the_dense_normal_equations(
    truth, array, robust, chunk
):
    """B = 2 walks of different lengths, NaN readings and a dropped sensor; robust: IRLS.

    ``chunk``: rows per part of the linearization, both walks at once or a few nodes of one.
    """
    walk0, state0 = truth(array, n_steps=1, stance_len=4, swing_len=6)
    walk1, state1 = truth(array, n_steps=1, stance_len=3, swing_len=4, seed=1)
    walk0.gyr[2, 0] = np.nan
    walk0.acc[5, -1, 1] = np.nan
    walk1.acc[:, -1] = np.nan  # the last (or only) accelerometer never measured
    batch = to_batch([walk0, walk1])
    num = batch.mask.shape[1]

    def pad(a, b):  # walk 1 padded with its last value
        b = torch.cat((b, b[:, -1:].expand(-1, num - b.shape[1], *b.shape[2:])), 1)
        return torch.cat((a, b))

    fields = {f.name: getattr(state0, f.name) for f in dataclasses.fields(state0)}
    state = SmootherState(**{name: pad(v, getattr(state1, name)) for name, v in fields.items()})
    x = _off_optimum(state, 2)
    cfg = SmootherConfig(
        robust=Robust(loss=robust, scale=3.0, apply_to="all"),
        stance=StanceModel(height="equal"),
        solver=SolverOptions(chunk_nodes=chunk),
    )
    g = torch.tensor([9.81, 9.81], dtype=torch.float64)
    problem = build_problem(batch, batch.stance.to(batch.t), g, x.q_lb[:, 0], cfg)
    problem.linearize(x)
    lin = problem.linearize(x)
    assert torch.allclose(lin.cost, problem.cost(x), rtol=1e-12)
    h, grad, _ = _dense(problem, x)  # with the IRLS weights (not a cost: ρ is not ‖Wr‖²)
    assert float(h[0, :, :, 1].abs().max()) == 0.0  # walks do not meet
    _check(lin, h, grad, batch.mask)


def test_per_sensor_factors_need_diagonal_own_blocks(truth, array):
    """An own Jacobian block off its diagonal fails the check; a misfit layout is an error."""
    _, state = truth(array, n_steps=1, stance_len=4, swing_len=6)
    b, num, k = state.b_g.shape[:3]
    rot = quat_to_matrix(so3_exp(torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)))

    def rotated_bias(omega_b, b_g):  # R (ω + b_g): not diagonal in b_g
        return (rot * (omega_b + b_g)[..., None, :]).sum(-1)

    factor = Factor(
        name="rotated_bias",
        fn=rotated_bias,
        variables=(VarRef("omega_b"), VarRef("b_g")),
        data=(),
        weight=torch.ones(b * num * k, 3, dtype=torch.float64),
        span="node",
        per_sensor=True,
        linear=True,
    )
    (check,) = check_jacobians(factor, state)
    assert not check.ok and check.max_error >= 0.1, check
    diagonal = dataclasses.replace(factor, fn=lambda omega_b, b_g: rotated_bias(omega_b, 0) + b_g)
    assert check_jacobians(diagonal, state)[0].ok
    mask = torch.ones(b, num, dtype=torch.bool)
    misordered = dataclasses.replace(
        diagonal, fn=lambda b_g, omega_b: omega_b + b_g, variables=factor.variables[::-1]
    )
    one = dataclasses.replace(
        diagonal, fn=lambda omega_b, b_g: (omega_b + b_g)[..., :1], weight=factor.weight[:, :1]
    )
    for wrong, message in ((misordered, "sensor variables last"), (one, "3 residuals")):
        with pytest.raises(ValueError, match=message):
            Problem([wrong], mask, k, Robust(), SolverOptions().chunk_nodes)


def test_sub_diagonal_entries_outside_the_structure_raise():
    """Body with body and each bias with itself fit SubBlocks; a body-bias coupling does not."""
    sub = SubBlocks(torch.zeros(1, 4, 18, 18), torch.zeros(1, 4, 6))
    assert _sub_part(sub, slice(0, 1), slice(0, 4), slice(3, 6), slice(0, 3), False, "f").shape == (
        1, 4, 3, 3,
    )  # fmt: skip
    assert _sub_part(sub, slice(0, 1), slice(0, 4), slice(18, 21), slice(18, 21), True, "f").shape \
        == (1, 4, 3)  # fmt: skip
    with pytest.raises(ValueError, match="factor f couples tangent entries 18:21 and 0:3"):
        _sub_part(sub, slice(0, 1), slice(0, 4), slice(18, 21), slice(0, 3), False, "f")
    with pytest.raises(ValueError, match="not in the structure"):
        _sub_part(sub, slice(0, 1), slice(0, 4), slice(18, 21), slice(18, 21), False, "f")


def test_scaled_identity_jacobians_are_cached_by_their_multiples_only_where_exact():
    jac = torch.zeros(4, 3, 6, dtype=torch.float64)
    for b, c in enumerate([2.0, -3.0]):
        for r in range(3):
            jac[:, r, 3 * b + r] = c * torch.arange(1.0, 5.0, dtype=torch.float64)
    scaled = _ScaledIdentities.of(jac)
    assert scaled.scale.shape == (4, 2) and torch.equal(scaled.blocks(), jac)
    rotated = jac.clone()
    rotated[1, 0, 1] = 1e-30  # an off-diagonal entry
    unequal = jac.clone()
    unequal[2, 1, 1] += 1e-12  # a diagonal entry not equal to the others
    for other in (rotated, unequal, jac[:, :1, :3]):
        assert _ScaledIdentities.of(other) is None
