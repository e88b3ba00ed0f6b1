"""The windowed start of long walks (pdr.smooth.api.windowed_start): windows, splice, optimum."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from pdr.data.walk import to_batch
from pdr.detect.registry import stance_mask
from pdr.geometry.quaternion import quat_yaw
from pdr.sim import simulate_preset
from pdr.smooth.api import _match_at, _windows, initial_state, smooth_batch, windowed_start
from pdr.smooth.config import SmootherConfig


def test_windows_cover_the_walk_with_overlaps_and_splice_in_their_middle():
    t = torch.arange(0.0, 100.0, 0.01, dtype=torch.float64)
    windows = _windows(t, 30.0, 6.0)
    assert windows[0][0] == 0 and windows[0][2] == 0 and windows[-1][1] == len(t)
    for (lo, hi, _), (lo2, _, splice) in zip(windows, windows[1:], strict=False):
        assert float(t[hi - 1] - t[lo]) == pytest.approx(30.0, abs=0.02)
        assert float(t[hi - 1] - t[lo2]) == pytest.approx(6.0, abs=0.02)  # the overlap
        assert lo2 < splice < hi and float(t[splice] - t[lo2]) == pytest.approx(3.0, abs=0.02)
    assert float(t[-1] - t[windows[-1][0]]) <= 45.0  # the last window: at most 1.5 windows


def test_a_window_matched_to_the_estimate_so_far_shares_its_position_and_heading():
    walk = simulate_preset("random", seed=1, duration=3.0)
    batch = to_batch([walk], dtype=torch.float64)
    gravity = torch.tensor([9.81], dtype=torch.float64)
    x = initial_state(batch, stance_mask(batch.stance) & batch.mask, gravity)
    ref = dataclasses.replace(x, p_l=x.p_l + torch.tensor([3.0, -2.0, 0.1], dtype=torch.float64))
    moved = _match_at(x, 100, dataclasses.replace(ref, q_lb=x.q_lb.roll(50, 1)), 250)
    assert torch.allclose(moved.p_l[:, 100], ref.p_l[:, 250], atol=1e-12)
    yaw = quat_yaw(moved.q_lb[:, 100]) - quat_yaw(x.q_lb[:, 200])
    assert float(torch.remainder(yaw + torch.pi, 2 * torch.pi) - torch.pi) == pytest.approx(
        0.0, abs=1e-12
    )
    step = torch.linalg.vector_norm(moved.p_l[:, 1:] - moved.p_l[:, :-1], dim=-1)
    step_ref = torch.linalg.vector_norm(x.p_l[:, 1:] - x.p_l[:, :-1], dim=-1)
    assert torch.allclose(step, step_ref, atol=1e-12)  # a rigid motion of the window
    assert torch.equal(moved.b_g, x.b_g) and torch.equal(moved.omega_b, x.omega_b)


def test_windowed_start_leads_to_the_optimum_of_the_plain_start():
    walk = simulate_preset("random", seed=4, duration=24.0)
    batch = to_batch([walk], dtype=torch.float64)
    gravity = torch.tensor([9.81], dtype=torch.float64)
    stance = batch.stance.to(batch.t) * batch.mask
    plain = SmootherConfig(start_window_s=1e9)
    windowed = SmootherConfig(start_window_s=8.0, start_overlap_s=2.0)
    x0 = initial_state(batch, stance_mask(stance), gravity)
    start = windowed_start(batch, stance, gravity, windowed, x0)
    assert not torch.equal(start.p_l, x0.p_l)  # three windows replaced the strapdown start
    assert torch.equal(windowed_start(batch, stance, gravity, plain, x0).p_l, x0.p_l)
    outs = [smooth_batch(batch, stance, cfg, gravity=gravity) for cfg in (plain, windowed)]
    assert outs[1].cost_history[0][0] < 1e-2 * outs[0].cost_history[0][0]
    assert [o.status[0].name for o in outs] == ["CONVERGED", "CONVERGED"]
    final = [o.cost_history[0][-1] for o in outs]
    assert final[1] == pytest.approx(final[0], rel=1e-8)
    # both stop within ftol of the optimum: measured 1.2 µm apart, the smallest position std is
    # 99 µm; a tenth of that std
    assert torch.allclose(outs[1].state.p_l, outs[0].state.p_l, rtol=0, atol=1e-5)


def test_overlap_must_be_shorter_than_the_window():
    with pytest.raises(ValueError, match="start_overlap_s"):
        SmootherConfig(start_window_s=10.0, start_overlap_s=10.0)
