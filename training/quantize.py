"""Quantize a float32 stance model to int8 and measure its parity with the float32 one.

``python -m training quantize [--model models/stance_detector.onnx]
[--out models/stance_detector_int8.onnx] [--method static|dynamic|float16]
[--downstream CONFIG.yaml]``

The shipped ``models/stance_detector_int8.onnx`` is ``--method static`` (the default):
onnxruntime's static quantization in the QDQ format (``quantize_static``), int8 weights per
output channel (symmetric), uint8 activations per tensor (asymmetric), their ranges the
min/max of every tensor over the normalized features of the 30 real (pyshoe) training walks
(``pdr.detect.scores.PYSHOE_TRAIN``, never the validation walks), after onnxruntime's
pre-processing (shape inference and graph clean-up, ``quant_pre_process``). onnxruntime fuses
the QDQ pairs around each convolution into an integer convolution (QLinearConv). The
normalized features stay the float32 input and the probabilities the float32 output: the file
is a drop-in for the float32 one (``OnnxStanceDetector``, ``pdr detect --detector
models/stance_detector_int8.onnx``). The quantization is deterministic (the same input model
and walks give the same file). ``--method dynamic`` (int8 weights, activations quantized at
run time by each convolution: ConvInteger) and ``--method float16`` (onnxruntime's float16
converter) were measured too and are not shipped (``models/README.md``).

The card ``<out>.json`` is the float32 card with this file's ``onnx``, ``sha256`` and
``created``, its own validation scores (onnxruntime on this file, the float32 card's threshold),
and ``quantization``: how the file was made, its size against the float32 file's and the parity
measured here on the 8 validation walks (``pdr.detect.scores.PYSHOE_VALIDATION``): per-sample F1
at the card's threshold and at ``--thresholds`` (means over walks, and per walk), the largest and
mean absolute probability difference, the samples whose decision flips; with ``--downstream
CONFIG``, the smoother's and the EKF's 2-D ARMSE per walk and their medians for both files from
the evaluation harness (``pdr.bench.datasets.evaluate_dataset``, the function of ``python -m
pdr.bench.datasets pyshoe --walks val --config CONFIG --detector FILE``), in the same run.
The float32 card's held-out simulated scores are left out (they are not re-measured here).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pdr.config import load_config
from pdr.data.atomic import atomic_path, refuse_overwriting, write_text_atomic
from pdr.detect.onnx_detector import OnnxStanceDetector, sha256_file
from pdr.detect.registry import learned_proba
from pdr.detect.scores import PYSHOE_TRAIN, PYSHOE_VALIDATION, calibration
from pdr.errors import ConfigError, PdrError
from pdr.smooth.config import SmootherConfig
from training.metrics import mean_scores, walk_scores

DEFAULT_MODEL = Path("models/stance_detector.onnx")
DEFAULT_OUT = Path("models/stance_detector_int8.onnx")
#: Decision thresholds of the parity table besides the card's: that of
#: ``configs/smoother/real-single-imu-detected.yaml`` (``stance.learned_threshold``).
PARITY_THRESHOLDS = (0.75,)


def walk_features(det: OnnxStanceDetector, walks: Sequence) -> list[np.ndarray]:
    """The normalized features ``(T, C)`` float32 of each walk (:class:`pdr.data.walk.Walk`)."""
    return [det.features(w.gyr, w.acc, w.array.r_sb, _gravity(w)) for w in walks]


def _gravity(walk) -> float | None:
    return float(walk.meta["gravity"]) if "gravity" in walk.meta else None


METHODS = ("static", "dynamic", "float16")


def quantize(
    src: str | Path, out: str | Path, method: str, calibration_features: list[np.ndarray]
) -> dict:
    """Write a quantized version of ``src`` to ``out`` (atomically); returns how it was made.

    Args:
        src: the float32 .onnx (input ``features (batch, time, C)``).
        out: the .onnx to write.
        method: ``static`` (the shipped int8 file: int8 QDQ, calibrated on
            ``calibration_features``), ``dynamic`` (int8 weights, activations quantized at run
            time: ConvInteger) or ``float16`` (weights and arithmetic in float16, float32 input
            and output kept).
        calibration_features: normalized features ``(T, C)`` of the calibration walks, one
            array per walk (any lengths; each is run as one batch of one); static only.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    with tempfile.TemporaryDirectory() as tmp, atomic_path(out) as out_tmp:
        if method == "float16":
            import onnx
            from onnxruntime.transformers.float16 import convert_float_to_float16

            model = convert_float_to_float16(onnx.load(str(src)), keep_io_types=True)
            onnx.save(model, str(out_tmp))
            return {"tool": "onnxruntime.transformers.float16.convert_float_to_float16",
                    "weights": "float16", "io": "float32 (keep_io_types)"}  # fmt: skip
        from onnxruntime.quantization import QuantType, quantize_dynamic
        from onnxruntime.quantization.shape_inference import quant_pre_process

        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(src), str(pre))
        settings = {"preprocess": "onnxruntime.quantization.shape_inference.quant_pre_process"}
        if method == "dynamic":
            quantize_dynamic(str(pre), str(out_tmp), weight_type=QuantType.QInt8,
                             op_types_to_quantize=["Conv"])  # fmt: skip
            return {"tool": "onnxruntime.quantization.quantize_dynamic", "op_types": ["Conv"],
                    "weights": "int8, per tensor", "activations": "uint8, at run time",
                    **settings}  # fmt: skip
        _quantize_static(pre, out_tmp, calibration_features)
    return {
        "tool": "onnxruntime.quantization.quantize_static",
        "format": "QDQ",
        "weights": "int8, per output channel, symmetric",
        "activations": "uint8, per tensor, asymmetric",
        "calibration": "MinMax",
        **settings,
    }


