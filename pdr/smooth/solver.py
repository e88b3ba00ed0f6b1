"""Levenberg-Marquardt on the block-tridiagonal smoothing problem, batched over walks.

Each iteration solves, for every walk b still running,

    (H + λ_b D) δ = -g,     D = clamp(diag(H), min_diagonal, ∞)   (``damping: marquardt``)
                            D = I                                  (``damping: identity``)

by a block-tridiagonal Cholesky factorization (:mod:`pdr.smooth.blocktri`, method chosen by
``linear_solver``), tries ``x ⊕ δ`` and computes the gain
ratio ``ρ = (F(x) - F(x ⊕ δ)) / (L(0) - L(δ))`` with the predicted decrease
``L(0) - L(δ) = ½ (λ δᵀDδ - gᵀδ)`` (F = ½ Σ ρ(‖r‖²), dimensionless: the residuals are
whitened). The step is accepted where ρ > 0 and λ is updated by Nielsen's rule
(:class:`NielsenDamping`): accepted ``λ ← λ · max(1/3, 1 - (2ρ - 1)³), ν ← 2``; rejected (or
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
* failed: a non-finite cost at the start, or λ > ``max_damping`` after a rejected step
  (singular or diverging; this wins over an ftol met by that same step).

ftol, xtol and gtol are raised to at least 10 ε of the state's dtype (ε = 2.2e-16 in float64,
1.2e-7 in float32): below that the cost, the step and the gradient are round-off. The cost, H,
g, the factorization and δ are float64 whatever the state's dtype
(:data:`pdr.smooth.problem.SYSTEM_DTYPE`; δ is rounded to the state's dtype before ``x ⊕ δ``),
so λ, ``initial_damping`` and ``max_damping`` mean the same in every dtype. A failed walk keeps
its last finite iterate; the solver itself never turns a finite state into NaN.

Memory: the blocks of H are the run's one ``O(N n²)`` buffer. Every linearization refills the
previous one's tensors instead of allocating new ones; λD is added to H's diagonal in place
(``"cr"`` restores it exactly afterwards); ``"seq"`` factors H in place, so that the buffer then
holds the factor of H + λD, and H is rebuilt, at the same state, only after an iteration that
accepted no step (after an accepted one the next linearization refills it anyway).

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

from pdr.smooth.blocktri import BlockTriFactor, Method, blocktri_factor_solve, choose_method
from pdr.smooth.config import SolverOptions
from pdr.smooth.device import sync
from pdr.smooth.problem import Linearization, Problem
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
    """What the callback sees after each iteration (per walk tensors, ``(B,)``).

    Attributes:
        iteration: 1 for the first iteration.
        cost: F after the iteration (dimensionless, whitened residuals).
        step_norm: ‖δ‖ of the trial step (tangent coordinates, mixed units), 0 where the
            factorization failed.
        damping: λ for the next iteration.
        accepted: whether the trial step was taken.
        elapsed: seconds since the solver started.
    """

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


@dataclass
class NielsenDamping:
    """The damping ``λ D`` added to H, and Nielsen's update of λ after each trial step.

    D is Marquardt's scaling ``clamp(diag(H), min_diagonal, ∞)`` (``"marquardt"``: λ is relative
    to each variable's own curvature, free of its units) or Levenberg's ``I`` (``"identity"``: λ
    in the units of H). λ follows H. B. Nielsen's rule ("Damping parameter in Marquardt's
    method", IMM-REP-1999-05, DTU; Madsen, Nielsen & Tingleff, "Methods for non-linear least
    squares problems", 2004, §3.2), ρ the gain ratio of the step:

    * accepted: ``λ ← λ · max(1/3, 1 - (2ρ - 1)³)``, ``ν ← 2`` (ρ ≈ 1 divides λ by 3, ρ ≈ ½ keeps
      it, ρ → 0 doubles it);
    * rejected: ``λ ← λ ν``, ``ν ← 2ν`` (λ grows ever faster while steps keep failing).

    Walks that no longer run keep their λ and ν.

    Attributes:
        scaling: ``"marquardt"`` or ``"identity"`` (:attr:`SolverOptions.damping`).
        min_diagonal: lower clamp of diag(H) in Marquardt's D.
        lam: ``(B,)`` λ per walk.
        nu: ``(B,)`` the factor ν by which a rejected step multiplies λ.
    """

    scaling: str
    min_diagonal: float
    lam: Tensor
    nu: Tensor

    @classmethod
    def start(cls, options: SolverOptions, like: Tensor) -> NielsenDamping:
        """λ = ``options.initial_damping`` and ν = 2 for every walk of ``like (B,)``."""
        lam = torch.full_like(like, options.initial_damping)
        return cls(options.damping, options.min_diagonal, lam, torch.full_like(like, 2.0))

    def matrix(self, lin: Linearization) -> Tensor:
        """``(B, N, n)`` the diagonal of D at ``lin`` (read before H is damped)."""
        d = lin.diag.diagonal(dim1=-2, dim2=-1)
        if self.scaling == "identity":
            return torch.ones_like(d)
        return d.clamp(min=self.min_diagonal)

    def update(self, rho: Tensor, accepted: Tensor, running: Tensor) -> None:
        """Nielsen's rule for gain ratios ``rho``; ``accepted``, ``running`` ``(B,)`` bool."""
        lam_accepted = self.lam * torch.clamp(1.0 - (2.0 * rho - 1.0) ** 3, min=1.0 / 3.0)
        lam_rejected = torch.where(running, self.lam * self.nu, self.lam)
        nu_rejected = torch.where(running, self.nu * 2.0, self.nu)
        self.lam = torch.where(accepted, lam_accepted, lam_rejected)
        self.nu = torch.where(accepted, torch.full_like(self.nu, 2.0), nu_rejected)


