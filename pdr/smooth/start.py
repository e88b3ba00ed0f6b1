"""Strapdown initial state of the smoother, vectorized over samples (no loop over them).

Steps, batched over B walks (padding ignored) in float64 on the batch's device:

1. Combine the array's sensors into one body-frame ω_m, f_m (:func:`pdr.ekf.combine_sensors`,
   lever arms removed). Gyro bias b_g (B) = mean ω_m over the longest stance phase (the first
   phase of a real walk's labels can be one sample); the accelerometer bias is 0.
2. Orientation: ``q_k = q_0 ⊗ Exp(T_0 ω_0) ⊗ … ⊗ Exp(T_{k-1} ω_{k-1})`` (ω = ω_m − b_g) by an
   associative prefix scan (:func:`quat_prefix_product`, ⌈log₂ N⌉ batched products), q_0 with
   roll and pitch from the mean f_m of the first stance phase and yaw 0. Tilt from gravity at
   every stance phase j: the mean of ``R(q) f_m`` over the phase should point up; the smallest
   rotation φ_j (about a horizontal axis of L) that turns it up is applied on the left,
   ``q ← Exp(φ_j) ⊗ q``, from the phase's first sample to the next phase's (φ_0 before the
   first), as an EKF corrects at stance and integrates freely in between: the tilt error of a
   swing stays constant, so its velocity drift is linear and step 3 removes it. (Interpolating
   φ through the swing instead turns the noise of short phases into quadratic drift: 0.32 m
   against 0.12 m start ATE on pyshoe 2017-11-22-11-40-44, whose labels have a 5 s gap; its
   first phase's bias instead of the longest's: 0.52 m with interpolation.) The heading is the
   integration's.
3. Velocity: ``a = R(q) f_m + g_L`` integrated as the smoother's dynamics do
   (``v_{k+1} = v_k + T_k a_k``), minus the drift D, the piecewise-linear interpolation in time
   of that velocity at the stance samples (held before the first and after the last), so that
   v = 0 at every stance sample ("ZUPT linear de-drift"); a is corrected by D's slope, which
   keeps ``v_{k+1} = v_k + T_k a_k`` exact, and ``p_{k+1} = p_k + T_k v_k + T_k²/2 a_k`` from 0.
4. α_B from differences of ω_B; biases constant, b_g mapped into every sensor frame
   (``b_S,i = R_SB,i b_B``).

A walk without any stance sample: b_g = 0, roll and pitch from the mean f_m of the first
``window`` seconds, no tilt correction and no de-drift (v from 0 at the first sample).
"""

from __future__ import annotations

import torch

from pdr.data.walk import WalkBatch
from pdr.ekf import combine_sensors
from pdr.geometry.quaternion import quat_mul, quat_normalize, quat_rotate, so3_exp
from pdr.smooth.state import SmootherState

Tensor = torch.Tensor

#: s: a walk without stance takes its initial roll and pitch from this first stretch.
INIT_WINDOW_S = 0.5


def quat_prefix_product(q: Tensor) -> Tensor:
    """Inclusive prefix products ``q_0 ⊗ q_1 ⊗ … ⊗ q_k`` along dim −2 of ``(..., N, 4)``.

    Hillis–Steele scan: ⌈log₂ N⌉ batched Hamilton products (associative, not commutative: the
    earlier partial product multiplies from the left).
    """
    out = q
    step = 1
    while step < q.shape[-2]:
        out = torch.cat((out[..., :step, :], quat_mul(out[..., :-step, :], out[..., step:, :])), -2)
        step *= 2
    return out


def _tilt_quat(f: Tensor) -> Tensor:
    """``(B, 4)`` q_LB with yaw 0 whose roll and pitch make the specific force ``f (B, 3)`` up.

    As the EKF: ``roll = atan2(f_y, f_z)``, ``pitch = atan2(−f_x, √(f_y² + f_z²))``,
    ``R = R_y(pitch) R_x(roll)``.
    """
    zero = torch.zeros_like(f[:, 0])
    roll = torch.atan2(f[:, 1], f[:, 2])
    pitch = torch.atan2(-f[:, 0], torch.hypot(f[:, 1], f[:, 2]))
    q_roll = so3_exp(torch.stack((roll, zero, zero), -1))
    q_pitch = so3_exp(torch.stack((zero, pitch, zero), -1))
    return quat_mul(q_pitch, q_roll)


