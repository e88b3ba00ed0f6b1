"""``pdr run WALK --out DIR``: detect → smooth → plot (→ evaluate) on one walk, in one command."""

import dataclasses
import json
import sys
import warnings

import pytest

from pdr.cli.main import main
from pdr.config import load_config
from pdr.data import WalkFormatWarning, write_walk
from pdr.resources import config_path
from pdr.sim import SensorConfig, simulate_preset
from pdr.smooth.config import SmootherConfig

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")

try:
    import matplotlib  # noqa: F401

    HAVE_MATPLOTLIB = True
except ImportError:
    HAVE_MATPLOTLIB = False


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """A 3 s single-IMU walk with its reference, and a jittery one without."""
    root = tmp_path_factory.mktemp("run")
    walk = simulate_preset("straight", array="single", seed=3, duration=3.0)
    write_walk(walk, root / "ref")
    jittery = simulate_preset("straight", array="single", seed=3, duration=3.0,
                              sensors=SensorConfig(jitter=1e-3))  # fmt: skip
    write_walk(dataclasses.replace(jittery, ref_p=None, ref_q=None), root / "noref")
    return root


def test_run_with_reference_writes_every_output(walks, tmp_path, capsys):
    out = tmp_path / "r"
    status = main(["run", str(walks / "ref"), "--out", str(out), "--max-iter", "3"])
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert status == (0 if report["status"] == "converged" else 3)
    for stage in ("detect", "smooth", "evaluate", "plot"):
        assert f"$ pdr {stage} {walks / 'ref'}" in printed
    for f in ("stance.csv", "trajectory.csv", "report.json", "manifest.json", "metrics.json"):
        assert (out / f).is_file(), f
    if HAVE_MATPLOTLIB:
        assert (out / "trajectory.png").is_file() and (out / "errors.png").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    assert f"position RMSE (ATE, 3-D): {metrics['ate_rmse_m'] * 100:.3g} cm" in printed
    assert "distance:" in printed and "along the reference" in printed
    assert report["stance"].startswith(f"file {out / 'stance.csv'}")
    assert f"pdr run wrote {out.resolve()}: stance.csv, trajectory.csv" in printed


def test_run_without_reference_writes_no_metrics_and_warns_once(walks, tmp_path, capsys):
    out = tmp_path / "r"
    with warnings.catch_warnings():
        warnings.simplefilter("always", WalkFormatWarning)
        status = main(["run", str(walks / "noref"), "--out", str(out), "--max-iter", "3",
                       "--stance", "labels", "--no-plot"])  # fmt: skip
    printed, err = capsys.readouterr()
    assert err.count("irregular sampling") == 1  # each stage reads the walk, one warning
    assert status in (0, 3)
    assert (out / "trajectory.csv").is_file() and (out / "report.json").is_file()
    assert not (out / "metrics.json").exists() and not (out / "stance.csv").exists()
    assert not (out / "trajectory.png").exists()
    assert "$ pdr detect" not in printed and "$ pdr evaluate" not in printed
    assert "along the estimate" in printed and "RMSE" not in printed


def test_run_without_matplotlib_skips_figures_and_takes_the_config(walks, tmp_path, capsys,
                                                            monkeypatch):  # fmt: skip
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib: ImportError
    out = tmp_path / "r"
    config = config_path("smoother", "real-single-imu-detected.yaml")
    threshold = load_config(SmootherConfig, config).stance.learned_threshold
    argv = [
        "run",
        str(walks / "ref"),
        "--out",
        str(out),
        "--max-iter",
        "1",
        "--config",
        str(config),
    ]
    assert main(argv) in (0, 3)
    captured = capsys.readouterr()
    assert captured.err.count("matplotlib is not installed") == 1
    assert "$ pdr plot" not in captured.out
    assert (out / "metrics.json").is_file() and not (out / "trajectory.png").exists()
    # the config's learned threshold reaches the detector (pdr smooth --stance learned's)
    assert f"--detector learned --threshold {threshold!r} --out" in captured.out
    assert f"--config {config} --out {out} --max-iter 1" in captured.out


def test_run_refuses_the_walk_folder_as_output(walks, capsys):
    before = sorted(p.name for p in (walks / "ref").iterdir())
    assert main(["run", str(walks / "ref"), "--out", str(walks / "ref" / ".")]) == 2
    assert "is the walk's own folder" in capsys.readouterr().err
    assert sorted(p.name for p in (walks / "ref").iterdir()) == before


def test_run_refuses_a_detector_name_as_stance(walks, tmp_path, capsys):
    assert main(["run", str(walks / "ref"), "--out", str(tmp_path / "r"), "--stance", "shoe"]) == 2
    assert "use --detector" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
