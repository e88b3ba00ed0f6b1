"""Levenberg-Marquardt on the block-tridiagonal smoothing problem, batched over walks.

Each iteration solves, for every walk b still running,

    (H + λ_b D) δ = -g,     D = clamp(diag(H), min_diagonal, ∞)   (``damping: marquardt``)
                            D = I                                  (``damping: identity``)

by a block-tridiagonal Cholesky factorization (:mod:`pdr.smooth.blocktri`, method chosen by
``linear_solver``), tries ``x ⊕ δ`` and computes the gain
ratio ``ρ = (F(x) - F(x ⊕ δ)) / (L(0) - L(δ))`` with the predicted decrease
``L(0) - L(δ) = ½ (λ δᵀDδ - gᵀδ)`` (F = ½ Σ ρ(‖r‖²)). The step is accepted where ρ > 0 and λ is
updated by Nielsen's rule: accepted ``λ ← λ · max(1/3, 1 - (2ρ - 1)³), ν ← 2``; rejected (or
H + λD not positive definite, or a non-finite trial cost) ``λ ← λ ν, ν ← 2ν``.

Stopping rules per walk (F before, F' after a trial step; ‖·‖ Euclidean over all nodes):

* converged (ftol): ``|F - F'| <= ftol · F`` for a trial step whose factorization succeeded and
  whose cost is finite (accepted or not: a step that changes the cost by less than that
  cannot be told from round-off), or a predicted decrease ``L(0) - L(δ) <= ftol · F`` (no step
  can gain more);
* converged (xtol): ``‖δ‖ <= xtol · (‖x‖ + xtol)``, ‖x‖ the norm of every variable but q;
* converged (gtol): ``max_j |g_j| / sqrt(D_j · 2F) <= gtol`` at the current linearization
  point, ``D_j = max(H_jj, min_diagonal)``: the largest cosine between the residual vector and a
  column of J (MINPACK's rule), free of the units of the variables and of the cost's scale;
* max_iterations: ``max_iterations`` steps (accepted or rejected) taken;
* failed: a non-finite cost at the start, or λ > ``max_damping`` (singular or diverging).

ftol, xtol and gtol are raised to at least 10 ε of the state's dtype (ε = 2.2e-16 in float64,
1.2e-7 in float32): below that the cost, the step and the gradient are round-off. The cost, H,
g, the factorization and δ are float64 whatever the state's dtype
(:data:`pdr.smooth.problem.SYSTEM_DTYPE`; δ is rounded to the state's dtype before ``x ⊕ δ``),
so λ, ``initial_damping`` and ``max_damping`` mean the same in every dtype. A failed walk keeps
its last finite iterate; the solver itself never turns a finite state into NaN.

Memory: with ``"seq"`` the factor overwrites H's blocks (then H is rebuilt, at the same state,
only after an iteration that accepted no step); every linearization refills the previous one's
tensors instead of allocating new ones.

The last factorization is kept for the marginals (:mod:`pdr.smooth.uncertainty`) instead of a
final linearization and factorization when every walk converged and every walk's last damping
was ``λ ≤`` :data:`REUSE_DAMPING` with ``damping: marquardt``: that factor is of
``H(x) + λ diag(H(x))`` at the iterate x before the last (converged, so negligibly small)
step, which changes the marginal variances by a relative ``O(λ)`` plus the step's effect on J.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import torch

from pdr.smooth.blocktri import BlockTriFactor, blocktri_cholesky, choose_method
from pdr.smooth.config import SolverOptions
from pdr.smooth.problem import Linearization, Problem, _sync
from pdr.smooth.state import SmootherState

Tensor = torch.Tensor

#: Largest Marquardt damping λ at which the last factor of ``H + λ diag(H)`` stands in for H's.
REUSE_DAMPING = 1e-9


class Status(IntEnum):
    """Outcome of the solver for one walk."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    FAILED = 2


