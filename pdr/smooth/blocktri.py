"""Batched solve of symmetric positive definite block-tridiagonal systems ``H x = g``.

The Gauss-Newton / Levenberg-Marquardt normal matrix of the smoother couples only consecutive
nodes, so ``H`` (``N`` nodes of ``n`` tangent dimensions each) is given by its blocks alone:

* ``diag: (B, N, n, n)``, ``diag[b, k] = H[k, k]`` (symmetric positive definite);
* ``sub: (B, N-1, n, n)``, ``sub[b, k] = H[k+1, k]``, so ``H[k, k+1] = sub[b, k]ᵀ``, or the
  same blocks stored by their structure (:class:`SubBlocks`: a dense leading block and a
  diagonal, the smoother's form);
* ``rhs: (B, N, n)``.

No dense ``(N n) × (N n)`` matrix is formed. Two methods factor it; the smoother picks one with
:func:`choose_method` (``linear_solver: auto``: ``"seq"`` on the CPU, ``"cr"`` on any other
device), the functions of this module default to ``"cr"``.

``"cr"`` is block cyclic reduction (odd-even elimination, [Heller 1976; Golub & Van Loan,
Matrix Computations, §4.5.4]): the odd nodes of a level are mutually uncoupled, so they are
eliminated all at once by a batched Cholesky of their diagonal blocks, and the Schur complement
onto the even nodes is again block-tridiagonal with half the nodes. After ``⌈log₂ N⌉`` levels
one block remains. This is a block Cholesky factorization of ``H`` in a nested-dissection order:
every step is one batched torch operation over all blocks of a level (no Python loop over
nodes), and ``H`` is positive definite if and only if every level's Cholesky succeeds
(Sylvester's law of inertia), which gives the per-walk failure flag. The work is about twice
that of the sequential block Thomas recursion, the sequential depth ``O(log N)`` instead of
``O(N)``.

Per level, odd node ``i`` with even neighbours ``i-1`` and ``i+1``: ``Rᵢᵀ Rᵢ = H[i, i]`` (``Rᵢ``
upper triangular), ``Pᵢ = H[i-1, i] Rᵢ⁻¹`` and ``Qᵢ = H[i+1, i] Rᵢ⁻¹``; the reduced system is
``H'[j, j] = H[j, j] - P_{j+1} P_{j+1}ᵀ - Q_{j-1} Q_{j-1}ᵀ``, ``H'[j+2, j] = -Q_{j+1} P_{j+1}ᵀ``,
``g'_j = g_j - P_{j+1} w_{j+1} - Q_{j-1} w_{j-1}`` with ``wᵢ = Rᵢ⁻ᵀ gᵢ``, and the back
substitution is ``xᵢ = Rᵢ⁻¹ (wᵢ - Pᵢᵀ x_{i-1} - Qᵢᵀ x_{i+1})``.

The sequential method ``"seq"`` is the block Thomas recursion (block Cholesky in the natural
order): ``R_0ᵀ R_0 = H[0, 0]``, ``E_k = H[k+1, k] R_k⁻¹``,
``R_{k+1}ᵀ R_{k+1} = H[k+1, k+1] - E_k E_kᵀ``. It keeps only the ``R_k`` (in place of the
diagonal blocks) and the caller's sub-diagonal blocks, not the dense ``E_k``: the substitution
applies ``H[k+1, k]`` and ``S_k⁻¹ = R_k⁻¹ R_k⁻ᵀ`` instead (``c_{k+1} = g_{k+1} - H[k+1, k] S_k⁻¹
c_k``, ``x_k = S_k⁻¹ (c_k - H[k+1, k]ᵀ x_{k+1})``), and the selected inversion works with
``S_k⁻¹`` and ``H[k+1, k]`` directly (:meth:`SequentialFactor._takahashi`), so that the factor
of the smoother's system takes ``n² + 18² + 6K`` values per node instead of ``2 n²`` (40 % less
at K = 4, 50 % at K = 32).
It has half the work of cyclic reduction but a loop over the ``N`` nodes (and the walks), so it
calls LAPACK/BLAS (through ``scipy.linalg``, one thread, in place) a few times per node:
on ``n × n`` blocks of this size torch's calls cost two to three times more than the same
LAPACK calls (42 × 42, one thread, on a 2-core AMD EPYC: Cholesky 15 µs against 11 µs,
triangular solve 31–38 µs against 9 µs, product 14 µs against 8 µs), and its batched kernels
reach only about 7 GFLOP/s on them. Measured there (random
systems, factor and solve, µs per node and walk, one thread, other jobs running): n = 42,
N = 2,000: B = 1: seq 54, cr 151; B = 4: seq 54, cr 185; B = 32: seq 99, cr 378; n = 210,
N = 500, B = 1: seq 3,332, cr 10,707. So the CPU gets "seq"; "cr" is the choice for GPUs
(``O(log N)`` sequential depth, every step one batched kernel), and "seq" runs on the CPU only.

Padded nodes (``H[k, k] = I``, no coupling, ``g_k = 0``) need no mask: they solve to zero.
"""

from __future__ import annotations

import contextlib
import functools
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from pdr.errors import ConfigError

Tensor = torch.Tensor

# Blocks (walks × even nodes) per piece of a reduction level on CPU (see _reduce_level); on GPUs
# a level is one piece. Measured on a 2-core AVX-512 CPU, n = 42, B = 1, N = 16,000 (factor and
# solve): 16 and 256 are 10 % slower than 64, a whole level at once is 1.5 times slower.
_CPU_PIECE_BLOCKS = 64
#: The sequential factorization's coupling blocks by ``trsm`` up to this many tangent dimensions
#: (K = 18 sensors), above it by ``trtri`` and products (:class:`_Coupling`).
TRSM_MAX_N = 128


