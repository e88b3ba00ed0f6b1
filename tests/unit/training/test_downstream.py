import numpy as np
import pytest

pytest.importorskip("lightning")

from pdr.sim.presets import simulate_preset  # noqa: E402
from training.downstream import (  # noqa: E402
    SOURCES,
    ekf_threshold,
    evaluate_downstream,
    table,
)


@pytest.fixture(scope="module")
def sim_walks():
    """Two short simulated walks of different lengths (exact stance labels, dense reference)."""
    return [
        simulate_preset("random", speed=s, duration=d, seed=i, array="single")
        for i, (s, d) in enumerate((("normal", 6.0), ("fast", 4.0)))
    ]


def test_downstream_table_has_every_source_and_the_median(sim_walks):
    res = evaluate_downstream(sim_walks, sim_walks, ["ekf"], log=lambda *_: None)
    names = [w.name for w in sim_walks]
    assert list(res["per_walk"]) == names and res["shoe_threshold"] > 0
    for src in SOURCES:
        per = [res["per_walk"][n]["ekf"][src] for n in names]
        assert res["median"]["ekf"][src] == pytest.approx(np.median(per))
    text = table(res, ["ekf"])
    lines = text.splitlines()
    assert len(lines) == 2 + len(names) + 1 and lines[-1].startswith("| **median**")
    assert "n/a" in lines[-1]  # simulated walks carry no source_best_error_m


def test_ekf_threshold_picks_the_grid_point_that_keeps_only_true_stance(sim_walks):
    probs = []
    for w in sim_walks:  # 0.8 in stance, 0.2 in swing but 0.5 on a quarter of the swing samples
        p = np.where(w.stance, 0.8, 0.2)
        p[~w.stance & (np.arange(w.n_samples) % 40 < 10)] = 0.5
        probs.append(p)
    best, medians = ekf_threshold(sim_walks, probs, grid=(0.4, 0.55, 0.7, 0.85))
    assert best == 0.55 and list(medians) == ["0.40", "0.55", "0.70", "0.85"]
    assert medians["0.55"] == medians["0.70"]  # both give the labels
    assert medians["0.40"] > medians["0.55"] < medians["0.85"]  # false stance / no stance