@dataclass
class IterationInfo:
    """What the callback sees after each iteration (per walk tensors, ``(B,)``)."""

    iteration: int
    cost: Tensor
    step_norm: Tensor
    damping: Tensor
    accepted: Tensor
    elapsed: float


@dataclass
class SolverResult:
    """Result of :func:`levenberg_marquardt`.

    Attributes:
        state: the estimate.
        status: per walk.
        reason: per walk, which rule ended it (``"ftol"``, ``"xtol"``, ``"gtol"``, …).
        iterations: per walk, LM iterations taken.
        cost_history: per walk, the cost at the start and after every accepted step.
        linearization: the (undamped) system at the returned state, or None where
            ``last_factor`` is given instead.
        last_factor: the factor of the last damped system, kept for the marginals when every
            walk converged with damping ≤ :data:`REUSE_DAMPING` (module docstring), else None.
        timings: seconds: ``residuals_jacobians``, ``assembly``, ``linear_solve``, ``total``.
    """

    state: SmootherState
    status: list[Status]
    reason: list[str]
    iterations: list[int]
    cost_history: list[list[float]]
    linearization: Linearization | None
    last_factor: BlockTriFactor | None = None
    timings: dict[str, float] = field(default_factory=dict)


def _damping_diag(lin: Linearization, options: SolverOptions) -> Tensor:
    d = lin.diag.diagonal(dim1=-2, dim2=-1)
    if options.damping == "identity":
        return torch.ones_like(d)
    return d.clamp(min=options.min_diagonal)


