"""The real-data harness on one short pyshoe walk (cut to its first seconds to stay fast)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import pdr
from pdr.bench import datasets
from pdr.bench.datasets import median, run_ekf, run_smoother
from pdr.config import load_config
from pdr.data.resample import crop
from pdr.ekf import ekf_trajectory
from pdr.metrics import armse_2d, evaluate
from pdr.resources import config_path, shared_data_root
from pdr.sim.presets import simulate_preset
from pdr.smooth.config import SmootherConfig

WALK = "2018-02-22-10-10-56"  # the shortest training walk (16 s)


def test_split_names():
    train = datasets.walk_names("pyshoe", "train")
    val = datasets.walk_names("pyshoe", "val")
    assert len(train) == 30 and len(val) == 8 and not set(train) & set(val)
    assert sorted(train + val) == datasets.walk_names("pyshoe", "all")
    folds = [datasets.walk_names("pyshoe", f"fold{i}") for i in range(5)]
    assert sorted(sum(folds, [])) == sorted(train)
    assert folds[2] == datasets.walk_names("pyshoe", "inner")
    with pytest.raises(ValueError):
        datasets.walk_names("koroglu", "train")


@pytest.fixture(scope="module")
def sim_walks():
    """Two short simulated walks of different lengths (exact stance labels, dense reference)."""
    return [
        simulate_preset("random", speed=s, duration=d, seed=i, array="single")
        for i, (s, d) in enumerate((("normal", 6.0), ("fast", 4.0)))
    ]


def test_the_data_root_honours_pdr_shared_data(tmp_path, monkeypatch):
    monkeypatch.setenv("PDR_SHARED_DATA", str(tmp_path))
    assert datasets.dataset_dir("pyshoe") == tmp_path / "pyshoe_vicon"
    (tmp_path / "koroglu_gx5_raw" / "exp1").mkdir(parents=True)
    assert datasets.walk_names("koroglu") == ["exp1"]
    monkeypatch.delenv("PDR_SHARED_DATA")
    beside = Path(pdr.__file__).resolve().parents[2] / "shared" / "data"
    assert shared_data_root() == beside and datasets.dataset_dir("koroglu", tmp_path).is_dir()


def test_batched_ekf_armse_is_the_single_walk_evaluation(sim_walks):
    for soft in (False, True):
        stances = [np.where(w.stance, 0.9, 0.0) if soft else w.stance for w in sim_walks]
        batched = run_ekf(sim_walks, stances, "armse_2d_m", soft=soft)
        single = [evaluate(w, ekf_trajectory(w, s, soft=soft))["armse_2d_m"]
                  for w, s in zip(sim_walks, stances, strict=True)]  # fmt: skip
        np.testing.assert_allclose(batched, single, rtol=1e-9)
        assert all(0.0 < e < 0.5 for e in batched)


def test_a_smoother_failure_is_reported_not_raised(sim_walks):
    cfg = SmootherConfig()
    cfg = replace(cfg, solver=replace(cfg.solver, max_iterations=1))
    no_stance = np.zeros(sim_walks[1].n_samples, dtype=bool)
    # in a batch with a good walk: the batch is retried walk by walk, only the bad one fails
    good, bad = run_smoother(sim_walks, [sim_walks[0].stance, no_stance], cfg, "armse_2d_m")
    assert bad["smoother_m"] is None and bad["status"] == "error" and bad["iterations"] is None
    assert "no stance phase" in bad["reason"]
    assert good["status"] != "error" and 0.0 < good["smoother_m"] < 0.5
    assert median([None, 1.0, 3.0]) == 2.0 and median([None]) is None


def test_real_config_loads():
    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu.yaml"))
    assert not cfg.stance.angular_rate and SmootherConfig().stance.angular_rate


def test_one_short_walk(shared_data, tmp_path):
    (walk,) = datasets.load_walks("pyshoe", [WALK], shared_data)
    walk = crop(walk, 0.0, 6.0)
    (stance,), (labels,) = datasets.walk_stances([walk], None)
    assert stance is labels
    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu.yaml"))
    cfg = replace(cfg, solver=replace(cfg.solver, max_iterations=3))
    (row,) = datasets.run_smoother([walk], [stance], cfg, "armse_2d_m")
    (ekf,) = datasets.run_ekf([walk], [stance], "armse_2d_m")
    assert row["iterations"] <= 3 and math.isfinite(row["smoother_m"]) and math.isfinite(ekf)
    # a few cm over 6 s of walking: far below the walk's extent (a broken frame gives metres)
    extent = armse_2d(0.0 * walk.ref_p, walk.ref_p)
    assert row["smoother_m"] < 0.25 * extent and ekf < 0.25 * extent
    rec = {"walk": walk.name, "duration_s": walk.duration, "stance_frac": float(stance.mean()),
           **row, "ekf_m": ekf, "source_m": None, "metric": "armse_2d_m"}  # fmt: skip
    result = {"rows": [rec], "median": {"smoother_m": row["smoother_m"], "ekf_m": ekf}}
    table = datasets.format_table(result)
    assert WALK in table and f"{row['smoother_m']:6.3f}" in table
    assert json.loads(json.dumps(result))["rows"][0]["iterations"] == row["iterations"]


def test_koroglu_stride_times_and_recall(shared_data):
    from pdr.detect.registry import detect_stance
    from pdr.detect.scores import stride_recall

    (walk,) = datasets.load_walks("koroglu", ["exp34"], shared_data)
    strides = datasets.stride_times("koroglu", "exp34", shared_data)
    assert strides is not None and len(strides) > 20 and (strides > walk.t[0]).all()
    assert datasets.stride_times("pyshoe", WALK, shared_data) is None
    at_strides = np.zeros(walk.n_samples, dtype=bool)
    at_strides[np.clip(np.searchsorted(walk.t, strides), 0, walk.n_samples - 1)] = True
    assert stride_recall(walk.t, at_strides, strides) == (len(strides), len(strides))
    found, total = stride_recall(walk.t, detect_stance(walk, "learned").stance, strides)
    assert total == len(strides) and 0 < found <= total
    row = {"walk": "w", "duration_s": 1.0, "stance_frac": 0.5, "smoother_m": 0.1, "ekf_m": 0.2,
           "source_m": None, "iterations": 3, "metric": "ate_rmse_2d_m",
           "strides_found": found, "strides_total": total}  # fmt: skip
    table = datasets.format_table({"rows": [row], "median": {"smoother_m": 0.1, "ekf_m": 0.2}})
    assert table.count(f"{found}/{total}") == 2


def test_soft_stance_is_the_learned_probability_and_weighs_both_estimators(shared_data):
    (walk,) = datasets.load_walks("pyshoe", [WALK], shared_data)
    walk = crop(walk, 0.0, 6.0)
    (mask,), (p,) = datasets.walk_stances([walk], "learned", learned_threshold=0.5, soft=True)
    assert p.dtype == np.float64 and 0 <= p.min() < 0.5 < p.max() <= 1
    np.testing.assert_array_equal(p >= 0.5, mask)
    (hard,) = datasets.run_ekf([walk], [mask], "armse_2d_m")
    (as_weights,) = datasets.run_ekf([walk], [mask.astype(float)], "armse_2d_m", soft=True)
    (soft,) = datasets.run_ekf([walk], [p], "armse_2d_m", soft=True)
    assert as_weights == hard and soft != hard and math.isfinite(soft)
    with pytest.raises(ValueError, match="learned"):
        datasets.walk_stances([walk], "shoe", soft=True)


def test_ekf_settings_reach_the_filter(sim_walks):
    from pdr.ekf import EkfConfig

    stances = [w.stance for w in sim_walks]
    default = run_ekf(sim_walks, stances, "armse_2d_m")
    other = run_ekf(sim_walks, stances, "armse_2d_m", config=replace(EkfConfig(), gyr_noise=0.05))
    assert default == run_ekf(sim_walks, stances, "armse_2d_m", config=EkfConfig())
    assert all(a != b for a, b in zip(default, other, strict=True))


def test_bad_ekf_settings_and_estimators_are_usage_errors(capsys):
    for argv, message in ((["--ekf", "bogus=1"], "unknown key"),
                          (["--ekf", "gyr_noise"], "NAME=VALUE"), (["--ekf", "zaru=yes"], "zaru"),
                          (["--ekf", "gyr_noise=-1"], "gyr_noise"),
                          (["--estimators", "ekf,filter"], "--estimators")):  # fmt: skip
        with pytest.raises(SystemExit) as exit_info:
            datasets.main(["pyshoe", *argv])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


def test_an_unknown_estimator_is_refused():
    with pytest.raises(ValueError, match="unknown estimators"):
        datasets.evaluate_dataset("pyshoe", names=[], estimators=("filter",))
