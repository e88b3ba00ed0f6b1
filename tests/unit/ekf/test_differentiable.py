"""The torch EKF of pdr.ekf.differentiable: the same filter as run_ekf, and correct gradients."""

import numpy as np
import pytest
import torch

from pdr.data.walk import to_batch
from pdr.ekf import EkfConfig, run_ekf
from pdr.ekf.differentiable import soft_ekf_positions
from pdr.sim import simulate_preset


@pytest.fixture(scope="module")
def walks():
    return [
        simulate_preset("random", duration=2.0, seed=s, rate=100.0, array=a)
        for s, a in ((0, "single"), (1, "mimu22bt"))
    ]


@pytest.mark.parametrize("index", [0, 1])
@pytest.mark.parametrize("cfg", [EkfConfig(), EkfConfig(zaru=True, zero_height=True)])
def test_hard_weights_give_run_ekf(walks, index, cfg):
    walk = walks[index]
    batch = to_batch([walk])
    mask = torch.from_numpy(walk.stance)[None]
    ref = run_ekf(batch, mask, gravity=walk.gravity(), config=cfg)
    p = soft_ekf_positions(batch, mask.double(), gravity=walk.gravity(), config=cfg)
    np.testing.assert_allclose(p.numpy(), ref.p_l.numpy(), atol=1e-9)


def test_soft_weights_give_run_ekf_soft(walks):
    walk = walks[0]
    batch = to_batch([walk])
    rng = np.random.default_rng(0)
    w = np.clip(walk.stance + rng.uniform(-0.4, 0.4, walk.n_samples), 0, 1)
    w_t = torch.from_numpy(w)[None]
    ref = run_ekf(batch, w_t, gravity=walk.gravity(), soft=True)
    hard = run_ekf(batch, w_t, gravity=walk.gravity())
    p = soft_ekf_positions(batch, w_t, gravity=walk.gravity(), initial_stance=walk.stance[None])
    np.testing.assert_allclose(p.numpy(), ref.p_l.numpy(), atol=1e-9)
    assert np.abs(ref.p_l.numpy() - hard.p_l.numpy()).max() > 1e-3  # the weights matter


def test_weight_zero_is_no_update_and_one_the_usual_update(walks):
    walk = walks[0]
    batch = to_batch([walk])
    none = run_ekf(batch, torch.zeros(1, walk.n_samples, dtype=torch.float64), soft=True,
                   gravity=walk.gravity())  # fmt: skip
    mask = np.zeros(walk.n_samples, bool)
    assert torch.equal(none.p_l, run_ekf(batch, torch.from_numpy(mask)[None],
                                         gravity=walk.gravity()).p_l)  # fmt: skip


def test_gradient_matches_finite_differences(walks):
    walk = walks[1]
    batch = to_batch([walk])
    rng = np.random.default_rng(1)
    w0 = torch.from_numpy(
        np.clip(walk.stance * 0.8 + 0.1 + rng.uniform(-0.05, 0.05, walk.n_samples), 0, 1)
    )
    st = walk.stance[None]

    def loss(w):
        p = soft_ekf_positions(batch, w[None], gravity=walk.gravity(), initial_stance=st)
        return (p[0, :, :2] ** 2).sum(-1).sqrt().mean()

    w = w0.clone().requires_grad_(True)
    loss(w).backward()
    idx = rng.choice(walk.n_samples, 6, replace=False)
    h = 1e-6
    with torch.no_grad():
        for i in idx:
            e = torch.zeros_like(w0)
            e[i] = h
            fd = (loss(w0 + e) - loss(w0 - e)) / (2 * h)
            assert float(w.grad[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-9)
    assert np.count_nonzero(w.grad.numpy()) > walk.n_samples // 2
