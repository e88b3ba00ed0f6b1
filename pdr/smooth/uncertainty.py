"""Marginal standard deviations at the solution, from the diagonal blocks of H⁻¹.

At the MAP estimate the Gauss-Newton matrix H = JᵀJ (whitened) is the information matrix of the
linearized problem; its inverse's diagonal blocks (selected inversion,
:class:`pdr.smooth.blocktri.BlockTriFactor.marginal_variances`, O(N)) are the marginal
covariances of each node's tangent vector (see :mod:`pdr.smooth.state` for the layout). Only
what the reported std need is kept: the diagonal of every block and its 3 × 3 attitude block.

Heading: ``std_yaw = sqrt(j Σ_θθ jᵀ)`` with ``j = ∂ yaw(q ⊗ exp(δθ)) / ∂δθ`` at δθ = 0 (by
autograd), i.e. the body-frame attitude covariance mapped through the linearized z-y-x
Euler yaw about L's z axis (for a level body, ``j`` is the third row of R_LB).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pdr.geometry.quaternion import quat_mul, quat_yaw, so3_exp
from pdr.smooth.blocktri import BlockTriFactor, MethodChoice, blocktri_cholesky, choose_method
from pdr.smooth.problem import Linearization
from pdr.smooth.state import SmootherState, tangent_index

Tensor = torch.Tensor


@dataclass
class Marginals:
    """Marginal standard deviations per node.

    Attributes:
        p_l: ``(B, N, 3)`` m.
        yaw: ``(B, N)`` rad, heading about L's z axis.
        b_g: ``(B, N, K, 3)`` rad/s; b_a ``(B, N, K, 3)`` m/s².
        ok: ``(B,)`` bool, False where H was not positive definite (std reported as zeros).
    """

    p_l: Tensor
    yaw: Tensor
    b_g: Tensor
    b_a: Tensor
    ok: Tensor


def yaw_jacobian(q_lb: Tensor) -> Tensor:
    """``(..., 3)`` derivative of the heading of ``q_lb ⊗ exp(δθ)`` w.r.t. δθ at 0.

    One backward pass over every node at once (each heading depends on its own δθ only).
    """
    flat = q_lb.detach().reshape(-1, 4)
    delta = flat.new_zeros(flat.shape[0], 3, requires_grad=True)
    with torch.enable_grad():
        (j,) = torch.autograd.grad(quat_yaw(quat_mul(flat, so3_exp(delta))).sum(), delta)
    return j.reshape(*q_lb.shape[:-1], 3)


def system_factor(lin: Linearization, method: MethodChoice = "auto") -> BlockTriFactor:
    """Cholesky factor of the undamped system ``lin``, formed in place (``lin`` is spent)."""
    chosen = choose_method(method, lin.grad.device)
    return blocktri_cholesky(lin.diag, lin.sub, chosen, overwrite=True)


def marginals(factor: BlockTriFactor, state: SmootherState) -> Marginals:
    """Marginal std of position, heading and every bias from the factor of H at the estimate.

    Args:
        factor: :func:`system_factor` of the system at the estimate, or the solver's
            ``last_factor`` (:mod:`pdr.smooth.solver`); ``"seq"``, the CPU's choice, needs
            ``O(N n)`` memory for the result.
        state: the estimate.
    """
    b, num = state.p_l.shape[:2]
    k = state.n_sensors
    iq = tangent_index("q_lb", k)
    var, p_th = factor.marginal_variances(slice(iq, iq + 3))
    ok = factor.ok
    var = var.clamp(min=0.0)
    j = yaw_jacobian(state.q_lb).to(p_th)
    var_yaw = torch.einsum("...i,...ij,...j->...", j, p_th, j).clamp(min=0.0)
    ig, ia = tangent_index("b_g", k), tangent_index("b_a", k)
    return Marginals(
        p_l=var[..., 0:3].sqrt(),
        yaw=var_yaw.sqrt(),
        b_g=var[..., ig : ig + 3 * k].reshape(b, num, k, 3).sqrt(),
        b_a=var[..., ia : ia + 3 * k].reshape(b, num, k, 3).sqrt(),
        ok=ok,
    )


def determination(
    std_b: Tensor, mask: Tensor, prior_sigma: float, weak_ratio: float
) -> tuple[Tensor, Tensor]:
    """How well the data determine each bias, relative to its prior.

    Args:
        std_b: ``(B, N, K, 3)`` marginal std of a bias.
        mask: ``(B, N)`` real nodes.
        prior_sigma: the bias prior's std.
        weak_ratio: threshold on the ratio.

    Returns:
        ``(ratio, weak)``: ``(B, K, 3)`` median over the walk of ``std / prior_sigma``, and
        ``ratio > weak_ratio`` (weakly determined: mostly the prior speaks).
    """
    ratios = []
    for i in range(std_b.shape[0]):
        ratios.append(std_b[i][mask[i]].median(dim=0).values / prior_sigma)
    ratio = torch.stack(ratios)
    return ratio, ratio > weak_ratio
