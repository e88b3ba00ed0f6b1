"""Evaluation on the public real datasets: the smoother and the EKF against the sources' results.

Run it as ``python -m pdr.bench.datasets pyshoe|koroglu [--config FILE]
[--walks train|val|inner|all|fold0…fold4] [--rate HZ] [--detector D] [--soft] [--ekf NAME=VALUE ...]
[--estimators smoother,ekf] [--json OUT]``. It prints one row per walk and the medians, and
writes the same as JSON. ``--ekf`` sets an EKF setting other than its default
(:class:`pdr.ekf.EkfConfig`, e.g. ``--ekf gyr_noise=6.2e-4``); ``--estimators ekf`` runs the
filter alone (seconds for a whole dataset).

* ``pyshoe``: the 38 VICON walks of ``shared/data/pyshoe_vicon`` (single LORD MicroStrain IMU on
  a shoe, 200 Hz, dense VICON positions), with the stance labels that come with them (pyshoe's
  best detector for each trial, its threshold grid-searched against VICON). Metric: pyshoe's 2-D
  ARMSE (:func:`pdr.metrics.armse_2d`), beside the walk's ``source_best_error_m`` (pyshoe's
  ZUPT-EKF with the same per-trial tuned detector). ``--walks`` picks
  :data:`pdr.detect.scores.PYSHOE_TRAIN` (30 walks), :data:`~pdr.detect.scores.PYSHOE_VALIDATION`
  (8), :data:`~pdr.detect.scores.PYSHOE_INNER_VALIDATION` (``inner``: 6 of the training walks,
  for model selection), fold I of the training walks' 5-fold cross-validation (``foldI``,
  :func:`pdr.detect.scores.crossval_fold`; ``inner`` is ``fold2``) or all.
* ``koroglu``: the 5 hallway walks of ``shared/data/koroglu_gx5_raw`` (single GX5-25, no stance
  labels, footprint positions at stride ends only). Stance from ``--detector`` (default
  ``learned``). Metric: RMSE at the footprints after SE(2) alignment (``ate_rmse_2d_m`` of
  :func:`pdr.metrics.evaluate`); the source publishes no per-walk error for these walks. Also
  the stride recall of the stance mask (:func:`pdr.detect.scores.stride_recall`) against each
  walk's ``strides.csv`` (found / total; the table's last row sums them).

Both estimators get the same stance mask. The smoother solves walks in batches of
``--batch-size`` walks of similar length (the pyshoe and koroglu walks are all K = 1); a walk it
refuses (:class:`~pdr.errors.PdrError`, e.g. no stance phase) gets status ``error``, its
message in ``reason``. The EKF runs on all walks at once (batched by gravity; it is causal, so a
walk's estimate is the same alone).

The functions here are the one evaluation harness of pdr: the data root
(:func:`pdr.resources.shared_data_root`: ``$PDR_SHARED_DATA``, else ``../shared/data``), the
splits (:mod:`pdr.detect.scores`), the readers, the stance masks, both estimators' errors and
the medians; ``python -m training downstream`` (``training/downstream.py``) uses them too.

JSON (schema ``"pdr-datasets/1"``)::

    {"schema": "pdr-datasets/1", "dataset": str, "walks": str, "config": str | null,
     "ekf": {name: value} (every EKF setting), "detector": str | null,
     "rate_hz": float | null, "soft": bool,
     "rows": [{"walk": str, "duration_s": float, "stance_frac": float,
        "smoother_m": float | null, "ekf_m": float | null, "source_m": float | null,
        "metric": "armse_2d_m" | "ate_rmse_2d_m", "iterations": int | null, "status": str,
        "reason": str, "smoother_s": float, "strides_found": int, "strides_total": int}],
     "median": {"smoother_m": float, "ekf_m": float, "source_m": float | null}}
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from pdr.config import from_overrides, load_config
from pdr.data.atomic import write_text_atomic
from pdr.data.io import json_text, read_walk
from pdr.data.resample import resample
from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk, to_batch
from pdr.detect.registry import detect_stance, is_learned
from pdr.detect.scores import (
    CROSSVAL_FOLDS,
    PYSHOE_INNER_VALIDATION,
    PYSHOE_TRAIN,
    PYSHOE_VALIDATION,
    PYSHOE_WALKS,
    crossval_fold,
    stride_recall,
)
from pdr.ekf import EkfConfig
from pdr.ekf import run_ekf as ekf_batch
from pdr.errors import ConfigError, PdrError
from pdr.metrics import evaluate
from pdr.resources import shared_data_root
from pdr.smooth.api import smooth
from pdr.smooth.config import SmootherConfig

#: Metric of each dataset (a key of :func:`pdr.metrics.evaluate`'s dict).
METRIC = {"pyshoe": "armse_2d_m", "koroglu": "ate_rmse_2d_m"}
_DIRS = {"pyshoe": "pyshoe_vicon", "koroglu": "koroglu_gx5_raw"}
#: The estimators the harness runs (``estimators`` of :func:`evaluate_dataset`).
ESTIMATORS = ("smoother", "ekf")
#: The ``walks`` choices of :func:`walk_names`.
WALK_SPLITS = ("train", "val", "inner", "all") + tuple(f"fold{i}" for i in range(CROSSVAL_FOLDS))


def parse_estimators(text: str) -> list[str]:
    """The estimators of a comma-separated ``--estimators`` value; ValueError if none or unknown."""
    estimators = [x.strip() for x in text.split(",") if x.strip()]
    if not estimators or set(estimators) - set(ESTIMATORS):
        raise ValueError(f"--estimators: {' and/or '.join(ESTIMATORS)}, not {text!r}")
    return estimators


def dataset_dir(dataset: str, root: Path | None = None) -> Path:
    """The folder of a dataset's walks under ``root`` (None: :func:`shared_data_root`)."""
    return (root or shared_data_root()) / _DIRS[dataset]


