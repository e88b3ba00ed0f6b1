"""``pdr smooth`` on a folder of walks: batched, one sub-folder per walk, summary, resume."""

import json

import pandas as pd
import pytest

from pdr.cli.main import main
from pdr.data.io import write_walk
from pdr.sim import simulate_preset

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


def test_folder_of_walks_is_smoothed_once_and_resumed(tmp_path, capsys):
    walks = tmp_path / "walks"
    for i in range(2):
        write_walk(simulate_preset("straight", duration=3.0, array="single", seed=i),
                   walks / f"w{i}")  # fmt: skip
    out = tmp_path / "out"
    argv = ["smooth", str(walks), "--max-iter", "3", "--batch-size", "2", "--out", str(out)]
    assert main(argv) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(summary["name"]) == ["w0", "w1"]
    assert set(summary["status"]) <= {"converged", "max_iterations"}
    for name in ("w0", "w1"):
        report = json.loads((out / name / "report.json").read_text())
        assert report["stance"] == "labels" and (out / name / "trajectory.csv").is_file()
    stamps = {n: (out / n / "trajectory.csv").stat().st_mtime_ns for n in ("w0", "w1")}
    capsys.readouterr()
    assert main(argv) == 0  # second run: both walks are finished, nothing is redone
    assert {n: (out / n / "trajectory.csv").stat().st_mtime_ns for n in stamps} == stamps


def test_ekf_method_takes_one_walk(tmp_path, capsys):
    walks = tmp_path / "walks"
    write_walk(simulate_preset("straight", duration=2.0, array="single", seed=0), walks / "a")
    assert main(["smooth", str(walks), "--method", "ekf", "--out", str(tmp_path / "o")]) == 2
    assert "--method ekf takes one walk at a time" in capsys.readouterr().err
