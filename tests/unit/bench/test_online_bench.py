"""The fixed-lag smoother's benchmark (pdr.bench.online_bench): playback and its bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from pdr.bench.online_bench import main, play
from pdr.sim import simulate_preset
from pdr.smooth.config import SmootherConfig


def test_play_gives_every_sample_once_as_head_and_final_with_its_latency():
    walk = simulate_preset("random", seed=2, duration=4.0)
    p = play(walk, walk.stance.astype(np.float64), SmootherConfig())
    assert np.array_equal(p.head.t, walk.t) and np.array_equal(p.final.t, walk.t)
    assert len(p.latency_s) == walk.n_samples and (p.latency_s >= 0).all()
    # a head row waits at most for the next update: one stance onset or max_interval_s later
    assert p.latency_s.max() < SmootherConfig().online.max_interval_s + 1.0
    assert p.status == "converged" and len(p.update_s) >= 2


def test_an_unknown_section_is_a_usage_error():
    with pytest.raises(SystemExit) as e:
        main(["--only", "accuracy,nonsense"])
    assert e.value.code == 2