@dataclass(frozen=True)
class SubBlocks:
    """Sub-diagonal blocks ``H[k+1, k]`` stored by their structure.

    A dense leading ``m × m`` block, a diagonal after it, zeros elsewhere. The smoother's
    system has this form with ``m = 18``: the dynamics couple the body entries of
    consecutive nodes, each bias random walk couples a bias entry only to itself, and nothing
    couples body and biases across nodes. A plain ``(B, N-1, n, n)`` tensor is the case
    ``m = n`` (:meth:`of`).

    Attributes:
        lead: ``(B, N-1, m, m)`` the blocks ``H[k+1, k][:m, :m]``.
        diagonal: ``(B, N-1, n - m)`` the diagonals of ``H[k+1, k][m:, m:]``.

    """

    lead: Tensor
    diagonal: Tensor

    @classmethod
    def of(cls, sub: Tensor | SubBlocks) -> SubBlocks:
        """``sub`` itself, or dense blocks ``(B, N-1, n, n)`` as ``m = n`` (a view, no copy)."""
        if isinstance(sub, SubBlocks):
            return sub
        return cls(sub, sub.new_empty(*sub.shape[:2], 0))

    @property
    def n(self) -> int:
        """Tangent dimension of a node."""
        return self.lead.shape[-1] + self.diagonal.shape[-1]

    def dense(self) -> Tensor:
        """``(B, N-1, n, n)`` the blocks (the caller's tensor where ``m = n``)."""
        if self.diagonal.shape[-1] == 0:
            return self.lead
        m = self.lead.shape[-1]
        out = self.lead.new_zeros(*self.lead.shape[:2], self.n, self.n)
        out[..., :m, :m] = self.lead
        out[..., m:, m:].diagonal(dim1=-2, dim2=-1).copy_(self.diagonal)
        return out


@dataclass(frozen=True)
class _Level:
    """One level of cyclic reduction: factors of its eliminated (odd) nodes ``i``.

    ``Pᵢ`` and ``Qᵢ`` are not stored: the solve applies ``H[i, i]⁻¹`` and the coupling blocks
    instead, which halves the factor's memory (and on CPU the cost of touching fresh pages).

    Attributes:
        r: ``(B, m_odd, n, n)`` upper Cholesky factors ``Rᵢ`` of the odd diagonal blocks.
        sub: ``(B, m-1, n, n)`` the level's sub-diagonal blocks (level 0: the caller's ``sub``).

    """

    r: Tensor
    sub: Tensor

    def couplings(self) -> tuple[Tensor, Tensor]:
        """``P: (B, m_odd, n, n)`` and ``Q: (B, m_even - 1, n, n)`` of the module docstring."""
        s = self.sub
        q_count = s[:, 1::2].shape[1]
        return _right_tri(s[:, 0::2].mT, self.r), _right_tri(s[:, 1::2], self.r[:, :q_count])


def _cholesky(a: Tensor) -> tuple[Tensor, Tensor]:
    """Batched upper Cholesky factor ``R`` (``Rᵀ R = a``) of ``a (B, m, n, n)``.

    Returns:
        ``(r, ok)``: the factors ``(B, m, n, n)`` and ``ok: (B,)``, False for a walk with any
        failed (not positive definite or non-finite) block. A failed walk's factors are garbage
        (maybe NaN) that stays in that walk (every operation is batched per walk); the results
        are masked by ``ok`` at the end, so the loop needs no data-dependent branch or sync.

    """
    # The upper factor of a row-major matrix is LAPACK's column-major lower one: no transposed
    # copies, twice as fast on CPU as upper=False.
    r, info = torch.linalg.cholesky_ex(a, upper=True)
    # Every entry of R enters a later diagonal one (r_jj² = a_jj - Σ_i r_ij²), so non-finite
    # input (or coupling blocks that went into a) shows on the diagonal: checking it is enough.
    bad = (info != 0) | ~torch.isfinite(r.diagonal(dim1=-2, dim2=-1).sum(-1))
    return r, ~bad.any(-1)


def _tri(r: Tensor, b: Tensor, transpose: bool = False) -> Tensor:
    """``R⁻¹ b`` (or ``R⁻ᵀ b`` with ``transpose``) for upper triangular ``R``, ``b (..., n, k)``."""
    if transpose:
        return torch.linalg.solve_triangular(r.mT, b, upper=False)
    return torch.linalg.solve_triangular(r, b, upper=True)


def _right_tri(a: Tensor, r: Tensor) -> Tensor:
    """``a R⁻¹`` for upper triangular ``R``."""
    return torch.linalg.solve_triangular(r, a, upper=True, left=False)


def _congruence_inverse(r: Tensor, inner: Tensor) -> Tensor:
    """``R⁻¹ inner R⁻ᵀ`` for symmetric ``inner``, as ``R⁻¹ (R⁻¹ inner)ᵀ``: two triangular solves."""
    return _tri(r, _tri(r, inner).mT)


def _check_shapes(diag: Tensor, sub: SubBlocks) -> tuple[int, int]:
    """``(B, N)`` of matching ``diag (B, N, n, n)`` and ``sub`` (``N - 1`` blocks of ``n``)."""
    b, num, n = diag.shape[:3]
    m = sub.lead.shape[-1]
    lead, rest = (b, num - 1, m, m), (b, num - 1, n - m)
    if diag.shape != (b, num, n, n) or sub.lead.shape != lead or sub.diagonal.shape != rest:
        shapes = f"lead {tuple(sub.lead.shape)}, diagonal {tuple(sub.diagonal.shape)}"
        raise ValueError(f"shapes diag {tuple(diag.shape)}, sub {shapes} do not match")
    return b, num


