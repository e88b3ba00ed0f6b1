"""Fine-tuning the stance network on the trajectory (training/trajectory.py)."""

import csv
import json
import math
import warnings

import numpy as np
import pytest
import torch

pytest.importorskip("lightning")
from test_training import tiny_fit_args  # noqa: E402

from pdr.data.io import write_walk  # noqa: E402
from pdr.detect.onnx_detector import OnnxStanceDetector  # noqa: E402
from pdr.sim import simulate_preset  # noqa: E402
from training import trajectory  # noqa: E402
from training.__main__ import main as training_main  # noqa: E402
from training.trajectory import se2_rmse  # noqa: E402


def test_se2_rmse_is_zero_for_a_rotated_and_shifted_copy_and_the_rmse_otherwise():
    rng = np.random.default_rng(0)
    ref = torch.from_numpy(rng.standard_normal((2, 50, 3)))
    a = 0.7
    rot = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]],
                       dtype=torch.float64)  # fmt: skip
    est = ref @ rot.T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    assert se2_rmse(est, ref).max() < 1e-12
    noisy = ref.clone()
    noisy[..., 2] += torch.from_numpy(np.where(np.arange(50) % 2, 0.1, -0.1))
    np.testing.assert_allclose(se2_rmse(noisy, ref).numpy(), 0.1, rtol=1e-12)


@pytest.fixture(scope="module")
def sim_data_dir(tmp_path_factory):
    """Four simulated single-IMU walks with reference positions and exact stance labels."""
    root = tmp_path_factory.mktemp("sim_walks")
    for seed in range(4):
        w = simulate_preset("random", duration=6.0, seed=seed, rate=200.0, array="single")
        write_walk(w, root / f"walk{seed}")
    return root


@pytest.fixture(scope="module")
def label_checkpoint(sim_data_dir, tmp_path_factory):
    """A tiny label-trained checkpoint of the simulated walks (walk0 is its validation walk)."""
    run = tmp_path_factory.mktemp("run")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "LightningCLI's args parameter")
        assert training_main(tiny_fit_args(sim_data_dir, run)) == 0
    return run / "final.ckpt"


def test_trajectory_fine_tuning_steps_logs_and_exports(sim_data_dir, label_checkpoint, tmp_path):
    out = tmp_path / "traj"
    args = ["trajectory", "--init", str(label_checkpoint), "--out", str(out), "--steps", "2",
            "--batch", "3", "--crop-s", "1.0", "--eval-every", "1", "--inner-val", "walk2",
            "--data-dir", str(sim_data_dir)]  # fmt: skip
    assert training_main(args) == 0
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2]
    assert all(math.isfinite(float(r["loss"])) and r["skipped"] == "0" for r in rows)
    evals = list(csv.DictReader((out / "eval.csv").open()))
    assert [int(r["step"]) for r in evals] == [0, 1, 2]
    assert all(0 < float(r["soft_median_m"]) < 10 for r in evals)
    onnx = tmp_path / "m.onnx"
    assert training_main(["export", "--ckpt", str(out / "best.ckpt"), "--out", str(onnx)]) == 0
    card = json.loads(onnx.with_suffix(".json").read_text())
    assert card["trajectory_training"]["steps"] == 2
    OnnxStanceDetector(onnx)


def test_whole_walk_fine_tuning_through_the_smoother_takes_finite_steps(
    sim_data_dir, label_checkpoint, tmp_path
):
    out = tmp_path / "smooth"
    args = ["--init", str(label_checkpoint), "--out", str(out), "--estimator", "smoother",
            "--steps", "1", "--walks-per-step", "2", "--eval-every", "1", "--inner-val", "walk2",
            "--data-dir", str(sim_data_dir), "--lr", "1e-2"]  # fmt: skip
    assert trajectory.main(args) == 0
    (row,) = csv.DictReader((out / "log.csv").open())
    assert row["skipped"] == "0" and float(row["grad_norm"]) > 0
    assert int(row["lm_iterations"]) >= 2 and 0 <= int(row["unconverged"]) <= 2
    assert 0 < float(row["median_crop_rmse_m"]) < 10  # whole-walk RMSE after the SE(2) fit
    evals = list(csv.DictReader((out / "eval.csv").open()))
    assert [int(r["step"]) for r in evals] == [0, 1]
    assert all(0 < float(r["soft_median_m"]) < 10 for r in evals)


def test_a_non_finite_loss_skips_the_step(
    sim_data_dir, label_checkpoint, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(
        trajectory, "soft_ekf", lambda *a, **k: a[3][..., None].expand(-1, -1, 3) * math.nan
    )
    out = tmp_path / "traj"
    args = [
        "--init",
        str(label_checkpoint),
        "--out",
        str(out),
        "--steps",
        "1",
        "--batch",
        "2",
        "--crop-s",
        "1.0",
        "--inner-val",
        "walk2",
        "--data-dir",
        str(sim_data_dir),
    ]
    before = torch.load(label_checkpoint, weights_only=True)["state_dict"]
    assert trajectory.main(args) == 0
    (row,) = csv.DictReader((out / "log.csv").open())
    assert row["skipped"] == "1"
    assert "non-finite" in capsys.readouterr().out
    after = torch.load(out / "best.ckpt", weights_only=True)["state_dict"]
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_walks_without_a_reference_are_refused_by_name(label_checkpoint, toy_data_dir, tmp_path,
                                                       capsys):  # fmt: skip
    args = ["--init", str(label_checkpoint), "--out", str(tmp_path / "t"), "--data-dir",
            str(toy_data_dir), "--inner-val", "walk2"]  # fmt: skip
    assert trajectory.main(args) == 2
    err = capsys.readouterr().err
    assert "walk1: the trajectory training needs reference positions (ref_p)" in err


def test_the_warm_start_is_never_written_over(label_checkpoint, sim_data_dir, tmp_path, capsys):
    init = tmp_path / "best.ckpt"  # a fine-tuned checkpoint fine-tuned again, into its own folder
    init.write_bytes(label_checkpoint.read_bytes())
    args = ["--init", str(init), "--out", str(tmp_path / "sub" / ".."), "--data-dir",
            str(sim_data_dir), "--inner-val", "walk2"]  # fmt: skip
    assert trajectory.main(args) == 2
    assert "best.ckpt" in capsys.readouterr().err
    assert init.read_bytes() == label_checkpoint.read_bytes()
    assert not (tmp_path / "log.csv").exists()
