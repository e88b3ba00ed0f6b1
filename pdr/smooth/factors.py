"""Whitened residuals of the model (sections III–IV of Kortier et al.), one function per factor.

Each function states only its residual ``r`` (measurement or prediction minus model, divided by
its standard deviation, so that the factor's cost is ½‖r‖²); Jacobians come from autograd in
:mod:`pdr.smooth.problem`, except for the hot factors, whose ``*_jacobian`` companion returns
the same residual and its analytic Jacobian with respect to the tangent perturbations of its
variables (``x ⊕ δ`` at ``δ = 0``, :mod:`pdr.smooth.state`), checked against ``torch.func`` and
central differences in tests/unit/smooth/test_analytic_jacobians.py. Arguments broadcast over
leading dimensions (one node, or many): vectors ``(..., 3)``, quaternions ``(..., 4)``,
rotations ``(..., 3, 3)``, periods ``(...)``. A factor touches one node (suffix 0) or two
consecutive nodes (0 = t, 1 = t + T).

Process noise (section IV-D). The paper's discrete dynamics carry noises w^X; here every noise
is the average over one period T of a continuous-time white noise of density σ_X (unit·√s), so
that ``std(w^X) = σ_X / √T`` where w^X is a rate (w^p, w^v, w^q, w^ω enter as T·w or T²/2·w) and
``std(w^X) = σ_X · √T`` where w^X is a random-walk increment (w^a, w^α, the biases). The
residual standard deviations are therefore::

    position      T²/2 · σ_p/√T = σ_p · T^{3/2} / 2      (m)
    velocity      T · σ_v/√T    = σ_v · √T               (m/s)
    acceleration  σ_a · √T                               (m/s²)
    orientation   σ_q · T^{3/2} / 2                      (rad, rotation vector)
    angular rate  σ_ω · √T                               (rad/s)
    angular acc.  σ_α · √T                               (rad/s²)
    biases        σ_b · √T                               (eqs 5, 8)

with T the actual period t[k+1] - t[k] of each pair of samples.
"""

from __future__ import annotations

import torch

from pdr.geometry.quaternion import (
    quat_conj,
    quat_mul,
    quat_rotate_inverse,
    quat_to_matrix,
    skew,
    so3_log,
)

Tensor = torch.Tensor


def _matvec(m: Tensor, v: Tensor) -> Tensor:
    return (m * v[..., None, :]).sum(-1)


def _eye(like: Tensor, scale: float | Tensor = 1.0) -> Tensor:
    """``scale · I₃`` broadcast to ``like``'s leading shape, ``(..., 3, 3)``."""
    eye = torch.eye(3, dtype=like.dtype, device=like.device)
    if isinstance(scale, Tensor):
        return scale[..., None, None] * eye
    return (scale * eye).expand(*like.shape[:-1], 3, 3)


def inverse_right_jacobian(phi: Tensor) -> Tensor:
    """Inverse right Jacobian ``J_r⁻¹(φ) = I + ½[φ]× + c(θ)[φ]×²`` of SO(3), θ = ‖φ‖ < π.

    ``Log(Exp(φ) Exp(ε)) ≈ φ + J_r⁻¹(φ) ε``; its transpose is ``J_l⁻¹(φ)``: ``Log(Exp(ε)
    Exp(φ)) ≈ φ + J_r⁻¹(φ)ᵀ ε``. ``c = 1/θ² - cot(θ/2)/(2θ)``, its series ``1/12 + θ²/720 +
    θ⁴/30240`` below θ = 0.1.
    """
    theta2 = (phi * phi).sum(-1)
    small = theta2 < 1e-2
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    c = torch.where(
        small,
        1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0,
        1.0 / safe2 - 0.5 / (theta * torch.tan(0.5 * theta)),
    )
    s = skew(phi)
    return _eye(phi) + 0.5 * s + c[..., None, None] * s @ s


def specific_force_b(
    a_l: Tensor, q_lb: Tensor, omega_b: Tensor, alpha_b: Tensor, p_b: Tensor, g_l: Tensor
) -> Tensor:
    """Specific force at a point ``p_b`` of the rigid body, in B (eq 7 plus gravity of eq 6).

    ``f_B = R_BL (a_L - g_L) + α_B × p_B + ω_B × (ω_B × p_B)``, m/s².
    """
    return quat_rotate_inverse(q_lb, a_l - g_l) + _lever(omega_b, alpha_b, p_b)


def _lever(omega_b: Tensor, alpha_b: Tensor, p_b: Tensor) -> Tensor:
    """``α_B × p_B + ω_B × (ω_B × p_B)``, m/s²."""
    cross = torch.linalg.cross
    alpha_b, omega_b, p_b = torch.broadcast_tensors(alpha_b, omega_b, p_b)
    return cross(alpha_b, p_b, dim=-1) + cross(omega_b, cross(omega_b, p_b, dim=-1), dim=-1)