def walk_names(dataset: str, walks: str = "all", root: Path | None = None) -> list[str]:
    """Directory names of a dataset's walks; ``walks`` is one of :data:`WALK_SPLITS`.

    ``inner``: the inner validation split of the training walks (model selection); ``foldI``:
    fold I of the training walks' cross-validation (:func:`pdr.detect.scores.crossval_fold`).
    """
    if dataset == "pyshoe":
        if walks.startswith("fold"):
            return list(crossval_fold(PYSHOE_TRAIN, int(walks[4:])))
        return list({"train": PYSHOE_TRAIN, "val": PYSHOE_VALIDATION, "all": PYSHOE_WALKS,
                     "inner": PYSHOE_INNER_VALIDATION}[walks])  # fmt: skip
    if walks != "all":
        raise ValueError(f"{dataset} has no train/val split; use --walks all")
    return sorted(p.name for p in dataset_dir(dataset, root).iterdir() if p.is_dir())


def read_walks(dirs: Sequence[Path]) -> list[Walk]:
    """Read walks, their known timing quirks not warned about (pyshoe: see its meta.json)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [read_walk(d) for d in dirs]


def load_walks(dataset: str, names: Sequence[str], root: Path | None = None) -> list[Walk]:
    """Read the walks ``names`` of ``dataset`` (:func:`read_walks`)."""
    base = dataset_dir(dataset, root)
    return read_walks([base / n for n in names])


def walk_stances(
    walks: Sequence[Walk],
    detector: str | None,
    learned_threshold: float | None = None,
    soft: bool = False,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per walk the stance mask and the estimators' stance input, from one detection.

    The mask is the walk's labels (``detector`` None) or the detector's mask (a learned one at
    ``learned_threshold``); the input is that mask, or with ``soft`` the learned detector's
    probabilities (float64); labels stay the mask.
    """
    if detector is None:
        masks = [np.asarray(w.stance, dtype=bool) for w in walks]
        return masks, masks  # with soft too: a 0/1 mask weighs as the mask
    if soft and not is_learned(detector):
        raise ValueError(f"soft stance needs a learned detector's probabilities, not {detector!r}")
    dets = [detect_stance(w, detector, learned_threshold=learned_threshold) for w in walks]
    masks = [d.stance for d in dets]
    return masks, [d.p_stance.astype(np.float64) for d in dets] if soft else masks


def _metric(walk: Walk, p_l: np.ndarray, metric: str, traj) -> float | None:
    if not np.isfinite(p_l).all():
        return None
    return evaluate(walk, traj)[metric]


