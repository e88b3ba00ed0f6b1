import dataclasses
import re
from dataclasses import dataclass, field

import pytest

from pdr.cli.main import main
from pdr.config import from_dict, load_config
from pdr.data.io import write_walk
from pdr.errors import ConfigError
from pdr.resources import config_path
from pdr.sim import simulate_preset
from pdr.sim.simulate import SimConfig
from pdr.smooth.config import Robust, SmootherConfig


def test_default_yaml_is_the_dataclass_default():
    assert load_config(SmootherConfig, config_path("smoother", "default.yaml")) == SmootherConfig()


def test_unknown_key_and_bad_values_are_errors():
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(SmootherConfig, {"stance": {"sigma_speed": 1.0}})
    with pytest.raises(ConfigError, match="stance.height: expected one of 'zero', 'equal', 'off'"):
        from_dict(SmootherConfig, {"stance": {"height": "flat"}})
    with pytest.raises(ConfigError, match="must be > 0"):
        from_dict(SmootherConfig, {"sensors": {"sigma_gyr": 0.0}})
    with pytest.raises(ConfigError, match="solver.linear_solver: expected one of 'auto', 'cr'"):
        from_dict(SmootherConfig, {"solver": {"linear_solver": "dense"}})
    with pytest.raises(ConfigError, match="robust.apply_to: expected one of 'sensors'"):
        from_dict(SmootherConfig, {"robust": {"apply_to": "zupt"}})
    with pytest.raises(ConfigError, match=r"learned_threshold must be in \(0, 1\)"):
        from_dict(SmootherConfig, {"stance": {"learned_threshold": 1.5}})
    with pytest.raises(ConfigError, match="time_stamps: expected one of 'actual', 'regular'"):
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


# Each YAML text and what its error must say after "<file>: ". Before the strict types the first
# two were coerced (true, 1.0); the next three, 30.0 and true passed into the smoother, which
# raised a traceback later; inf was taken; the Literal fields' errors named no section.
WRONG_TYPES = [
    ('stance: {angular_rate: "no"}', "stance.angular_rate: expected true or false, got 'no' (str)"),
    ("sensors: {sigma_gyr: true}", "sensors.sigma_gyr: expected a finite number, got True (bool)"),
    ('sensors: {sigma_gyr: "0.01"}', "sensors.sigma_gyr: expected a finite number, got '0.01'"),
    ("solver: {max_iterations: 2.5}", "solver.max_iterations: expected an integer, got 2.5 ("),
    ("solver: {num_threads: 1.5}", "solver.num_threads: expected an integer, got 1.5 (float)"),
    ("solver: {max_iterations: 30.0}", "solver.max_iterations: expected an integer, got 30.0"),
    ("solver: {chunk_nodes: true}", "solver.chunk_nodes: expected an integer, got True (bool)"),
    ("sensors: {sigma_acc: .inf}", "sensors.sigma_acc: expected a finite number, got inf"),
    ("dynamics: {density_p: .nan}", "dynamics.density_p: expected a finite number, got nan"),
    ("gravity: [9.81]", "gravity: expected a finite number, got [9.81] (list)"),
    ("stance: {height: 0}", "stance.height: expected one of 'zero', 'equal', 'off', got 0 (int)"),
    ("stance: {learned_threshold: yes}", "stance.learned_threshold: expected a finite number or "
     "null, got 'yes' (str)"),
    ("robust: {loss: null}", "robust.loss: expected one of 'none', 'huber', 'cauchy', got None"),
    ("solver: 30", "solver: expected a mapping, got 30 (int)"),
    # ranges: the dataclasses' own checks, under the section's key
    ("sensors: {sigma_gyr: -0.01}", "sensors: sigma_gyr must be > 0, got -0.01"),
    ("prior: {sigma_yaw: 0}", "prior: sigma_yaw must be > 0, got 0.0"),
    ("solver: {max_iterations: -1}", "solver: max_iterations must be >= 0, got -1"),
    ("solver: {chunk_nodes: 0}", "solver: chunk_nodes must be >= 1, got 0"),
    ("solver: {num_threads: -2}", "solver: num_threads must be >= 0, got -2"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "message"), WRONG_TYPES)
def test_a_value_of_the_wrong_type_or_range_is_refused_naming_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as e:
        load_config(SmootherConfig, path)
    assert str(e.value).startswith(f"{path}: {message}")
    key = re.search(r"(\w+): -", text)  # a negative value: its key is named
    assert key is None or key[1] in str(e.value)


