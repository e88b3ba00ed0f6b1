import json

import numpy as np
import pytest
import torch

from pdr.cli.main import main
from pdr.data import read_walk, write_trajectory, write_walk
from pdr.data.trajectory import Trajectory
from pdr.data.walk import ArrayGeometry, Walk
from pdr.ekf import ekf_trajectory
from pdr.geometry import matrix_to_quat, quat_to_matrix, so3_exp

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


@pytest.fixture
def walk_dir(tmp_path):
    """A small walk on a circle with a full reference pose and true biases."""
    n = 400
    t = np.arange(n) / 100.0
    p = np.stack([np.cos(t), np.sin(t), 0.02 * np.sin(5 * t)], 1)
    r = quat_to_matrix(so3_exp(torch.from_numpy(np.c_[0 * t, 0 * t, t])))
    b = np.full((n, 1, 3), 0.01)
    noise = 1e-3 * np.random.default_rng(0).standard_normal((2, n, 1, 3))  # a live (not dead) IMU
    walk = Walk(
        t=t, gyr=noise[0], acc=np.tile([0.0, 0.0, 9.81], (n, 1, 1)) + noise[1],
        array=ArrayGeometry.single(), stance=np.arange(n) % 50 < 20, ref_p=p,
        ref_q=matrix_to_quat(r).numpy(), bias_g=b, bias_a=b, meta={"name": "circle"},
    )  # fmt: skip
    write_walk(walk, tmp_path / "walk")
    return tmp_path / "walk"


def write_estimate(walk_dir, out, offset=(0.0, 0.0, 0.0), rows=None):
    walk = read_walk(walk_dir)
    m = rows or walk.n_samples
    traj = Trajectory(
        t=walk.t[:m], p_l=walk.ref_p[:m] + offset, q_lb=walk.ref_q[:m], v_l=np.zeros((m, 3)),
        b_g=walk.bias_g[:m], b_a=walk.bias_a[:m] + 0.02, stance=walk.stance[:m],
    )  # fmt: skip
    write_trajectory(out / "trajectory.csv", traj)


def test_evaluate_prints_and_writes_metrics(walk_dir, tmp_path, capsys):
    out = tmp_path / "est"
    write_estimate(walk_dir, out, offset=(1.0, -2.0, 0.5))
    assert main(["evaluate", str(walk_dir), str(out)]) == 0
    text = capsys.readouterr().out
    assert "ate_rmse_m:" in text and f"wrote {out / 'metrics.json'}" in text
    m = json.loads((out / "metrics.json").read_text())
    assert m["align"] == "se2" and m["align_t_m"] == pytest.approx([-1.0, 2.0, -0.5])
    assert m["ate_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["heading_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["bias_g_rmse_rad_s"] == [0.0]
    assert m["bias_a_rmse_m_s2"] == [pytest.approx(0.02)]
    assert main(["evaluate", str(walk_dir), str(out), "--align", "se3"]) == 0
    assert json.loads((out / "metrics.json").read_text())["align"] == "se3"


def test_plot_writes_three_pngs(walk_dir, tmp_path, capsys):
    out = tmp_path / "est"
    write_estimate(walk_dir, out)
    assert main(["plot", str(walk_dir), str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(out / n) for n in ("trajectory.png", "errors.png", "biases.png")]
    assert all((out / n).read_bytes()[:4] == b"\x89PNG" for n in ("trajectory.png", "errors.png"))


def test_bad_input_exits_2(walk_dir, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["evaluate", str(walk_dir), str(empty)]) == 2
    assert "trajectory.csv: file not found" in capsys.readouterr().err
    short = tmp_path / "short"
    write_estimate(walk_dir, short, rows=100)
    assert main(["evaluate", str(walk_dir), str(short)]) == 2
    assert "100 rows, the walk has 400 samples" in capsys.readouterr().err
    assert main(["plot", str(walk_dir), str(short)]) == 2
    capsys.readouterr()
    good = tmp_path / "good"
    write_estimate(walk_dir, good)
    assert main(["evaluate", str(walk_dir), str(good), "--max-time-offset", "-1"]) == 2
    assert "--max-time-offset must be >= 0" in capsys.readouterr().err


def test_se3_needs_reference_heights(shared_data, tmp_path, capsys):
    walk_dir = shared_data / "koroglu_gx5_raw" / "exp31"
    walk = read_walk(walk_dir)
    stance = np.zeros(walk.n_samples, bool)  # footprint samples are the ends of stance phases
    for k in np.flatnonzero(np.isfinite(walk.ref_p[:, 0])):
        stance[max(0, k - 40) : k + 1] = True
    write_trajectory(tmp_path / "trajectory.csv", ekf_trajectory(walk, stance))
    assert main(["evaluate", str(walk_dir), str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ate_rmse_m"] is None and m["ate_rmse_2d_m"] < 1.0
    capsys.readouterr()
    assert main(["evaluate", str(walk_dir), str(tmp_path), "--align", "se3"]) == 2
    assert "3-D reference" in capsys.readouterr().err
