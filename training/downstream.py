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
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pdr.config import load_config
from pdr.data.atomic import write_text_atomic
from pdr.data.io import read_walk
from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk, to_batch
from pdr.detect.registry import detect_stance, tune_threshold
from pdr.ekf import EkfConfig, run_ekf
from pdr.metrics import evaluate
from pdr.resources import config_path
from training.data import default_data_dir, split_walk_dirs

SOURCES: tuple[str, ...] = ("learned", "shoe", "labels")
ESTIMATORS: tuple[str, ...] = ("ekf", "smoother")


def read_walks(dirs: Sequence[Path]) -> list[Walk]:
    """Read pyshoe VICON walks (their known timing quirks not warned about: see meta.json)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [read_walk(d) for d in dirs]


def ekf_armse(
    walks: Sequence[Walk], stances: Sequence[np.ndarray], config: EkfConfig | None = None
) -> list[float]:
    """Return the pyshoe 2-D ARMSE (m) of the EKF on each walk with its stance mask, walks batched.

    The filter is causal, so a walk's estimate is the same alone or padded in a batch. Walks are
    batched by gravity (``run_ekf`` takes one value).

    Args:
        walks: B walks of one array geometry, with ``ref_p``.
        stances: per walk ``(T,)`` bool stance mask.
        config: EKF options; None uses the defaults.
    """
    out = [float("nan")] * len(walks)
    gravities = [w.gravity() for w in walks]
    for g in sorted(set(gravities)):
        idx = [i for i, gi in enumerate(gravities) if gi == g]
        batch = to_batch([walks[i] for i in idx])
        zv = torch.zeros(batch.t.shape, dtype=torch.bool)
        for b, i in enumerate(idx):
            zv[b, : walks[i].n_samples] = torch.from_numpy(np.asarray(stances[i], dtype=bool))
        res = run_ekf(batch, zv, gravity=g, config=config)
        for b, i in enumerate(idx):
            w, n = walks[i], walks[i].n_samples
            traj = Trajectory(
                t=w.t, p_l=res.p_l[b, :n].numpy(), q_lb=res.q_lb[b, :n].numpy(),
                v_l=res.v_l[b, :n].numpy(),
            )  # fmt: skip
            out[i] = float(evaluate(w, traj)["armse_2d_m"])
    return out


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
        keyed ``"0.70"`` etc.
    """
    medians = {
        f"{thr:.2f}": float(np.median(ekf_armse(walks, [p >= thr for p in probs]))) for thr in grid
    }
    best = min(medians, key=medians.get)
    return float(best), medians


def smoother_armse(walk: Walk, stance: np.ndarray, config) -> dict:
    """Smooth one walk: ``armse_2d_m`` (None on failure), ``status``, ``iterations``, ``seconds``.

    A failure is reported as ``error`` (exception type and message), not raised.
    """
    from pdr.smooth.api import smooth

    t0 = time.perf_counter()
    try:
        (res,) = smooth([walk], [stance], config)
    except Exception as e:  # noqa: BLE001 (reported per walk, the table goes on)
        return {"armse_2d_m": None, "error": f"{type(e).__name__}: {e}",
                "seconds": time.perf_counter() - t0}  # fmt: skip
    return {
        "armse_2d_m": float(evaluate(walk, res.trajectory)["armse_2d_m"]),
        "status": res.status.name,
        "reason": res.reason,
        "iterations": int(res.iterations),
        "seconds": time.perf_counter() - t0,
    }


def stance_masks(
    walk: Walk, shoe_threshold: float, detector: str, learned_threshold: float | None = None
) -> dict[str, np.ndarray]:
    """The stance masks of :data:`SOURCES` for one walk (learned: None = the card's threshold)."""
    return {
        "learned": detect_stance(walk, detector, threshold=learned_threshold).stance,
        "shoe": detect_stance(walk, "shoe", threshold=shoe_threshold).stance,
        "labels": np.asarray(walk.stance, dtype=bool),
    }


def median(values: Sequence[float | None]) -> float | None:
    """Median of the values that are not None (None if there are none)."""
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def evaluate_downstream(
    walks: Sequence[Walk], train_walks: Sequence[Walk], estimators: Sequence[str],
    detector: str = "learned", smoother_config=None, log=print,
) -> dict:  # fmt: skip
    """Compute the table of the module docstring (JSON-ready dict).

    Args:
        walks: the walks to score (with ``ref_p``, ``stance`` and meta ``source_best_error_m``).
        train_walks: the walks SHOE's single threshold is tuned on.
        estimators: a subset of :data:`ESTIMATORS`.
        detector: the learned detector (``"learned"`` or an ``.onnx`` path).
        smoother_config: a :class:`pdr.smooth.config.SmootherConfig` (None: the shipped
            default YAML).
        log: progress output (one line per smoothed walk).
    """
    from pdr.smooth.config import SmootherConfig

    cfg = smoother_config or load_config(SmootherConfig, config_path("smoother", "default.yaml"))
    shoe = tune_threshold(train_walks, "shoe")
    learned_threshold = cfg.stance.learned_threshold
    masks = [stance_masks(w, shoe.threshold, detector, learned_threshold) for w in walks]
    rows = {w.name: {"source_best_error_m": w.meta.get("source_best_error_m")} for w in walks}
    if "ekf" in estimators:
        for src in SOURCES:
            err = ekf_armse(walks, [m[src] for m in masks])
            for w, e in zip(walks, err, strict=True):
                rows[w.name].setdefault("ekf", {})[src] = e
    runs: dict[str, dict] = {}
    if "smoother" in estimators:
        for w, m in zip(walks, masks, strict=True):
            for src in SOURCES:
                r = smoother_armse(w, m[src], cfg)
                runs[f"{w.name}/{src}"] = r
                rows[w.name].setdefault("smoother", {})[src] = r["armse_2d_m"]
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
    parser.add_argument("--data-dir", default=None, help="pyshoe_vicon folder")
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
    train_dirs, val_dirs = split_walk_dirs(Path(args.data_dir or default_data_dir()))
    train = read_walks(train_dirs)
    if args.walks == "train":
        walks = train
    else:
        val = read_walks(val_dirs)
        walks = val if args.walks == "val" else sorted(val + train, key=lambda w: w.name)
    smoother_config = None
    if args.smoother_config:
        from pdr.smooth.config import SmootherConfig

        smoother_config = load_config(SmootherConfig, args.smoother_config)
    result = evaluate_downstream(walks, train, estimators, args.detector, smoother_config)
    result["walk_set"] = args.walks
    print(table(result, estimators))
    print(f"SHOE threshold (tuned on the training walks): {result['shoe_threshold']:.4g}")
    if args.out:
        write_text_atomic(args.out, json.dumps(result, indent=1))
    return 0
