"""The strapdown initial state (pdr.smooth.start): scan, de-drift, accuracy, batching."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from pdr.data.trajectory import Trajectory
from pdr.data.walk import to_batch
from pdr.detect.registry import stance_mask
from pdr.geometry.quaternion import quat_mul, so3_exp
from pdr.metrics import evaluate
from pdr.sim import simulate_preset
from pdr.smooth.api import align_gauge, initial_state, smooth_batch
from pdr.smooth.config import SmootherConfig
from pdr.smooth.solver import Status
from pdr.smooth.start import quat_prefix_product, strapdown_start


@pytest.fixture(scope="module")
def walks():
    return [
        simulate_preset("straight", array="mimu22bt", seed=2, duration=3.0),
        simulate_preset("random", array="mimu22bt", seed=3, duration=2.0),
    ]


def _inputs(walks):
    batch = to_batch(walks, dtype=torch.float64)
    gravity = torch.full((len(walks),), 9.81, dtype=torch.float64)
    return batch, stance_mask(batch.stance) & batch.mask, gravity


def _ate(walk, state, i=0) -> float:
    m = walk.n_samples
    traj = Trajectory(t=walk.t, p_l=state.p_l[i, :m].numpy(), q_lb=state.q_lb[i, :m].numpy(),
                      v_l=state.v_l[i, :m].numpy())  # fmt: skip
    return evaluate(walk, traj)["ate_rmse_2d_m"]


def test_scan_equals_sequential_products():
    gen = torch.Generator().manual_seed(0)
    dq = so3_exp(0.05 * torch.randn(2, 500, 3, generator=gen, dtype=torch.float64))
    seq = [dq[:, 0]]
    for k in range(1, dq.shape[1]):
        seq.append(quat_mul(seq[-1], dq[:, k]))
    torch.testing.assert_close(quat_prefix_product(dq), torch.stack(seq, 1), rtol=0, atol=1e-13)


def test_velocity_is_zero_at_stance_and_dynamics_hold(walks):
    batch, stance, gravity = _inputs(walks[:1])
    x = strapdown_start(batch, stance, gravity)
    assert stance.sum() > 100
    assert x.v_l[stance].abs().max() < 1e-12
    dt = (batch.t[:, 1:] - batch.t[:, :-1])[..., None]
    # The smoother's discrete velocity and position dynamics hold exactly.
    torch.testing.assert_close(x.v_l[:, 1:], x.v_l[:, :-1] + dt * x.a_l[:, :-1], atol=1e-12, rtol=0)
    p1 = x.p_l[:, :-1] + dt * (x.v_l[:, :-1] + 0.5 * dt * x.a_l[:, :-1])
    torch.testing.assert_close(x.p_l[:, 1:], p1, atol=1e-12, rtol=0)


def test_start_is_accurate_and_the_smoother_converges_from_it(walks):
    # Measured: start ATE 3.7 mm (seeds 3, 4 of this walk: 3.6, 3.9 mm; the EKF start 2.6-2.7 mm),
    # 2.5 mm converged.
    walk = simulate_preset("straight", array="mimu22bt", seed=2, duration=4.0)
    batch, stance, gravity = _inputs([walk])
    x0 = align_gauge(strapdown_start(batch, stance, gravity))
    assert _ate(walk, x0) < 0.02
    cfg = SmootherConfig()
    out = smooth_batch(batch, batch.stance, cfg, gravity=gravity, initial=x0)
    assert out.status == [Status.CONVERGED]
    assert _ate(walk, out.state) < 0.01


def test_padded_batch_equals_one_by_one(walks):
    batch, stance, gravity = _inputs(walks)
    together = strapdown_start(batch, stance, gravity)
    for i, w in enumerate(walks):
        one = strapdown_start(*_inputs([w]))
        m = w.n_samples
        for name, value in dataclasses.asdict(one).items():
            torch.testing.assert_close(getattr(together, name)[i : i + 1, :m], value, atol=1e-12,
                                       rtol=0, msg=name)  # fmt: skip


def test_walk_without_stance_integrates_from_rest(walks):
    batch, _, gravity = _inputs(walks[:1])
    none = torch.zeros_like(batch.mask)
    x = strapdown_start(batch, none, gravity)
    assert torch.isfinite(x.p_l).all() and torch.isfinite(x.q_lb).all()
    assert (x.b_g == 0).all() and (x.v_l[:, 0] == 0).all()
    # Roll and pitch from the first 0.5 s (the walk starts at rest): gravity points up.
    f_l = x.a_l[:, 0, 2] + 9.81
    assert abs(float(f_l) - 9.81) < 0.05


def test_initial_state_uses_the_strapdown_start(walks):
    batch, stance, gravity = _inputs(walks[:1])
    x = initial_state(batch, stance, gravity)
    ref = align_gauge(strapdown_start(batch, stance, gravity))
    torch.testing.assert_close(x.p_l, ref.p_l, rtol=0, atol=0)
