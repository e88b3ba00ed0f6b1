import csv
import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("lightning")
import lightning as L  # noqa: E402
from lightning.fabric.utilities.distributed import DistributedSamplerWrapper  # noqa: E402

import training.__main__ as training_cli  # noqa: E402
from pdr.detect.onnx_detector import OnnxStanceDetector, sha256_file  # noqa: E402
from pdr.resources import config_path  # noqa: E402
from training.__main__ import main as training_main  # noqa: E402
from training.data import (  # noqa: E402
    Augment,
    CropDataset,
    SeedSampler,
    StanceDataModule,
    band_limit,
    label_weights,
    split_walk_dirs,
)
from training.export import THRESHOLDS, load_checkpoint  # noqa: E402
from training.metrics import mean_scores  # noqa: E402
from training.model import StanceDetectorModule, StanceTCN  # noqa: E402

CONFIG = config_path("detector", "tcn.yaml")
TINY_DATA = dict(val_positions=(0,), crop_s=1.0, warmup_s=0.5, samples_per_epoch=4, batch_size=2)


def test_label_weights_ignore_a_margin_around_transitions():
    stance = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 0, 0, 0], dtype=bool)
    w = label_weights(stance, margin=2, walk_weight=0.5)
    np.testing.assert_array_equal(w, [0.5, 0.5, 0, 0, 0, 0, 0.5, 0, 0, 0, 0, 0.5])


def test_seed_sampler_is_reproducible_and_new_every_epoch():
    a, b = SeedSampler(8, seed=3), SeedSampler(8, seed=3)
    assert list(a) == list(b) and len(a) == 8
    first = list(a)
    a.set_epoch(1)
    assert list(a) != first


def test_receptive_field_is_what_the_network_sees():
    net = StanceTCN(hidden=4, dilations=(1, 2, 4))
    assert net.receptive_field == 15
    with torch.no_grad():  # positive weights and inputs: every ReLU passes, no zero gradients
        for p in net.parameters():
            p.fill_(0.1)
    x = torch.ones(1, 40, 8, requires_grad=True)
    net(x)[0, 30].backward()
    seen = torch.nonzero(x.grad.abs().sum(-1)[0]).flatten()
    assert seen.min() == 30 - 14 and seen.max() == 30  # causal, 15 samples


def test_crops_are_deterministic_with_unweighted_warmup(toy_data_dir):
    dm = StanceDataModule(data_dir=str(toy_data_dir), **TINY_DATA)
    dm.setup("fit")
    ds = dm.train_dataloader().dataset
    assert isinstance(ds, CropDataset)
    x, y, w = ds[123]
    x2, _, _ = ds[123]
    warmup = 199  # at least the 1-s feature window's context, though warmup_s asks for 100
    assert x.shape == (warmup + 200, 8) and y.shape == w.shape == (warmup + 200,)
    torch.testing.assert_close(x, x2)
    assert torch.all(w[:warmup] == 0) and torch.any(w[warmup:] > 0)
    assert not torch.equal(ds[124][0], x)


def test_band_limit_keeps_what_a_lower_rate_records_and_removes_the_rest():
    t = np.arange(2000) / 200.0
    slow, fast = np.sin(2 * np.pi * 3.0 * t), np.sin(2 * np.pi * 40.0 * t)
    x = np.stack([slow, fast], axis=1)[:, None, :]  # (n, K=1, 2)
    y = band_limit(x, 200.0, 50.0, phase=0.3)
    inner = slice(200, -200)
    assert np.max(np.abs(y[inner, 0, 0] - slow[inner])) < 0.02  # 3 Hz: kept
    assert np.max(np.abs(y[inner, 0, 1])) < 0.05  # 40 Hz, above 0.4 x 50 Hz: gone
    np.testing.assert_array_equal(band_limit(x, 200.0, 200.0, 0.0), x)


def _crop(toy_data_dir, **augment):
    dm = StanceDataModule(data_dir=str(toy_data_dir), **TINY_DATA, augment=Augment(**augment))
    dm.setup("fit")
    return dm.train_dataloader().dataset, dm


