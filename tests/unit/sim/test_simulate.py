import json

import numpy as np
import pytest
import torch

from pdr.config import from_dict, to_dict
from pdr.data.array import load_array
from pdr.errors import ConfigError
from pdr.geometry.quaternion import quat_yaw
from pdr.sim import (
    PATHS,
    VELOCITY_COLUMNS,
    SimConfig,
    config_from_meta,
    preset_config,
    simulate_preset,
    simulate_walk,
)


@pytest.fixture(scope="module")
def trial():
    """The seed's acceptance walk: ``pdr simulate --preset rectangle --laps 10 --seed 1``."""
    return simulate_preset("rectangle", laps=10, seed=1)


def test_acceptance_walk(trial):
    w = trial
    assert w.array.name == "mimu22bt" and w.gyr.shape == w.acc.shape == (w.n_samples, 4, 3)
    assert w.bias_g.shape == w.bias_a.shape == (w.n_samples, 4, 3)
    assert w.rate == pytest.approx(200.0) and 100.0 < w.duration < 120.0
    assert w.meta["simulator"]["config"]["sensors"]["biases"]["gyr_trend"] > 0  # paper-like
    # Closed loop, still at both ends for over a second.
    assert np.linalg.norm(w.ref_p[-1] - w.ref_p[0]) < 0.03
    for run in (w.stance[:300], w.stance[-300:]):
        assert run.all()
    # Ten laps: the heading turns 10 × 360°, and the walk stays on the 3.5 m × 1.5 m rectangle.
    yaw = np.unwrap(quat_yaw(torch.from_numpy(w.ref_q)).numpy())
    assert round((yaw[-1] - yaw[0]) / (2 * np.pi)) == 10
    lo, hi = w.ref_p.min(axis=0), w.ref_p.max(axis=0)
    assert np.all(np.abs((hi - lo)[:2] - [3.5, 1.5]) < 0.2)
    assert 90.0 < np.linalg.norm(np.diff(w.ref_p, axis=0), axis=1).sum() < 110.0


def test_velocity_extra(trial):
    v = np.stack([trial.extra[c] for c in VELOCITY_COLUMNS], axis=-1)
    v_fd = (trial.ref_p[2:] - trial.ref_p[:-2]) / (trial.t[2:] - trial.t[:-2])[:, None]
    assert np.abs(v[1:-1] - v_fd).max() < 0.05 * np.abs(v).max()
    assert np.all(v[trial.stance] == 0.0)


def test_reproducible(trial):
    again = simulate_preset("rectangle", laps=10, seed=1)
    for name in ("t", "gyr", "acc", "stance", "ref_p", "ref_q", "bias_g", "bias_a"):
        np.testing.assert_array_equal(getattr(again, name), getattr(trial, name))
    other = simulate_preset("rectangle", laps=10, seed=2)
    assert other.n_samples != trial.n_samples or np.any(other.acc != trial.acc)


def test_motion_does_not_depend_on_sensor_errors(trial):
    clean = simulate_preset("rectangle", laps=10, seed=1, biases="none")
    np.testing.assert_array_equal(clean.ref_p, trial.ref_p)
    assert np.all(clean.bias_g == 0) and np.any(trial.bias_g != 0)


def test_regenerate_from_meta(trial):
    meta = json.loads(json.dumps(trial.meta))
    assert meta["source"] == "pdr simulator" and meta["gravity"] == 9.81
    assert {"name", "license", "notes"} <= set(meta)
    cfg, seed = config_from_meta(meta)
    assert seed == 1 and cfg == preset_config("rectangle", laps=10)
    again = simulate_walk(cfg, load_array(meta["simulator"]["array"]), seed)
    np.testing.assert_array_equal(again.acc, trial.acc)


@pytest.mark.parametrize("preset", PATHS)
def test_duration(preset):
    w = simulate_preset(preset, duration=30.0, seed=4, array="single")
    tol = {"rectangle": 6.0, "figure8": 12.0, "stairs": 6.0}.get(preset, 1.5)
    assert abs(w.duration - 30.0) < tol, w.duration
    assert np.isfinite(w.acc).all() and w.stance[0] and w.stance[-1]


def test_ten_minutes():
    w = simulate_preset("random", duration=600.0, seed=0, array="single")
    assert abs(w.duration - 600.0) < 2.0


def test_gravity_parameter():
    cfg = preset_config("straight", biases="none")
    cfg = from_dict(SimConfig, {**to_dict(cfg), "gravity": 9.7803})
    w = simulate_walk(cfg, load_array("single"), 0)
    assert w.meta["gravity"] == 9.7803
    assert abs(np.linalg.norm(w.acc[:100, 0], axis=-1).mean() - 9.7803) < 0.01


def test_bad_presets_and_config():
    with pytest.raises(ValueError, match="preset"):
        simulate_preset("circle")
    with pytest.raises(ValueError, match="biases"):
        simulate_preset("straight", biases="huge")
    with pytest.raises(ValueError, match="speed"):
        simulate_preset("straight", speed="crawl")
    with pytest.raises(ConfigError, match="rate"):
        from_dict(SimConfig, {"rate": 50})
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(SimConfig, {"path": {"kind": "straight", "lenght": 3}})