def run_smoother(
    walks: Sequence[Walk],
    stances: Sequence[np.ndarray],
    config: SmootherConfig,
    metric: str,
    batch_size: int = 8,
    soft: bool = False,
) -> list[dict]:
    """Smooth the walks in batches of similar length; per walk its error, iterations, status.

    A batch the smoother refuses (:class:`~pdr.errors.PdrError`) is smoothed walk by walk, and
    a walk refused alone gets status ``error`` (message in ``reason``, no error, no iterations).

    Args:
        walks: the walks (one geometry).
        stances: ``(T,)`` bool per walk, or with ``soft`` stance probabilities.
        config: the smoother's settings.
        metric: a key of :func:`pdr.metrics.evaluate`'s dict.
        batch_size: walks per :func:`pdr.smooth.api.smooth` call.
        soft: weight the pseudo-measurements by the probabilities (``smooth(soft=True)``).

    Returns:
        One dict per walk, in the order given: ``smoother_m``, ``iterations``, ``status``,
        ``reason``, ``smoother_s`` (wall time of its batch).
    """
    order = sorted(range(len(walks)), key=lambda i: walks[i].n_samples)
    out: list[dict] = [{} for _ in walks]
    for start in range(0, len(order), batch_size):
        idx = order[start : start + batch_size]
        t0 = time.perf_counter()
        try:
            res = smooth([walks[i] for i in idx], [stances[i] for i in idx], config, soft=soft)
        except PdrError as e:
            if len(idx) > 1:
                for i in idx:
                    (out[i],) = run_smoother([walks[i]], [stances[i]], config, metric, 1, soft)
                continue
            (i,) = idx
            out[i] = {"smoother_m": None, "iterations": None, "status": "error",
                      "reason": f"{type(e).__name__}: {e}",
                      "smoother_s": time.perf_counter() - t0}  # fmt: skip
            continue
        wall = time.perf_counter() - t0
        for i, r in zip(idx, res, strict=True):
            traj = r.trajectory
            out[i] = {
                "smoother_m": _metric(walks[i], traj.p_l, metric, traj),
                "iterations": r.iterations,
                "status": r.status.name,
                "reason": r.reason,
                "smoother_s": wall,
            }
    return out


def run_ekf(
    walks: Sequence[Walk],
    stances: Sequence[np.ndarray],
    metric: str,
    soft: bool = False,
    config: EkfConfig | None = None,
) -> list[float | None]:
    """The EKF's error on every walk (:func:`pdr.ekf.run_ekf`; None: diverged).

    The walks (one geometry) are filtered at once, batched by gravity (one value per call).
    With ``soft`` the stances are weights in [0, 1]. ``config``: the EKF's settings (None: the
    defaults of :class:`~pdr.ekf.EkfConfig`).
    """
    out: list[float | None] = [None] * len(walks)
    gravities = [w.gravity() for w in walks]
    for g in sorted(set(gravities)):
        idx = [i for i, gi in enumerate(gravities) if gi == g]
        batch = to_batch([walks[i] for i in idx])
        weights = np.zeros(tuple(batch.t.shape), dtype=np.float64 if soft else bool)
        for b, i in enumerate(idx):
            weights[b, : walks[i].n_samples] = stances[i]
        res = ekf_batch(batch, torch.from_numpy(weights), gravity=g, config=config, soft=soft)
        for b, i in enumerate(idx):
            w, n = walks[i], walks[i].n_samples
            traj = Trajectory(
                t=w.t, p_l=res.p_l[b, :n].numpy(), q_lb=res.q_lb[b, :n].numpy(),
                v_l=res.v_l[b, :n].numpy(),
            )  # fmt: skip
            out[i] = _metric(w, traj.p_l, metric, traj)
    return out


def median(values: Sequence[float | None]) -> float | None:
    """Median of the values that are not None (None if there are none)."""
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def evaluate_dataset(
    dataset: str,
    walks: str = "all",
    config: SmootherConfig | None = None,
    detector: str | None = None,
    batch_size: int = 8,
    root: Path | None = None,
    names: Sequence[str] | None = None,
    rate_hz: float | None = None,
    soft: bool = False,
    ekf_config: EkfConfig | None = None,
    estimators: Sequence[str] = ESTIMATORS,
) -> dict:
    """Smoother, EKF and source on a dataset's walks (the JSON of the module docstring).

    Args:
        dataset: ``pyshoe`` or ``koroglu``.
        walks: ``train``, ``val`` or ``all``.
        config: smoother settings; None = defaults.
        detector: stance detector; None = the walks' labels (pyshoe), ``learned`` for koroglu.
        batch_size: walks per smoother call.
        root: the datasets' folder; None = :func:`pdr.resources.shared_data_root`.
        names: walk directory names, overriding ``walks``.
        rate_hz: resample every walk to this rate first (:func:`pdr.data.resample.resample`,
            anti-aliased): how the estimators fare on a slower or faster sensor.
        soft: (or the config's ``stance.learned_soft`` with a learned detector) weight both
            estimators' pseudo-measurements by the learned detector's
            probability (EKF: noise ``R / p``; smoother: residuals × √p) instead of its mask;
            ``stance_frac`` and the stride recall use the mask at the threshold.
        ekf_config: the EKF's settings (None: the defaults).
        estimators: which of ``smoother`` and ``ekf`` to run (the other's errors are None).
    """
    unknown = set(estimators) - set(ESTIMATORS)
    if unknown:
        raise ValueError(f"unknown estimators {sorted(unknown)}: {', '.join(ESTIMATORS)}")
    if dataset == "koroglu" and detector is None:
        detector = "learned"
    names = list(names) if names is not None else walk_names(dataset, walks, root)
    ws = load_walks(dataset, names, root)
    if rate_hz is not None:
        ws = [resample(w, rate_hz) for w in ws]
    cfg = config or SmootherConfig()
    soft = soft or bool(cfg.stance.learned_soft and detector and is_learned(detector))
    masks, stances = walk_stances(ws, detector, cfg.stance.learned_threshold, soft)
    metric = METRIC[dataset]
    sm = (
        run_smoother(ws, stances, cfg, metric, batch_size, soft)
        if "smoother" in estimators
        else [{"smoother_m": None, "iterations": None, "status": "not run"} for _ in ws]
    )
    ek = (run_ekf(ws, stances, metric, soft, ekf_config) if "ekf" in estimators
          else [None] * len(ws))  # fmt: skip
    rows = []
    for name, w, s, r, e in zip(names, ws, masks, sm, ek, strict=True):
        src = w.meta.get("source_best_error_m")
        rows.append({"walk": w.name, "duration_s": w.duration, "stance_frac": float(s.mean()),
                     **r, "ekf_m": e, "source_m": src, "metric": metric})  # fmt: skip
        strides = stride_times(dataset, name, root)
        if strides is not None:
            found, total = stride_recall(w.t, s, strides)
            rows[-1].update(strides_found=found, strides_total=total)
    medians = {k: median([r[k] for r in rows]) for k in ("smoother_m", "ekf_m", "source_m")}
    return {"schema": "pdr-datasets/1", "dataset": dataset, "walks": walks, "detector": detector,
            "rate_hz": rate_hz, "soft": soft, "rows": rows, "median": medians}  # fmt: skip