def gyroscope(omega_b: Tensor, b_g: Tensor, y: Tensor, r_sb: Tensor, sigma: float) -> Tensor:
    """Eq 4: ``(y_g,i - (R_SB,i ω_B + b_g,i)) / σ_g``; y in rad/s in S_i."""
    return (y - (_matvec(r_sb, omega_b) + b_g)) / sigma


def gyroscope_jacobian(
    omega_b: Tensor, b_g: Tensor, y: Tensor, r_sb: Tensor, sigma: float
) -> tuple[Tensor, Tensor]:
    """:func:`gyroscope` and its Jacobian ``(..., 3, 6)`` in ``(δω_B, δb_g)``.

    ``[-R_SB, -I] / σ_g``.
    """
    r = gyroscope(omega_b, b_g, y, r_sb, sigma)
    return r, torch.cat((r_sb.expand(*r.shape, 3), _eye(r)), -1) / -sigma


def accelerometer(
    a_l: Tensor,
    q_lb: Tensor,
    omega_b: Tensor,
    alpha_b: Tensor,
    b_a: Tensor,
    y: Tensor,
    r_sb: Tensor,
    p_b: Tensor,
    g_l: Tensor,
    sigma: float,
) -> Tensor:
    """Eqs 6–7: ``(y_a,i - (R_SB,i f_B(p_i) + b_a,i)) / σ_a``, specific force y in S_i (m/s²)."""
    f_b = specific_force_b(a_l, q_lb, omega_b, alpha_b, p_b, g_l)
    return (y - (_matvec(r_sb, f_b) + b_a)) / sigma


def accelerometer_jacobian(
    a_l: Tensor,
    q_lb: Tensor,
    omega_b: Tensor,
    alpha_b: Tensor,
    b_a: Tensor,
    y: Tensor,
    r_sb: Tensor,
    p_b: Tensor,
    g_l: Tensor,
    sigma: float,
) -> tuple[Tensor, Tensor]:
    """:func:`accelerometer` and its Jacobian ``(..., 3, 15)`` in ``(δa_L, δθ, δω_B, δα_B, δb_a)``.

    ``-[R_SB ∂f_B, I] / σ_a`` with ``∂f_B/∂a_L = R_BL``, ``∂f_B/∂δθ = [u]×`` (u = R_BL (a_L -
    g_L), from ``R_BL(q ⊕ δθ) = Exp(-δθ) R_BL``), ``∂f_B/∂ω_B = (ω·p) I + ω pᵀ - 2 p ωᵀ``,
    ``∂f_B/∂α_B = -[p]×`` (unit ``q_lb``).
    """
    u = quat_rotate_inverse(q_lb, a_l - g_l)
    r = (y - (_matvec(r_sb, u + _lever(omega_b, alpha_b, p_b)) + b_a)) / sigma
    d_omega = omega_b[..., :, None] * p_b[..., None, :]
    d_omega -= 2.0 * p_b[..., :, None] * omega_b[..., None, :]
    d_omega.diagonal(dim1=-2, dim2=-1).add_((omega_b * p_b).sum(-1, keepdim=True))
    # the blocks of -[R_SB ∂f_B, I] / σ, each product broadcast over the node's sensors
    s = -1.0 / sigma
    jac = r.new_empty(*r.shape, 15)
    jac[..., 0:3] = r_sb @ (s * quat_to_matrix(q_lb).mT)
    jac[..., 3:6] = r_sb @ (s * skew(u))
    jac[..., 6:9] = r_sb @ (s * d_omega)
    jac[..., 9:12] = r_sb @ (-s * skew(p_b))
    jac[..., 12:] = _eye(r, s)
    return r, jac


def bias_walk(b0: Tensor, b1: Tensor, dt: Tensor, density: float) -> Tensor:
    """Eqs 5, 8: ``(b_{t+T} - b_t) / (σ_b √T)``."""
    return (b1 - b0) / (density * torch.sqrt(dt))[..., None]


def position_dynamics(
    p0: Tensor, v0: Tensor, a0: Tensor, p1: Tensor, dt: Tensor, density: float
) -> Tensor:
    """``p_{t+T} - (p_t + T v_t + T²/2 a_t)`` over ``σ_p T^{3/2} / 2``."""
    t = dt[..., None]
    return (p1 - p0 - t * v0 - 0.5 * t * t * a0) / (0.5 * density * t**1.5)


def velocity_dynamics(v0: Tensor, a0: Tensor, v1: Tensor, dt: Tensor, density: float) -> Tensor:
    """``v_{t+T} - (v_t + T a_t)`` over ``σ_v √T``."""
    t = dt[..., None]
    return (v1 - v0 - t * a0) / (density * torch.sqrt(t))


def random_walk(x0: Tensor, x1: Tensor, dt: Tensor, density: float) -> Tensor:
    """``x_{t+T} - x_t`` over ``σ √T`` (acceleration a_L and angular acceleration α_B)."""
    return (x1 - x0) / (density * torch.sqrt(dt))[..., None]