@dataclass
class _Walks:
    """Per-walk bookkeeping of a run: which walks still iterate and how each one ended."""

    running: Tensor  # (B,) bool
    status: list[Status]
    reason: list[str]
    iterations: list[int]
    history: list[list[float]]

    @classmethod
    def start(cls, cost: Tensor) -> _Walks:
        """Every walk running except those whose initial cost is not finite (failed)."""
        b = cost.shape[0]
        walks = cls(
            running=torch.ones_like(cost, dtype=torch.bool),
            status=[Status.MAX_ITERATIONS] * b,
            reason=["max_iterations"] * b,
            iterations=[0] * b,
            history=[[float(c)] for c in cost],
        )
        walks.stop(~torch.isfinite(cost), Status.FAILED, "non-finite initial cost")
        return walks

    def any_running(self) -> bool:
        return bool(self.running.any())

    def stop(self, sel: Tensor, status: Status, why: str) -> None:
        """End the running walks of ``sel`` with ``status`` (later calls leave them alone)."""
        for i in torch.nonzero(sel & self.running).flatten().tolist():
            self.status[i], self.reason[i] = status, why
        self.running = self.running & ~sel

    def count_iteration(self) -> None:
        for i in torch.nonzero(self.running).flatten().tolist():
            self.iterations[i] += 1

    def record(self, accepted: Tensor, cost: Tensor) -> None:
        """Append the cost of the walks whose step was accepted to their history."""
        for i in torch.nonzero(accepted).flatten().tolist():
            self.history[i].append(float(cost[i]))


def levenberg_marquardt(
    problem: Problem,
    state: SmootherState,
    options: SolverOptions,
    callback: Callable[[IterationInfo], None] | None = None,
    keep_bounded_factor: bool = False,
) -> SolverResult:
    """Minimize the problem's cost from ``state`` (the rules: module docstring).

    Args:
        problem: the factors of B walks (:func:`pdr.smooth.problem.build_problem`).
        state: the start.
        options: tolerances, damping and linear solver.
        callback: called after every iteration.
        keep_bounded_factor: keep the last factor (under the damping condition of the module
            docstring) also where ``max_iterations`` ended a walk: for a solve that is one of a
            sequence from warm starts (the fixed-lag smoother's updates), whose marginals may
            come from the iterate before its last step.
    """
    start = time.perf_counter()
    solve_s = 0.0
    device = state.p_l.device
    ftol, xtol, gtol = _tolerances(options, state.p_l.dtype)
    # lin is the system at `state`; its blocks are the run's one O(N n²) buffer (module
    # docstring). `factored`: an in-place ("seq") factorization has replaced H in those blocks by
    # the factor of H + λD; lin.cost and lin.grad stay valid, the next linearization refills it.
    lin = problem.linearize(state)
    factored = False
    cost = lin.cost
    walks = _Walks.start(cost)
    damping = NielsenDamping.start(options, cost)
    method = choose_method(options.linear_solver, device)
    last_factor: BlockTriFactor | None = None
    walks.stop(_gradient_cosine(lin, options) <= gtol, Status.CONVERGED, "gtol")
    for it in range(options.max_iterations):
        if not walks.any_running():
            break
        if factored:  # no step accepted since H was factored in place: rebuild it, same state
            lin, factored = problem.linearize(state, reuse=lin), False
        t0 = time.perf_counter()
        d = damping.matrix(lin)
        lam = damping.lam  # the λ of this iteration's factor
        factor, delta = _damped_step(lin, lam, d, method)
        factored = method == "seq"
        ok = factor.ok & walks.running
        delta.masked_fill_(~ok[:, None, None], 0.0)
        sync(device)
        solve_s += time.perf_counter() - t0
        trial = state.retract(delta.to(state.p_l.dtype))
        new_cost = problem.cost(trial)
        pred = _predicted_decrease(lam, d, delta, lin.grad)
        rho = (cost - new_cost) / torch.where(pred > 0, pred, torch.ones_like(pred))
        accept = ok & torch.isfinite(new_cost) & (pred > 0) & (rho > 0)
        step = torch.linalg.vector_norm(delta.flatten(1), dim=-1)
        walks.count_iteration()
        damping.update(rho, accept, walks.running)
        same = torch.isfinite(new_cost) & ((cost - new_cost).abs() <= ftol * cost)
        ftol_hit = ok & ((pred <= ftol * cost) | same)
        xtol_hit = accept & (step <= xtol * (state.additive_norm() + xtol))
        failed = walks.running & ~accept & (damping.lam > options.max_damping)
        state = trial.select(accept, state)
        cost = torch.where(accept, new_cost, cost)
        walks.record(accept, cost)
        walks.stop(failed, Status.FAILED, "damping exceeded max_damping (singular or diverging)")
        walks.stop(ftol_hit, Status.CONVERGED, "ftol")
        walks.stop(xtol_hit, Status.CONVERGED, "xtol")
        finished = not walks.any_running() or it + 1 == options.max_iterations
        if finished and _reusable(walks.status, lam, options, keep_bounded_factor):
            last_factor = factor
        del factor
        if last_factor is None and bool(accept.any()):
            lin, factored = problem.linearize(state, reuse=lin), False
            walks.stop(_gradient_cosine(lin, options) <= gtol, Status.CONVERGED, "gtol")
        if callback is not None:
            elapsed = time.perf_counter() - start
            callback(IterationInfo(it + 1, cost, step, damping.lam, accept, elapsed))
    if last_factor is not None:
        final = None  # stale ("cr": at the iterate before the last step) or overwritten ("seq")
    elif factored:
        final = problem.linearize(state, reuse=lin)
    else:
        final = lin
    timings = dict(problem.timings)
    timings["linear_solve"] = solve_s
    timings["total"] = time.perf_counter() - start
    return SolverResult(
        state=state,
        status=walks.status,
        reason=walks.reason,
        iterations=walks.iterations,
        cost_history=walks.history,
        linearization=final,
        last_factor=last_factor,
        timings=timings,
    )


