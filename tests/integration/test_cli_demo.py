"""``pdr demo`` runs every stage and writes what it says it wrote."""

import json

import pytest

from pdr.cli.main import main

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


def test_demo_runs_every_stage(tmp_path, capsys):
    out = tmp_path / "demo"
    status = main(["demo", "--out", str(out), "--laps", "1", "--max-iter", "2"])
    printed = capsys.readouterr().out
    converged = json.loads((out / "smoother" / "report.json").read_text())["status"] == "converged"
    assert status == (0 if converged else 3)  # two iterations: results, maybe not converged
    assert converged or "the smoother did not converge (exit status 3)" in printed
    for stage in ("simulate", "detect", "smooth", "evaluate", "plot"):
        assert f"$ pdr {stage}" in printed
    assert f"pdr demo wrote {out.resolve()}" in printed
    for f in ("walk/imu.csv", "walk/array.json", "walk/meta.json", "stance.csv",
              "smoother/trajectory.csv", "smoother/report.json", "smoother/trajectory.png",
              "smoother/errors.png", "smoother/biases.png", "ekf/trajectory.csv"):  # fmt: skip
        assert (out / f).is_file(), f
    metrics = json.loads((out / "smoother" / "metrics.json").read_text())
    assert len(metrics["bias_g_rmse_rad_s"]) == 4  # the MIMU22BT array's four sensors
    assert metrics["ate_rmse_m"] < 0.05  # one 9-m lap, two LM iterations from the EKF start


def test_demo_refuses_zero_laps(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--laps", "0"]) == 2
    assert "--laps must be >= 1" in capsys.readouterr().err


def test_demo_without_matplotlib_skips_the_figures_with_one_warning(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib: ImportError
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--laps", "1", "--max-iter", "1"]) in (0, 3)
    captured = capsys.readouterr()
    assert captured.err.count("matplotlib is not installed") == 1
    assert "$ pdr plot" not in captured.out and "*.png" not in captured.out
    assert (out / "smoother" / "metrics.json").is_file()
    assert not (out / "smoother" / "trajectory.png").exists()
