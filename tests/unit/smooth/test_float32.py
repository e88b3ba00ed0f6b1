"""float32 walks converge to the float64 result (the system is float64, pdr.smooth.problem)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pdr.data.resample import crop
from pdr.data.walk import to_batch
from pdr.sim import simulate_preset
from pdr.smooth.api import align_gauge, initial_state, smooth
from pdr.smooth.config import SmootherConfig, SolverOptions
from pdr.smooth.problem import build_problem
from pdr.smooth.solver import Status, levenberg_marquardt

CONFIG = SmootherConfig()

SEEDS = range(5)
# One step between two stance phases at 100 Hz (~150 samples); the 32-IMU walk shorter.
SPAN = {"single": (1.1, 2.6), "mimu22bt": (1.1, 2.6), "mimu4444": (1.45, 2.25)}


def _walk(array: str, seed: int):
    walk = simulate_preset("straight", duration=2.0, seed=seed, array=array, rate=100.0)
    return crop(walk, *SPAN[array])


def _check(low, ref):
    for a, b in zip(low, ref, strict=True):
        assert b.status == Status.CONVERGED
        assert a.status == Status.CONVERGED and a.reason != "max_iterations", a.reason
        assert np.abs(a.trajectory.p_l - b.trajectory.p_l).max() < 1e-3


@pytest.mark.parametrize("array", list(SPAN))
def test_float32_converges_to_the_float64_result(array):
    walks = [_walk(array, seed) for seed in SEEDS]  # one batch: each walk stops on its own
    _check(smooth(walks, dtype=torch.float32), smooth(walks))


@pytest.mark.parametrize(("threads", "method"), [(1, "seq"), (2, "seq"), (1, "cr")])
def test_float32_with_threads_and_linear_solver(threads, method):
    walk = _walk("mimu22bt", 1)
    cfg = SmootherConfig(solver=SolverOptions(num_threads=threads, linear_solver=method))
    _check(smooth([walk], config=cfg, dtype=torch.float32), smooth([walk]))


def test_float32_with_one_ulp_of_input_noise():
    walk = _walk("mimu22bt", 2)
    rng = np.random.default_rng(0)

    def ulp(x):
        return np.nextafter(x, np.where(rng.random(x.shape) < 0.5, -np.inf, np.inf))

    noisy = dataclasses.replace(walk, gyr=ulp(walk.gyr), acc=ulp(walk.acc))
    _check(smooth([noisy], dtype=torch.float32), smooth([walk]))


def test_gradient_rule_is_scale_free():
    # At a minimum (reached with ftol/xtol at the float64 floor) the scaled gradient rule
    # (cosine of the residual with each column of J, pdr.smooth.solver) stops at once; an
    # absolute bound on the unscaled gradient (1e-8) did not. The cosine there is round-off
    # (~1e-11 on one machine), so the bound asked for is well above it.
    batch = to_batch([_walk("single", 0)])
    gravity = torch.tensor([9.81], dtype=torch.float64)
    x0 = initial_state(batch, batch.stance, gravity)
    problem = build_problem(batch, batch.stance, gravity, align_gauge(x0).q_lb[:, 0], CONFIG)
    tight = SolverOptions(ftol=1e-20, xtol=1e-20, gtol=1e-20)
    first = levenberg_marquardt(problem, x0, tight)
    again = levenberg_marquardt(problem, first.state, dataclasses.replace(CONFIG.solver, gtol=1e-8))
    assert again.status == [Status.CONVERGED] and again.reason == ["gtol"]
