"""Export a trained checkpoint to ONNX + JSON model card, and score it with onnxruntime.

``python -m training export --ckpt runs/tcn/checkpoints/final.ckpt \
--out models/stance_detector.onnx``

Writes ``<out>`` (the ONNX graph: ``features (batch, time, C)`` float32 → ``p_stance (batch,
time)``, dynamic batch and time axes) and ``<out>.json`` (the card, see ``models/README.md``). The
decision threshold is chosen on the real (pyshoe) TRAINING walks only: with ``--threshold-from
f1`` (default) the one that maximizes the per-sample F1 averaged over them
(:func:`pdr.detect.scores.best_threshold`); with ``--threshold-from ekf`` the one of a 0.05 grid
that minimizes the median over them of the EKF's 2-D ARMSE against VICON
(:func:`training.downstream.ekf_threshold`: what the detector is for). The validation metrics in
the card are then those of the exported file in onnxruntime on the fixed validation walks at that
threshold (means over walks and per walk, :func:`pdr.detect.scores.score_stance`), and on
held-out simulated walks per path and speed, with the reliability curve and expected calibration
error of the validation walks' probabilities against their labels
(:func:`pdr.detect.scores.calibration`).

A checkpoint is data, never code: it is unpickled weights-only (tensors, plain containers and
numbers, and the data module's :data:`CHECKPOINT_GLOBALS`); one that needs anything else (an
object whose unpickling could run code) is refused, naming the file and the globals.
"""

from __future__ import annotations

import argparse
import datetime
import json
import pickle
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from pdr.data.atomic import atomic_path, write_text_atomic
from pdr.detect.features import FEATURE_NAMES
from pdr.detect.onnx_detector import OnnxStanceDetector, sha256_file
from pdr.detect.scores import best_threshold, calibration
from pdr.errors import PdrError
from training.data import Augment, LabelledWalk, SimSpec, StanceDataModule
from training.metrics import mean_scores, walk_scores
from training.model import StanceDetectorModule, StanceProbability, StanceTCN

OPSET = 18
THRESHOLDS = np.round(np.arange(0.05, 0.96, 0.01), 2)
# What our checkpoints hold beyond tensors and plain values: the data module's hyper-parameters
# where it was built in Python (LightningCLI stores them as dicts).
CHECKPOINT_GLOBALS = (Augment, SimSpec)


def load_checkpoint(
    path: str | Path, data_dir: str | None = None
) -> tuple[dict, StanceDetectorModule, StanceDataModule]:
    """The checkpoint's dict, its network (eval mode) and data module, unpickled weights-only.

    Args:
        path: a Lightning checkpoint of ``python -m training fit``.
        data_dir: the data module's walk folder instead of the checkpoint's.

    Raises:
        PdrError: a missing file, or one that needs globals other than
            :data:`CHECKPOINT_GLOBALS` (named) or is not a torch checkpoint; nothing of it runs.
    """
    override = {} if data_dir is None else {"data_dir": data_dir}
    load = {"map_location": "cpu", "weights_only": True}
    try:
        with torch.serialization.safe_globals(list(CHECKPOINT_GLOBALS)):
            ckpt = torch.load(path, **load)
            module = StanceDetectorModule.load_from_checkpoint(path, **load).eval()
            dm = StanceDataModule.load_from_checkpoint(path, **load, **override)
    except FileNotFoundError:
        raise PdrError(f"{path}: checkpoint not found") from None
    except pickle.UnpicklingError as e:
        try:
            unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(path)
        except ValueError:  # not torch.save's zip format: the unpickler names the first one
            unsafe = re.findall(r"GLOBAL ([\w.]+)", str(e))[:1]
        allowed = [f"{c.__module__}.{c.__qualname__}" for c in CHECKPOINT_GLOBALS]
        unsafe = [g for g in unsafe if g not in allowed]
        what = f"it needs {', '.join(unsafe)}" if unsafe else "not a torch checkpoint"
        raise PdrError(
            f"{path}: refusing to unpickle the checkpoint: {what}; a checkpoint of our training "
            f"holds only tensors, plain values and {', '.join(allowed)}, and loading anything "
            "else could run code from the file"
        ) from None
    return ckpt, module, dm


def export_onnx(net: StanceTCN, path: str | Path, opset: int = OPSET) -> None:
    """Write ``net`` (with its sigmoid) as ONNX to ``path`` (atomically)."""
    graph = StanceProbability(net).eval()
    x = torch.zeros(1, 256, len(FEATURE_NAMES))
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            graph, (x,), str(tmp), dynamo=False, opset_version=opset,
            input_names=["features"], output_names=["p_stance"],
            dynamic_axes={"features": {0: "batch", 1: "time"}, "p_stance": {0: "batch", 1: "time"}},
        )  # fmt: skip


def predict_walks(det: OnnxStanceDetector, walks: list[LabelledWalk]) -> list[np.ndarray]:
    """Stance probabilities of each walk with the exported detector."""
    return [det.predict_proba(w.t, w.gyr, w.acc, w.r_sb, gravity=w.gravity) for w in walks]