@dataclass(frozen=True)
class BlockTriFactor(ABC):
    """Cholesky factorization of an SPD block-tridiagonal matrix ``H``.

    Build it with :func:`blocktri_cholesky`; reuse it for several right-hand sides. The
    cyclic-reduction factor keeps a reference to the caller's ``sub`` (not a copy): do not change
    that tensor in place while the factor is in use.

    Attributes:
        ok: ``(B,)`` bool, False for a walk whose matrix is not (numerically) positive definite or
            holds non-finite values. Such a walk's solution and inverse blocks are returned as
            zeros (never NaN); the caller should mark it failed (e.g. raise the LM damping).

    """

    ok: Tensor

    def solve(self, rhs: Tensor) -> Tensor:
        """Solve ``H x = rhs``.

        Args:
            rhs: ``(B, N, n)``.

        Returns:
            ``x: (B, N, n)``, zeros for the walks with ``ok`` False.

        """
        x = self._solve(rhs.unsqueeze(-1)).squeeze(-1)
        return torch.where(self.ok[:, None, None], x, torch.zeros_like(x))

    def inverse_blocks(self) -> tuple[Tensor, Tensor]:
        """Diagonal and sub-diagonal blocks of ``Σ = H⁻¹`` by selected inversion, ``O(N)`` work.

        Returns:
            ``(diag, sub)``: ``(B, N, n, n)`` blocks ``Σ[k, k]`` (the marginal covariances) and
            ``(B, N-1, n, n)`` blocks ``Σ[k+1, k]``; zeros for walks with ``ok`` False.

        """
        diag, sub = self._inverse_blocks()
        failed = ~self.ok[:, None, None, None]
        return diag.masked_fill_(failed, 0.0), sub.masked_fill_(failed, 0.0)

    def inverse_diag(self) -> Tensor:
        """Diagonal blocks ``Σ[k, k]`` of ``H⁻¹``, ``(B, N, n, n)`` (see :meth:`inverse_blocks`).

        Only their diagonals (the marginal variances) would not be cheaper: every recursion
        step needs the full blocks of its neighbours.
        """
        return self.inverse_blocks()[0]

    def marginal_variances(self, block: slice) -> tuple[Tensor, Tensor]:
        """Diagonals of the blocks ``Σ[k, k]`` and one square sub-block of each.

        What marginal standard deviations need, without the ``(B, N, n, n)`` blocks: the
        sequential factor keeps only one full block at a time (``O(N n)`` memory, not
        ``O(N n²)``); the others compute :meth:`inverse_diag` and cut it.

        Args:
            block: the rows and columns of the sub-block, e.g. ``slice(9, 12)``.

        Returns:
            ``(var, part)``: ``(B, N, n)`` the diagonals, ``(B, N, m, m)`` the sub-blocks
            ``Σ[k, k][block, block]``; zeros for walks with ``ok`` False.

        """
        cov = self.inverse_diag()
        return cov.diagonal(dim1=-2, dim2=-1).clone(), cov[..., block, block].clone()

    @abstractmethod
    def _solve(self, g: Tensor) -> Tensor:
        """``H⁻¹ g`` for ``g: (B, N, n, r)``, not masked by ``ok``."""

    @abstractmethod
    def _inverse_blocks(self) -> tuple[Tensor, Tensor]:
        """Diagonal and sub-diagonal blocks of ``H⁻¹`` as fresh tensors, not masked by ``ok``."""


@dataclass(frozen=True)
class CyclicReductionFactor(BlockTriFactor):
    """Factor by block cyclic reduction (see the module docstring).

    Attributes:
        levels: the eliminated nodes of each reduction level, finest first.
        root: ``(B, 1, n, n)`` upper Cholesky factor of the last remaining block.

    """

    levels: tuple[_Level, ...]
    root: Tensor

    def _solve(self, g: Tensor) -> Tensor:
        return self._solve_level(g, 0)

    def _solve_level(self, g: Tensor, depth: int) -> Tensor:
        """Recursive solve of level ``depth`` for right-hand sides ``g (B, m, n, k)``."""
        if depth == len(self.levels):
            return torch.cholesky_solve(g, self.root, upper=True)
        lev = self.levels[depth]
        # g'_j = g_j - H[j, j+1] zⱼ₊₁ - H[j, j-1] zⱼ₋₁ with zᵢ = H[i, i]⁻¹ gᵢ, and
        # xᵢ = H[i, i]⁻¹ (gᵢ - H[i, i-1] x_{i-1} - H[i, i+1] x_{i+1}). The products run over all
        # of the contiguous sub (zeros on the other nodes): strided halves of it would be copied.
        sub, r = lev.sub, lev.r
        g_odd = g[:, 1::2]
        v = torch.zeros_like(g)
        v[:, 1::2] = _tri(r, _tri(r, g_odd, transpose=True))
        g_even = g[:, 0::2].clone()
        g_even[:, : g_odd.shape[1]] -= (sub.mT @ v[:, 1:])[:, 0::2]
        g_even[:, 1:] -= (sub @ v[:, :-1])[:, 1::2]
        v.zero_()
        v[:, 0::2] = self._solve_level(g_even, depth + 1)
        t = g_odd - (sub @ v[:, :-1])[:, 0::2]
        t[:, : g_even.shape[1] - 1] -= (sub.mT @ v[:, 1:])[:, 1::2]
        v[:, 1::2] = _tri(r, _tri(r, t, transpose=True))
        return v

    def _inverse_blocks(self) -> tuple[Tensor, Tensor]:
        # Level by level from the root: with Σ known on the even nodes (see _invert_level).
        inv_root = torch.cholesky_inverse(self.root, upper=True)
        diag, sub = inv_root, inv_root[:, :0]
        for lev in reversed(self.levels):
            diag, sub = _invert_level(lev, diag, sub)
        return diag, sub


