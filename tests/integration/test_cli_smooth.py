import dataclasses
import errno
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.csv
import pytest

from pdr.cli.main import main
from pdr.data import read_trajectory, write_stance
from pdr.data.io import write_walk
from pdr.sim import simulate_preset

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


@pytest.fixture(scope="module")
def walk_dir(tmp_path_factory):
    walk = simulate_preset("straight", duration=5.0, seed=2)
    path = tmp_path_factory.mktemp("walk") / "w"
    write_walk(walk, path)
    return walk, path


def test_smooth_end_to_end(walk_dir, tmp_path, capsys):
    walk, path = walk_dir
    out = tmp_path / "out"
    assert main(["smooth", str(path), "--max-iter", "15", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "iter   1" in err and "cost" in err and "damping" in err
    traj = read_trajectory(out / "trajectory.csv")
    assert len(traj.t) == walk.n_samples and traj.b_g.shape == (walk.n_samples, 4, 3)
    for col in ("std_px", "std_yaw", "std_bg3_z", "std_ba0_x"):
        assert np.isfinite(traj.std[col]).all() and (traj.std[col] > 0).all()
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "converged" and report["stance"] == "labels"
    assert report["iterations"] >= 1 and len(report["cost_history"]) >= 2
    assert set(report["timings_s"]) >= {"residuals_jacobians", "assembly", "linear_solve"}
    assert "ba0_x" in report["determined"]["ratio"] and report["robust"] == {}
    # a few metres walked: the smoother lands within centimetres of the exact reference
    end_err = np.linalg.norm(traj.p_l[-1, :2] - traj.p_l[0, :2]) - np.linalg.norm(
        walk.ref_p[-1, :2] - walk.ref_p[0, :2]
    )
    assert abs(end_err) < 0.05


def test_smooth_stance_file_and_ekf(walk_dir, tmp_path):
    walk, path = walk_dir
    stance_csv = tmp_path / "stance.csv"
    write_stance(stance_csv, walk.t, walk.stance)
    out = tmp_path / "ekf"
    assert (
        main(
            ["smooth", str(path), "--stance", str(stance_csv), "--method", "ekf", "--out", str(out)]
        )
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    assert report["method"] == "ekf" and report["stance"].startswith("file")
    assert len(read_trajectory(out / "trajectory.csv").t) == walk.n_samples


def test_smooth_reports_the_stance_samples_a_robust_loss_overrules(walk_dir, tmp_path, capsys):
    walk, path = walk_dir
    stance = walk.stance.copy()
    lift = np.flatnonzero(np.diff(stance.astype(int)) == -1)[0] + 1  # first swing sample
    mid = lift + np.flatnonzero(stance[lift:])[0] // 2  # the middle of the first swing
    stance[mid - 5 : mid + 5] = True  # ten mid-swing samples called stance
    stance_csv = tmp_path / "stance.csv"
    write_stance(stance_csv, walk.t, stance)
    config = tmp_path / "robust.yaml"
    config.write_text("robust: {loss: cauchy, scale: 3.0, apply_to: stance}\n")
    out = tmp_path / "out"
    args = ["smooth", str(path), "--stance", str(stance_csv), "--config", str(config)]
    assert main([*args, "--max-iter", "30", "--out", str(out)]) == 0
    robust = json.loads((out / "report.json").read_text())["robust"]
    assert robust["zero_velocity"]["rows"] == int(stance.sum())
    assert robust["zero_velocity"]["overruled"] == 10, robust
    assert "overruled" in capsys.readouterr().err


def test_smooth_refuses_a_walk_without_stance(walk_dir, tmp_path, capsys):
    walk, path = walk_dir
    stance_csv = tmp_path / "none.csv"
    write_stance(stance_csv, walk.t, np.zeros(walk.n_samples, bool))
    out = tmp_path / "x"
    assert main(["smooth", str(path), "--stance", str(stance_csv), "--out", str(out)]) == 2
    assert "no stance phase at all" in capsys.readouterr().err
    assert not (out / "trajectory.csv").exists()


def test_smooth_soft_needs_probabilities(walk_dir, tmp_path, capsys):
    _, path = walk_dir
    assert main(["smooth", str(path), "--soft", "--out", str(tmp_path / "s")]) == 2
    assert "soft stance needs probabilities" in capsys.readouterr().err


def test_help_points_to_the_exit_status_table(capsys):
    for argv in (["--help"], ["smooth", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
        out = " ".join(capsys.readouterr().out.split())
        assert "3 results written but a walk did not converge" in out and "docs/cli.md" in out


def test_a_walk_that_does_not_converge_exits_3(walk_dir, tmp_path, capsys):
    walk, path = walk_dir
    out = tmp_path / "out"
    assert main(["smooth", str(path), "--max-iter", "1", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert f"1 of 1 walk(s) did not converge: {walk.name} (max_iterations" in err
    assert json.loads((out / "report.json").read_text())["status"] == "max_iterations"
    assert len(read_trajectory(out / "trajectory.csv").t) == walk.n_samples  # results written


def test_smooth_refuses_to_overwrite_its_input(walk_dir, tmp_path, capsys):
    walk, path = walk_dir
    out = tmp_path / "out"
    write_stance(out / "trajectory.csv", walk.t, walk.stance)
    before = (out / "trajectory.csv").read_bytes()
    argv = ["smooth", str(path), "--stance", str(out / "trajectory.csv"), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "trajectory.csv is an input of this command" in err and "iter" not in err
    assert (out / "trajectory.csv").read_bytes() == before


def test_an_unwritable_out_is_refused_before_computing(walk_dir, tmp_path, capsys):
    _, path = walk_dir
    (tmp_path / "file").write_text("")
    for out in (tmp_path / "file", tmp_path / "file" / "out"):
        assert main(["smooth", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "is a file, not a folder" in err and "iter" not in err


def test_a_full_disk_is_exit_2_and_keeps_the_old_outputs(walk_dir, tmp_path, capsys, monkeypatch):
    _, path = walk_dir
    out = tmp_path / "out"
    argv = ["smooth", str(path), "--method", "ekf", "--out", str(out)]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    monkeypatch.setattr(pyarrow.csv, "write_csv", full)  # trajectory.csv's writer
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"pdr: error: cannot write {out / 'trajectory.csv'}: No space left on device" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_outputs_interrupted_between_renames_are_not_evaluated(walk_dir, tmp_path, capsys,
                                                               monkeypatch):  # fmt: skip
    _, path = walk_dir
    out = tmp_path / "out"
    assert main(["smooth", str(path), "--method", "ekf", "--out", str(out)]) == 0
    assert main(["evaluate", str(path), str(out)]) == 0
    stance = tmp_path / "stance.csv"
    write_stance(stance, walk_dir[0].t, np.roll(walk_dir[0].stance, 3))  # another estimate
    real = os.replace

    def replace(src, dst):  # trajectory.csv is renamed into place, then the run dies
        if Path(dst).name != "trajectory.csv":
            raise OSError(errno.EIO, "killed")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    argv = ["smooth", str(path), "--method", "ekf", "--stance", str(stance), "--out", str(out)]
    assert main(argv) == 2
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["evaluate", str(path), str(out)]) == 2
    assert "trajectory.csv differs from manifest.json" in capsys.readouterr().err


def test_dead_sensor_is_dropped_and_reported(walk_dir, tmp_path, capsys):
    walk, _ = walk_dir
    dead = walk.gyr.copy(), walk.acc.copy()
    dead[0][:, 1] = 0.0  # sensor 1 reads zeros throughout: dead while the others move
    dead[1][:, 1] = 0.0
    path = tmp_path / "dead"
    write_walk(dataclasses.replace(walk, gyr=dead[0], acc=dead[1]), path)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        code = main(["smooth", str(path), "--max-iter", "15", "--out", str(out)])
    assert code in (0, 3)
    assert "sensor 1 is dead and dropped" in capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["dropped_sensors"] == [1]
    assert not any(k.startswith(("bg1", "ba1")) for k in report["determined"]["ratio"])
    traj = read_trajectory(out / "trajectory.csv")
    assert np.isnan(traj.b_g[:, 1]).all() and np.isnan(traj.b_a[:, 1]).all()
    assert np.isfinite(traj.b_g[:, [0, 2, 3]]).all() and np.isfinite(traj.p_l).all()


@pytest.mark.parametrize("method", ["smoother", "ekf"])
def test_config_learned_soft_weights_a_learned_detector_but_keeps_labels_a_mask(
    walk_dir, tmp_path, method
):
    _, path = walk_dir
    cfg = tmp_path / "soft.yaml"
    cfg.write_text("stance:\n  learned_soft: true\nsolver:\n  max_iterations: 3\n")
    runs = {}
    for stance in ("learned", "labels"):
        out = tmp_path / f"{method}-{stance}"
        args = ["smooth", str(path), "--stance", stance, "--config", str(cfg), "--method", method]
        assert main([*args, "--out", str(out)]) in (0, 3)
        runs[stance] = out
    if method == "smoother":
        assert json.loads((runs["learned"] / "report.json").read_text())["soft"] is True
        assert json.loads((runs["labels"] / "report.json").read_text())["soft"] is False
    soft = tmp_path / f"{method}-flag"
    assert main(["smooth", str(path), "--stance", "learned", "--soft", "--max-iter", "3",
                 "--method", method, "--out", str(soft)]) in (0, 3)  # fmt: skip
    a = read_trajectory(runs["learned"] / "trajectory.csv").p_l
    b = read_trajectory(soft / "trajectory.csv").p_l
    np.testing.assert_allclose(a, b, atol=1e-9)  # the config key is the --soft flag
