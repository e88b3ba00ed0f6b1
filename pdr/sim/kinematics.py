"""Exact, smooth foot kinematics: p(t), q(t) and their analytic derivatives.

Every swing is built from two C² primitives of the swing phase ``s`` (see :mod:`pdr.sim.gait`):
the quintic (minimum-jerk) ramp ``S(u) = 10u³ - 15u⁴ + 6u⁵`` from 0 to 1 over a phase window
(0 before it, 1 after) and the bump ``B(u) = 64u³(1-u)³`` (peak 1, 0 outside). Both have zero
first and second derivatives at the window ends, so position, velocity, acceleration, attitude,
angular velocity and angular acceleration are continuous and the stances are exactly still
(all derivatives exactly zero, the pose exactly constant).

Attitude: z-y-x Euler angles (yaw ψ, pitch θ, roll φ), ``R_LB = Rz(ψ) Ry(θ) Rx(φ)``, with

- pitch ``θ = θp S(0, s_pk) - (θp + θh) S(s_pk, s_hs) + θh S(s_hs, 1)`` (up to the toe-off pitch
  θp, over to the toes-up heel-strike pitch -θh, back to level);
- yaw ``ψ = ψ_k + Δψ S(s_to, s_hs)`` (turns only with the foot in the air);
- roll ``φ = φa B(s_to, s_hs)``.

Body rates by analytic differentiation: ``ω_B = E(φ, θ) (φ̇, θ̇, ψ̇)`` and ``α_B = dω_B/dt``.

Position of the heel (body origin): ``p = P - w R_LB r`` with the toe pivot ``r = (ℓ, 0, 0)`` in B
and ``w = 1 - S(s_to, s_hs)``: until toe-off the foot rolls about its toe ``P = toe_k`` on the
ground; then the pivot point ``P`` flies to the next heel footprint (plus a lift bump and a small
sideways bump) while ``w`` hands the pivot over from the toe to the heel; after heel strike the
foot rolls flat about the fixed heel. Derivatives: ``Ṙ = R[ω]×``, ``R̈ = R([α]× + [ω]×²)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pdr.sim.gait import GaitConfig, Strides
from pdr.sim.paths import Footprints


@dataclass(frozen=True)
class Plan:
    """A walk's timeline: footprints, per-stride gait, swing times (n strides).

    Attributes:
        footprints: the n+1 stance poses.
        strides: per-stride gait parameters.
        swing_start: ``(n,)`` s, start of swing k (from footprint k to k+1).
        swing_time: ``(n,)`` s, duration of swing k.
        duration: s, end of the walk (after the last stance).
        gait: the gait (phase fractions, foot length).
    """

    footprints: Footprints
    strides: Strides
    swing_start: np.ndarray
    swing_time: np.ndarray
    duration: float
    gait: GaitConfig


def make_plan(
    footprints: Footprints,
    strides: Strides,
    gait: GaitConfig,
    still_start: float,
    still_end: float,
) -> Plan:
    """Lay out the strides in time: ``still_start`` s still, n strides, ``still_end`` s still."""
    swing = strides.swing
    stance = strides.stance_fraction * strides.cycle
    stance[-1] = still_end
    ends = still_start + np.cumsum(swing + stance)
    start = ends - stance - swing
    return Plan(footprints, strides, start, swing, float(ends[-1]), gait)


def _ramp(s: np.ndarray, a, b):
    """Quintic ramp 0→1 over ``[a, b]`` and its first two derivatives with respect to ``s``."""
    d = b - a
    u = np.clip((s - a) / d, 0.0, 1.0)
    v = 1.0 - u
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * (u * v) ** 2 / d, \
        60.0 * u * v * (1.0 - 2.0 * u) / d**2  # fmt: skip


def _bump(s: np.ndarray, a, b):
    """Bump ``64u³(1-u)³`` over ``[a, b]`` (0 outside) and its first two ``s``-derivatives."""
    d = b - a
    u = np.clip((s - a) / d, 0.0, 1.0)
    v = 1.0 - u
    return 64.0 * (u * v) ** 3, 192.0 * (u * v) ** 2 * (1.0 - 2.0 * u) / d, \
        384.0 * u * v * (1.0 - 5.0 * u + 5.0 * u * u) / d**2  # fmt: skip


def _lin(*terms):
    """Sum of ``coefficient * (f, f', f'')`` terms, per derivative order."""
    return tuple(sum(c * f[i] for c, f in terms) for i in range(3))


def euler_rates(euler: np.ndarray, euler_d: np.ndarray, euler_dd: np.ndarray):
    """Rotation matrix, body angular velocity and acceleration of z-y-x Euler angles.

    Args:
        euler: ``(N, 3)`` rad, (roll φ, pitch θ, yaw ψ).
        euler_d: ``(N, 3)`` rad/s, their first time derivatives.
        euler_dd: ``(N, 3)`` rad/s², their second time derivatives.

    Returns:
        ``r_lb (N, 3, 3)`` = Rz(ψ) Ry(θ) Rx(φ), ``omega_b (N, 3)`` rad/s and ``alpha_b (N, 3)``
        rad/s² (the angular velocity of B relative to L, in B, and its time derivative).
    """
    sf, cf = np.sin(euler[:, 0]), np.cos(euler[:, 0])
    st, ct = np.sin(euler[:, 1]), np.cos(euler[:, 1])
    sp, cp = np.sin(euler[:, 2]), np.cos(euler[:, 2])
    fd, td, pd = euler_d.T
    fdd, tdd, pdd = euler_dd.T
    r = np.stack((
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
        -st, ct * sf, ct * cf,
    ), axis=-1).reshape(-1, 3, 3)  # fmt: skip
    omega = np.stack((fd - pd * st, td * cf + pd * ct * sf, -td * sf + pd * ct * cf), axis=-1)
    alpha = np.stack((
        fdd - pdd * st - pd * td * ct,
        tdd * cf - td * fd * sf + pdd * ct * sf - pd * td * st * sf + pd * fd * ct * cf,
        -tdd * sf - td * fd * cf + pdd * ct * cf - pd * td * st * cf - pd * fd * ct * sf,
    ), axis=-1)  # fmt: skip
    return r, omega, alpha


@dataclass(frozen=True)
class Kinematics:
    """True motion of the body frame B at sample times ``t`` (N samples).

    Attributes:
        p_l, v_l, a_l: ``(N, 3)`` position (m), velocity (m/s), acceleration (m/s²) of the body
            origin in L.
        r_lb: ``(N, 3, 3)`` attitude R^{LB}.
        omega_b, alpha_b: ``(N, 3)`` angular velocity (rad/s) and acceleration (rad/s²) of B
            relative to L, in B.
        stance: ``(N,)`` bool, True where the foot is still.
    """

    p_l: np.ndarray
    v_l: np.ndarray
    a_l: np.ndarray
    r_lb: np.ndarray
    omega_b: np.ndarray
    alpha_b: np.ndarray
    stance: np.ndarray


def evaluate(plan: Plan, t: np.ndarray) -> Kinematics:
    """The exact kinematics of ``plan`` at times ``t (N,)`` s (vectorized, no loop over samples).

    Each sample is evaluated with the swing it is in or last finished (phase clipped to [0, 1]),
    so a stance reuses the end state of the swing before it: constant pose, zero derivatives.
    """
    fp, st, g = plan.footprints, plan.strides, plan.gait
    n = len(plan.swing_start)
    k_raw = np.searchsorted(plan.swing_start, t, side="right") - 1
    k = np.clip(k_raw, 0, n - 1)
    tw = plan.swing_time[k]
    s_raw = (t - plan.swing_start[k]) / tw
    stance = ~((k_raw >= 0) & (s_raw > 0.0) & (s_raw < 1.0))
    s = np.clip(s_raw, 0.0, 1.0)

    up = _ramp(s, 0.0, g.pitch_peak)
    over = _ramp(s, g.pitch_peak, g.heel_strike)
    flat = _ramp(s, g.heel_strike, 1.0)
    fly = _ramp(s, g.toe_off, g.heel_strike)
    hump = _bump(s, g.toe_off, g.heel_strike)
    tp, th = st.pitch_peak[k], st.pitch_strike[k]
    yaw0 = fp.yaw[k]
    pitch = _lin((tp, up), (-(tp + th), over), (th, flat))
    yaw = _lin((fp.yaw[k + 1] - yaw0, fly))
    yaw = (yaw0 + yaw[0], yaw[1], yaw[2])
    roll = _lin((st.roll[k], hump))
    scale = np.stack((np.ones_like(tw), 1.0 / tw, 1.0 / tw**2))[:, :, None]  # d/dt = d/ds / T
    euler = [np.stack((roll[i], pitch[i], yaw[i]), axis=-1) * scale[i] for i in range(3)]
    r, omega, alpha = euler_rates(*euler)

    # Pivot point P: from the toe of footprint k to the heel of footprint k+1, plus lift (z) and a
    # sideways bump; a step up (stairs) is climbed early in the flight, before the foot reaches it.
    r_toe = np.array([g.foot_length, 0.0, 0.0])
    c0, s0 = np.cos(yaw0), np.sin(yaw0)
    toe = fp.heel_l[k] + g.foot_length * np.stack((c0, s0, np.zeros_like(c0)), axis=-1)
    d = fp.heel_l[k + 1] - toe
    normal = (
        np.stack((-d[:, 1], d[:, 0]), axis=-1)
        / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    )
    dz = d[:, 2]
    rise = _ramp(s, g.toe_off, g.toe_off + 0.6 * (g.heel_strike - g.toe_off))
    lat = st.lateral[k][:, None]
    pivot = [np.concatenate((
        d[:, :2] * fly[i][:, None] + lat * normal * hump[i][:, None],
        (dz * rise[i] + st.lift[k] * hump[i])[:, None]), axis=-1) * scale[i]
        for i in range(3)]  # fmt: skip
    pivot[0] = pivot[0] + toe
    w = (1.0 - fly[0], -fly[1] * scale[1, :, 0], -fly[2] * scale[2, :, 0])

    rr = r @ r_toe  # R r
    wr = np.einsum("nij,nj->ni", r, np.cross(omega, r_toe))  # R (ω × r) = d(R r)/dt
    arr = np.einsum(
        "nij,nj->ni", r, np.cross(alpha, r_toe) + np.cross(omega, np.cross(omega, r_toe))
    )  # d²(R r)/dt²
    p = pivot[0] - w[0][:, None] * rr
    v = pivot[1] - w[1][:, None] * rr - w[0][:, None] * wr
    a = pivot[2] - w[2][:, None] * rr - 2.0 * w[1][:, None] * wr - w[0][:, None] * arr
    return Kinematics(p, v, a, r, omega, alpha, stance)