def orientation_dynamics(
    q0: Tensor, omega0: Tensor, alpha0: Tensor, q1: Tensor, dt: Tensor, density: float
) -> Tensor:
    """``log(q_t* ⊗ q_{t+T}) - (T ω_t + T²/2 α_t)`` over ``σ_q T^{3/2} / 2`` (rad).

    The paper's ``q_{t+T} = q_t ⊗ exp(½(T ω + T²/2 (α + w_q)))`` (its exp(½·) of a pure
    quaternion is :func:`pdr.geometry.so3_exp`), solved for the noise: the rotation vector of
    the relative rotation minus the predicted one is ``T²/2 w_q``.
    """
    t = dt[..., None]
    phi = so3_log(quat_mul(quat_conj(q0), q1))
    return (phi - t * omega0 - 0.5 * t * t * alpha0) / (0.5 * density * t**1.5)


def orientation_dynamics_jacobian(
    q0: Tensor, omega0: Tensor, alpha0: Tensor, q1: Tensor, dt: Tensor, density: float
) -> tuple[Tensor, Tensor]:
    """:func:`orientation_dynamics` and its Jacobian ``(..., 3, 12)``.

    In ``(δθ_0, δω_0, δα_0, δθ_1)``: ``[-J_r⁻¹(φ)ᵀ, -T I, -T²/2 I, J_r⁻¹(φ)] / s`` with
    φ = Log(q_0* ⊗ q_1), s = σ_q T^{3/2}/2, from ``Log(Exp(-δθ_0) Exp(φ) Exp(δθ_1))``.
    """
    t = dt[..., None]
    phi = so3_log(quat_mul(quat_conj(q0), q1))
    scale = 0.5 * density * t**1.5
    r = (phi - t * omega0 - 0.5 * t * t * alpha0) / scale
    j_inv = inverse_right_jacobian(phi)
    blocks = (-j_inv.mT, _eye(phi, -dt), _eye(phi, -0.5 * dt * dt), j_inv)
    return r, torch.cat(blocks, -1) / scale[..., None]


def angular_rate_dynamics(
    omega0: Tensor, alpha0: Tensor, omega1: Tensor, dt: Tensor, density: float
) -> Tensor:
    """``ω_{t+T} - (ω_t + T α_t)`` over ``σ_ω √T``."""
    t = dt[..., None]
    return (omega1 - omega0 - t * alpha0) / (density * torch.sqrt(t))


def zero_velocity(v_l: Tensor, sigma: float) -> Tensor:
    """Eq 9: ``v_L / σ_v0`` at a stance sample."""
    return v_l / sigma


def zero_angular_rate(omega_b: Tensor, sigma: float) -> Tensor:
    """Eq 10: ``ω_B / σ_ω0`` at a stance sample."""
    return omega_b / sigma


def zero_height(p_l: Tensor, sigma: float) -> Tensor:
    """Eq 11: ``p_z / σ_pz0`` at a stance sample (flat floor), shape ``(..., 1)``."""
    return p_l[..., 2:] / sigma


def equal_height(p0: Tensor, p1: Tensor, sigma: float) -> Tensor:
    """``(p_z,t+T - p_z,t) / σ_pz0`` between consecutive stance samples (stairs, ramps)."""
    return (p1[..., 2:] - p0[..., 2:]) / sigma


def prior_position(p_l: Tensor, sigma: float) -> Tensor:
    """First position at the origin of L: ``p_L / σ``."""
    return p_l / sigma


def prior_orientation(q_lb: Tensor, q_ref: Tensor, inv_sigma: Tensor) -> Tensor:
    """First orientation: ``log(q_lb ⊗ q_ref*) ⊙ (1/σ_tilt, 1/σ_tilt, 1/σ_yaw)``.

    The error is a rotation vector in L (left error), so its z component is the heading error
    and x, y the tilt error; ``inv_sigma (3,)``.
    """
    return so3_log(quat_mul(q_lb, quat_conj(q_ref))) * inv_sigma


def prior_orientation_jacobian(
    q_lb: Tensor, q_ref: Tensor, inv_sigma: Tensor
) -> tuple[Tensor, Tensor]:
    """:func:`prior_orientation` and its Jacobian ``(..., 3, 3)`` in δθ.

    ``diag(1/σ) J_r⁻¹(φ) R(q_ref)``, from ``q ⊕ δθ ⊗ q_ref* = Exp(φ) Exp(R(q_ref) δθ)``.
    """
    phi = so3_log(quat_mul(q_lb, quat_conj(q_ref)))
    jac = inverse_right_jacobian(phi) @ quat_to_matrix(q_ref)
    return phi * inv_sigma, inv_sigma[..., None] * jac


def prior_bias(b: Tensor, sigma: float) -> Tensor:
    """Weak prior on a first bias: ``b / σ`` (around zero)."""
    return b / sigma
