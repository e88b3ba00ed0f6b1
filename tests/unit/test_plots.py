import sys

import numpy as np
import pytest
import torch

from pdr.data.trajectory import Trajectory
from pdr.data.walk import ArrayGeometry, Walk
from pdr.errors import PdrError
from pdr.geometry import matrix_to_quat, quat_to_matrix, so3_exp
from pdr.plots import plot_all, plot_biases, plot_errors

PNG = b"\x89PNG\r\n\x1a\n"


def walk_and_estimate(ref="dense", biases=True):
    n = 300
    t = np.arange(n) / 100.0
    p = np.stack([np.cos(t), np.sin(t), 0.02 * np.sin(5 * t)], 1)
    q = matrix_to_quat(quat_to_matrix(so3_exp(torch.from_numpy(np.c_[0 * t, 0 * t, t])))).numpy()
    ref_p = p.copy()
    if ref == "sparse":
        ref_p[np.arange(n) % 30 != 0] = np.nan
        ref_p[:, 2] = np.nan
    b = np.full((n, 2, 3), 0.01) if biases else None
    walk = Walk(
        t=t, gyr=np.zeros((n, 2, 3)), acc=np.zeros((n, 2, 3)),
        array=ArrayGeometry("two", np.zeros((2, 3)), np.stack([np.eye(3)] * 2)),
        stance=np.arange(n) % 50 < 20, ref_p=None if ref is None else ref_p,
        ref_q=q if ref == "dense" else None, bias_g=b, bias_a=b, meta={"name": "plot-test"},
    )  # fmt: skip
    std = {f"std_b{s}{i}_{a}": np.full(n, 0.002) for s in "ga" for i in range(2) for a in "xyz"}
    traj = Trajectory(
        t=t, p_l=p + 0.01, q_lb=q, v_l=np.zeros_like(p), b_g=None if b is None else b + 0.001,
        b_a=None if b is None else b - 0.001, stance=walk.stance, std=std if biases else {},
    )  # fmt: skip
    return walk, traj


@pytest.mark.parametrize("ref", ["dense", "sparse", None])
def test_plot_all_writes_the_pngs_that_apply(tmp_path, ref):
    walk, traj = walk_and_estimate(ref)
    paths = plot_all(walk, traj, tmp_path)
    expected = ["trajectory.png"] + (["errors.png"] if ref else []) + ["biases.png"]
    assert [p.name for p in paths] == expected
    for p in paths:
        assert p.read_bytes()[:8] == PNG
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(expected)  # no temporary files


def test_figures_that_do_not_apply_say_why(tmp_path):
    walk, traj = walk_and_estimate(None, biases=False)
    with pytest.raises(PdrError, match="no reference positions"):
        plot_errors(walk, traj, tmp_path / "errors.png")
    with pytest.raises(PdrError, match="no bias estimates"):
        plot_biases(walk, traj, tmp_path / "biases.png")
    assert [p.name for p in plot_all(walk, traj, tmp_path)] == ["trajectory.png"]


def test_missing_matplotlib_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    walk, traj = walk_and_estimate()
    with pytest.raises(PdrError, match=r"pdr\[plot\]"):
        plot_all(walk, traj, tmp_path)