def build_card(
    module: StanceDetectorModule, data: dict, data_hparams: dict, onnx_path: Path, opset: int,
    threshold: float, train_time_s: float | None,
) -> dict:  # fmt: skip
    """Build the model card of an exported network (:func:`main` adds the metrics)."""
    net = module.net
    rate = float(data["rate_hz"])
    return {
        "format": "pdr-stance-detector/1",
        "onnx": onnx_path.name,
        "sha256": sha256_file(onnx_path),
        "opset": opset,
        "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "input": {"name": "features", "shape": ["batch", "time", len(FEATURE_NAMES)],
                  "dtype": "float32"},
        "output": {"name": "p_stance", "shape": ["batch", "time"], "dtype": "float32",
                   "meaning": "P(stance) of sample time - lookahead"},
        "rate_hz": rate,
        "features": list(FEATURE_NAMES),
        "feature_window": int(data["feature_window"]),
        "gravity": 9.81,
        "normalization": {"mean": data["feature_mean"], "std": data["feature_std"]},
        "threshold": threshold,
        "threshold_from": "max per-sample F1 averaged over the real (pyshoe) training walks",
        "architecture": {
            "type": "causal dilated TCN", "hidden": module.hparams.hidden,
            "kernel_size": module.hparams.kernel_size, "dilations": list(module.hparams.dilations),
        },
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "receptive_field": net.receptive_field,
        "receptive_field_s": net.receptive_field / rate,
        "lookahead": module.lookahead,
        "latency_s": module.lookahead / rate,
        "training_data": {
            "source": "pyshoe VICON walks (Wagstaff et al. 2020), single IMU, 200 Hz",
            "labels": "the walks' stance column (best classical detector per trial, or 'vicon')",
            "ignore_margin_samples": data_hparams.get("ignore_margin"),
            "vicon_label_weight": data_hparams.get("vicon_weight"),
            "augment": str(data_hparams.get("augment")),
            "simulated": str(data_hparams.get("sim")),
            "train_walks": data["train_walks"],
            "val_walks": data["val_walks"],
        },
        "train_time_to_checkpoint_s": train_time_s,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Export ``--ckpt`` to ``--out`` (+ card), tune the threshold, score the validation walks."""
    parser = argparse.ArgumentParser(prog="python -m training export", description=__doc__)
    parser.add_argument("--ckpt", required=True, help="Lightning checkpoint")
    parser.add_argument("--out", required=True, help="output .onnx (the card goes beside it)")
    parser.add_argument("--opset", type=int, default=OPSET)
    parser.add_argument("--data-dir", default=None, help="pyshoe_vicon folder (default: ckpt's)")
    parser.add_argument(
        "--threshold-from", choices=("f1", "ekf"), default="f1",
        help="criterion on the real training walks: mean per-sample F1, or median EKF ARMSE",
    )  # fmt: skip
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        ckpt, module, dm = load_checkpoint(args.ckpt, args.data_dir)
    except PdrError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    data = ckpt[StanceDataModule.__qualname__]
    hparams = dict(dm.hparams)
    out = Path(args.out)
    card_path = out.with_suffix(".json")
    export_onnx(module.net, out, args.opset)
    card = build_card(module, data, hparams, out, args.opset, 0.5, ckpt.get("train_time_s"))
    if "trajectory_training" in ckpt:  # fine-tuned by python -m training trajectory
        card["trajectory_training"] = ckpt["trajectory_training"]
    write_text_atomic(card_path, json.dumps(card, indent=1))

    dm.setup("validate")
    det = OnnxStanceDetector(out)
    real_train = [w for w in dm.train_walks if w.group == "pyshoe"]
    p_train = predict_walks(det, real_train)
    f1_choice = best_threshold(
        p_train, [w.stance for w in real_train], stance_below=False, grid=THRESHOLDS
    )
    threshold = card["threshold_max_f1"] = f1_choice.threshold
    if args.threshold_from == "ekf":
        from pdr.detect.registry import detect_stance
        from training.downstream import ekf_threshold, read_walks

        walks = read_walks(dm.training_dirs())
        probs = [detect_stance(w, str(out)).p_stance for w in walks]
        threshold, medians = ekf_threshold(walks, probs)
        card["threshold_from"] = (
            f"min over a 0.05 grid of the median EKF 2-D ARMSE (pdr.ekf, pdr.metrics.armse_2d) "
            f"over the {len(walks)} real (pyshoe) training walks"
        )
        card["threshold_search_median_armse_m"] = medians
    card["threshold"] = threshold

    def scores(walks: list[LabelledWalk], probs: list[np.ndarray]) -> dict[str, dict]:
        return {
            w.name: walk_scores(w.t, p >= threshold, w.stance)
            for w, p in zip(walks, probs, strict=True)
        }

    train = scores(real_train, p_train)
    p_val = predict_walks(det, dm.val_walks)
    val = scores(dm.val_walks, p_val)
    card["train_metrics"] = mean_scores(list(train.values()))
    card["validation"] = {
        "walks": [w.name for w in dm.val_walks],
        "mean_over_walks": mean_scores(list(val.values())),
        "per_walk": val,
        "calibration": calibration(p_val, [w.stance for w in dm.val_walks]),
    }
    sim = dm.held_out_simulated()
    if sim:
        sim_scores = scores(sim, predict_walks(det, sim))
        groups = sorted({w.group for w in sim})
        card["validation_sim"] = {
            g: mean_scores([sim_scores[w.name] for w in sim if w.group == g]) for g in groups
        }
    write_text_atomic(card_path, json.dumps(card, indent=1))
    summary = {k: card[k] for k in ("threshold", "train_metrics")}
    print(json.dumps({**summary, "validation": card["validation"]["mean_over_walks"],
                      "validation_sim": card.get("validation_sim")}, indent=1))  # fmt: skip
    return 0
