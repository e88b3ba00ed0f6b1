"""The ⊕/⊖ law of the smoother state."""

from __future__ import annotations

import pytest
import torch

from pdr.geometry.quaternion import so3_exp
from pdr.smooth.state import SmootherState, tangent_dim, tangent_index

DT = torch.float64


def _state(gen, n=7, k=4, angle=1.0):
    def rnd(*shape):
        return torch.randn(*shape, generator=gen, dtype=DT)

    axis = rnd(2, n, 3)
    q = so3_exp(axis / axis.norm(dim=-1, keepdim=True) * angle)
    return SmootherState(
        rnd(2, n, 3),
        rnd(2, n, 3),
        rnd(2, n, 3),
        q,
        rnd(2, n, 3),
        rnd(2, n, 3),
        rnd(2, n, k, 3),
        rnd(2, n, k, 3),
    )


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1.0, torch.pi - 1e-4])
@pytest.mark.parametrize("step", [1e-8, 0.3, 3.0])
def test_retract_local_round_trip(angle, step):
    gen = torch.Generator().manual_seed(0)
    x = _state(gen, angle=angle)
    delta = torch.randn(2, 7, x.dim, generator=gen, dtype=DT)
    delta[..., 9:12] *= step / delta[..., 9:12].norm(dim=-1, keepdim=True)
    y = x.retract(delta)
    assert torch.allclose(y.q_lb.norm(dim=-1), torch.ones(2, 7, dtype=DT), atol=1e-14)
    assert torch.allclose(x.local(y), delta, atol=1e-10)
    assert torch.allclose(x.local(x), torch.zeros_like(delta), atol=1e-12)


def test_layout():
    assert tangent_dim(1) == 24 and tangent_dim(4) == 42 and tangent_dim(32) == 210
    assert tangent_index("q_lb", 4) == 9
    assert tangent_index("b_g", 4, 2) == 24
    assert tangent_index("b_a", 4, 0) == 30


def test_select_picks_per_walk():
    gen = torch.Generator().manual_seed(1)
    x, y = _state(gen), _state(gen)
    z = x.select(torch.tensor([True, False]), y)
    assert torch.equal(z.b_a[0], x.b_a[0]) and torch.equal(z.b_a[1], y.b_a[1])