def _longest_run(mask) -> int:
    best = run = 0
    for m in np.asarray(mask):
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def test_stand_still_augmentation_holds_a_stance_sample(toy_data_dir):
    ds, _ = _crop(toy_data_dir, stand_prob=1.0, stand_s=(1.5, 1.5))
    runs = [_longest_run(ds[seed][1].numpy() > 0.5) for seed in range(6)]
    assert max(runs) >= 300  # 1.5 s at 200 Hz held (a run may start before the crop's end)
    plain, _ = _crop(toy_data_dir)
    assert max(_longest_run(plain[seed][1].numpy() > 0.5) for seed in range(6)) < 300


def test_missing_readings_augmentation_is_not_weighted_and_reads_as_the_mean(toy_data_dir):
    ds, _ = _crop(toy_data_dir, missing_prob=1.0, missing_s=(0.2, 0.2))
    x, _, w = ds[5]
    assert torch.isfinite(x).all()
    gone = torch.all(x == 0, dim=1)  # NaN features are standardized to 0 (the training mean)
    assert int(gone.sum()) >= 40 and torch.all(w[gone] == 0)


def test_walks_without_labels_are_labelled_from_the_reference_speed():
    from pdr.sim import simulate_preset
    from training.data import labelled, reference_stance

    walk = simulate_preset("straight", duration=8.0, seed=0, biases="none")
    stance, known = reference_stance(walk, window_s=0.1)
    truth = np.asarray(walk.stance, dtype=bool)
    assert known[10:-10].all() and not known[:10].any() and not known[-10:].any()
    assert np.mean(stance[known] == truth[known]) > 0.9  # the simulator's own stance
    walk.ref_p[100:110] = np.nan  # untracked: no label there
    unlabelled = dataclasses.replace(walk, stance=None)
    lw = labelled(unlabelled, margin=0, walk_weight=1.0, ref_weight=0.5)
    assert np.all(lw.weight[100:110] == 0) and set(np.unique(lw.weight)) == {0.0, 0.5}
    with pytest.raises(ValueError, match="neither stance labels nor reference positions"):
        labelled(dataclasses.replace(unlabelled, ref_p=None), 0, 1.0, 0.5)


def test_a_few_lightning_steps_train_the_network(toy_data_dir):
    dm = StanceDataModule(data_dir=str(toy_data_dir), **TINY_DATA)
    with torch.random.fork_rng():  # a fixed initialisation, global RNG state left as it was
        torch.manual_seed(0)
        module = StanceDetectorModule(hidden=8, dilations=(1, 2), lookahead=2)
    before = [p.detach().clone() for p in module.parameters()]
    trainer = L.Trainer(
        fast_dev_run=2, accelerator="cpu", logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False,
    )  # fmt: skip
    trainer.fit(module, dm)
    assert all(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))
    assert module.pos_weight.item() == pytest.approx(dm.negative_positive_ratio())
    assert 0.0 <= trainer.callback_metrics["val_f1"].item() <= 1.0


def tiny_fit_args(data_dir, run, *extra: str) -> list[str]:
    """``fit`` of the shipped config on the toy walks, tiny network, one short epoch."""
    return [
        "fit", "--config", str(CONFIG), "--data.data_dir", str(data_dir),
        "--data.crop_s", "1.0", "--data.warmup_s", "0.5", "--data.samples_per_epoch", "4",
        "--data.batch_size", "2", "--data.sim.walks", "0", "--model.hidden", "8",
        "--model.dilations", "[1, 2]", "--trainer.max_epochs", "1",
        "--trainer.log_every_n_steps", "1",
        "--trainer.default_root_dir", str(run), "--trainer.logger.init_args.save_dir", str(run),
        "--trainer.callbacks.init_args.dirpath", str(run), *extra,
    ]  # fmt: skip


IN_PROCESS_CLI = pytest.mark.filterwarnings("ignore:LightningCLI's args parameter")  # pytest argv