def _tolerances(options: SolverOptions, dtype: torch.dtype) -> tuple[float, float, float]:
    """ftol, xtol, gtol raised to at least 10 ε of ``dtype`` (module docstring)."""
    floor = 10.0 * torch.finfo(dtype).eps
    ftol, xtol, gtol = (max(tol, floor) for tol in (options.ftol, options.xtol, options.gtol))
    return ftol, xtol, gtol


def _damped_step(
    lin: Linearization, lam: Tensor, d: Tensor, method: Method
) -> tuple[BlockTriFactor, Tensor]:
    """Factor ``H + λD`` and solve ``(H + λD) δ = -g``: the factor and δ ``(B, N, n)``.

    λD is added to ``lin.diag`` in place (no second ``(B, N, n, n)`` tensor). ``"seq"`` factors
    the blocks in place too (they hold the factor afterwards, H is lost); ``"cr"`` leaves them,
    and their diagonal is restored exactly from a copy.
    """
    overwrite = method == "seq"
    diagonal = lin.diag.diagonal(dim1=-2, dim2=-1)
    undamped = None if overwrite else diagonal.clone()
    diagonal.add_(lam[:, None, None] * d)
    factor, delta = blocktri_factor_solve(lin.diag, lin.sub, -lin.grad, method, overwrite)
    if undamped is not None:
        diagonal.copy_(undamped)
    return factor, delta


def _predicted_decrease(lam: Tensor, d: Tensor, delta: Tensor, grad: Tensor) -> Tensor:
    """``(B,)`` ``L(0) - L(δ) = ½ (λ δᵀDδ - gᵀδ)``, for δ solving ``(H + λD) δ = -g``."""
    damped = lam * torch.einsum("bkn,bkn->b", d * delta, delta)
    return 0.5 * (damped - torch.einsum("bkn,bkn->b", grad, delta))


def _gradient_cosine(lin: Linearization, options: SolverOptions) -> Tensor:
    """``(B,)`` ``max_j |g_j| / sqrt(D_jj · 2F)``, D = clamp(diag(H), min_diagonal, ∞)."""
    d = lin.diag.diagonal(dim1=-2, dim2=-1).clamp(min=options.min_diagonal)
    # in place: two (B, N, n) temporaries (d and |g|), not four
    cos = d.sqrt_().reciprocal_().mul_(lin.grad.abs()).flatten(1).amax(-1)
    return cos / torch.sqrt(2.0 * lin.cost).clamp(min=torch.finfo(lin.cost.dtype).tiny)


def _reusable(status: list[Status], lam: Tensor, options: SolverOptions, bounded: bool) -> bool:
    """Whether the last factor may stand in for the final system's (module docstring).

    ``bounded``: also where the iteration bound ended a walk.
    """
    ended = (Status.CONVERGED, Status.MAX_ITERATIONS) if bounded else (Status.CONVERGED,)
    converged = all(s in ended for s in status)
    return converged and options.damping == "marquardt" and bool((lam <= REUSE_DAMPING).all())