def test_yaml_1_2_scalars_ints_widen_to_float_and_null_fills_an_optional(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text(
        "gravity: 10\nstance: {height: off, angular_rate: false, learned_threshold: null}\n"
        "solver: {gtol: 1e-7, max_iterations: 12}\n"
    )
    cfg = load_config(SmootherConfig, path)
    assert cfg.gravity == 10.0 and type(cfg.gravity) is float
    assert cfg.stance.height == "off" and cfg.stance.angular_rate is False  # "off": not false
    assert cfg.solver.gtol == 1e-7 and cfg.solver.max_iterations == 12
    assert cfg.stance.learned_threshold is None
    path.write_text("stance: {learned_threshold: 0.6}\n")
    assert load_config(SmootherConfig, path).stance.learned_threshold == 0.6


def test_a_yaml_tag_that_builds_an_object_is_refused(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("gravity: !!python/object/apply:os.system ['touch pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(SmootherConfig, path)
    assert not (tmp_path / "pwned").exists()


@dataclass(frozen=True)
class _Inner:
    pair: tuple[float, int] = (0.0, 0)


@dataclass(frozen=True)
class _Outer:
    values: tuple[float, ...] = ()
    inner: _Inner = field(default_factory=_Inner)
    name: str = "a"


def test_tuples_nested_dataclasses_and_strings_are_checked_element_by_element():
    cfg = from_dict(_Outer, {"values": [1, 2.5], "inner": {"pair": [3, 4]}, "name": "b"})
    assert cfg == _Outer(values=(1.0, 2.5), inner=_Inner(pair=(3.0, 4)), name="b")
    with pytest.raises(ConfigError, match=re.escape("c.yaml: values[1]: expected a finite")):
        from_dict(_Outer, {"values": [1.0, "2"]}, "c.yaml")
    with pytest.raises(ConfigError, match=re.escape("inner.pair[1]: expected an integer, got 4.5")):
        from_dict(_Outer, {"inner": {"pair": [3.0, 4.5]}})
    with pytest.raises(ConfigError, match=re.escape("inner.pair: expected a list of 2, got 3")):
        from_dict(_Outer, {"inner": {"pair": [1, 2, 3]}})
    with pytest.raises(ConfigError, match="values: expected a list, got 1.0"):
        from_dict(_Outer, {"values": 1.0})
    with pytest.raises(ConfigError, match="name: expected a string, got 1 "):
        from_dict(_Outer, {"name": 1})


def test_simulator_config_types_are_checked_too():
    with pytest.raises(ConfigError, match=re.escape("path.laps: expected an integer, got 2.5")):
        from_dict(SimConfig, {"path": {"laps": 2.5}})
    with pytest.raises(ConfigError, match="sensors.gyr_range: expected a finite number or null"):
        from_dict(SimConfig, {"sensors": {"gyr_range": "2000 dps"}})
    assert from_dict(SimConfig, {"sensors": {"gyr_range": None}}).sensors.gyr_range is None


def test_pdr_smooth_with_a_config_of_the_wrong_type_exits_2_naming_the_key(tmp_path, capsys):
    walk = tmp_path / "walk"
    write_walk(simulate_preset("straight", duration=2.0, seed=0), walk)
    bad = tmp_path / "bad.yaml"
    bad.write_text("solver:\n  max_iterations: 2.5\n")
    out = tmp_path / "out"
    argv = ["smooth", str(walk), "--stance", "labels", "--config", str(bad), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"pdr: error: {bad}: solver.max_iterations: expected an integer, got 2.5" in err
    assert not out.exists()


def test_overrides_replace_defaults_as_yaml_scalars_and_refuse_bad_items():
    from pdr.config import from_overrides
    from pdr.ekf import EkfConfig

    cfg = from_overrides(EkfConfig, ["gyr_noise=1e-3", "zaru=true", "zupt_std=1"], "--ekf")
    assert cfg == dataclasses.replace(EkfConfig(), gyr_noise=1e-3, zaru=True, zupt_std=1.0)
    assert from_overrides(EkfConfig, [], "--ekf") == EkfConfig()
    for item, message in (("bogus=1", "--ekf: unknown key"), ("gyr_noise", "not NAME=VALUE"),
                          ("=1", "not NAME=VALUE"), ("zaru=yes", "zaru"),
                          ("gyr_noise=x", "gyr_noise"), ("gyr_noise=[", "not a YAML value"),
                          ("gyr_noise=-1", "gyr_noise")):  # fmt: skip
        with pytest.raises(ConfigError, match=message):
            from_overrides(EkfConfig, [item], "--ekf")