@IN_PROCESS_CLI
def test_cli_fit_then_export_writes_a_consistent_model_card(toy_data_dir, tmp_path):
    run = tmp_path / "run"
    sim = {"walks": 1, "val_walks": 1, "presets": ["random"], "speeds": ["normal"],
           "duration_s": 4.0}  # fmt: skip
    assert training_main(
        tiny_fit_args(toy_data_dir, run, "--data.val_positions", "[0]",
                      "--data.sim", json.dumps(sim))
    ) == 0  # fmt: skip
    assert (run / "logs" / "version_0" / "config.yaml").is_file()  # saved by LightningCLI
    out = tmp_path / "m.onnx"
    assert training_main(["export", "--ckpt", str(run / "final.ckpt"), "--out", str(out)]) == 0
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["sha256"] == sha256_file(out)
    assert card["threshold"] in THRESHOLDS
    assert card["validation"]["walks"] == ["toy0"]
    assert card["receptive_field"] == 7 and card["lookahead"] == 8
    assert card["train_time_to_checkpoint_s"] > 0
    assert set(card["validation_sim"]) == {"sim/random/normal"}
    det = OnnxStanceDetector(out)
    assert det.threshold == card["threshold"]

    # fine-tune from the exported detector: its weights and its card's normalization
    tuned = StanceDetectorModule(hidden=8, dilations=(1, 2), init_from=str(out))
    x = np.random.default_rng(0).standard_normal((1, 50, 8)).astype(np.float32)
    with torch.no_grad():
        p_torch = torch.sigmoid(tuned(torch.from_numpy(x)))[0].numpy()
    np.testing.assert_allclose(p_torch, det.run(x[0]), atol=1e-5)
    with pytest.raises(ValueError, match="model.hidden"):
        StanceDetectorModule(hidden=4, dilations=(1, 2), init_from=str(out))
    with pytest.raises(ValueError, match="does not exist"):
        StanceDetectorModule(hidden=8, dilations=(1, 2), init_from=str(tmp_path / "none.onnx"))
    run2 = tmp_path / "tuned"
    assert training_main(
        tiny_fit_args(toy_data_dir, run2, "--data.val_positions", "[0]",
                      "--model.init_from", str(out))
    ) == 0  # fmt: skip
    data = torch.load(run2 / "final.ckpt", weights_only=False)["StanceDataModule"]
    assert data["feature_mean"] == card["normalization"]["mean"]


@IN_PROCESS_CLI
def test_cli_fast_dev_run_and_config_errors(toy_data_dir, tmp_path, capsys):
    args = tiny_fit_args(toy_data_dir, tmp_path, "--data.val_positions", "[0]")
    assert training_main([*args, "--trainer.fast_dev_run", "true"]) == 0
    with pytest.raises(SystemExit):  # jsonargparse rejects a misspelt key
        training_main([*args, "--model.hiden", "8"])
    assert "hiden" in capsys.readouterr().err