def levenberg_marquardt(
    problem: Problem,
    state: SmootherState,
    options: SolverOptions,
    callback: Callable[[IterationInfo], None] | None = None,
) -> SolverResult:
    """Minimize the problem's cost from ``state`` (see the module docstring for the rules)."""
    start = time.perf_counter()
    solve_time = 0.0
    device = state.p_l.device
    lin = problem.linearize(state)
    b = lin.cost.shape[0]
    floor = 10.0 * torch.finfo(state.p_l.dtype).eps
    ftol, xtol, gtol = (max(tol, floor) for tol in (options.ftol, options.xtol, options.gtol))
    cost = lin.cost
    status = [Status.MAX_ITERATIONS] * b
    reason = ["max_iterations"] * b
    active = torch.isfinite(cost)
    for i in torch.nonzero(~active).flatten().tolist():
        status[i], reason[i] = Status.FAILED, "non-finite initial cost"
    history = [[float(c)] for c in cost]
    iterations = [0] * b
    lam = torch.full_like(cost, options.initial_damping)
    nu = torch.full_like(cost, 2.0)

    def mark(sel: Tensor, st: Status, why: str) -> None:
        for i in torch.nonzero(sel & active).flatten().tolist():
            status[i], reason[i] = st, why

    method = choose_method(options.linear_solver, b, lin.grad.shape[-1], device)
    overwrite = method == "seq"
    grad = lin.grad
    spent: Linearization | None = None  # blocks overwritten by the factor, kept as buffers
    last_factor: BlockTriFactor | None = None
    g_hit = _gradient_cosine(lin, options) <= gtol
    mark(g_hit, Status.CONVERGED, "gtol")
    active = active & ~g_hit
    for it in range(options.max_iterations):
        if not bool(active.any()):
            break
        if lin is None:  # the last factor overwrote H and no step was accepted: rebuild it
            lin = problem.linearize(state, reuse=spent)
            spent, grad = None, lin.grad
        t0 = time.perf_counter()
        dmp = _damping_diag(lin, options)
        # Damp H in place (no second (B, N, n, n)); "seq" factors it in place (H is lost and
        # rebuilt where needed), "cr" leaves it and its diagonal is restored exactly.
        diagonal = lin.diag.diagonal(dim1=-2, dim2=-1)
        undamped = None if overwrite else diagonal.clone()
        diagonal.add_(lam[:, None, None] * dmp)
        factor = blocktri_cholesky(lin.diag, lin.sub, method, overwrite=overwrite)
        delta = factor.solve(-lin.grad)
        if overwrite:
            spent, lin = lin, None
        else:
            diagonal.copy_(undamped)
        ok = factor.ok & active
        lam_factor = lam
        delta = torch.where(ok[:, None, None], delta, torch.zeros_like(delta))
        _sync(device)
        solve_time += time.perf_counter() - t0
        trial = state.retract(delta.to(state.p_l.dtype))
        new_cost = problem.cost(trial)
        pred = 0.5 * ((lam[:, None, None] * dmp * delta * delta).flatten(1).sum(-1)
                      - (grad * delta).flatten(1).sum(-1))  # fmt: skip
        rho = (cost - new_cost) / torch.where(pred > 0, pred, torch.ones_like(pred))
        accept = ok & torch.isfinite(new_cost) & (pred > 0) & (rho > 0)
        step = torch.linalg.vector_norm(delta.flatten(1), dim=-1)
        for i in torch.nonzero(active).flatten().tolist():
            iterations[i] += 1
        # λ update (Nielsen); only running walks change.
        lam_acc = lam * torch.clamp(1.0 - (2.0 * rho - 1.0) ** 3, min=1.0 / 3.0)
        lam = torch.where(accept, lam_acc, torch.where(active, lam * nu, lam))
        nu = torch.where(accept, torch.full_like(nu, 2.0), torch.where(active, nu * 2.0, nu))
        same = torch.isfinite(new_cost) & ((cost - new_cost).abs() <= ftol * cost)
        ftol_hit = active & ok & ((pred <= ftol * cost) | same)
        xtol_hit = accept & (step <= xtol * (state.additive_norm() + xtol))
        state = trial.select(accept, state)
        cost = torch.where(accept, new_cost, cost)
        for i in torch.nonzero(accept).flatten().tolist():
            history[i].append(float(cost[i]))
        mark(ftol_hit, Status.CONVERGED, "ftol")
        mark(xtol_hit & ~ftol_hit, Status.CONVERGED, "xtol")
        failed = active & ~accept & (lam > options.max_damping)
        mark(failed, Status.FAILED, "damping exceeded max_damping (singular or diverging)")
        active = active & ~ftol_hit & ~xtol_hit & ~failed
        finished = not bool(active.any()) or it + 1 == options.max_iterations
        if finished and _reusable(status, lam_factor, options):
            last_factor = factor
        del factor
        if last_factor is None and bool(accept.any()):
            lin = problem.linearize(state, reuse=lin if lin is not None else spent)
            spent = None
            grad = lin.grad
            g_hit = active & (_gradient_cosine(lin, options) <= gtol)
            mark(g_hit, Status.CONVERGED, "gtol")
            active = active & ~g_hit
        if callback is not None:
            callback(IterationInfo(it + 1, cost, step, lam, accept, time.perf_counter() - start))
    if last_factor is not None:
        lin = None  # stale (cr: at the iterate before the last step) or overwritten (seq)
    elif lin is None:
        lin = problem.linearize(state, reuse=spent)
    timings = dict(problem.timings)
    timings["linear_solve"] = solve_time
    timings["total"] = time.perf_counter() - start
    return SolverResult(state, status, reason, iterations, history, lin, last_factor, timings)


def _gradient_cosine(lin: Linearization, options: SolverOptions) -> Tensor:
    """``(B,)`` ``max_j |g_j| / sqrt(D_jj · 2F)``, D = clamp(diag(H), min_diagonal, ∞)."""
    d = lin.diag.diagonal(dim1=-2, dim2=-1).clamp(min=options.min_diagonal)
    cos = (lin.grad.abs() / d.sqrt()).flatten(1).amax(-1)
    return cos / torch.sqrt(2.0 * lin.cost).clamp(min=torch.finfo(lin.cost.dtype).tiny)


def _reusable(status: list[Status], lam: Tensor, options: SolverOptions) -> bool:
    """Whether the last factor may stand in for the final system's (module docstring)."""
    converged = all(s == Status.CONVERGED for s in status)
    return converged and options.damping == "marquardt" and bool((lam <= REUSE_DAMPING).all())
