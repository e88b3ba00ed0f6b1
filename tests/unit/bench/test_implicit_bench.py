import pytest

from pdr.bench.implicit_bench import measure
from pdr.config import load_config
from pdr.resources import config_path
from pdr.sim import simulate_preset
from pdr.smooth.config import SmootherConfig


def test_the_gradient_and_the_solve_are_timed_on_the_same_walk():
    walk = simulate_preset("straight", duration=2.0, seed=0, array="single", rate=100.0)
    r = measure(walk, load_config(SmootherConfig, config_path("smoother", "real-single-imu.yaml")))
    assert r["finite"] and r["iterations"] >= 1 and r["samples"] == walk.n_samples
    assert r["solve_s"] > 0 and r["gradient_s"] > 0
    assert r["per_iteration_s"] * r["iterations"] == pytest.approx(r["solve_s"], rel=1e-12)


def test_a_walk_that_cannot_be_read_is_an_error_not_a_traceback(tmp_path, capsys):
    from pdr.bench.implicit_bench import main

    assert main([str(tmp_path / "no-walk")]) == 2
    assert "implicit_bench: error:" in capsys.readouterr().err