def _invert_level(lev: _Level, s_even: Tensor, r_even: Tensor) -> tuple[Tensor, Tensor]:
    """Extend ``Σ = H⁻¹`` from the even nodes of a level (diag ``s_even``, sub ``r_even``) to all.

    For odd ``i``: ``Σ[i, i-1] = -Rᵢ⁻¹ (Pᵢᵀ Σ[i-1, i-1] + Qᵢᵀ Σ[i+1, i-1])``,
    ``Σ[i, i+1] = -Rᵢ⁻¹ (Pᵢᵀ Σ[i-1, i+1] + Qᵢᵀ Σ[i+1, i+1])`` and
    ``Σ[i, i] = Rᵢ⁻¹ (I + [Pᵢ Qᵢ]ᵀ Σ_nbr [Pᵢ Qᵢ]) Rᵢ⁻ᵀ`` (``Σ_nbr`` the 2×2 block of the two
    neighbours), i.e. ``Σ_oo = H_oo⁻¹ + H_oo⁻¹ H_oe Σ_ee H_eo H_oo⁻¹``.
    """
    p, q = lev.couplings()
    m_o, m_q = p.shape[1], q.shape[1]
    pt, qt = p.mT, q.mT
    g_left = pt @ s_even[:, :m_o]
    g_left[:, :m_q] += qt @ r_even
    g_right = qt @ s_even[:, 1:] + pt[:, :m_q] @ r_even.mT
    eye = torch.eye(lev.r.shape[-1], dtype=lev.r.dtype, device=lev.r.device)
    inner = eye + pt @ g_left.mT
    inner[:, :m_q] += qt @ g_right.mT
    b, m_e, n = s_even.shape[:3]
    diag = s_even.new_empty(b, m_e + m_o, n, n)
    diag[:, 0::2] = s_even
    diag[:, 1::2] = _congruence_inverse(lev.r, 0.5 * (inner + inner.mT))
    sub = s_even.new_empty(b, m_e + m_o - 1, n, n)
    sub[:, 0::2] = -_tri(lev.r, g_left)  # Σ[i, i-1]
    sub[:, 1::2] = -_tri(lev.r[:, :m_q], g_right).mT  # Σ[i+1, i] = Σ[i, i+1]ᵀ
    return diag, sub


def _reduce_level(d: Tensor, s: Tensor, chunk: int) -> tuple[_Level, Tensor, Tensor, Tensor]:
    """Eliminate the odd nodes of one level; returns the level, the reduced blocks and ``ok``.

    The level is processed in pieces of ``chunk`` even nodes so that each piece's blocks stay in
    the CPU cache across the half-dozen batched operations on them (a level at once streams
    every block through memory once per operation: 1.5 times slower at 16,000 nodes).
    """
    b, m, n = d.shape[:3]
    m_e, m_o = (m + 1) // 2, m // 2
    m_q = m_e - 1
    # Column-major like the LAPACK results stored in it: a plain copy, no transposes.
    r = d.new_empty(b, m_o, n, n).mT
    d_next = d.new_empty(b, m_e, n, n)
    s_next = d.new_empty(b, m_q, n, n)
    ok = torch.ones(b, dtype=torch.bool, device=d.device)
    carry = None  # Q_{lo-1} Q_{lo-1}ᵀ of the previous piece's last odd node, for even node lo
    for lo in range(0, m_e, chunk):
        hi = min(lo + chunk, m_e)
        o_hi, q_hi = min(hi, m_o), min(hi, m_q)
        r_p, ok_piece = _cholesky(d[:, 2 * lo + 1 : 2 * o_hi : 2])
        ok = ok & ok_piece
        r[:, lo:o_hi] = r_p
        p_p = _right_tri(s[:, 2 * lo : 2 * o_hi : 2].mT, r_p)
        q_p = _right_tri(s[:, 2 * lo + 1 : 2 * q_hi : 2], r_p[:, : q_hi - lo])
        torch.matmul(q_p, p_p[:, : q_hi - lo].mT, out=s_next[:, lo:q_hi]).neg_()
        # Even node t loses P_t P_tᵀ from odd t and Q_{t-1} Q_{t-1}ᵀ from odd t-1.
        qq = q_p @ q_p.mT
        inside = min(q_hi, hi - 1) - lo
        d_p = d_next[:, lo:hi]
        d_p.copy_(d[:, 2 * lo : 2 * hi : 2])
        d_p[:, : o_hi - lo] -= p_p @ p_p.mT
        d_p[:, 1 : 1 + inside] -= qq[:, :inside]
        if carry is not None:
            d_p[:, 0] -= carry
        carry = qq[:, inside] if q_hi == hi else None
    return _Level(r, s), d_next, s_next, ok


