import dataclasses

import pytest

from pdr.config import from_dict, load_config
from pdr.errors import ConfigError
from pdr.resources import config_path
from pdr.smooth.config import Robust, SmootherConfig


def test_default_yaml_is_the_dataclass_default():
    assert load_config(SmootherConfig, config_path("smoother", "default.yaml")) == SmootherConfig()


def test_unknown_key_and_bad_values_are_errors():
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(SmootherConfig, {"stance": {"sigma_speed": 1.0}})
    with pytest.raises(ConfigError, match="height must be one of"):
        from_dict(SmootherConfig, {"stance": {"height": "flat"}})
    with pytest.raises(ConfigError, match="must be > 0"):
        from_dict(SmootherConfig, {"sensors": {"sigma_gyr": 0.0}})
    with pytest.raises(ConfigError, match="linear_solver must be one of"):
        from_dict(SmootherConfig, {"solver": {"linear_solver": "dense"}})
    with pytest.raises(ConfigError, match="apply_to must be one of"):
        from_dict(SmootherConfig, {"robust": {"apply_to": "zupt"}})
    with pytest.raises(ConfigError, match=r"learned_threshold must be in \(0, 1\)"):
        from_dict(SmootherConfig, {"stance": {"learned_threshold": 1.5}})
    with pytest.raises(ConfigError, match="time_stamps must be one of"):
        from_dict(SmootherConfig, {"time_stamps": "uniform"})


def test_detected_stance_config_differs_from_the_real_walk_config_in_three_settings_only():
    real = load_config(SmootherConfig, config_path("smoother", "real-single-imu.yaml"))
    detected = load_config(SmootherConfig, config_path("smoother", "real-single-imu-detected.yaml"))
    assert detected.robust == Robust(loss="cauchy", scale=3.0, apply_to="stance")
    assert detected.stance.learned_threshold == 0.75 and real.stance.learned_threshold is None
    assert (detected.solver.max_iterations, real.solver.max_iterations) == (50, 25)
    stance = dataclasses.replace(detected.stance, learned_threshold=None)
    solver = dataclasses.replace(detected.solver, max_iterations=real.solver.max_iterations)
    assert dataclasses.replace(detected, robust=real.robust, stance=stance, solver=solver) == real
