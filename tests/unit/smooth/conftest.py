"""Fixtures of the smoother tests: walks generated with the smoother's own discrete model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pdr.data.array import load_array
from pdr.data.walk import ArrayGeometry, Walk
from pdr.geometry.quaternion import quat_mul, quat_yaw, so3_exp
from pdr.smooth.factors import specific_force_b
from pdr.smooth.state import SmootherState


def _project(profile: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``profile`` minus its component in the span of ``rows`` (so that ``rows @ out = 0``)."""
    coef = np.linalg.lstsq(rows.T, profile, rcond=None)[0]
    return profile - rows.T @ coef


def discrete_truth(
    array: ArrayGeometry,
    n_steps: int = 3,
    stance_len: int = 30,
    swing_len: int = 60,
    rate: float = 100.0,
    gravity: float = 9.81,
    seed: int = 0,
    drop: tuple[int, ...] = (),
) -> tuple[Walk, SmootherState]:
    """A noise-free walk that obeys the smoother's discrete model exactly.

    Stance phases (a = α = v = ω = 0) alternate with swings whose acceleration and angular
    acceleration profiles are projected so that v and ω return exactly to zero and p_z to its
    stance value at the end of each swing (the discrete dynamics of section IV-D with zero
    process noise besides the a/α increments). Sensor readings follow eqs 4, 6–7 with constant
    biases. ``drop`` removes samples (a varying period).
    """
    rng = np.random.default_rng(seed)
    labels = np.concatenate(
        [np.r_[np.ones(stance_len), np.zeros(swing_len)] for _ in range(n_steps)]
        + [np.ones(stance_len)]
    ).astype(bool)
    keep = np.setdiff1d(np.arange(len(labels)), np.asarray(drop, dtype=int))
    t = keep / rate
    stance = labels[keep]
    n = len(t)
    dt = np.diff(t)
    a = np.zeros((n, 3))
    alpha = np.zeros((n, 3))
    k = 0
    while k < n:
        if stance[k]:
            k += 1
            continue
        e = k
        while e < n and not stance[e]:
            e += 1
        idx = np.arange(k, e)
        tt = dt[idx]
        window = np.sin(np.pi * (np.arange(len(idx)) + 0.5) / len(idx)) ** 2
        # v_e = Σ T_j a_j; p_e - p_k = Σ_j a_j (T_j²/2 + T_j Σ_{i>j} T_i).
        later = np.cumsum(tt[::-1])[::-1] - tt
        rows_v = tt[None]
        rows_p = np.stack([tt, tt**2 / 2 + tt * later])
        for ax in range(3):
            prof = window * (
                rng.normal(size=len(idx)).cumsum()
                + 3.0 * np.sin(2 * np.pi * rng.uniform(0.5, 2.0) * np.arange(len(idx)) / len(idx))
            )
            a[idx, ax] = 2.0 * _project(prof, rows_p if ax == 2 else rows_v)
            prof = window * rng.normal(size=len(idx)).cumsum()
            alpha[idx, ax] = 10.0 * _project(prof, rows_v)
        k = e
    p = np.zeros((n, 3))
    v = np.zeros((n, 3))
    w = np.zeros((n, 3))
    q = torch.zeros(n, 4, dtype=torch.float64)
    q0 = so3_exp(torch.tensor([0.05, -0.03, 0.0], dtype=torch.float64))
    q[0] = quat_mul(so3_exp(torch.tensor([0.0, 0.0, -float(quat_yaw(q0))])).to(q0), q0)
    for i in range(n - 1):
        p[i + 1] = p[i] + dt[i] * v[i] + 0.5 * dt[i] ** 2 * a[i]
        v[i + 1] = v[i] + dt[i] * a[i]
        w[i + 1] = w[i] + dt[i] * alpha[i]
        phi = torch.as_tensor(dt[i] * w[i] + 0.5 * dt[i] ** 2 * alpha[i])
        q[i + 1] = quat_mul(q[i], so3_exp(phi))
    kk = array.n_sensors
    b_g = np.broadcast_to(rng.normal(scale=0.01, size=(1, kk, 3)), (n, kk, 3)).copy()
    b_a = np.broadcast_to(rng.normal(scale=0.1, size=(1, kk, 3)), (n, kk, 3)).copy()
    f = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    g_l = f([0.0, 0.0, -gravity])
    r_sb, p_b = f(array.r_sb), f(array.p_b)
    gyr = torch.einsum("kij,tj->tki", r_sb, f(w)) + f(b_g)
    f_b = specific_force_b(
        f(a)[:, None], q[:, None], f(w)[:, None], f(alpha)[:, None], p_b[None], g_l
    )
    acc = torch.einsum("kij,tkj->tki", r_sb, f_b) + f(b_a)
    walk = Walk(
        t=t,
        gyr=gyr.numpy(),
        acc=acc.numpy(),
        array=array,
        stance=stance,
        ref_p=p,
        ref_q=q.numpy(),
        bias_g=b_g,
        bias_a=b_a,
        meta={"name": f"discrete{seed}", "gravity": gravity},
    )
    state = SmootherState(
        p_l=f(p)[None],
        v_l=f(v)[None],
        a_l=f(a)[None],
        q_lb=q[None],
        omega_b=f(w)[None],
        alpha_b=f(alpha)[None],
        b_g=f(b_g)[None],
        b_a=f(b_a)[None],
    )
    return walk, state


@pytest.fixture
def truth():
    """The factory :func:`discrete_truth`."""
    return discrete_truth


@pytest.fixture(params=["single", "mimu22bt"])
def array(request) -> ArrayGeometry:
    """K = 1 and K = 4 arrays."""
    return ArrayGeometry.single() if request.param == "single" else load_array("mimu22bt")
