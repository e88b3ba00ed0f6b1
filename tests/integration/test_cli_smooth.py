import json

import numpy as np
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
