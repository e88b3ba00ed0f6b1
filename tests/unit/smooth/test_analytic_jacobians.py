"""The analytic Jacobians of the hot factors equal torch.func's and central differences."""

from __future__ import annotations

import dataclasses
import functools

import pytest
import torch

from pdr.data.walk import to_batch
from pdr.geometry.quaternion import quat_mul, quat_normalize, so3_exp
from pdr.smooth import factors as F
from pdr.smooth.config import SmootherConfig
from pdr.smooth.problem import (
    _central_differences,
    _rows_jacobian,
    build_problem,
    check_jacobians,
)
from pdr.smooth.state import SmootherState

HOOKED = {"gyroscope", "accelerometer", "orientation", "prior_orientation"}
#: allowed |J_analytic - J_reference| relative to max(1, max |J|), per dtype
RTOL = {torch.float64: 1e-8, torch.float32: 1e-5}
#: the same against central differences (check_jacobians' default for float64)
FD_RTOL = {torch.float64: 1e-6, torch.float32: 1e-4}


def _state(n: int, k: int, seed: int, dtype: torch.dtype) -> SmootherState:
    """Random state; relative rotations between nodes from 1e-8 to 2.5 rad."""
    gen = torch.Generator().manual_seed(seed)

    def rnd(*shape, scale=1.0):
        return scale * torch.randn(*shape, generator=gen, dtype=torch.float64)

    q = so3_exp(rnd(1, n, 3))
    rel = rnd(1, n, 3)
    angles = torch.logspace(-8, 0.4, n, dtype=torch.float64)[:, None]
    rel = rel / rel.norm(dim=-1, keepdim=True) * angles
    q[:, 1:] = quat_normalize(quat_mul(q[:, :-1], so3_exp(rel[:, 1:])))
    x = SmootherState(
        p_l=rnd(1, n, 3),
        v_l=rnd(1, n, 3),
        a_l=rnd(1, n, 3, scale=5.0),
        q_lb=q,
        omega_b=rnd(1, n, 3, scale=3.0),
        alpha_b=rnd(1, n, 3, scale=20.0),
        b_g=rnd(1, n, k, 3, scale=0.01),
        b_a=rnd(1, n, k, 3, scale=0.1),
    )
    return SmootherState(**{f.name: getattr(x, f.name).to(dtype) for f in dataclasses.fields(x)})


def _problem(truth, array, dtype: torch.dtype):
    walk, _ = truth(array, n_steps=1, stance_len=4, swing_len=6)
    batch = to_batch([walk], dtype=dtype)
    x = _state(walk.n_samples, array.n_sensors, 7, dtype)
    gravity = torch.tensor([9.81], dtype=dtype)
    return build_problem(batch, batch.stance, gravity, x.q_lb[:, 0], SmootherConfig()), x


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_analytic_jacobians_equal_autograd_and_central_differences(truth, array, dtype):
    problem, x = _problem(truth, array, dtype)
    assert {f.name for f in problem.factors if f.jacobian is not None} == HOOKED
    linear = {f.name for f in problem.factors if f.linear and f.jacobian is None}
    assert {"velocity", "zero_velocity", "gyro_bias_walk", "prior_position"} <= linear, linear
    for f in problem.factors:  # the hooked ones and the linear ones (residual at unit inputs)
        if f.jacobian is None and not f.linear:
            continue
        values = problem._values(f, x)
        r_ref, j_ref = _rows_jacobian(f, values, list(f.data), analytic=False)
        r, jac = _rows_jacobian(f, values, list(f.data), analytic=True)
        assert jac.dtype == dtype and jac.shape == j_ref.shape, f.name
        assert torch.equal(r, f.fn(*values, *f.data)), f.name  # the residual fn gives
        scale = float(j_ref.abs().max().clamp(min=1.0))
        assert float((jac - j_ref).abs().max()) <= RTOL[dtype] * scale, f.name
        # central differences of the float64 residual through ⊕ (float32: its Jacobian)
        f64 = dataclasses.replace(f, data=tuple(d.to(torch.float64) for d in f.data))
        fd = _central_differences(f64, [v.to(torch.float64) for v in values], 1e-6)
        assert float((jac.to(torch.float64) - fd).abs().max()) <= FD_RTOL[dtype] * scale, f.name
    if dtype == torch.float64:  # the public check, both Jacobians and the residual
        failed = [str(c) for c in check_jacobians(problem, x) if not c.ok]
        assert not failed, failed


def test_check_jacobians_fails_a_wrong_analytic_jacobian_or_residual(truth, array):
    problem, x = _problem(truth, array, torch.float64)
    (gyro,) = [f for f in problem.factors if f.name == "gyroscope"]
    sigma = gyro.fn.keywords["sigma"]

    def sign_error(*args):
        r, jac = F.gyroscope_jacobian(*args, sigma=sigma)
        return r, torch.cat((-jac[..., :3], jac[..., 3:]), -1)

    def offset(*args):
        r, jac = F.gyroscope_jacobian(*args, sigma=sigma)
        return r + 1.0, jac

    right = dataclasses.replace(gyro, jacobian=functools.partial(F.gyroscope_jacobian, sigma=sigma))
    assert check_jacobians(right, x)[0].ok
    for wrong in (sign_error, offset):
        (check,) = check_jacobians(dataclasses.replace(gyro, jacobian=wrong), x)
        assert not check.ok and check.max_error >= 1.0, check


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_linearization_is_the_same_with_autograd_jacobians(truth, array, dtype):
    problem, x = _problem(truth, array, dtype)
    plain, _ = _problem(truth, array, dtype)
    plain.factors = [dataclasses.replace(f, jacobian=None) for f in plain.factors]
    a, b = problem.linearize(x), plain.linearize(x)
    for name in ("cost", "diag", "sub", "grad"):
        u, v = getattr(a, name), getattr(b, name)
        if name == "sub":
            u, v = u.dense(), v.dense()
        assert float((u - v).abs().max()) <= RTOL[dtype] * float(v.abs().max()), name