def _level(u: Tensor) -> Tensor:
    """Rotation vectors ``(..., 3)`` of the smallest rotations that turn ``u`` to L's +z axis."""
    c = torch.stack((u[..., 1], -u[..., 0], torch.zeros_like(u[..., 0])), -1)  # u × e_z
    s = torch.linalg.vector_norm(c, dim=-1, keepdim=True)
    angle = torch.atan2(s, u[..., 2:])
    return c * torch.where(s > 1e-12, angle / s.clamp(min=1e-300), 1.0)


def _hold(t: Tensor, knots: Tensor, values: Tensor, count: Tensor) -> Tensor:
    """Per walk the value of the last knot at or before ``t`` (the first knot's before it).

    Args:
        t: ``(B, N)`` query times.
        knots: ``(B, P)`` increasing knot times; slots past ``count`` are ignored.
        values: ``(B, P, 3)`` values at the knots.
        count: ``(B,)`` knots per walk; 0: the value is 0.
    """
    slot = torch.arange(knots.shape[1], device=t.device)
    kn = torch.where(slot < count[:, None], knots, torch.finfo(t.dtype).max)
    j = (torch.searchsorted(kn, t.contiguous(), right=True) - 1).clamp(min=0)
    out = values.gather(1, j[..., None].expand(*j.shape, 3))
    return torch.where(count[:, None, None] > 0, out, 0.0)


def _phase_means(x: Tensor, phase: Tensor, n_phases: int) -> tuple[Tensor, Tensor]:
    """Per walk and stance phase the mean of ``x (B, N, C)`` and the sample count ``(B, P)``.

    ``phase``: ``(B, N)`` phase index of every stance sample, −1 elsewhere.
    """
    b, _, c = x.shape
    slot = torch.where(phase >= 0, phase, n_phases)  # one spare slot for the others
    sums = x.new_zeros(b, n_phases + 1, c).scatter_add_(1, slot[..., None].expand_as(x), x)
    counts = x.new_zeros(b, n_phases + 1).scatter_add_(1, slot, torch.ones_like(x[..., 0]))
    counts = counts[:, :n_phases]
    return sums[:, :n_phases] / counts.clamp(min=1)[..., None], counts


def stance_drift(t: Tensor, v: Tensor, stance: Tensor) -> Tensor:
    """``(B, N, 3)`` linear interpolation in time of ``v`` between the stance samples.

    Held at the first (last) stance sample's value before (after) it; 0 without stance.
    """
    n = t.shape[1]
    idx = torch.arange(n, device=t.device).expand_as(stance)
    prev = torch.where(stance, idx, -1).cummax(1).values
    nxt = torch.where(stance, idx, n).flip(1).cummin(1).values.flip(1)
    prev_ok, next_ok = prev >= 0, nxt < n
    lo = torch.where(prev_ok, prev, nxt).clamp(0, n - 1)
    hi = torch.where(next_ok, nxt, prev).clamp(0, n - 1)
    t_lo, t_hi = t.gather(1, lo), t.gather(1, hi)
    w = torch.where(t_hi > t_lo, (t - t_lo) / (t_hi - t_lo), 0.0)[..., None]
    pick = lambda i: v.gather(1, i[..., None].expand_as(v))  # noqa: E731
    out = (1.0 - w) * pick(lo) + w * pick(hi)
    return torch.where((prev_ok | next_ok)[..., None], out, 0.0)


def angular_acceleration(omega: Tensor, t: Tensor, mask: Tensor) -> Tensor:
    """``(B, N, 3)`` α_B (rad/s²) as forward differences of ``omega (B, N, 3)`` rad/s.

    Over each pair of real samples (``mask (B, N)``) at times ``t (B, N)`` s; 0 at the last
    sample and on padding.
    """
    pair = mask[:, 1:] & mask[:, :-1]
    dt = torch.where(pair, t[:, 1:] - t[:, :-1], 1.0)
    alpha = torch.where(pair[..., None], (omega[:, 1:] - omega[:, :-1]) / dt[..., None], 0.0)
    return torch.cat((alpha, torch.zeros_like(alpha[:, :1])), 1)