def cyclic_reduction_cholesky(
    diag: Tensor, sub: Tensor | SubBlocks, chunk: int | None = None
) -> CyclicReductionFactor:
    """Factor ``H`` by block cyclic reduction, ``⌈log₂ N⌉`` levels of batched operations.

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks ``H[k, k]``, symmetric (only the upper triangle
            is read).
        sub: ``(B, N-1, n, n)`` sub-diagonal blocks ``H[k+1, k]`` (:class:`SubBlocks` are
            expanded to them: the reduced levels are dense).
        chunk: even nodes per piece of a reduction level (a CPU cache blocking; the result does
            not depend on it); None: ``max(1, 64 // B)`` on CPU, a whole level elsewhere.

    Returns:
        The factor.

    """
    b, num = _check_shapes(diag, SubBlocks.of(sub))
    sub = SubBlocks.of(sub).dense()
    if chunk is None:
        chunk = max(1, _CPU_PIECE_BLOCKS // b) if diag.device.type == "cpu" else num
    ok = torch.ones(b, dtype=torch.bool, device=diag.device)
    levels = []
    d, s = diag, sub
    while d.shape[1] > 1:
        level, d, s, ok_level = _reduce_level(d, s, chunk)
        levels.append(level)
        ok = ok & ok_level
    root, ok_root = _cholesky(d)
    return CyclicReductionFactor(ok & ok_root, tuple(levels), root)


@dataclass(frozen=True)
class SequentialFactor(BlockTriFactor):
    """Factor by the block Thomas recursion (see the module docstring), on the CPU.

    Attributes:
        r: ``(B, N, n, n)`` upper Cholesky factors ``R_k`` of the Schur complements (row-major,
            zeros below the diagonal).
        sub: the caller's blocks ``H[k+1, k]`` (a reference: do not change them in place while
            the factor is in use).

    """

    r: Tensor
    sub: SubBlocks

    def _solve(self, g: Tensor) -> Tensor:
        blas = _Blas(self.r.dtype)
        x = g.detach().clone(memory_format=torch.contiguous_format)  # not the caller's memory
        with blas.one_thread():
            for col in range(x.shape[-1]):
                xs = x[..., col].contiguous()
                self._substitute(blas, xs.numpy())
                x[..., col] = xs
        return x

    def _substitute(self, blas: _Blas, xs: np.ndarray) -> None:
        """Forward and back substitution in place of the right-hand sides ``xs (B, N, n)``."""
        r, lead, diagonal = (t.detach().numpy() for t in (self.r, self.sub.lead, self.sub.diagonal))
        m = lead.shape[-1]
        lo, tr, over = 1, 1, 1  # LAPACK flags, positional (keywords cost a µs per call)
        for w in np.flatnonzero(self.ok.numpy()):
            rk, sk, dk, c = _columns(r[w]), _columns(lead[w]), diagonal[w], xs[w]
            rest = dk.shape[-1] > 0
            for k in range(len(rk) - 1):  # c_{k+1} -= H[k+1, k] S_k⁻¹ c_k
                z = blas.potrs(rk[k], c[k], lo)[0]  # a new vector
                blas.gemv(-1.0, sk[k], z[:m], 1.0, c[k + 1][:m], 0, 1, 0, 1, tr, over)
                if rest:
                    c[k + 1][m:] -= dk[k] * z[m:]
        self._back_substitute(blas, xs)

    def _back_substitute(self, blas: _Blas, xs: np.ndarray) -> None:
        """``x_k = S_k⁻¹ (c_k - H[k+1, k]ᵀ x_{k+1})`` from the last node, in place of ``xs``.

        ``xs (B, N, n)`` holds the forward-substituted right-hand sides ``c_k``.
        """
        r, lead, diagonal = (t.detach().numpy() for t in (self.r, self.sub.lead, self.sub.diagonal))
        m = lead.shape[-1]
        lo, over = 1, 1  # LAPACK flags, positional (keywords cost a µs per call)
        for w in np.flatnonzero(self.ok.numpy()):
            rk, sk, dk, c = _columns(r[w]), _columns(lead[w]), diagonal[w], xs[w]
            rest = dk.shape[-1] > 0
            blas.potrs(rk[-1], c[-1], lo, over)
            for k in range(len(rk) - 2, -1, -1):
                blas.gemv(-1.0, sk[k], c[k + 1][:m], 1.0, c[k][:m], 0, 1, 0, 1, 0, over)
                if rest:
                    c[k][m:] -= dk[k] * c[k + 1][m:]
                blas.potrs(rk[k], c[k], lo, over)

    def _takahashi(self, keep: Callable[[int, int, np.ndarray, np.ndarray | None], None]) -> None:
        """Takahashi's backward recursion, ``keep(walk, k, Σ[k, k], Σ[k+1, k] or None)``.

        The blocks passed to ``keep`` are scratch, valid during the call only. With
        ``S_k = R_kᵀ R_k`` and ``C_k = H[k+1, k]``: ``Σ[k+1, k] = -Σ[k+1, k+1] C_k S_k⁻¹`` and
        ``Σ[k, k] = S_k⁻¹ (I - C_kᵀ Σ[k+1, k])``: ``S_k⁻¹`` from the factor (LAPACK ``potri``)
        and two symmetric products per node (see :class:`_Coupling` for why not triangular
        solves); the products with ``C_k`` use its structure (:class:`SubBlocks`). Only the
        walks with ``ok``.
        """
        blas = _Blas(self.r.dtype)
        r, lead, diagonal = (t.numpy() for t in (self.r, self.sub.lead, self.sub.diagonal))
        n, m = r.shape[-1], lead.shape[-1]
        eye = np.eye(n, dtype=r.dtype)
        # scratch, reused per node: S_k⁻¹ (lower triangle), P = Σ[k+1, k+1] C_k, Σ[k+1, k],
        # I - C_kᵀ Σ[k+1, k], S_k⁻¹ of it; Σ[k, k]
        inv, p, sub, x, s_x = (np.empty((n, n), dtype=r.dtype, order="F") for _ in range(5))
        cov = np.empty((n, n), dtype=r.dtype)
        lo, over = 1, 1  # LAPACK flags, positional (keywords cost a µs per call)
        with blas.one_thread():
            for w in np.flatnonzero(self.ok.numpy()):
                rk, ck, dk = _columns(r[w]), lead[w], diagonal[w]
                np.copyto(cov, blas.potrs(rk[-1], eye, lo)[0])  # S⁻¹, symmetric
                keep(w, len(rk) - 1, cov, None)
                for k in range(len(rk) - 2, -1, -1):
                    np.copyto(inv, rk[k])
                    blas.potri(inv, lo, over)
                    np.matmul(cov[:, :m], ck[k], out=p[:, :m])
                    np.multiply(cov[:, m:], dk[k], out=p[:, m:])
                    blas.symm(-1.0, inv, p, 0.0, sub, 1, lo, over)  # -P S⁻¹ = Σ[k+1, k]
                    np.matmul(ck[k].T, sub[:m], out=x[:m])
                    np.multiply(dk[k][:, None], sub[m:], out=x[m:])
                    np.subtract(eye, x, out=x)
                    blas.symm(1.0, inv, x, 0.0, s_x, 0, lo, over)  # S⁻¹ x = Σ[k, k]
                    np.add(s_x, s_x.T, out=cov)
                    cov *= 0.5
                    keep(w, k, cov, sub)

    def _inverse_blocks(self) -> tuple[Tensor, Tensor]:
        b, num, n = self.r.shape[:3]
        diag = torch.zeros_like(self.r)
        sub = torch.zeros(b, max(num - 1, 0), n, n, dtype=self.r.dtype)
        d, s = diag.numpy(), sub.numpy()

        def keep(w: int, k: int, cov: np.ndarray, off: np.ndarray | None) -> None:
            d[w, k] = cov
            if off is not None:
                s[w, k] = off

        self._takahashi(keep)
        return diag, sub

    def marginal_variances(self, block: slice) -> tuple[Tensor, Tensor]:
        """See :meth:`BlockTriFactor.marginal_variances`: ``O(N n)`` memory here."""
        b, num, n = self.r.shape[:3]
        m = len(range(n)[block])
        var = torch.zeros(b, num, n, dtype=self.r.dtype)
        part = torch.zeros(b, num, m, m, dtype=self.r.dtype)
        v, p = var.numpy(), part.numpy()

        def keep(w: int, k: int, cov: np.ndarray, off: np.ndarray | None) -> None:
            v[w, k] = cov.diagonal()
            p[w, k] = cov[block, block]

        self._takahashi(keep)
        return var, part


def _columns(blocks: np.ndarray) -> list[np.ndarray]:
    """Each row-major block of ``blocks (m, p, q)`` as its column-major transpose (a view)."""
    return [x.T for x in blocks]


class _Coupling:
    """``E_k = H[k+1, k] R_k⁻¹`` of one node at a time, in column-major scratch blocks.

    Up to :data:`TRSM_MAX_N` tangent dimensions by one triangular solve with ``n`` right-hand
    sides (``trsm``) of the structured ``H[k+1, k]ᵀ`` written into the scratch block; above it
    by the explicit inverse ``R_k⁻¹`` (``trtri``) and products with the structure
    (:class:`SubBlocks`). Which is faster depends on the CPU's OpenBLAS kernels (one thread,
    µs): on a 2-core AMD EPYC of 2026-12-25, E_k by trsm against trtri and products, n = 24:
    5.2 against 9.6, n = 42: 11.1 against 17.4, n = 78: 34.5 against 53.3, n = 210: 485
    against 485; on the AMD EPYC of 2026-12-17, single calls of trsm, trtri and a dense
    product, n = 42: 10.5, 7.2 and 2.9, n = 210: 1,630, 380 and 450 (docs/performance.md).
    """

    def __init__(self, sub: SubBlocks):
        self.lead, self.diagonal = sub.lead.detach().numpy(), sub.diagonal.detach().numpy()
        self.m, n = self.lead.shape[-1], sub.n
        self.trsm = n <= TRSM_MAX_N
        self.inv = np.empty((n, n), dtype=self.lead.dtype, order="F")
        self.e = np.empty((n, n), dtype=self.lead.dtype, order="F")
        # a writable view of the diagonal of e[m:, m:] (ndarray.diagonal is read-only)
        step = self.e.strides[0] + self.e.strides[1]
        self.e_diagonal = np.lib.stride_tricks.as_strided(
            self.e[self.m :, self.m :], shape=(n - self.m,), strides=(step,), writeable=True
        )

    def factor(self, blas: _Blas, w: int, k: int, lower: np.ndarray) -> np.ndarray:
        """The column-major ``E_kᵀ = L⁻¹ H[k+1, k]ᵀ`` of walk ``w`` for ``lower = L = R_kᵀ``.

        (LAPACK's view of the row-major ``E_k``, see :class:`_Blas`.) Valid until the next call.
        """
        e, m = self.e, self.m
        if self.trsm:
            e.fill(0.0)
            np.copyto(e[:m, :m], self.lead[w, k].T)
            np.copyto(self.e_diagonal, self.diagonal[w, k])
            blas.trsm(1.0, lower, e, 0, 1, 0, 0, 1)  # left, lower, no transpose, in place
            return e
        inv = self.inv
        np.copyto(inv, lower)  # zeros above the diagonal (potrf's clean)
        blas.trtri(inv, 1, 0, 1)  # L⁻¹, lower, in place
        np.matmul(inv[:, :m], self.lead[w, k].T, out=e[:, :m])
        np.multiply(inv[:, m:], self.diagonal[w, k], out=e[:, m:])
        return e


class _Blas:
    """The LAPACK/BLAS routines of one dtype, on row-major blocks seen as column-major.

    A row-major block ``X`` passed as ``X.T`` is the column-major matrix ``Xᵀ`` in the same
    memory, so the upper factor ``R`` of a row-major block is LAPACK's lower ``L = Rᵀ`` and
    ``E`` is LAPACK's ``Eᵀ``: every call works in place, without copies.
    """

    def __init__(self, dtype: torch.dtype):
        from scipy.linalg import blas, lapack

        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"the sequential factorization needs float32 or float64, not {dtype}")
        p = "d" if dtype == torch.float64 else "s"
        self.potrf = getattr(lapack, p + "potrf")
        self.potrs = getattr(lapack, p + "potrs")
        self.potri = getattr(lapack, p + "potri")
        self.trtri = getattr(lapack, p + "trtri")
        self.trsm = getattr(blas, p + "trsm")
        self.trsv = getattr(blas, p + "trsv")
        self.symm = getattr(blas, p + "symm")
        self.syrk = getattr(blas, p + "syrk")
        self.gemm = getattr(blas, p + "gemm")
        self.gemv = getattr(blas, p + "gemv")

    @staticmethod
    def one_thread() -> contextlib.AbstractContextManager:
        """BLAS on one thread: on blocks of this size threads only cost time (5× here, 2 cores).

        Without ``threadpoolctl`` (a source tree run on a bare machine) BLAS keeps its threads.
        The libraries are found once per process (:func:`_blas_pools`: 1.5 ms a search here,
        which short solves, e.g. the fixed-lag smoother's, would pay every call).
        """
        pools = _blas_pools()
        return contextlib.nullcontext() if pools is None else pools.limit(limits=1)


