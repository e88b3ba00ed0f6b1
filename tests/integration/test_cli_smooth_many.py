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
    status = main(argv)
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(summary["name"]) == ["w0", "w1"]
    assert set(summary["status"]) <= {"converged", "max_iterations"}
    assert status == (0 if set(summary["status"]) == {"converged"} else 3)
    for name in ("w0", "w1"):
        report = json.loads((out / name / "report.json").read_text())
        assert report["stance"] == "labels" and (out / name / "trajectory.csv").is_file()
    stamps = {n: (out / n / "trajectory.csv").stat().st_mtime_ns for n in ("w0", "w1")}
    capsys.readouterr()
    assert main(argv) == status  # second run: both walks are finished, nothing is redone
    assert {n: (out / n / "trajectory.csv").stat().st_mtime_ns for n in stamps} == stamps


def test_ekf_method_takes_one_walk(tmp_path, capsys):
    walks = tmp_path / "walks"
    write_walk(simulate_preset("straight", duration=2.0, array="single", seed=0), walks / "a")
    assert main(["smooth", str(walks), "--method", "ekf", "--out", str(tmp_path / "o")]) == 2
    assert "--method ekf takes one walk at a time" in capsys.readouterr().err


def _walks(root, n: int = 2):
    for i in range(n):
        write_walk(simulate_preset("straight", duration=2.0, array="single", seed=i),
                   root / f"w{i}")  # fmt: skip
    return root


def test_walks_not_converged_exit_3_and_are_retried_on_request(tmp_path, capsys):
    walks, out = _walks(tmp_path / "walks"), tmp_path / "out"
    argv = ["smooth", str(walks), "--batch-size", "2", "--out", str(out)]
    assert main([*argv, "--max-iter", "1"]) == 3
    err = capsys.readouterr().err
    assert "2 of 2 walk(s) did not converge: w0 (max_iterations), w1 (max_iterations)" in err
    stamp = (out / "w0" / "trajectory.csv").stat().st_mtime_ns
    assert main([*argv, "--max-iter", "1"]) == 3  # resume: finished, not redone
    assert "2 already done: 2 max_iterations" in capsys.readouterr().err
    assert (out / "w0" / "trajectory.csv").stat().st_mtime_ns == stamp
    status = main([*argv, "--max-iter", "50", "--retry-unconverged"])
    summary = pd.read_csv(out / "summary.csv")
    assert (out / "w0" / "trajectory.csv").stat().st_mtime_ns != stamp
    assert set(summary["status"]) == {"converged"} and status == 0


def test_walks_in_error_exit_3_and_nothing_computed_exits_2(tmp_path, capsys):
    walks, out = _walks(tmp_path / "walks"), tmp_path / "out"
    write_walk(simulate_preset("straight", duration=2.0, array="single", seed=5), walks / "bad")
    (walks / "bad" / "imu.csv").write_text("t,acc0_x\n0.0,nope\n")
    argv = ["smooth", str(walks), "--max-iter", "50", "--out", str(out)]
    assert main(argv) == 3
    assert "1 of 3 walk(s) did not converge: bad (error)" in capsys.readouterr().err
    assert list(pd.read_csv(out / "summary.csv")["status"]) == ["error", "converged", "converged"]
    bad = str(walks / "bad")
    assert main(["smooth", bad, bad, "--out", str(tmp_path / "o")]) == 2  # many-walk mode
    assert "no walk could be smoothed: bad (error)" in capsys.readouterr().err