def _quantize_static(src: Path, out: Path, calibration_features: list[np.ndarray]) -> None:
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    class Walks(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter(calibration_features)

        def get_next(self) -> dict | None:
            x = next(self._it, None)
            return None if x is None else {"features": x[None].astype(np.float32)}

    quantize_static(
        str(src), str(out), Walks(), quant_format=QuantFormat.QDQ, per_channel=True,
        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
        calibrate_method=CalibrationMethod.MinMax,
    )  # fmt: skip
    # (extra_options CalibMaxIntermediateOutputs, documented to bound the memory for the
    # same ranges, gave other ranges in onnxruntime 1.32 and twice the probability error;
    # without it the whole command peaked at 0.53 GB resident)


def probabilities(det: OnnxStanceDetector, walks: Sequence) -> list[np.ndarray]:
    """Stance probabilities of each walk (at its own rate: the pyshoe walks are at 200 Hz)."""
    return [learned_proba(det, w) for w in walks]


def parity(
    walks: Sequence, p_ref: list[np.ndarray], p_q: list[np.ndarray], thresholds: Sequence[float]
) -> dict:
    """Both models' per-sample F1 and their probability differences on labelled walks.

    F1 at each threshold as the mean over walks and per walk; the largest, mean and 99th
    percentile absolute probability difference; the samples whose decision flips.
    """
    pairs = list(zip(p_ref, p_q, strict=True))
    diff = np.concatenate([np.abs(a.astype(np.float64) - b) for a, b in pairs])
    out: dict = {
        "max_abs_proba_diff": float(diff.max()),
        "mean_abs_proba_diff": float(diff.mean()),
        "p99_abs_proba_diff": float(np.quantile(diff, 0.99)),
        "samples": int(diff.size),
        "by_threshold": {},
    }
    for thr in thresholds:
        f1 = {
            name: [
                walk_scores(w.t, p >= thr, w.stance)["f1"] for w, p in zip(walks, ps, strict=True)
            ]
            for name, ps in (("float32", p_ref), ("quantized", p_q))
        }
        flips = sum(int(((a >= thr) != (b >= thr)).sum()) for a, b in pairs)
        out["by_threshold"][f"{thr:g}"] = {
            "f1_float32": float(np.mean(f1["float32"])),
            "f1_quantized": float(np.mean(f1["quantized"])),
            "f1_diff": float(np.mean(f1["quantized"]) - np.mean(f1["float32"])),
            "decisions_flipped": flips,
            "per_walk_f1": {
                w.name: [a, b]
                for w, a, b in zip(walks, f1["float32"], f1["quantized"], strict=True)
            },
        }
    return out


def downstream(models: dict[str, Path], config: SmootherConfig, config_name: str) -> dict:
    """Smoother and EKF 2-D ARMSE on the validation walks for each model (one harness run each)."""
    from pdr.bench.datasets import evaluate_dataset, format_table

    out: dict = {"config": config_name, "walks": "val", "per_walk": {}, "median": {}}
    for name, path in models.items():
        t0 = time.perf_counter()
        res = evaluate_dataset("pyshoe", "val", config, str(path))
        print(f"{name} ({path}):\n{format_table(res)}", file=sys.stderr)
        out["median"][name] = res["median"]
        out[f"wall_s_{name}"] = time.perf_counter() - t0
        for r in res["rows"]:
            row = out["per_walk"].setdefault(r["walk"], {})
            row[name] = {k: r[k] for k in ("smoother_m", "ekf_m", "iterations", "status")}
    m = out["median"]
    out["median_diff_m"] = {k: m["quantized"][k] - m["float32"][k] for k in ("smoother_m", "ekf_m")}
    return out


def main(argv: list[str] | None = None) -> int:
    """Quantize ``--model`` to ``--out``, write its card, print the parity as JSON."""
    parser = argparse.ArgumentParser(prog="python -m training quantize", description=__doc__)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="float32 .onnx")
    parser.add_argument(
        "--method", choices=METHODS, default="static",
        help="static int8 (default, the shipped file), dynamic int8 or float16",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, help=f"the .onnx to write, its card beside it (static: {DEFAULT_OUT})"
    )
    parser.add_argument(
        "--thresholds", type=float, nargs="*", default=list(PARITY_THRESHOLDS),
        help="parity thresholds besides the card's (default: 0.75)",
    )  # fmt: skip
    parser.add_argument(
        "--downstream", type=Path, metavar="CONFIG",
        help="also run the smoother and the EKF on the validation walks with both models",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.out is None:
        if args.method != "static":
            parser.error(f"--method {args.method} needs --out (the shipped file is static)")
        args.out = DEFAULT_OUT
    from pdr.bench.datasets import load_walks  # reads Walks: torch, as the rest of training

    try:
        refuse_overwriting([args.out, args.out.with_suffix(".json")],
                           [args.model, args.model.with_suffix(".json")])  # fmt: skip
        cfg = None if args.downstream is None else load_config(SmootherConfig, args.downstream)
        ref = OnnxStanceDetector(args.model)
        train = load_walks("pyshoe", PYSHOE_TRAIN)
        val = load_walks("pyshoe", PYSHOE_VALIDATION)
    except (PdrError, ConfigError, FileNotFoundError) as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    features = walk_features(ref, train) if args.method == "static" else []
    settings = {"method": args.method, **quantize(args.model, args.out, args.method, features)}
    import onnxruntime

    if args.method == "static":
        settings.update(
            calibration_walks=[f"pyshoe_vicon/{n}" for n in PYSHOE_TRAIN],
            calibration_samples=int(sum(len(x) for x in features)),
        )
    settings.update(
        onnxruntime=onnxruntime.__version__,
        source=args.model.name,
        source_sha256=ref.card["sha256"],
        source_size_bytes=args.model.stat().st_size,
        size_bytes=args.out.stat().st_size,
    )
    card = {k: v for k, v in ref.card.items() if k != "validation_sim"}
    card.update(
        onnx=args.out.name,
        sha256=sha256_file(args.out),
        created=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        quantization=settings,
    )
    card_path = args.out.with_suffix(".json")
    write_text_atomic(card_path, json.dumps(card, indent=1))  # the detector checks the sha256
    q = OnnxStanceDetector(args.out)
    thr = q.threshold
    p_train, p_val = probabilities(q, train), probabilities(q, val)
    card["train_metrics"] = mean_scores(
        [walk_scores(w.t, p >= thr, w.stance) for w, p in zip(train, p_train, strict=True)]
    )
    per_walk = {
        w.name: walk_scores(w.t, p >= thr, w.stance) for w, p in zip(val, p_val, strict=True)
    }
    card["validation"] = {
        "walks": [w.name for w in val],
        "mean_over_walks": mean_scores(list(per_walk.values())),
        "per_walk": per_walk,
        "calibration": calibration(p_val, [w.stance for w in val]),
    }
    thresholds = [thr, *[t for t in args.thresholds if t != thr]]
    settings["parity"] = parity(val, probabilities(ref, val), p_val, thresholds)
    if args.downstream is not None:
        settings["parity"]["downstream"] = downstream(
            {"float32": args.model, "quantized": args.out}, cfg, str(args.downstream)
        )
    settings["parity"]["measured"] = datetime.datetime.now(datetime.timezone.utc).strftime(
        "%Y-%m-%dT%H:%M:%SZ"
    )
    write_text_atomic(card_path, json.dumps(card, indent=1))
    print(json.dumps(settings, indent=1))
    return 0