@functools.cache
def _blas_pools():
    """The loaded BLAS libraries as one threadpoolctl controller (None without threadpoolctl)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController().select(user_api="blas")


def sequential_cholesky(
    diag: Tensor, sub: Tensor | SubBlocks, overwrite: bool = False
) -> SequentialFactor:
    """Factor ``H`` by the block Thomas recursion: LAPACK/BLAS calls per node, on the CPU.

    Each node costs ``potrf``, ``E_k`` (:class:`_Coupling`: ``trsm``, or ``trtri`` and a
    product with the structured ``H[k+1, k]``) and ``syrk`` through ``scipy.linalg``: on blocks
    of this size the per-call cost of LAPACK is a third of torch's (see the module docstring),
    and the recursion is sequential anyway. ``E_k`` lives in one scratch block.

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks ``H[k, k]``, symmetric (only the upper triangle
            is read), on the CPU, float32 or float64.
        sub: ``(B, N-1, n, n)`` sub-diagonal blocks ``H[k+1, k]`` or :class:`SubBlocks`; kept by
            reference, never written.
        overwrite: store ``R_k`` in ``diag`` (no new ``O(N n²)`` memory; ``H[k, k]`` is lost)
            where it is contiguous.

    Returns:
        The factor.

    """
    return _sequential(diag, sub, overwrite, None)[0]


def _sequential(
    diag: Tensor, sub: Tensor | SubBlocks, overwrite: bool, rhs: Tensor | None
) -> tuple[SequentialFactor, Tensor | None]:
    """:func:`sequential_cholesky`; with ``rhs (B, N, n)`` also ``H⁻¹ rhs`` (not masked by ok).

    The forward substitution runs inside the factorization, with the ``E_k`` at hand
    (``c_{k+1} -= E_k L_k⁻¹ c_k``: one ``trsv`` and one ``gemv`` per node, and no second loop
    over the nodes); the back substitution follows.
    """
    sub = SubBlocks.of(sub)
    b, num = _check_shapes(diag, sub)
    if diag.device.type != "cpu":
        raise ValueError(f"the sequential factorization runs on the CPU, not {diag.device}")
    blas = _Blas(diag.dtype)
    sub = SubBlocks(*(t.detach().contiguous() for t in (sub.lead, sub.diagonal)))
    inplace = overwrite and diag.is_contiguous()
    r = diag.detach() if inplace else diag.detach().clone(memory_format=torch.contiguous_format)
    x, xs = None, None
    if rhs is not None:
        x = rhs.detach().to(diag.dtype).clone(memory_format=torch.contiguous_format)
        xs = x.numpy()
    coupling = _Coupling(sub)
    ok = np.ones(b, dtype=bool)
    lo, tr, over = 1, 1, 1  # LAPACK flags, positional (keywords cost a µs per call)
    # non-finite input is found on the diagonal below, not by numpy's warnings
    with blas.one_thread(), np.errstate(invalid="ignore", over="ignore"):
        for w, rw in enumerate(r.numpy()):
            rk, c = _columns(rw), None if xs is None else xs[w]
            for k in range(num):  # S_k = R_kᵀ R_k, E_k = H[k+1, k] R_k⁻¹, S_k+1 -= E_k E_kᵀ
                if blas.potrf(rk[k], lo, 1, over)[1] != 0:  # clean=1: zeros below R's diagonal
                    ok[w] = False  # not positive definite: the rest of the walk is not factored
                    break
                if k + 1 < num:
                    ek = coupling.factor(blas, w, k, rk[k])  # E_kᵀ, column-major
                    blas.syrk(-1.0, ek, 1.0, rk[k + 1], tr, lo, over)
                    if c is not None:  # c_{k+1} -= E_k (L_k⁻¹ c_k)
                        z = blas.trsv(rk[k], c[k], 1, 0, lo)  # a new vector
                        blas.gemv(-1.0, ek, z, 1.0, c[k + 1], 0, 1, 0, 1, tr, over)
        # Non-finite input passes potrf unnoticed: as in _cholesky it shows on the diagonal.
        finite = torch.isfinite(r.diagonal(dim1=-2, dim2=-1).sum((-1, -2)))
        factor = SequentialFactor(torch.from_numpy(ok) & finite, r, sub)
        if xs is not None:
            factor._back_substitute(blas, xs)
    return factor, x


Method = Literal["cr", "seq"]
MethodChoice = Literal["auto", "cr", "seq"]


def choose_method(choice: MethodChoice, device: torch.device) -> Method:
    """The factorization for ``choice`` on ``device``: ``"cr"`` or ``"seq"`` as given.

    ``"auto"`` is ``"seq"`` on the CPU, whatever the batch size and tangent dimension (the
    module docstring's measurements), and ``"cr"`` on any other device (GPUs: ``O(log N)``
    depth). ``"seq"`` on another device than the CPU is a :class:`ConfigError`.
    """
    if choice == "seq" and device.type != "cpu":
        raise ConfigError(f"solver.linear_solver: seq runs on the CPU; use cr or auto on {device}")
    if choice != "auto":
        return choice
    return "cr" if device.type != "cpu" else "seq"


def blocktri_cholesky(
    diag: Tensor, sub: Tensor | SubBlocks, method: Method = "cr", overwrite: bool = False
) -> BlockTriFactor:
    """Factor the SPD block-tridiagonal matrix ``H``.

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks ``H[k, k]``, symmetric (only the upper triangle
            is read).
        sub: ``(B, N-1, n, n)`` sub-diagonal blocks ``H[k+1, k]``, or :class:`SubBlocks`;
            never written, and kept by reference in the factor.
        method: ``"cr"`` block cyclic reduction (``O(log N)`` sequential depth: the choice
            for GPUs), ``"seq"`` the block Thomas recursion (half the work, ``N`` sequential
            steps: the choice on CPU); :func:`choose_method` picks one for the smoother.
        overwrite: allow the factorization to store its factor in ``diag`` (then ``H[k, k]``
            is lost): ``"seq"`` does, saving ``N n²`` values; ``"cr"`` leaves it intact (its
            levels differ in size from the input).

    Returns:
        The factor; ``factor.ok: (B,)`` tells which walks' matrices were positive definite.

    """
    if method == "seq":
        return sequential_cholesky(diag, sub, overwrite)
    if method == "cr":
        return cyclic_reduction_cholesky(diag, sub)
    raise ValueError(f"unknown method {method!r}")


def blocktri_factor_solve(
    diag: Tensor,
    sub: Tensor | SubBlocks,
    rhs: Tensor,
    method: Method = "cr",
    overwrite: bool = False,
) -> tuple[BlockTriFactor, Tensor]:
    """Factor ``H`` and solve ``H x = rhs``: :func:`blocktri_cholesky`, then ``factor.solve``.

    ``"seq"`` substitutes forward inside its factorization (one loop over the nodes less, see
    :func:`_sequential`); the result is the same to round-off.

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks (see :func:`blocktri_cholesky`).
        sub: the sub-diagonal blocks ``H[k+1, k]`` or :class:`SubBlocks`.
        rhs: ``(B, N, n)``.
        method: ``"cr"`` or ``"seq"``.
        overwrite: see :func:`blocktri_cholesky`.

    Returns:
        ``(factor, x)``: ``x: (B, N, n)``, zeros for the walks with ``factor.ok`` False.

    """
    if method != "seq":
        factor = blocktri_cholesky(diag, sub, method, overwrite)
        return factor, factor.solve(rhs)
    factor, x = _sequential(diag, sub, overwrite, rhs)
    return factor, torch.where(factor.ok[:, None, None], x, torch.zeros_like(x))


def blocktri_solve(
    diag: Tensor, sub: Tensor | SubBlocks, rhs: Tensor, method: Method = "cr"
) -> tuple[Tensor, Tensor]:
    """Solve ``H x = rhs`` for an SPD block-tridiagonal ``H`` (see :func:`blocktri_cholesky`).

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks.
        sub: ``(B, N-1, n, n)`` sub-diagonal blocks ``H[k+1, k]`` or :class:`SubBlocks`.
        rhs: ``(B, N, n)``.
        method: see :func:`blocktri_cholesky`.

    Returns:
        ``(x, ok)``: ``x: (B, N, n)`` (zeros where not ok) and ``ok: (B,)`` bool.

    """
    factor = blocktri_cholesky(diag, sub, method)
    return factor.solve(rhs), factor.ok


def blocktri_inverse_diag(
    diag: Tensor, sub: Tensor | SubBlocks, method: Method = "cr"
) -> tuple[Tensor, Tensor]:
    """Diagonal blocks of ``H⁻¹`` (marginal covariances), ``O(N)``.

    On CPU the sequential method is the faster one here even for one walk (n = 42, N = 4,096,
    factor excluded: cr 147, seq 90 µs per node).

    Args:
        diag: ``(B, N, n, n)`` diagonal blocks.
        sub: ``(B, N-1, n, n)`` sub-diagonal blocks ``H[k+1, k]`` or :class:`SubBlocks`.
        method: see :func:`blocktri_cholesky`.

    Returns:
        ``(cov, ok)``: ``cov: (B, N, n, n)`` (zeros where not ok) and ``ok: (B,)`` bool.

    """
    factor = blocktri_cholesky(diag, sub, method)
    return factor.inverse_diag(), factor.ok