def stride_times(dataset: str, name: str, root: Path | None = None) -> np.ndarray | None:
    """``(S,)`` s, the stride times in a walk's ``strides.csv`` (column ``t``), or None."""
    path = dataset_dir(dataset, root) / name / "strides.csv"
    return pd.read_csv(path)["t"].to_numpy(dtype=float) if path.is_file() else None


def _fmt(x: float | None) -> str:
    return "   -  " if x is None or not math.isfinite(x) else f"{x:6.3f}"


def _strides(found: int | None, total: int | None) -> str:
    return "-" if total is None else f"{found}/{total}"


def format_table(result: dict) -> str:
    """The per-walk table and the medians (stride recall: the sums), as Markdown."""
    lines = [
        f"| walk | s | stance | smoother {result['rows'][0]['metric']} | EKF | source | it | "
        "strides |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['walk']} | {r['duration_s']:.1f} | {r['stance_frac']:.2f} | "
            f"{_fmt(r['smoother_m'])} | {_fmt(r['ekf_m'])} | {_fmt(r['source_m'])} | "
            f"{'-' if r['iterations'] is None else r['iterations']} | "
            f"{_strides(r.get('strides_found'), r.get('strides_total'))} |"
        )
    m = result["median"]
    counted = [r for r in result["rows"] if "strides_total" in r]
    found = sum(r["strides_found"] for r in counted) if counted else None
    total = sum(r["strides_total"] for r in counted) if counted else None
    lines.append(
        f"| **median** ({len(result['rows'])}) | | | {_fmt(m['smoother_m'])} | "
        f"{_fmt(m['ekf_m'])} | {_fmt(m.get('source_m'))} | | {_strides(found, total)} |"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m pdr.bench.datasets", description=__doc__)
    ap.add_argument("dataset", choices=sorted(METRIC))
    ap.add_argument("--config", type=Path, help="smoother YAML (default: defaults)")
    ap.add_argument("--walks", choices=WALK_SPLITS, default="all")
    ap.add_argument("--detector", help="stance detector instead of the labels")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--rate", type=float, metavar="HZ", help="resample the walks to HZ first")
    ap.add_argument(
        "--soft",
        action="store_true",
        help="weight the pseudo-measurements by the learned detector's probability",
    )
    ap.add_argument(
        "--ekf",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an EKF setting other than its default (pdr.ekf.EkfConfig), e.g. gyr_noise=6.2e-4",
    )
    ap.add_argument(
        "--estimators", default="smoother,ekf", help="comma-separated: smoother, ekf (default both)"
    )
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args(argv)
    cfg = load_config(SmootherConfig, args.config)
    try:
        ekf = from_overrides(EkfConfig, args.ekf, "--ekf")
        estimators = parse_estimators(args.estimators)
    except (ConfigError, ValueError) as e:
        ap.error(str(e))
    result = evaluate_dataset(args.dataset, args.walks, cfg, args.detector, args.batch_size,
                              rate_hz=args.rate, soft=args.soft, ekf_config=ekf,
                              estimators=estimators)  # fmt: skip
    result["config"] = None if args.config is None else str(args.config)
    result["ekf"] = dataclasses.asdict(ekf)
    print(format_table(result))
    if args.json is not None:
        write_text_atomic(args.json, json_text(result, str(args.json)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
