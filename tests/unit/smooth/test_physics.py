"""Analytic cases of the measurement and dynamics models."""

from __future__ import annotations

import torch

from pdr.data.array import load_array
from pdr.geometry.quaternion import quat_mul, so3_exp
from pdr.smooth import factors as F

DT = torch.float64
G_L = torch.tensor([0.0, 0.0, -9.81], dtype=DT)


def _t(x):
    return torch.as_tensor(x, dtype=DT)


def test_rest_state_has_zero_residuals():
    arr = load_array("mimu22bt")
    r_sb, p_b = _t(arr.r_sb), _t(arr.p_b)
    q = so3_exp(_t([0.1, -0.2, 0.7])).expand(4, 4)
    zero = torch.zeros(4, 3, dtype=DT)
    b_g, b_a = _t([[0.01, 0, 0]] * 4), _t([[0, 0.1, 0]] * 4)
    # at rest each accelerometer reads R_SB R_BL (0, 0, g) plus its bias
    up_b = F.quat_rotate_inverse(q, -G_L.expand(4, 3))
    y_a = torch.einsum("kij,kj->ki", r_sb, up_b) + b_a
    assert torch.allclose(F.gyroscope(zero, b_g, b_g, r_sb, 0.01), zero)
    assert torch.allclose(
        F.accelerometer(zero, q, zero, zero, b_a, y_a, r_sb, p_b, G_L, 0.05), zero, atol=1e-14
    )
    dt = _t(0.005)
    assert torch.equal(F.position_dynamics(zero, zero, zero, zero, dt, 1.0), zero)
    assert F.orientation_dynamics(q, zero, zero, q, dt, 1.0).abs().max() < 1e-12
    assert torch.equal(F.zero_velocity(zero, 0.01), zero)
    # a level board at rest reads +g on its upward axis (specific force)
    level = F.specific_force_b(zero[0], _t([1, 0, 0, 0]), zero[0], zero[0], zero[0], G_L)
    assert torch.allclose(level, _t([0, 0, 9.81]))


def test_constant_rotation_has_zero_dynamics_residual():
    omega = _t([0.3, -2.0, 5.0])
    dt = _t(0.01)
    q = [so3_exp(_t([0.2, 0.1, -0.3]))]
    for _ in range(50):
        q.append(quat_mul(q[-1], so3_exp(dt * omega)))
    q = torch.stack(q)
    zero = torch.zeros(50, 3, dtype=DT)
    r = F.orientation_dynamics(q[:-1], omega.expand(50, 3), zero, q[1:], dt, 1e-3)
    assert r.abs().max() < 1e-6  # whitened by σ T^1.5/2 = 5e-7 rad: exact to round-off
    r = F.angular_rate_dynamics(omega.expand(50, 3), zero, omega.expand(50, 3), dt, 1.0)
    assert torch.equal(r, zero)


def test_pure_translation():
    dt = _t(0.01)
    a = _t([1.0, -2.0, 0.5])
    p, v = [torch.zeros(3, dtype=DT)], [_t([0.3, 0.0, 0.0])]
    for _ in range(20):
        p.append(p[-1] + dt * v[-1] + 0.5 * dt * dt * a)
        v.append(v[-1] + dt * a)
    p, v = torch.stack(p), torch.stack(v)
    aa = a.expand(20, 3)
    assert F.position_dynamics(p[:-1], v[:-1], aa, p[1:], dt, 1.0).abs().max() < 1e-9
    assert F.velocity_dynamics(v[:-1], aa, v[1:], dt, 1.0).abs().max() < 1e-12
    # no rotation: every sensor of the array measures the same specific force (rotated into S_i)
    arr = load_array("mimu22bt")
    f_b = F.specific_force_b(
        a, _t([1, 0, 0, 0]), torch.zeros(3, dtype=DT), torch.zeros(3, dtype=DT), _t(arr.p_b), G_L
    )
    assert torch.allclose(f_b, (a - G_L).expand(4, 3))


def test_lever_arm_of_a_rotating_array():
    arr = load_array("mimu22bt")
    p_b = _t(arr.p_b)
    omega, alpha = _t([1.0, -3.0, 8.0]), _t([40.0, 10.0, -25.0])
    q = so3_exp(_t([0.3, 0.2, 0.1]))
    a_l = _t([0.5, 1.0, -2.0])
    f = F.specific_force_b(a_l, q, omega, alpha, p_b, G_L)
    for i in range(4):
        for j in range(4):
            dp = p_b[i] - p_b[j]
            expect = torch.linalg.cross(alpha, dp) + torch.linalg.cross(
                omega, torch.linalg.cross(omega, dp)
            )
            assert torch.allclose(f[i] - f[j], expect, atol=1e-12)
    assert (f[0] - f[2]).abs().max() > 0.1  # the effect is not negligible at these rates
