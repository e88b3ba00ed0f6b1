"""The ZUPT-aided EKF of :mod:`pdr.ekf.filter` in torch, differentiable in the stance weights.

Used to train a stance detector on the trajectory it produces (``python -m training
trajectory``): the same error-state filter, mechanization and noise model as
:func:`pdr.ekf.run_ekf` (a test holds them equal), with each stance pseudo-measurement weighted
by ``w ∈ [0, 1]`` — its noise covariance is ``R / w``, so the Kalman update is

    S = w H P Hᵀ + R,   Kᵀ = w S⁻¹ H P,   x ← x ⊕ K y,   P ← P − (H P)ᵀ Kᵀ

(``w = 1`` the usual update, ``w = 0`` none, smooth in between). The time loop runs in chunks
under activation checkpointing, so the memory of a backward pass grows with the walk's length by
one saved state per chunk, not by the whole graph of every step.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from pdr.data.walk import WalkBatch
from pdr.detect.registry import stance_mask
from pdr.ekf.filter import (
    _SMALL_ANGLE2,
    EkfConfig,
    _initial_attitude,
    _prior_std,
    _process_noise,
    _stance_model,
    combine_sensors,
)
from pdr.geometry import skew


def _exp_jl(phi: Tensor) -> tuple[Tensor, Tensor]:
    """``Exp(phi)`` and the left Jacobian ``J_l(phi)`` of SO(3), ``(B, 3, 3)`` (as filter.py)."""
    th2 = (phi * phi).sum(-1)
    small = th2 < _SMALL_ANGLE2
    th2s = torch.where(small, torch.ones_like(th2), th2)
    th = th2s.sqrt()
    a = torch.where(small, 1.0 - th2 / 6.0, torch.sin(th) / th)
    c = torch.where(small, 0.5 - th2 / 24.0, (1.0 - torch.cos(th)) / th2s)
    d = torch.where(small, 1.0 / 6.0 - th2 / 120.0, (1.0 - a) / th2s)
    k = skew(phi)
    k2 = k @ k
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    c = c[:, None, None]
    return eye + a[:, None, None] * k + c * k2, eye + c * k + d[:, None, None] * k2


class _Filter:
    """The per-step maps of the filter for fixed inputs (readings, periods, noise, model)."""

    def __init__(self, omega_m: Tensor, f_m: Tensor, dt: Tensor, weight: Tensor,
                 gravity: float, cfg: EkfConfig):  # fmt: skip
        self.omega_m, self.f_m, self.dt, self.weight, self.cfg = omega_m, f_m, dt, weight, cfg
        opts = {"dtype": omega_m.dtype, "device": omega_m.device}
        h, r = _stance_model(cfg)
        self.h, self.r = torch.as_tensor(h, **opts), torch.as_tensor(r, **opts)
        self.g_l = torch.tensor([0.0, 0.0, -gravity], **opts)
        self.q_c = torch.as_tensor(_process_noise(cfg), **opts)
        self.eye15 = torch.eye(15, **opts)

    def update(self, k: int, x: Tensor, rot: Tensor, cov: Tensor):
        """The weighted stance update at sample ``k``."""
        cfg, w = self.cfg, self.weight[:, k, None, None]
        parts = [x[:, 3:6]]
        if cfg.zaru:
            parts.append(self.omega_m[:, k] - x[:, 6:9])
        if cfg.zero_height:
            parts.append(x[:, 2:3])
        y = -torch.cat(parts, 1)
        hp = self.h @ cov
        gain_t = w * torch.linalg.solve(w * (hp @ self.h.T) + self.r, hp)
        dx = (y[:, None, :] @ gain_t)[:, 0]
        x = x + torch.cat((dx[:, 0:6], dx[:, 9:15]), 1)
        rot = _exp_jl(dx[:, 6:9])[0] @ rot
        cov = cov - hp.transpose(1, 2) @ gain_t
        return x, rot, 0.5 * (cov + cov.transpose(1, 2))

    def propagate(self, k: int, x: Tensor, rot: Tensor, cov: Tensor):
        """One strapdown step from sample ``k`` to ``k + 1`` (``_propagate`` of filter.py)."""
        dt = self.dt[:, k, None]
        w_b = self.omega_m[:, k] - x[:, 6:9]
        f_b = self.f_m[:, k] - x[:, 9:12]
        k_w, k_f = skew(w_b), skew(f_b)
        f_mid = f_b + 0.5 * dt * torch.linalg.cross(w_b, f_b)
        f_l = (rot @ f_mid[..., None])[..., 0]
        a_l = f_l + self.g_l
        e, j_l = _exp_jl(w_b * dt)
        dt3 = dt[..., None]
        rdt = rot * dt3
        v_row = torch.cat(
            (skew(f_l * -dt), 0.5 * dt3 * (rdt @ k_f), -(rdt + 0.5 * dt3 * (rdt @ k_w))), 2
        )
        n_b = x.shape[0]
        z3 = x.new_zeros(n_b, 3, 3)
        eye3 = self.eye15[:3, :3].expand(n_b, 3, 3)
        fmat = torch.cat((
            torch.cat((eye3, eye3 * dt3, 0.5 * dt3 * v_row), 2),
            torch.cat((z3, eye3, v_row), 2),
            torch.cat((z3, z3, eye3, -(rdt @ j_l), z3), 2),
            self.eye15[9:15].expand(n_b, 6, 15),
        ), 1)  # fmt: skip
        p = x[:, 0:3] + dt * (x[:, 3:6] + 0.5 * dt * a_l)
        v = x[:, 3:6] + dt * a_l
        cov = fmat @ cov @ fmat.transpose(1, 2) + torch.diag_embed(dt * self.q_c)
        return torch.cat((p, v, x[:, 6:12]), 1), rot @ e, cov

    def run(self, start: int, stop: int, x: Tensor, rot: Tensor, cov: Tensor):
        """Filter samples ``start .. stop - 1``.

        Returns their positions ``(B, stop - start, 3)`` and the state propagated to ``stop``
        (if ``stop`` is a sample).
        """
        n_t = self.omega_m.shape[1]
        out = []
        for k in range(start, stop):
            x, rot, cov = self.update(k, x, rot, cov)
            out.append(x[:, 0:3])
            if k < n_t - 1:
                x, rot, cov = self.propagate(k, x, rot, cov)
        return torch.stack(out, 1), x, rot, cov


def initial_covariance(cfg: EkfConfig, n_b: int, **opts) -> Tensor:
    """The filter's prior covariance ``(n_b, 15, 15)`` (as :func:`pdr.ekf.run_ekf`)."""
    var0 = torch.as_tensor(_prior_std(cfg) ** 2, **opts)
    return torch.diag_embed(var0).expand(n_b, 15, 15).clone()