def strapdown_start(
    batch: WalkBatch, stance: Tensor, gravity: Tensor, window: float = INIT_WINDOW_S
) -> SmootherState:
    """The strapdown initial state (module docstring), in the batch's dtype, heading not aligned.

    Args:
        batch: the walks, padded.
        stance: ``(B, N)`` bool stance mask (padding ignored).
        gravity: ``(B,)`` m/s².
        window: s, roll and pitch of a walk without stance from its first ``window`` seconds.
    """
    dev, f64 = batch.t.device, torch.float64
    omega_m, f_m = (torch.from_numpy(a).to(dev) for a in combine_sensors(batch))
    t = batch.t.to(f64)
    mask = batch.mask
    stance = stance.bool() & mask
    b, n = stance.shape
    pair = mask[:, 1:] & mask[:, :-1]
    dt = torch.where(pair, t[:, 1:] - t[:, :-1], 0.0)

    # Stance phases: index of each stance sample's phase (−1 elsewhere), the first phase.
    starts = stance & ~torch.nn.functional.pad(stance[:, :-1], (1, 0))
    phase = torch.where(stance, starts.long().cumsum(1) - 1, -1)
    count = starts.sum(1)
    n_phases = max(int(count.max()), 1)
    first = phase == 0
    _, size = _phase_means(t[..., None], phase, n_phases)
    longest = phase == size.argmax(1, keepdim=True)
    early = mask & (t < t[:, :1] + window)
    init = torch.where((count > 0)[:, None], first, early)[..., None]
    mean = lambda x, m: (x * m).sum(1) / m.sum(1).clamp(min=1)  # noqa: E731
    b_g = torch.where((count > 0)[:, None], mean(omega_m, longest[..., None]), 0.0)
    omega = omega_m - b_g[:, None]

    # Orientation: q_0 from gravity, gyro integrated by the scan, tilt corrected per phase.
    q0 = _tilt_quat(mean(f_m, init))
    dq = so3_exp(omega[:, :-1] * dt[..., None])
    q = torch.cat((q0[:, None], quat_mul(q0[:, None].expand_as(dq), quat_prefix_product(dq))), 1)
    f_l, _ = _phase_means(quat_rotate(q, f_m), phase, n_phases)
    t_start = t.new_zeros(b, n_phases + 1).scatter_(1, torch.where(starts, phase, n_phases), t)
    phi = _level(f_l / torch.linalg.vector_norm(f_l, dim=-1, keepdim=True).clamp(min=1e-300))
    q = quat_normalize(quat_mul(so3_exp(_hold(t, t_start[:, :n_phases], phi, count)), q))

    # Velocity and position: the smoother's discrete dynamics, velocity de-drifted at stance.
    g_l = torch.zeros(b, 1, 3, dtype=f64, device=dev)
    g_l[..., 2] = -gravity.to(f64)[:, None]
    a_l = quat_rotate(q, f_m) + g_l
    step = dt[..., None] * a_l[:, :-1]
    v_raw = torch.cat((torch.zeros_like(step[:, :1]), step.cumsum(1)), 1)
    drift = stance_drift(t, v_raw, stance)
    v_l = v_raw - drift
    slope = torch.where(
        pair[..., None], (drift[:, 1:] - drift[:, :-1]) / dt.where(pair, 1.0)[..., None], 0.0
    )
    a_l = torch.cat((a_l[:, :-1] - slope, a_l[:, -1:]), 1)
    dp = dt[..., None] * (v_l[:, :-1] + 0.5 * dt[..., None] * a_l[:, :-1])
    p_l = torch.cat((torch.zeros_like(dp[:, :1]), dp.cumsum(1)), 1)

    alpha = angular_acceleration(omega, t, mask)
    r_sb = batch.r_sb.to(f64)
    b_g_s = torch.einsum("kij,bj->bki", r_sb, b_g)[:, None].expand(b, n, -1, -1)
    dtype = batch.t.dtype
    return SmootherState(
        p_l=p_l.to(dtype), v_l=v_l.to(dtype), a_l=a_l.to(dtype), q_lb=q.to(dtype),
        omega_b=omega.to(dtype), alpha_b=alpha.to(dtype), b_g=b_g_s.contiguous().to(dtype),
        b_a=torch.zeros_like(b_g_s).to(dtype),
    )  # fmt: skip
