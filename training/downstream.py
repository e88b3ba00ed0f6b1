"""Downstream evaluation of the stance detectors: trajectory error on the pyshoe VICON walks.

``python -m training downstream [--walks val|train|all] [--estimators ekf,smoother]
[--detector learned|PATH.onnx] [--out FILE.json]``

For every walk, the pyshoe 2-D ARMSE (``armse_2d_m`` of :func:`pdr.metrics.evaluate`) of

- the ZUPT-aided EKF (:func:`pdr.ekf.run_ekf`, the filter of :func:`pdr.ekf.ekf_trajectory`,
  batched over walks) and the MAP smoother (:func:`pdr.smooth.api.smooth`, one walk per call,
  ``configs/smoother/default.yaml``),
- each with the stance of (a) the learned detector at its card's threshold (or the smoother
  config's ``stance.learned_threshold``, for both estimators), (b) SHOE with the
  single threshold that maximises the mean per-sample F1 over the 30 training walks
  (:func:`pdr.detect.registry.tune_threshold`, sliding windows), (c) the walk's own labels,

next to (d) the walk's ``source_best_error_m``: pyshoe's EKF with a threshold grid-searched per
trial against VICON (the labels of (c) are that detector's output). On the validation walks
(``--walks val``, the default) nothing is tuned on the walks it scores except (c) and (d), which
are per-trial ceilings; on ``train``/``all`` the learned model and SHOE's threshold were fitted to
(some of) them. Prints a Markdown table (per walk, then the median over walks) and writes the
numbers as JSON.

The walks, splits, stance masks, both estimators and the medians are those of the evaluation
harness :mod:`pdr.bench.datasets` (the EKF batched over walks, the smoother one walk per call).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pdr.bench.datasets import (
    dataset_dir,
    median,
    read_walks,
    run_ekf,
    run_smoother,
    walk_stances,
)
from pdr.config import load_config
from pdr.data.atomic import write_text_atomic
from pdr.data.walk import Walk
from pdr.detect.registry import detect_stance, tune_threshold
from pdr.detect.scores import PYSHOE_TRAIN, PYSHOE_VALIDATION
from pdr.resources import config_path
from pdr.smooth.config import SmootherConfig

SOURCES: tuple[str, ...] = ("learned", "shoe", "labels")
ESTIMATORS: tuple[str, ...] = ("ekf", "smoother")
METRIC = "armse_2d_m"

EKF_THRESHOLDS: tuple[float, ...] = tuple(np.round(np.arange(0.30, 0.91, 0.05), 2).tolist())
"""Stance-probability thresholds :func:`ekf_threshold` tries."""


def ekf_threshold(
    walks: Sequence[Walk], probs: Sequence[np.ndarray], grid: Sequence[float] = EKF_THRESHOLDS
) -> tuple[float, dict[str, float]]:
    """The threshold of ``grid`` whose stance masks give the smallest median EKF ARMSE.

    Args:
        walks: walks with ``ref_p`` (for the shipped model: the real training walks only).
        probs: per walk ``(T,)`` stance probabilities.
        grid: thresholds to try.

    Returns:
        The threshold (the lowest of any tie) and the median ARMSE (m) of every threshold,
        keyed ``"0.70"`` etc. (diverged walks left out of the median).
    """
    medians = {
        f"{thr:.2f}": median(run_ekf(walks, [p >= thr for p in probs], METRIC)) for thr in grid
    }
    best = min(medians, key=medians.get)
    return float(best), medians


def stance_masks(
    walks: Sequence[Walk], shoe_threshold: float, detector: str, learned_threshold: float | None
) -> dict[str, list[np.ndarray]]:
    """Per source of :data:`SOURCES` the walks' stance masks (learned: None = the card's)."""
    return {
        "learned": walk_stances(walks, detector, learned_threshold)[0],
        "shoe": [detect_stance(w, "shoe", threshold=shoe_threshold).stance for w in walks],
        "labels": walk_stances(walks, None)[0],
    }


def evaluate_downstream(
    walks: Sequence[Walk], train_walks: Sequence[Walk], estimators: Sequence[str],
    detector: str = "learned", smoother_config: SmootherConfig | None = None, log=print,
) -> dict:  # fmt: skip
    """Compute the table of the module docstring (JSON-ready dict).

    Args:
        walks: the walks to score (with ``ref_p``, ``stance`` and meta ``source_best_error_m``).
        train_walks: the walks SHOE's single threshold is tuned on.
        estimators: a subset of :data:`ESTIMATORS`.
        detector: the learned detector (``"learned"`` or an ``.onnx`` path).
        smoother_config: the smoother's settings (None: the shipped default YAML).
        log: progress output (one line per smoothed walk).
    """
    cfg = smoother_config or load_config(SmootherConfig, config_path("smoother", "default.yaml"))
    shoe = tune_threshold(train_walks, "shoe")
    learned_threshold = cfg.stance.learned_threshold
    masks = stance_masks(walks, shoe.threshold, detector, learned_threshold)
    rows = {w.name: {"source_best_error_m": w.meta.get("source_best_error_m")} for w in walks}
    if "ekf" in estimators:
        for src in SOURCES:
            for w, e in zip(walks, run_ekf(walks, masks[src], METRIC), strict=True):
                rows[w.name].setdefault("ekf", {})[src] = e
    runs: dict[str, dict] = {}
    if "smoother" in estimators:
        for i, w in enumerate(walks):
            for src in SOURCES:
                (r,) = run_smoother([w], [masks[src][i]], cfg, METRIC)
                runs[f"{w.name}/{src}"] = r
                rows[w.name].setdefault("smoother", {})[src] = r["smoother_m"]
                log(f"smoother {w.name} {src}: {r}")
    med: dict = {"source_best_error_m": median([r["source_best_error_m"] for r in rows.values()])}
    for est in estimators:
        med[est] = {src: median([r[est][src] for r in rows.values()]) for src in SOURCES}
    return {
        "metric": "armse_2d_m (pyshoe 2-D ARMSE, pdr.metrics.armse_2d), m",
        "detector": detector,
        "learned_threshold": learned_threshold,
        "shoe_threshold": shoe.threshold,
        "shoe_threshold_from": f"max mean per-sample F1 over {len(train_walks)} training walks",
        "walks": [w.name for w in walks],
        "per_walk": rows,
        "median": med,
        "smoother_runs": runs,
    }


def table(result: dict, estimators: Sequence[str]) -> str:
    """The result as a Markdown table: per walk, then the median ("fail": no estimate)."""
    cols = [(est, src) for est in estimators for src in SOURCES]
    head = ["walk", *(f"{est} {src}" for est, src in cols), "pyshoe per-trial"]

    def fmt(x, missing="fail"):
        return missing if x is None else f"{x:.3f}"

    def line(name, r, bold=False):
        cells = [fmt(r[est][src]) for est, src in cols] + [fmt(r["source_best_error_m"], "n/a")]
        if bold:
            cells = [f"**{c}**" for c in cells]
        return "| " + " | ".join([name, *cells]) + " |"

    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += [line(name.rsplit("/", 1)[-1], r) for name, r in result["per_walk"].items()]
    out.append(line("**median**", result["median"], bold=True))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """Run the downstream evaluation, print the table and write the JSON."""
    parser = argparse.ArgumentParser(prog="python -m training downstream", description=__doc__)
    parser.add_argument(
        "--walks", choices=("val", "train", "all"), default="val",
        help="the 8 validation walks (default), the 30 training walks, or all 38",
    )  # fmt: skip
    parser.add_argument(
        "--estimators", default=",".join(ESTIMATORS), help="comma-separated subset of ekf,smoother"
    )
    parser.add_argument("--detector", default="learned", help="learned or an .onnx path")
    parser.add_argument(
        "--data-dir", default=None,
        help="pyshoe_vicon folder (default: under $PDR_SHARED_DATA, else ../shared/data)",
    )  # fmt: skip
    parser.add_argument(
        "--smoother-config", default=None,
        help="smoother YAML (default configs/smoother/default.yaml; real walks with detected "
        "stance: configs/smoother/real-single-imu.yaml)",
    )  # fmt: skip
    parser.add_argument("--out", default=None, help="JSON output file")
    args = parser.parse_args(argv)
    estimators = [e for e in args.estimators.split(",") if e]
    unknown = set(estimators) - set(ESTIMATORS)
    if unknown:
        parser.error(f"unknown estimator(s): {', '.join(sorted(unknown))}")
    torch.set_num_threads(1)
    base = Path(args.data_dir) if args.data_dir else dataset_dir("pyshoe")
    train = read_walks([base / n for n in PYSHOE_TRAIN])
    if args.walks == "train":
        walks = train
    else:
        val = read_walks([base / n for n in PYSHOE_VALIDATION])
        walks = val if args.walks == "val" else sorted(val + train, key=lambda w: w.name)
    smoother_config = None
    if args.smoother_config:
        smoother_config = load_config(SmootherConfig, args.smoother_config)
    result = evaluate_downstream(walks, train, estimators, args.detector, smoother_config)
    result["walk_set"] = args.walks
    print(table(result, estimators))
    print(f"SHOE threshold (tuned on the training walks): {result['shoe_threshold']:.4g}")
    if args.out:
        write_text_atomic(args.out, json.dumps(result, indent=1))
    return 0