def soft_ekf(
    omega_m: Tensor, f_m: Tensor, dt: Tensor, weight: Tensor, x0: Tensor, rot0: Tensor,
    cov0: Tensor, gravity: float = 9.81, config: EkfConfig | None = None, chunk: int = 256,
) -> Tensor:  # fmt: skip
    """Positions ``(B, T, 3)`` (m, in L) of the EKF with stance weights, from a given state.

    Args:
        omega_m: ``(B, T, 3)`` rad/s, combined body-frame angular rate (:func:`combine_sensors`).
        f_m: ``(B, T, 3)`` m/s², combined body-frame specific force.
        dt: ``(B, T - 1)`` s, sample periods (0 on padding).
        weight: ``(B, T)`` stance weights in [0, 1] (may require grad; 0 on padding).
        x0: ``(B, 12)`` nominal ``(p_l, v_l, b_g, b_a)`` at sample 0, before its update.
        rot0: ``(B, 3, 3)`` R_lb at sample 0.
        cov0: ``(B, 15, 15)`` error covariance there.
        gravity: m/s².
        config: the EKF's options.
        chunk: samples per checkpointed segment of the time loop (memory vs recomputation).
    """
    filt = _Filter(omega_m, f_m, dt, weight, gravity, config or EkfConfig())
    x, rot, cov = x0, rot0, cov0
    out = []
    for start in range(0, omega_m.shape[1], chunk):
        stop = min(start + chunk, omega_m.shape[1])
        if torch.is_grad_enabled() and weight.requires_grad:
            p, x, rot, cov = checkpoint(filt.run, start, stop, x, rot, cov, use_reentrant=False)
        else:
            p, x, rot, cov = filt.run(start, stop, x, rot, cov)
        out.append(p)
    return torch.cat(out, 1)


def soft_ekf_positions(
    batch: WalkBatch,
    weight: Tensor,
    gravity: float = 9.81,
    config: EkfConfig | None = None,
    initial_stance: np.ndarray | None = None,
) -> Tensor:
    """Positions ``p_l (B, T, 3)`` (m, in L) of the EKF on whole walks with stance weights.

    The start is that of :func:`pdr.ekf.run_ekf`: zero position, velocity and biases, roll and
    pitch from gravity over the samples of ``initial_stance`` (None: ``weight > 0.5``; not
    differentiated).

    Args:
        batch: B walks of one array.
        weight: ``(B, T)`` stance weights in [0, 1] (float64; may require grad).
        gravity: m/s².
        config: the EKF's options.
        initial_stance: ``(B, T)`` bool.
    """
    cfg = config or EkfConfig()
    omega_m, f_m = combine_sensors(batch, cfg.lever_arm)
    t = batch.t.detach().cpu().numpy().astype(np.float64)
    n_b, n_t = t.shape
    if tuple(weight.shape) != (n_b, n_t):
        raise ValueError(f"weight has shape {tuple(weight.shape)}, the batch {(n_b, n_t)}")
    st = stance_mask(weight.detach().cpu().numpy()) if initial_stance is None else initial_stance
    rot0 = _initial_attitude(f_m, t, st, batch.lengths.cpu().numpy(), cfg.init_window)
    opts = {"dtype": weight.dtype, "device": weight.device}
    return soft_ekf(
        torch.as_tensor(omega_m, **opts), torch.as_tensor(f_m, **opts),
        torch.as_tensor(np.diff(t, axis=1), **opts), weight, torch.zeros(n_b, 12, **opts),
        torch.as_tensor(rot0, **opts), initial_covariance(cfg, n_b, **opts), gravity, cfg,
    )  # fmt: skip
