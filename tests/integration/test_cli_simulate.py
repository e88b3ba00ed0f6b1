import numpy as np
import pytest

from pdr.cli.main import main
from pdr.data.io import read_walk
from pdr.sim import config_from_meta, simulate_preset

# Reading warns of the extra columns ref_vx..vz (exact velocity) and of the gaps of --drop.
pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


def test_simulate_rectangle(tmp_path, capsys):
    out = tmp_path / "rect"
    assert (
        main(["simulate", "--preset", "rectangle", "--laps", "1", "--seed", "1", "--out", str(out)])
        == 0
    )
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "biases paper-like" in printed
    walk = read_walk(out)
    expected = simulate_preset("rectangle", laps=1, seed=1)
    np.testing.assert_array_equal(walk.acc, expected.acc)
    np.testing.assert_array_equal(walk.bias_g, expected.bias_g)
    np.testing.assert_array_equal(walk.stance, expected.stance)
    np.testing.assert_array_equal(walk.extra["ref_vx"], expected.extra["ref_vx"])
    cfg, seed = config_from_meta(walk.meta)
    assert seed == 1 and cfg.path.laps == 1 and walk.array.n_sensors == 4


def test_simulate_options_parquet(tmp_path, capsys):
    out = tmp_path / "s"
    assert (
        main(
            [
                "simulate",
                "--preset",
                "straight",
                "--duration",
                "8",
                "--speed",
                "fast",
                "--rate",
                "400",
                "--array",
                "single",
                "--drop",
                "0.05",
                "--jitter",
                "1e-4",
                "--biases",
                "none",
                "--format",
                "parquet",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "imu.parquet").exists() and not (out / "imu.csv").exists()
    walk = read_walk(out)
    assert walk.n_sensors == 1 and np.all(walk.bias_g == 0)
    assert 0.9 < walk.n_samples / (walk.duration * 400) < 0.99
    assert walk.meta["simulator"]["config"]["sensors"]["drop"] == 0.05


@pytest.mark.parametrize(
    "args, message",
    [
        (["--rate", "50"], "rate must be within 100 to 1000 Hz"),
        (["--drop", "1"], "drop must be a probability"),
        (["--laps", "0"], "--laps must be >= 1"),
        (["--array", "nosuch.json"], "no such array file"),
    ],
)
def test_simulate_bad_input(tmp_path, capsys, args, message):
    assert main(["simulate", "--preset", "straight", "--out", str(tmp_path / "x"), *args]) == 2
    assert message in capsys.readouterr().err
