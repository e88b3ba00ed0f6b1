"""``pdr smooth``: estimate a walk's trajectory and sensor biases with the MAP smoother."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from pdr.config import load_config, to_dict
from pdr.data import read_stance, read_walk, write_trajectory
from pdr.data.atomic import write_text_atomic
from pdr.detect.registry import DETECTORS, detect_stance
from pdr.errors import PdrError
from pdr.resources import config_path
from pdr.smooth.api import smooth
from pdr.smooth.config import SmootherConfig
from pdr.smooth.solver import IterationInfo

HELP = "smooth a walk (MAP smoother with bias estimation) and write trajectory.csv + report.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr smooth``."""
    parser.add_argument("walk", help="walk directory (imu.csv/imu.parquet + array.json)")
    parser.add_argument(
        "--stance",
        metavar="SRC",
        help=f"labels | FILE.csv | {'|'.join(DETECTORS)} | PATH.onnx "
        "(default: labels where the walk has them, else learned)",
    )
    parser.add_argument(
        "--soft", action="store_true",
        help="weight the pseudo-measurements by the stance probability (needs p_stance)",
    )  # fmt: skip
    parser.add_argument("--config", help="smoother YAML (default: configs/smoother/default.yaml)")
    parser.add_argument("--method", choices=("smoother", "ekf"), default="smoother")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--max-iter", type=int, metavar="N", help="most LM iterations")
    parser.add_argument("--out", required=True, help="output directory")


def _stance(walk, source: str, soft: bool) -> tuple[np.ndarray, np.ndarray | None, str]:
    """(mask, probabilities or None, description) from ``--stance``."""
    if source == "labels":
        if walk.stance is None:
            raise PdrError(
                f"{walk.name} has no stance labels: pass --stance FILE.csv or a detector"
            )
        return np.asarray(walk.stance, bool), None, "labels"
    if source.lower().endswith(".csv"):
        mask, p = read_stance(source, walk)
        return mask, p, f"file {source}"
    res = detect_stance(walk, source)
    return res.stance, res.p_stance, f"detector {source}"


def _progress(info: IterationInfo) -> None:
    for b in range(info.cost.shape[0]):
        print(
            f"pdr smooth: iter {info.iteration:3d}  cost {float(info.cost[b]):.9e}  "
            f"step {float(info.step_norm[b]):.3e}  damping {float(info.damping[b]):.2e}  "
            f"{'accepted' if info.accepted[b] else 'rejected'}  {info.elapsed:7.1f} s",
            file=sys.stderr, flush=True,
        )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Run ``pdr smooth``."""
    walk = read_walk(args.walk)
    cfg = load_config(SmootherConfig, args.config or config_path("smoother", "default.yaml"))
    if args.max_iter is not None:
        if args.max_iter < 0:
            raise PdrError(f"--max-iter must be >= 0, got {args.max_iter}")
        cfg = dataclasses.replace(
            cfg, solver=dataclasses.replace(cfg.solver, max_iterations=args.max_iter)
        )
    if args.device == "cuda" and not torch.cuda.is_available():
        raise PdrError("--device cuda: no CUDA device is available")
    source = args.stance or ("labels" if walk.stance is not None else "learned")
    mask, p, described = _stance(walk, source, args.soft)
    if not mask.any():
        raise PdrError(
            f"{walk.name}: the stance ({described}) holds no stance phase at all; the smoother "
            "needs zero-velocity samples"
        )
    if args.soft and p is None:
        raise PdrError(f"--soft needs stance probabilities; {described} gives a 0/1 mask only")
    out = Path(args.out)
    report: dict = {"walk": str(args.walk), "method": args.method, "stance": described,
                    "soft": bool(args.soft), "stance_fraction": float(mask.mean())}  # fmt: skip
    if args.method == "ekf":
        from pdr.ekf import ekf_trajectory

        traj = ekf_trajectory(walk, mask, gravity=walk.gravity(cfg.gravity))
        report["status"] = "filtered"
    else:
        (res,) = smooth([walk], [p if args.soft else mask], cfg, soft=args.soft,
                        device=args.device, callback=_progress)  # fmt: skip
        traj = res.trajectory
        report.update(
            status=res.status.name.lower(), reason=res.reason, iterations=res.iterations,
            cost_history=res.cost_history, timings_s=res.timings, determined=res.determined,
            config=to_dict(cfg),
        )  # fmt: skip
        if res.status.name == "FAILED":
            print(f"pdr: warning: the smoother failed on {walk.name}: {res.reason}",
                  file=sys.stderr)  # fmt: skip
    write_trajectory(out / "trajectory.csv", traj)
    write_text_atomic(out / "report.json", json.dumps(report, indent=1) + "\n")
    print(f"wrote {out / 'trajectory.csv'} and {out / 'report.json'}", file=sys.stderr)
    return 0
