"""The smoothing problem: factors wired to the data, Jacobians (analytic, autograd), assembly.

A :class:`Factor` is a residual function of :mod:`pdr.smooth.factors` bound to the variables it
touches (at node k and/or k+1), its per-node data and per-row weights. Its Jacobian blocks with
respect to the tangent perturbations of those variables (``x ⊕ δ`` at ``δ = 0``, see
:mod:`pdr.smooth.state`) come from the factor's analytic ``jacobian`` where it has one (the hot
factors: gyroscope, accelerometer, orientation dynamics, orientation prior), a linear factor's
of vector variables from its residual at unit inputs (:func:`_linear_jacobian`), else from
reverse-mode autograd over all rows (nodes × sensors) at once (:func:`_autograd_jacobian`): one
zero perturbation δ per row and variable, one backward pass per residual component. Rows are
independent (row m reads only its own node's values), so the gradient of a component's sum over
rows is, row by row, that row's own Jacobian row; no ``vmap`` (its per-op batching overhead was
about 50× here for ``so3_log``) and no ``torch.func`` (its first call imports ``torch._dynamo``,
3 s of every run's start-up).
Gauss-Newton blocks: diagonal blocks ``(B, N, n, n)``, sub-diagonal blocks ``H[k+1, k]``
``(B, N-1, n, n)`` and the gradient ``(B, N, n)``. No dense Jacobian or dense normal matrix
exists; a factor's Jacobian only has the columns of the variables it touches, in runs:
*shared* (adjacent body variables at node k or k+1; every variable of a factor that is not
per-sensor) and a per-sensor factor's *own* ones (a sensor's b_g or b_a; their 3K tangent
entries are the K sensors'). Per node, shared × shared is one batched product over the node's
S·R rows (S = K sensors or 1, R residuals); own × shared is the shared rows scaled by the own
block's diagonal d (own blocks are diagonal, e.g. ``-I/σ`` for a bias); own × own is ``d ⊙ d'``
on a diagonal (a row meets only its own sensor's entries). Each lands on a slice of the blocks
(and ``Jᵀr`` on a slice of the gradient): no index scatter, no n × n product per row. On CPU
the adds into the large blocks, not the products, are most of the assembly's time.

Row weights multiply residual and Jacobian rows: 0 drops a row (a NaN measurement, a padded
node, a non-stance sample), √p weights a soft stance pseudo-measurement, and the robust loss
adds IRLS weights √ρ'(‖r‖²) per residual block (a sensor's reading, or a stance sample's
pseudo-measurement). Linear factors (constant Jacobian) are differentiated once and their
Jacobian reused; those with constant weights too (no robust loss on them) have a constant
``JᵀJ``: the first linearization assembles it into the blocks and keeps their non-zero entries
compactly (``(B, N, nnz + 1)``, a zero column last); a later one gathers it into every entry of
the blocks (one pass, which also clears the rest) and adds only the other factors' ``JᵀJ`` and
every factor's ``Jᵀr``.

Precision: residuals and Jacobians are evaluated in the state's dtype (float32 or float64);
the cost, the Gauss-Newton blocks and the gradient are accumulated in float64
(:data:`SYSTEM_DTYPE`) whatever that dtype. The Jacobi-scaled H of a walk has a condition number
far above float32's 1/ε (the chains of the dynamics leave global modes, such as a drift of
position, curved only by the priors and the zero-velocity updates), so H rounded to float32, even
once, loses them: Levenberg-Marquardt then creeps along those modes and stops millimetres away
from the float64 estimate. A float32 Jacobian only perturbs the problem by O(ε) (the Jacobian of
a nearby problem); the sums are what must be wide (tests/unit/smooth/test_float32.py).

Memory model (bytes per node of the batch, n = 18 + 6K tangent dimensions; the system is float64
for a float32 state too):

* the system: ``diag`` ``n² · 8`` and ``sub`` by its structure (:class:`SubBlocks`: the
  18 × 18 body block and the 6K bias diagonal) ``(18² + 6K) · 8``: 16.9 KB at K = 4 (n = 42;
  dense sub-diagonal blocks took 28 KB), 357 KB at K = 32 (n = 210; dense 706 KB); allocated
  once and refilled by every later linearization;
* the LM factor: ``"seq"`` factors ``diag`` in place and reads ``sub`` (0 extra), ``"cr"``
  expands ``sub`` and keeps about ``2 n² · 8`` more; the marginals factor the final system in
  place (``"seq"``) and keep ``n + 9`` values;
* the constant factors' ``JᵀJ`` (compact, a few hundred to a few thousand values) and the
  cached Jacobians of the linear factors (about ``0.2 K`` KB: by their multiples of I where
  every block is one, :class:`_ScaledIdentities`);
* transient: the rows of one part of one factor (``chunk_nodes`` rows, e.g. 4,096 nodes of
  the accelerometer at K = 4: its Jacobian, weighted copy and products, ≈ ``1 K + 1`` KB per
  node of the part).

Peak ≈ ``(n² + 18² + 6K) · 8 + 2 K`` KB per node with ``"seq"`` plus ~0.4 GB of torch and the
walk itself; measured (``pdr bench``, docs/performance.md): K = 4, the 10-minute walk
(119,845 nodes); K = 32, a 40 s walk (7,901 nodes).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from pdr.data.walk import WalkBatch
from pdr.smooth import factors as F
from pdr.smooth.blocktri import SubBlocks
from pdr.smooth.config import Robust, SmootherConfig, SolverOptions
from pdr.smooth.device import sync
from pdr.smooth.state import (
    BODY_VARIABLES,
    SENSOR_VARIABLES,
    SmootherState,
    perturb,
    tangent_dim,
    tangent_index,
)

Tensor = torch.Tensor

#: dtype of the cost, the Gauss-Newton system and the step, whatever the state's (module docstring).
SYSTEM_DTYPE = torch.float64


@dataclass(frozen=True)
class VarRef:
    """A variable a factor touches: ``name`` at node ``k + offset`` (offset 0 or 1)."""

    name: str
    offset: int = 0


@dataclass(frozen=True)
class Factor:
    """One residual function applied at every node (or pair of nodes, or the first node).

    Attributes:
        name: a label.
        fn: ``fn(*variables, *data) -> (..., R)`` whitened residual.
        variables: the variables it touches, in ``fn``'s argument order.
        data: per-row data, each ``(M, ...)`` with ``M = B·N'·S`` rows (``N'`` nodes of its
            span, S = K for a per-sensor factor, else 1), flattened walk-major.
        weight: ``(M, R)`` row weights (0 drops a row).
        span: ``"node"`` (every node), ``"pair"`` (k, k+1 for k < N-1) or ``"first"`` (node 0).
        per_sensor: one residual block per sensor (variables b_g, b_a are that sensor's, its
            own variables, listed after the others). Its Jacobian in an own variable must be
            diagonal (3 residuals; e.g. ``-I/σ`` for a bias), which the assembly relies on and
            :func:`check_jacobians` checks.
        linear: the residual is affine in the tangent perturbation (Jacobian computed once).
        robust: the robust loss applies to its residual blocks.
        jacobian: optional analytic ``jacobian(*variables, *data) -> (r (M, R), J (M, R, D))``,
            the residual ``fn`` gives and its Jacobian in the tangent perturbations of
            ``variables`` (3 columns each, in order); None: autograd (the reference, which
            :func:`check_jacobians` compares it with).
        grouped: a per-sensor factor whose ``fn`` and ``jacobian`` broadcast over the sensors:
            the problem passes them a node's variables once, ``(M/K, 1, d)``, its own variables
            and data as ``(M/K, K, ...)``, and they return ``(M/K, K, R)`` (``(M/K, K, R, D)``)
            instead of K copies of every node's variables in rows.
    """

    name: str
    fn: Callable[..., Tensor]
    variables: tuple[VarRef, ...]
    data: tuple[Tensor, ...]
    weight: Tensor
    span: str
    per_sensor: bool = False
    linear: bool = False
    robust: bool = False
    jacobian: Callable[..., tuple[Tensor, Tensor]] | None = None
    grouped: bool = False


@dataclass(frozen=True)
class _Part:
    """Rows of a factor evaluated and assembled together (bounding the linearization's memory).

    Either whole walks ``walks`` (every node of the factor's span), or one walk's ``nodes``;
    ``rows`` are their rows of the factor's data (contiguous: rows are walk-major).
    """

    walks: slice
    nodes: slice
    rows: slice


@dataclass(frozen=True)
class _ScaledIdentities:
    """A Jacobian ``(M, 3, 3P)`` whose 3 × 3 blocks are all multiples of I, by the multiples.

    Most linear factors' Jacobians have this form (``±I/σ``, ``-dt I/σ``, …), so their cache
    takes P values per row instead of 9P (a third of a GB on a 10-minute walk).

    Attributes:
        scale: ``(M, P)`` the multiple of I of each block.
    """

    scale: Tensor

    @classmethod
    def of(cls, jac: Tensor) -> _ScaledIdentities | None:
        """``jac`` by its multiples where it has that form exactly, else None."""
        if jac.dim() != 3 or jac.shape[1] != 3 or jac.shape[2] % 3 or not len(jac):
            return None
        scale = jac[:, 0, 0::3]
        if not torch.equal(cls(scale).blocks(), jac):
            return None
        return cls(scale.clone())

    def blocks(self) -> Tensor:
        """The Jacobian ``(M, 3, 3P)``."""
        eye = torch.eye(3, dtype=self.scale.dtype, device=self.scale.device)
        return (self.scale[:, None, :, None] * eye[None, :, None, :]).flatten(2)


@dataclass(frozen=True)
class _Run:
    """Jacobian columns ``cols`` of a factor that enter tangent entries ``rows`` of node k + offset.

    Shared: body variables (every variable of a factor that is not per-sensor), the same
    entries for each of its rows at a node; adjacent ones merged. Own: a sensor's b_g or b_a
    (3 columns), ``rows`` spans all K sensors', sensor s's at ``rows.start + 3s``.
    """

    offset: int
    rows: slice
    cols: slice


@dataclass
class Linearization:
    """Gauss-Newton system at a state: ``H δ = -grad`` with ``H`` block-tridiagonal.

    Attributes:
        cost: ``(B,)`` ½ Σ ρ(‖r‖²) per walk.
        diag: ``(B, N, n, n)`` diagonal blocks of JᵀJ (identity on padded nodes).
        sub: the blocks ``H[k+1, k]`` by their structure (:class:`SubBlocks`: the 18 × 18 body
            block and the diagonal of the biases).
        grad: ``(B, N, n)`` Jᵀr.
    """

    cost: Tensor
    diag: Tensor
    sub: SubBlocks
    grad: Tensor


@dataclass(frozen=True)
class NodePrior:
    """A Gaussian prior on the first node, ``½ ‖R (x₀ ⊖ x̄) + e‖²``: marginalized nodes' information.

    The fixed-lag smoother (:mod:`pdr.smooth.fixed_lag`) keeps what the nodes leaving its window
    knew about the first remaining node as this prior: ``RᵀR`` is the Schur complement of their
    Gauss-Newton system onto that node, ``Rᵀe`` the reduced gradient, both at the linearization
    point ``x̄`` of the marginalization, which stays fixed (first-estimate Jacobians: the prior
    is linear in the tangent difference ``x₀ ⊖ x̄``; its Jacobian in the perturbation of x₀ is
    ``R`` with the rotation columns times ``J_r⁻¹(δθ)``).

    Attributes:
        mean: ``x̄``, a state of one walk and one node.
        r: ``(n, n)`` upper triangular, in the tangent layout of :mod:`pdr.smooth.state`.
        e: ``(n,)``.
    """

    mean: SmootherState
    r: Tensor
    e: Tensor

    def residual(self, state: SmootherState) -> tuple[Tensor, Tensor]:
        """``(r (1, n), J (1, n, n))`` at the first node of ``state`` (one walk), float64."""
        first = SmootherState(**{name: state.variable(name)[:, :1]
                                 for name in BODY_VARIABLES + SENSOR_VARIABLES})  # fmt: skip
        delta = self.mean.local(first)[:, 0].to(SYSTEM_DTYPE)
        r = delta @ self.r.mT + self.e
        iq = tangent_index("q_lb", state.n_sensors)
        jac = self.r.expand(len(delta), -1, -1).clone()
        jac[..., iq : iq + 3] = jac[..., iq : iq + 3] @ F.inverse_right_jacobian(
            delta[:, iq : iq + 3]
        )
        return r, jac


def _robust(loss: str, scale: float, s2: Tensor) -> tuple[Tensor, Tensor]:
    """``(ρ(s²), ρ'(s²))`` of the robust loss on squared block norms (ρ(s²) = s² for none)."""
    c2 = scale * scale
    if loss == "huber":
        s = torch.sqrt(s2)
        inside = s2 <= c2
        rho = torch.where(inside, s2, 2.0 * scale * s - c2)
        return rho, torch.where(inside, torch.ones_like(s), scale / torch.where(inside, 1.0, s))
    if loss == "cauchy":
        return c2 * torch.log1p(s2 / c2), 1.0 / (1.0 + s2 / c2)
    return s2, torch.ones_like(s2)


class Problem:
    """The weighted nonlinear least-squares problem of B walks (N nodes, K sensors).

    Attributes:
        factors: the factors.
        mask: ``(B, N)`` bool, real (not padded) nodes.
        prior: a Gaussian prior on the first node (one walk), or None.
        keep_constant: keep the constant factors' ``JᵀJ`` after the first linearization (False
            for a problem linearized once or twice, e.g. a fixed-lag update: compacting it
            costs more than assembling it again).
        timings: accumulated seconds, ``"residuals_jacobians"`` and ``"assembly"``.
    """

    def __init__(
        self,
        factors: list[Factor],
        mask: Tensor,
        n_sensors: int,
        robust: Robust,
        chunk: int,
        prior: NodePrior | None = None,
        keep_constant: bool = True,
    ):
        if prior is not None and mask.shape[0] != 1:
            raise ValueError("a node prior is for a problem of one walk")
        self.factors = factors
        self.prior = prior
        self.mask = mask
        self.batch, self.nodes = mask.shape
        self.n_sensors = n_sensors
        self.n = tangent_dim(n_sensors)
        self.robust = robust
        self.chunk = chunk
        self.timings = {"residuals_jacobians": 0.0, "assembly": 0.0}
        self._jac_cache: dict[tuple[int, int], Tensor | _ScaledIdentities] = {}
        self._layout = [self._runs(f) for f in factors]
        self._parts = [self._split(f) for f in factors]
        robust_on = robust.loss != "none"
        self._constant = [f.linear and not (f.robust and robust_on) for f in factors]
        # JᵀJ of the constant factors, diag, sub.lead and sub.diagonal: (index (E',),
        # values (B, N', E + 1)), see _compact
        self._constant_jtj: list[tuple[Tensor, Tensor]] | None = None
        self.keep_constant = keep_constant

    # ---- evaluation -------------------------------------------------------------------------

    def _span_nodes(self, f: Factor) -> int:
        return {"node": self.nodes, "pair": self.nodes - 1, "first": 1}[f.span]

    def _split(self, f: Factor) -> list[_Part]:
        """``f``'s rows in parts of at most ``chunk`` rows (or one node's rows), walk-major."""
        b, m, s = self.batch, self._span_nodes(f), self._sensors(f)
        per_walk = m * s
        if per_walk <= self.chunk:
            step = max(1, self.chunk // max(per_walk, 1))
            return [_Part(slice(w, min(w + step, b)), slice(0, m),
                          slice(w * per_walk, min(w + step, b) * per_walk))
                    for w in range(0, b, step)]  # fmt: skip
        step = max(1, self.chunk // s)
        return [_Part(slice(w, w + 1), slice(lo, min(lo + step, m)),
                      slice(w * per_walk + lo * s, w * per_walk + min(lo + step, m) * s))
                for w in range(b) for lo in range(0, m, step)]  # fmt: skip

    def _values(
        self, f: Factor, state: SmootherState, part: _Part | None = None, grouped: bool = False
    ) -> list[Tensor]:
        """Variables of ``f`` as ``(M, d)`` rows (of ``part``; None: every row).

        ``grouped`` (a per-sensor factor): a node's variables as ``(M/K, 1, d)``, the sensors'
        own as ``(M/K, K, d)`` (:attr:`Factor.grouped`).
        """
        walks, nodes = (part.walks, part.nodes) if part else (slice(None), slice(0, None))
        stop = self._span_nodes(f) if nodes.stop is None else nodes.stop
        out = []
        for ref in f.variables:
            v = state.variable(ref.name)[walks, ref.offset + nodes.start : ref.offset + stop]
            own = ref.name in SENSOR_VARIABLES
            if grouped:
                out.append(v.reshape(-1, self.n_sensors if own else 1, v.shape[-1]))
                continue
            if f.per_sensor and not own:
                v = v[:, :, None].expand(-1, -1, self.n_sensors, -1)
            out.append(v.reshape(-1, v.shape[-1]))
        return out

    def _data(self, f: Factor, part: _Part | None, grouped: bool) -> list[Tensor]:
        """``f``'s data rows (of ``part``), ``(M/K, K, ...)`` where ``grouped``."""
        data = f.data if part is None else [x[part.rows] for x in f.data]
        if grouped:
            return [x.reshape(-1, self.n_sensors, *x.shape[1:]) for x in data]
        return list(data)

    def _grouped(self, f: Factor) -> bool:
        return f.grouped and f.per_sensor

    def _loss(self, f: Factor, r: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
        """``(ρ, ρ')`` per block of ``f``'s rows ``r`` with weights ``weight`` (ρ = ‖W r‖²)."""
        loss = self.robust.loss if f.robust else "none"
        return _robust(loss, self.robust.scale, (r * weight).square().sum(-1))

    def _blocks(self, f: Factor, r: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
        """Per-row weights (incl. IRLS) and per-block cost terms ρ for weighted residuals."""
        rho, drho = self._loss(f, r, weight)
        if f.robust and self.robust.loss != "none":
            return weight * torch.sqrt(drho)[:, None], rho
        return weight, rho

    def robust_weights(self, state: SmootherState) -> dict[str, tuple[Tensor, Tensor]]:
        """IRLS weight ``ρ'(‖r‖²)`` of every block of the robust factors, per walk.

        Returns ``{factor name: (weights (B, M'), active (B, M') bool)}`` (``M'`` blocks per
        walk; active: a block with a non-zero row weight, e.g. a stance sample); empty without
        a robust loss. A weight of 1 is a block the loss leaves alone, 0.1 one it overrules
        (Cauchy: a residual of 3 scales).
        """
        if self.robust.loss == "none":
            return {}
        out = {}
        for f in self.factors:
            if f.robust:
                _, drho = self._loss(f, self._residual(f, state), f.weight)
                active = (f.weight != 0).any(-1)
                out[f.name] = (drho.reshape(self.batch, -1), active.reshape(self.batch, -1))
        return out

    def _residual(self, f: Factor, state: SmootherState, part: _Part | None = None) -> Tensor:
        """Residual rows ``(M, R)`` of ``f`` (of ``part``; None: every row)."""
        grouped = self._grouped(f)
        r = f.fn(*self._values(f, state, part, grouped), *self._data(f, part, grouped))
        return r.reshape(-1, r.shape[-1])

    def cost(self, state: SmootherState) -> Tensor:
        """``(B,)`` float64 cost ½ Σ ρ(‖r‖²) per walk (non-finite where a residual is)."""
        total = torch.zeros(self.batch, dtype=SYSTEM_DTYPE, device=state.p_l.device)
        for i, f in enumerate(self.factors):
            for part in self._parts[i]:
                r = self._residual(f, state, part).to(SYSTEM_DTYPE)
                _, rho = self._blocks(f, r, f.weight[part.rows])
                walks = part.walks.stop - part.walks.start
                total[part.walks] += 0.5 * rho.reshape(walks, -1).sum(-1)
        if self.prior is not None:
            total += 0.5 * self.prior.residual(state)[0].square().sum(-1)
        return total

    def _jacobian(
        self, i: int, f: Factor, state: SmootherState, part: _Part
    ) -> tuple[Tensor, Tensor]:
        """Residual ``(M', R)`` and Jacobian ``(M', R, D)`` of factor ``i``'s rows ``part``.

        A linear factor's Jacobian is computed once and cached (:class:`_ScaledIdentities`
        where every 3 × 3 block is a multiple of I).
        """
        key = (i, part.rows.start)
        cached = self._jac_cache.get(key)
        if cached is not None:
            jac = cached.blocks() if isinstance(cached, _ScaledIdentities) else cached
            return self._residual(f, state, part), jac
        if self._grouped(f) and f.jacobian is not None:
            r, jac = f.jacobian(*self._values(f, state, part, True), *self._data(f, part, True))
            r, jac = r.reshape(-1, r.shape[-1]), jac.reshape(-1, *jac.shape[-2:])
        else:
            values, data = self._values(f, state, part), self._data(f, part, False)
            r, jac = _rows_jacobian(f, values, data, analytic=True)
        if f.linear:
            self._jac_cache[key] = _ScaledIdentities.of(jac) or jac
        return r, jac

    def jacobian_product(
        self, i: int, state: SmootherState, vectors: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Factor ``i``'s residual ``r (M, R)`` and ``J v (M, R)`` for node vectors ``v``.

        ``vectors``: ``(B, N, n)`` tangent vectors of every node; each row of the factor gets
        the entries of its variables (the transpose of the gradient's scatter in
        :meth:`linearize`). Row weights do not enter.
        """
        f = self.factors[i]
        s = self._sensors(f)
        shared, own = self._layout[i]
        rs, products = [], []
        for part in self._parts[i]:
            r, jac = (x.to(vectors.dtype) for x in self._jacobian(i, f, state, part))
            lo, m = part.nodes.start, part.nodes.stop - part.nodes.start
            v = vectors[part.walks]
            cols = vectors.new_empty(v.shape[0], m, s, jac.shape[-1])
            for run in shared:
                cols[..., run.cols] = v[:, lo + run.offset : lo + run.offset + m, None, run.rows]
            for run in own:
                cols[..., run.cols] = v[:, lo + run.offset : lo + run.offset + m, run.rows]\
                    .unflatten(-1, (s, 3))  # fmt: skip
            rs.append(r)
            products.append(torch.einsum("mrd,md->mr", jac, cols.reshape(-1, jac.shape[-1])))
        if not rs:  # no rows (a pair factor of one-node walks)
            empty = vectors.new_empty(0, f.weight.shape[-1])
            return empty, empty
        return torch.cat(rs), torch.cat(products)

    # ---- assembly ---------------------------------------------------------------------------

    def _sensors(self, f: Factor) -> int:
        """Rows of ``f`` per node: K for a per-sensor factor, else 1."""
        return self.n_sensors if f.per_sensor else 1

    def _runs(self, f: Factor) -> tuple[list[_Run], list[_Run]]:
        """``f``'s Jacobian columns as shared runs (merged where adjacent) and own runs."""
        shared: list[_Run] = []
        own: list[_Run] = []
        for j, ref in enumerate(f.variables):
            t, c = tangent_index(ref.name, self.n_sensors), 3 * j
            if f.per_sensor and ref.name in SENSOR_VARIABLES:
                if f.weight.shape[-1] != 3:
                    raise ValueError(f"per-sensor factor {f.name}: 3 residuals per sensor")
                own.append(_Run(ref.offset, slice(t, t + 3 * self.n_sensors), slice(c, c + 3)))
                continue
            if own:
                raise ValueError(f"per-sensor factor {f.name}: list its sensor variables last")
            last = shared[-1] if shared else None
            if last and last.offset == ref.offset and last.rows.stop == t:
                rows, cols = slice(last.rows.start, t + 3), slice(last.cols.start, c + 3)
                shared[-1] = _Run(ref.offset, rows, cols)
            else:
                shared.append(_Run(ref.offset, slice(t, t + 3), slice(c, c + 3)))
        return shared, own

    def _assemble(
        self,
        i: int,
        part: _Part,
        jw: Tensor,
        rw: Tensor | None,
        diag: Tensor | None,
        sub: SubBlocks | None,
        grad: Tensor | None,
    ) -> None:
        """Add ``JᵀJ`` of factor ``i``'s rows ``part`` to ``diag``, ``sub``, ``Jᵀr`` to ``grad``.

        Args:
            i: the factor.
            part: its rows.
            jw: ``(M', R, D)`` their weighted Jacobian rows ``W J``.
            rw: ``(M', R)`` their weighted residual rows ``W r``, read for ``grad`` only
                (without ``diag``, ``J`` and ``W² r`` give the same ``Jᵀr``).
            diag: ``(B, N, n, n)`` diagonal blocks; None: no ``JᵀJ``.
            sub: the blocks ``H[k+1, k]`` (None with ``diag``).
            grad: ``(B, N, n)``; None: no ``Jᵀr``.

        Shared × shared: one product per node over its S·R rows; own × shared: the rows
        scaled by the own block's diagonal ``d``; own × own: ``d ⊙ d'`` on a diagonal (a row
        meets only its own sensor). Each block lands on a slice of the system (module docstring).
        """
        f = self.factors[i]
        walks, lo, s = part.walks, part.nodes.start, self._sensors(f)
        m = part.nodes.stop - lo
        shared, own = self._layout[i]
        rows = jw.view(-1, m, s, *jw.shape[1:])  # (B', m, S, R, D)
        b = rows.shape[0]

        def add(a: _Run, c: _Run, values: Tensor, diagonal: bool = False) -> None:
            """``values`` into the blocks H[k + a.offset, k + c.offset], rows a, columns c."""
            if a.offset == c.offset:
                block = diag[walks, lo + a.offset : lo + a.offset + m][..., a.rows, c.rows]
            elif (a.offset, c.offset) == (1, 0):
                block = _sub_part(sub, walks, slice(lo, lo + m), a.rows, c.rows, diagonal, f.name)
                diagonal = diagonal and block.dim() == 4  # a lead block, not bias entries
            else:
                return  # H[k, k+1] = H[k+1, k]ᵀ: not stored
            (block.diagonal(dim1=-2, dim2=-1) if diagonal else block).add_(values)

        if shared:
            js = rows[..., : shared[-1].cols.stop]  # (B, m, S, R, Ds)
            flat = js.reshape(b * m, s * rows.shape[3], -1)
            if diag is not None:
                g = torch.bmm(flat.mT, flat).view(b, m, js.shape[-1], -1)
                for p in shared:
                    for q in shared:
                        add(p, q, g[..., p.cols, q.cols])
            if grad is not None:
                g = torch.bmm(rw.reshape(b * m, 1, -1), flat).view(b, m, -1)
                for p in shared:
                    grad[walks, lo + p.offset : lo + p.offset + m, p.rows].add_(g[..., p.cols])
        for u in own:
            d = rows[..., u.cols].diagonal(dim1=-2, dim2=-1)  # (B, m, S, 3)
            if grad is not None:
                own_grad = (d * rw.view(d.shape)).flatten(2)
                grad[walks, lo + u.offset : lo + u.offset + m, u.rows].add_(own_grad)
            if diag is None:
                continue
            if shared:
                x = (d[..., None] * js).flatten(2, 3)  # (B, m, 3S, Ds)
                for q in shared:
                    add(u, q, x[..., q.cols])
                    add(q, u, x[..., q.cols].mT)
            for v in own:
                add(u, v, (d * rows[..., v.cols].diagonal(dim1=-2, dim2=-1)).flatten(2), True)

    def _constant_system(self, state: SmootherState, diag: Tensor, sub: SubBlocks) -> None:
        """Set ``diag``, ``sub`` to the constant factors' ``JᵀJ`` (every other entry 0).

        Assembled at the first call; its non-zero block entries are kept compactly, ``(B, N',
        E + 1)`` with a zero last column, and later gathered into every entry (one pass over
        the blocks, no separate zeroing).
        """
        blocks = [diag.flatten(2), sub.lead.flatten(2), sub.diagonal]
        if self._constant_jtj is not None:
            for x, (index, values) in zip(blocks, self._constant_jtj, strict=True):
                torch.gather(values, 2, index.expand_as(x), out=x)
            return
        for x in blocks:
            x.zero_()
        for i, f in enumerate(self.factors):
            if not self._constant[i]:
                continue
            for part in self._parts[i]:
                _, jac = self._jacobian(i, f, state, part)
                jw = jac.to(SYSTEM_DTYPE) * f.weight[part.rows][..., None]
                self._assemble(i, part, jw, None, diag, sub, None)
        if self.keep_constant:
            self._constant_jtj = [_compact(x) for x in blocks]

    def linearize(self, state: SmootherState, reuse: Linearization | None = None) -> Linearization:
        """Cost, Gauss-Newton blocks and gradient at ``state``, in float64 (module docstring).

        Args:
            state: the linearization point.
            reuse: a linearization of this problem whose block tensors may be overwritten
                (saves allocating, and on CPU touching, ``2 N n²`` fresh values); it is invalid
                afterwards.
        """
        b, num, n = self.batch, self.nodes, self.n
        dtype, device = SYSTEM_DTYPE, state.p_l.device
        t0 = time.perf_counter()
        if reuse is not None:
            diag, sub = reuse.diag, reuse.sub
            del reuse
        else:
            diag = torch.empty(b, num, n, n, dtype=dtype, device=device)
            m, pairs = 3 * len(BODY_VARIABLES), max(num - 1, 0)
            lead = torch.empty(b, pairs, m, m, dtype=dtype, device=device)
            sub = SubBlocks(lead, torch.empty(b, pairs, n - m, dtype=dtype, device=device))
        self._constant_system(state, diag, sub)
        self.timings["assembly"] += time.perf_counter() - t0
        grad = torch.zeros(b, num, n, dtype=dtype, device=device)
        cost = torch.zeros(b, dtype=dtype, device=device)
        for i, f in enumerate(self.factors):
            for part in self._parts[i]:
                t0 = time.perf_counter()
                r, jac = (x.to(dtype) for x in self._jacobian(i, f, state, part))
                w, rho = self._blocks(f, r, f.weight[part.rows])
                walks = part.walks.stop - part.walks.start
                cost[part.walks] += 0.5 * rho.reshape(walks, -1).sum(-1)
                rw = r * w
                sync(device)
                t1 = time.perf_counter()
                if self._constant[i]:  # Jᵀr only: (W J)ᵀ (W r) = Jᵀ (W² r)
                    self._assemble(i, part, jac, rw * w, None, None, grad)
                else:
                    self._assemble(i, part, jac * w[..., None], rw, diag, sub, grad)
                sync(device)
                self.timings["residuals_jacobians"] += t1 - t0
                self.timings["assembly"] += time.perf_counter() - t1
        diag[~self.mask] = torch.eye(n, dtype=dtype, device=device)  # padded nodes: H = I
        if self.prior is not None:
            r, jac = self.prior.residual(state)
            cost += 0.5 * r.square().sum(-1)
            diag[:, 0] += jac.mT @ jac
            grad[:, 0] += (jac.mT @ r[..., None])[..., 0]
        return Linearization(cost, diag, sub, grad)


def _sub_part(
    sub: SubBlocks, walks: slice, nodes: slice, rows: slice, cols: slice, diagonal: bool, name: str
) -> Tensor:
    """Entries ``rows``, ``cols`` of the blocks ``H[k+1, k]`` (``walks``, ``k`` in ``nodes``).

    A view of ``sub``: a diagonal part of the biases is ``(B', m, len)`` (its entries), any
    other is a block of ``sub.lead``. Entries outside the structure of :class:`SubBlocks` raise.
    """
    body = sub.lead.shape[-1]
    if rows.stop <= body and cols.stop <= body:
        return sub.lead[walks, nodes][..., rows, cols]
    if diagonal and rows == cols and rows.start >= body:
        return sub.diagonal[walks, nodes, rows.start - body : rows.stop - body]
    raise ValueError(
        f"factor {name} couples tangent entries {rows.start}:{rows.stop} and {cols.start}:"
        f"{cols.stop} of consecutive nodes: not in the structure of the system's sub-diagonal"
        " blocks (body with body, each bias with itself)"
    )


def _compact(x: Tensor) -> tuple[Tensor, Tensor]:
    """``(index (E',), values (B, N', E + 1))`` of flat blocks ``x (B, N', E')``.

    ``values``: the E entries non-zero at some node, then 0; ``index``: each entry's column in
    ``values`` (E where zero everywhere). Scanned by chunks of nodes (no full-size temporary).
    """
    hit = torch.zeros(x.shape[-1], dtype=torch.bool, device=x.device)
    for s in range(0, x.shape[1], 1024):
        hit |= (x[:, s : s + 1024] != 0).flatten(0, 1).any(0)
    entries = torch.nonzero(hit).flatten()
    index = torch.full_like(hit, len(entries), dtype=torch.long)
    index[entries] = torch.arange(len(entries), device=x.device)
    values = torch.cat((x[..., entries], x.new_zeros(*x.shape[:2], 1)), -1)
    return index, values


# ---- wiring the model to a batch ------------------------------------------------------------


def build_problem(
    batch: WalkBatch,
    stance: Tensor,
    gravity: Tensor,
    q_ref: Tensor,
    config: SmootherConfig,
    node_prior: NodePrior | None = None,
) -> Problem:
    """Every factor of the model for a batch of walks.

    Args:
        batch: the padded walks (NaN where a sensor value was not measured).
        stance: ``(B, N)`` stance weight in [0, 1] (a mask, or probabilities for soft ZUPT),
            0 on padding; the pseudo-measurements' residuals are scaled by √stance.
        gravity: ``(B,)`` m/s², g of each walk (g_L = (0, 0, -g)).
        q_ref: ``(B, 4)`` roll/pitch reference of the first orientation, zero yaw.
        config: the smoother settings.
        node_prior: a Gaussian prior on the first node of one walk (:class:`NodePrior`, a fixed-lag
            window) in place of the first node's priors of the config (the gauge).
    """
    cfg_s, cfg_d, cfg_z, cfg_p = config.sensors, config.dynamics, config.stance, config.prior
    mask = batch.mask
    b, num, k = batch.gyr.shape[:3]
    dtype, device = batch.gyr.dtype, batch.gyr.device
    pair = mask[:, :-1] & mask[:, 1:]
    dt = batch.t[:, 1:] - batch.t[:, :-1]
    if bool((dt[pair] <= 0).any()):
        raise ValueError("sample times must be strictly increasing")
    dt = torch.where(pair, dt, torch.ones_like(dt))  # padding: any finite period, weight 0
    fmask = mask.to(dtype)
    fpair = pair.to(dtype)

    def rows(x: Tensor, tail: int) -> Tensor:
        """(B, N', [K], ...) with ``tail`` trailing dims -> (M, ...)."""
        return x.reshape(-1, *x.shape[x.dim() - tail :]) if tail else x.reshape(-1)

    def per_sensor(x: Tensor, m: int) -> Tensor:
        """A per-sensor constant (K, ...) broadcast to (B, m, K, ...)."""
        return x.expand(b, m, *x.shape)

    def per_node(x: Tensor) -> Tensor:
        """(B, N', ...) broadcast over sensors to (B, N', K, ...)."""
        return x[:, :, None].expand(x.shape[0], x.shape[1], k, *x.shape[2:])

    def clean(y: Tensor) -> tuple[Tensor, Tensor]:
        ok = torch.isfinite(y) & mask[:, :, None, None]
        return torch.where(ok, y, torch.zeros_like(y)), ok.to(dtype)

    gyr, w_gyr = clean(batch.gyr)
    acc, w_acc = clean(batch.acc)
    g_l = torch.zeros(b, 3, dtype=dtype, device=device)
    g_l[:, 2] = -gravity
    ones3 = torch.ones(3, dtype=dtype, device=device)
    r_sb_rows = rows(per_sensor(batch.r_sb, num), 2)
    p_b_rows = rows(per_sensor(batch.p_b, num), 1)
    g_l_rows = rows(per_node(g_l[:, None].expand(b, num, 3)), 1)
    dt_rows = rows(dt, 0)
    dt_sensor_rows = rows(per_node(dt), 0)
    w_pair3 = rows(fpair[..., None] * ones3, 1)
    w_pair_sensor3 = rows(per_node(fpair)[..., None] * ones3, 1)
    robust_sensors = config.robust.apply_to in ("sensors", "all")
    robust_stance = config.robust.apply_to in ("stance", "all")
    v = VarRef

    def bias_walk(name: str, variable: str, density: float) -> Factor:
        """Random walk of one sensor's bias between consecutive nodes (eqs 5, 8)."""
        return Factor(
            name=name,
            fn=functools.partial(F.bias_walk, density=density),
            variables=(v(variable), v(variable, 1)),
            data=(dt_sensor_rows,),
            weight=w_pair_sensor3,
            span="pair",
            per_sensor=True,
            linear=True,
        )

    def dynamics(
        name: str,
        fn: Callable,
        density: float,
        variables: tuple[VarRef, ...],
        linear=True,
        jacobian: Callable | None = None,
    ) -> Factor:
        """A process model between consecutive nodes (section IV-D), data: the period T."""
        return Factor(
            name=name,
            fn=functools.partial(fn, density=density),
            variables=variables,
            data=(dt_rows,),
            weight=w_pair3,
            span="pair",
            linear=linear,
            jacobian=jacobian and functools.partial(jacobian, density=density),
        )

    def stance_update(
        name: str,
        fn: Callable,
        sigma: float,
        variables: tuple[VarRef, ...],
        weight: Tensor,
        span: str = "node",
    ) -> Factor:
        """A pseudo-measurement at stance samples (eqs 9–11), weighted by √stance."""
        return Factor(
            name=name,
            fn=functools.partial(fn, sigma=sigma),
            variables=variables,
            data=(),
            weight=weight,
            span=span,
            linear=True,
            robust=robust_stance,
        )

    factors = [
        Factor(
            name="gyroscope",
            fn=functools.partial(F.gyroscope, sigma=cfg_s.sigma_gyr),
            jacobian=functools.partial(F.gyroscope_jacobian, sigma=cfg_s.sigma_gyr),
            variables=(v("omega_b"), v("b_g")),
            data=(rows(gyr, 1), r_sb_rows),
            weight=rows(w_gyr, 1),
            span="node",
            per_sensor=True,
            linear=True,
            robust=robust_sensors,
            grouped=True,
        ),
        Factor(
            name="accelerometer",
            fn=functools.partial(F.accelerometer, sigma=cfg_s.sigma_acc),
            jacobian=functools.partial(F.accelerometer_jacobian, sigma=cfg_s.sigma_acc),
            variables=(v("a_l"), v("q_lb"), v("omega_b"), v("alpha_b"), v("b_a")),
            data=(rows(acc, 1), r_sb_rows, p_b_rows, g_l_rows),
            weight=rows(w_acc, 1),
            span="node",
            per_sensor=True,
            robust=robust_sensors,
            grouped=True,
        ),
        bias_walk("gyro_bias_walk", "b_g", cfg_s.density_bias_gyr),
        bias_walk("acc_bias_walk", "b_a", cfg_s.density_bias_acc),
        dynamics(
            "position",
            F.position_dynamics,
            cfg_d.density_p,
            (v("p_l"), v("v_l"), v("a_l"), v("p_l", 1)),
        ),
        dynamics(
            "velocity", F.velocity_dynamics, cfg_d.density_v, (v("v_l"), v("a_l"), v("v_l", 1))
        ),
        dynamics("acceleration", F.random_walk, cfg_d.density_a, (v("a_l"), v("a_l", 1))),
        dynamics(
            "orientation",
            F.orientation_dynamics,
            cfg_d.density_q,
            (v("q_lb"), v("omega_b"), v("alpha_b"), v("q_lb", 1)),
            linear=False,
            jacobian=F.orientation_dynamics_jacobian,
        ),
        dynamics(
            "angular_rate",
            F.angular_rate_dynamics,
            cfg_d.density_omega,
            (v("omega_b"), v("alpha_b"), v("omega_b", 1)),
        ),
        dynamics(
            "angular_acceleration",
            F.random_walk,
            cfg_d.density_alpha,
            (v("alpha_b"), v("alpha_b", 1)),
        ),
    ]
    w_st = torch.sqrt(stance.clamp(0.0, 1.0)) * fmask
    w_st3 = rows(w_st[..., None] * ones3, 1)
    factors.append(
        stance_update("zero_velocity", F.zero_velocity, cfg_z.sigma_velocity, (v("v_l"),), w_st3)
    )
    if cfg_z.angular_rate:
        factors.append(
            stance_update(
                "zero_angular_rate",
                F.zero_angular_rate,
                cfg_z.sigma_angular_rate,
                (v("omega_b"),),
                w_st3,
            )
        )
    if cfg_z.height == "zero":
        w_height = rows(w_st[..., None], 1)
        factors.append(
            stance_update("zero_height", F.zero_height, cfg_z.sigma_height, (v("p_l"),), w_height)
        )
    elif cfg_z.height == "equal":
        w_equal = rows((torch.minimum(w_st[:, :-1], w_st[:, 1:]) * fpair)[..., None], 1)
        factors.append(
            stance_update(
                "equal_height",
                F.equal_height,
                cfg_z.sigma_height,
                (v("p_l"), v("p_l", 1)),
                w_equal,
                span="pair",
            )
        )
    inv_att = torch.tensor(
        [1.0 / cfg_p.sigma_tilt, 1.0 / cfg_p.sigma_tilt, 1.0 / cfg_p.sigma_yaw],
        dtype=dtype,
        device=device,
    ).expand(b, 3)
    w_first = torch.ones(b, 3, dtype=dtype, device=device)
    w_first_sensor = torch.ones(b * k, 3, dtype=dtype, device=device)

    def prior(name: str, fn: Callable, sigma: float, variable: str, per_sensor=False) -> Factor:
        """A weak linear prior ``x / σ`` on the first node's ``variable``."""
        return Factor(
            name=name,
            fn=functools.partial(fn, sigma=sigma),
            variables=(v(variable),),
            data=(),
            weight=w_first_sensor if per_sensor else w_first,
            span="first",
            per_sensor=per_sensor,
            linear=True,
        )

    if node_prior is not None:
        return Problem(factors, mask, k, config.robust, config.solver.chunk_nodes, node_prior)
    factors += [
        prior("prior_position", F.prior_position, cfg_p.sigma_position, "p_l"),
        Factor(
            name="prior_orientation",
            fn=F.prior_orientation,
            jacobian=F.prior_orientation_jacobian,
            variables=(v("q_lb"),),
            data=(q_ref, inv_att),
            weight=w_first,
            span="first",
        ),
        prior("prior_gyro_bias", F.prior_bias, cfg_p.sigma_bias_gyr, "b_g", per_sensor=True),
        prior("prior_acc_bias", F.prior_bias, cfg_p.sigma_bias_acc, "b_a", per_sensor=True),
    ]
    return Problem(factors, mask, k, config.robust, config.solver.chunk_nodes)


def _rows_jacobian(
    f: Factor, values: list[Tensor], data: list[Tensor], analytic: bool
) -> tuple[Tensor, Tensor]:
    """Residual ``(M, R)`` and Jacobian ``(M, R, D)`` of ``f`` at rows ``values``, ``data``.

    The Jacobian is with respect to the tangent perturbation of each variable: ``f.jacobian``
    where ``analytic`` and ``f`` has one, else :func:`_autograd_jacobian`.
    """
    if analytic and f.jacobian is not None:
        return f.jacobian(*values, *data)
    if analytic and f.linear and all(ref.name != "q_lb" for ref in f.variables):
        return f.fn(*values, *data), _linear_jacobian(f, values, data)
    return _autograd_jacobian(f, *values, *data)


def _linear_jacobian(f: Factor, values: list[Tensor], data: list[Tensor]) -> Tensor:
    """Jacobian ``(M, R, D)`` of a linear factor of vector variables: its residual at unit inputs.

    Column j is ``r(e_j) - r(0)``: the D + 1 evaluations at 0 and at each unit input run as one
    (broadcast along a leading axis). For the model's linear factors ``r(0) = 0``, so column j is
    ``r(e_j)`` as evaluated, the same arithmetic as the residual's own (``-T/s`` stays a
    multiple of I), and D + 1 cheap element-wise passes replace R backward passes.
    """
    m, d = values[0].shape[0], 3 * len(values)
    basis = values[0].new_zeros(d + 1, m, d)
    basis[1:].diagonal(dim1=0, dim2=2).fill_(1.0)  # basis[1 + j, :, j] = 1
    r = f.fn(*(basis[..., 3 * i : 3 * i + 3] for i in range(len(values))), *data)
    return (r[1:] - r[:1]).permute(1, 2, 0)


def _autograd_jacobian(f: Factor, *args: Tensor) -> tuple[Tensor, Tensor]:
    """Residual ``(M, R)`` and Jacobian ``(M, R, D)`` of ``f`` by reverse-mode autograd.

    ``args``: its variables' rows, then its data rows. Every row gets its own zero perturbation
    δ per variable; rows are independent, so the gradient of the sum over rows of residual
    component i is, row by row, row i of each row's Jacobian: R backward passes (R ≤ 3 here).
    Plain ``torch.autograd`` (not ``torch.func``, whose first call imports ``torch._dynamo``:
    3 s of start-up here).
    """
    names = [ref.name for ref in f.variables]
    values, data = args[: len(names)], args[len(names) :]
    deltas = [v.new_zeros(v.shape[0], 3, requires_grad=True) for v in values]
    with torch.enable_grad():
        moved = [perturb(n, v.detach(), d) for n, v, d in zip(names, values, deltas, strict=True)]
        r = f.fn(*moved, *data)
        rows = []
        for i in range(r.shape[-1]):
            grads = torch.autograd.grad(r[:, i].sum(), deltas, retain_graph=i + 1 < r.shape[-1],
                                        allow_unused=True)  # fmt: skip
            rows.append(torch.cat([torch.zeros_like(d) if g is None else g
                                   for g, d in zip(grads, deltas, strict=True)], -1))  # fmt: skip
    return r.detach(), torch.stack(rows, dim=1)


# ---- checking a factor's Jacobian -----------------------------------------------------------


@dataclass(frozen=True)
class JacobianCheck:
    """One factor's Jacobians against central differences (:func:`check_jacobians`).

    Attributes:
        name: the factor's name.
        max_error: largest ``|J - J_fd|`` over every row and entry (residual per tangent unit)
            of its autograd Jacobian and, where it has one, its analytic Jacobian (whose
            residual's largest difference from ``fn``'s counts too, and so do the entries of a
            per-sensor factor's own blocks off their diagonal).
        allowed: ``rtol · max(1, max |J|)``, the largest error that passes.
        ok: both Jacobians finite and ``max_error <= allowed``.
    """

    name: str
    max_error: float
    allowed: float
    ok: bool

    def __str__(self) -> str:
        verdict = "ok" if self.ok else "FAILED"
        error = f"max |J - J_fd| {self.max_error:.3g} (allowed {self.allowed:.3g})"
        return f"{self.name}: {error} {verdict}"


def check_jacobians(
    target: Problem | Factor, state: SmootherState, *, eps: float = 1e-6, rtol: float = 1e-6
) -> list[JacobianCheck]:
    """Compare each factor's Jacobians with central differences taken through ⊕.

    Column j of a variable X is ``(r(x ⊕ ε e_j) - r(x ⊕ -ε e_j)) / 2ε``, where ⊕ moves X alone
    (:func:`pdr.smooth.state.perturb`: added to a vector, a right rotation vector for ``q_lb``),
    at every row (node or pair of nodes, and sensor) at once. A new factor must pass it: its
    residual written in differentiable torch ops (no ``.item()``, no
    numpy, no in-place change of an input), its ``variables`` in ``fn``'s argument order. The
    Jacobian is computed afresh (a linear factor's cached one is neither read nor filled); row
    weights do not enter. ``linear=True`` claims a constant Jacobian, which one state cannot
    show: check such a factor at two states. A factor with an analytic ``jacobian`` has both
    its Jacobians checked (and its residual against ``fn``'s), a grouped one also as the problem
    evaluates it (broadcast over the sensors, :class:`Factor`). In a per-sensor factor, the
    entries off the diagonal of a sensor's own blocks count as errors (the assembly takes them
    as 0, :class:`Factor`).

    Args:
        target: a :class:`Problem` (each of its factors), or one :class:`Factor` whose data
            rows fit ``state`` (``M = B · N' · S`` rows, see :class:`Factor`).
        state: where to check; float64, away from the singularities of the model.
        eps: the difference step, in tangent units (m, m/s, rad, …).
        rtol: the allowed error relative to the largest Jacobian entry, or to 1 if that is
            smaller.

    Returns:
        One :class:`JacobianCheck` per factor, in the problem's order.

    Example, a new residual (the yaw rate, whitened by σ = 0.1 rad/s) on a state of the walk's
    shape (e.g. :func:`pdr.smooth.api.initial_state`)::

        import functools, torch
        from pdr.smooth.problem import Factor, VarRef, check_jacobians

        def yaw_rate(omega_b, sigma):
            return omega_b[..., 2:] / sigma

        b, n = state.p_l.shape[:2]
        factor = Factor(
            name="yaw_rate",
            fn=functools.partial(yaw_rate, sigma=0.1),
            variables=(VarRef("omega_b"),),
            data=(),
            weight=torch.ones(b * n, 1, dtype=torch.float64),
            span="node",
            linear=True,
        )
        for check in check_jacobians(factor, state):
            assert check.ok, check
    """
    if isinstance(target, Factor):
        b, num = state.p_l.shape[:2]
        mask = torch.ones(b, num, dtype=torch.bool, device=state.p_l.device)
        target = Problem([target], mask, state.n_sensors, Robust(), SolverOptions().chunk_nodes)
    out = []
    for f, (_, own) in zip(target.factors, target._layout, strict=True):
        values = target._values(f, state)
        r, jac = _rows_jacobian(f, values, list(f.data), analytic=False)
        fd = _central_differences(f, values, eps)
        if jac.numel() == 0:  # no rows (a pair factor of one-node walks)
            out.append(JacobianCheck(f.name, 0.0, 0.0, True))
            continue
        jacs = [jac]
        errors = []
        if f.jacobian is not None or f.linear:
            r_a, jac_a = _rows_jacobian(f, values, list(f.data), analytic=True)
            jacs.append(jac_a)
            errors.append(r_a - r)
        if target._grouped(f):  # as the problem evaluates it, broadcast over the sensors
            args = target._values(f, state, grouped=True) + target._data(f, None, True)
            errors.append(f.fn(*args).reshape(r.shape) - r)
            if f.jacobian is not None:
                r_g, jac_g = f.jacobian(*args)
                jacs.append(jac_g.reshape(jac.shape))
                errors.append(r_g.reshape(r.shape) - r)
        for j in jacs:
            errors.append(j - fd)
            for run in own:  # the assembly takes these entries as 0
                errors.append(j[..., run.cols] * (1 - torch.eye(3, dtype=j.dtype, device=j.device)))
        finite = all(bool(torch.isfinite(e).all()) for e in errors)
        allowed = rtol * float(jac.abs().max().clamp(min=1.0))
        error = max(float(e.abs().max()) for e in errors)
        out.append(JacobianCheck(f.name, error, allowed, finite and error <= allowed))
    return out


def _central_differences(f: Factor, values: list[Tensor], eps: float) -> Tensor:
    """``(M, R, D)`` central differences of ``f`` at its rows ``values``, taken through ⊕."""
    cols = []
    for s, ref in enumerate(f.variables):
        for j in range(3):
            e = values[s].new_zeros(3)
            e[j] = eps
            plus, minus = list(values), list(values)
            plus[s] = perturb(ref.name, values[s], e)
            minus[s] = perturb(ref.name, values[s], -e)
            cols.append((f.fn(*plus, *f.data) - f.fn(*minus, *f.data)) / (2 * eps))
    return torch.stack(cols, -1)
