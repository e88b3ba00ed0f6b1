"""The smoother's optimum differentiated in its stance weights (implicit function theorem).

At the converged state x* of the soft-stance problem the cost's gradient vanishes,
∇ₓC(x*, w) = 0, so for a loss L(x*) of the estimate

    dL/dw = −λᵀ ∂(∇ₓC)/∂w,   H λ = ∂L/∂x,

with H the Gauss-Newton matrix at x* (undamped): one more linearization and one
block-tridiagonal solve, whatever the number of LM iterations. A stance pseudo-measurement of
sample k enters the cost as ½ w_k ‖r_k‖² (its residual rows are scaled by √w_k; the equal-height
residual of samples k, k+1 by √min(w_k, w_{k+1})), so ∂(∇ₓC)/∂w_k = J_kᵀ r_k and
dL/dw_k = −(J_k λ)·r_k.

Approximations, checked against finite differences in ``tests/unit/smooth/test_implicit.py``: H
is the Gauss-Newton matrix, not the Hessian (the terms Σ r ∇²r are left out: small where the
residuals are); the robust loss must be off (with IRLS the Gauss-Newton matrix is not even that);
the EKF start and the orientation prior's reference, which depend on the 0/1 mask, are held.
"""

from __future__ import annotations

import torch

from pdr.smooth.blocktri import blocktri_cholesky
from pdr.smooth.problem import Problem
from pdr.smooth.state import SmootherState, tangent_index

Tensor = torch.Tensor

#: The factors weighted by the stance weights (``build_problem``).
STANCE_FACTORS = ("zero_velocity", "zero_angular_rate", "zero_height", "equal_height")


def stance_weight_gradient(
    problem: Problem, state: SmootherState, weights: Tensor, dl_dp: Tensor
) -> Tensor:
    """``dL/dw (B, N)`` from ``dL/dp_l (B, N, 3)`` at the converged ``state`` (module docstring).

    Args:
        problem: the problem ``state`` solves, built with the stance weights ``weights``
            (``build_problem``; no robust loss).
        state: its converged state x*.
        weights: ``(B, N)`` the stance weights w in [0, 1] the problem was built with.
        dl_dp: the loss's gradient with respect to the positions p_l of x*, 1/m.

    Returns:
        The gradient with respect to each sample's stance weight (0 on padding).
    """
    if problem.robust.loss != "none":
        raise ValueError("the implicit gradient needs the robust loss off (loss: none)")
    mask = problem.mask
    lin = problem.linearize(state)
    rhs = torch.zeros_like(lin.grad)
    i0 = tangent_index("p_l", problem.n_sensors)
    rhs[..., i0 : i0 + 3] = dl_dp.to(rhs) * mask[..., None]
    lam = blocktri_cholesky(lin.diag, lin.sub).solve(rhs)
    grad = torch.zeros(problem.batch, problem.nodes, dtype=lam.dtype, device=lam.device)
    for i, f in enumerate(problem.factors):
        if f.name not in STANCE_FACTORS:
            continue
        r, j_lam = problem.jacobian_product(i, state, lam)
        per_row = -(j_lam * r).sum(-1).reshape(problem.batch, -1)
        if f.span == "node":
            grad += per_row * mask
        else:  # a pair weighted by min(w_k, w_k+1): the gradient goes to the smaller weight
            w = weights.to(lam)
            pair = mask[:, :-1] & mask[:, 1:]
            left = (w[:, :-1] <= w[:, 1:]) & pair
            grad[:, :-1] += per_row * left
            grad[:, 1:] += per_row * (~left & pair)
    return grad