class _OpensAFile:
    """Unpickling this creates ``path``: stands for any code a downloaded checkpoint could run."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("kind", ["zip", "legacy"])
def test_export_refuses_a_checkpoint_that_would_run_code(tmp_path, capsys, kind):
    marker, ckpt, out = tmp_path / "pwned", tmp_path / "evil.ckpt", tmp_path / "m.onnx"
    payload = {"state_dict": {}, "hyper_parameters": {"hidden": _OpensAFile(marker)}}
    torch.save(payload, ckpt, _use_new_zipfile_serialization=kind == "zip")
    assert training_main(["export", "--ckpt", str(ckpt), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"error: {ckpt}: refusing to unpickle the checkpoint" in err
    assert "it needs io.open" in err  # builtins.open pickles as io.open
    assert not marker.exists() and not out.exists()


def test_a_checkpoint_of_a_data_module_built_in_python_loads_weights_only(toy_data_dir, tmp_path):
    dm = StanceDataModule(data_dir=str(toy_data_dir), **TINY_DATA)  # Augment, SimSpec hparams
    module = StanceDetectorModule(hidden=8, dilations=(1, 2), lookahead=2)
    trainer = L.Trainer(
        fast_dev_run=1, accelerator="cpu", logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False,
    )  # fmt: skip
    trainer.fit(module, dm)
    trainer.save_checkpoint(tmp_path / "p.ckpt")
    ckpt, loaded, loaded_dm = load_checkpoint(tmp_path / "p.ckpt")
    assert loaded_dm.hparams.augment == dm.hparams.augment and not loaded.training
    assert ckpt["StanceDataModule"]["val_walks"] == ["toy0"]
    for a, b in zip(module.parameters(), loaded.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_missing_train_extra_is_named(monkeypatch, capsys):
    monkeypatch.setattr(training_cli, "TRAIN_REQUIREMENTS", ("pdr-no-such-package>=1",))
    assert training_main(["fit", "--config", str(CONFIG)]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[train]'" in err and "pdr-no-such-package" in err


def test_ddp_ranks_train_on_disjoint_crops():
    shares = [list(DistributedSamplerWrapper(SeedSampler(8, seed=3), num_replicas=2, rank=r))
              for r in range(2)]  # fmt: skip
    assert len(shares[0]) == len(shares[1]) == 4
    assert sorted(shares[0] + shares[1]) == sorted(SeedSampler(8, seed=3))


def test_two_process_ddp_fit_logs_the_single_process_validation_scores(toy_data_dir, tmp_path):
    """2 CPU processes (gloo), 3 validation walks: uneven shares, one walk scored twice."""
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    args = tiny_fit_args(
        toy_data_dir, run, "--data.val_positions", "[0, 1, 2]", "--trainer.accelerator", "cpu",
        "--trainer.devices", "2", "--trainer.strategy", "ddp",
    )  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "training", *args], cwd=tmp_path, env=env, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    logged = list(csv.DictReader((run / "logs" / "version_0" / "metrics.csv").open()))
    ddp_f1 = [float(r["val_f1"]) for r in logged if r["val_f1"]]
    assert len(ddp_f1) == 1
    module = StanceDetectorModule.load_from_checkpoint(run / "final.ckpt", map_location="cpu")
    dm = StanceDataModule(data_dir=str(toy_data_dir), **{**TINY_DATA, "val_positions": (0, 1, 2)})
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False)  # fmt: skip
    (single,) = trainer.validate(module, dm, verbose=False)
    assert ddp_f1[0] == pytest.approx(single["val_f1"], rel=1e-6)


def test_mean_scores_average_over_walks_and_skip_missing_timing():
    a = {"f1": 1.0, "precision": 1.0, "recall": 1.0, "onset_error_s": 0.01, "offset_error_s": 0.03}
    b = {"f1": 0.5, "precision": 0.25, "recall": 1.0, "onset_error_s": float("nan"),
         "offset_error_s": float("nan")}  # fmt: skip
    m = mean_scores([a, b])
    assert m["f1"] == 0.75 and m["precision"] == 0.625 and m["onset_error_s"] == 0.01


def test_a_held_out_fold_is_left_out_of_training_and_the_threshold_search(toy_data_dir):
    dm = StanceDataModule(data_dir=str(toy_data_dir), hold_out_fold=1, folds=3, **TINY_DATA)
    assert [d.name for d in dm.training_dirs()] == ["walk1", "walk3"]  # walk2 held out
    dm.setup("fit")
    assert [w.name for w in dm.train_walks] == ["toy1", "toy3"]
    assert [w.name for w in dm.val_walks] == ["toy0"]
    full = StanceDataModule(data_dir=str(toy_data_dir), **TINY_DATA).training_dirs()
    assert [d.name for d in full] == ["walk1", "walk2", "walk3"]


def test_validation_split_is_the_shared_one(shared_data):
    from pdr.detect.scores import PYSHOE_VALIDATION

    train, val = split_walk_dirs(shared_data / "pyshoe_vicon")
    assert tuple(d.name for d in val) == PYSHOE_VALIDATION
    assert len(train) == 30 and not {d.name for d in train} & set(PYSHOE_VALIDATION)
