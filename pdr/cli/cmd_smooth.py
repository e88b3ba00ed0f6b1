"""``pdr smooth``: estimate walks' trajectories and sensor biases with the MAP smoother.

One walk: ``DIR/trajectory.csv`` + ``DIR/report.json`` (one unit with ``DIR/manifest.json``,
:func:`pdr.data.atomic.write_unit`). A folder of walks or several walks: batched, resumable,
optionally sharded over processes/GPUs/nodes (:mod:`pdr.scaleout`), one sub-folder per walk
plus ``DIR/summary.csv``. Exit status 3 where a walk did not converge (``docs/cli.md``).

torch, pandas and the smoother are imported in :func:`run`, so ``pdr smooth --help`` starts
fast; lightning (many walks over processes) and onnxruntime (a learned detector) only where used.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pdr.config import load_config
from pdr.data.atomic import MANIFEST, check_output_dir, refuse_overwriting
from pdr.detect.registry import DETECTORS
from pdr.errors import PdrError
from pdr.resources import config_path

if TYPE_CHECKING:
    from pdr.smooth.config import SmootherConfig
    from pdr.smooth.solver import IterationInfo

HELP = "smooth walks (MAP smoother with bias estimation): trajectory.csv + report.json per walk"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr smooth``."""
    parser.add_argument(
        "walk", nargs="+",
        help="walk directory (imu.csv/imu.parquet + array.json), several, or a folder of walks",
    )  # fmt: skip
    parser.add_argument(
        "--stance",
        metavar="SRC",
        help=f"labels | FILE.csv | {'|'.join(DETECTORS)} | PATH.onnx "
        "(default: labels where the walk has them, else learned)",
    )
    parser.add_argument(
        "--soft", action="store_true",
        help="weight the pseudo-measurements by the stance probability (needs p_stance; EKF: "
        "noise R/p). The config key stance.learned_soft does it for a learned detector",
    )  # fmt: skip
    parser.add_argument("--config", help="smoother YAML (default: configs/smoother/default.yaml)")
    parser.add_argument("--method", choices=("smoother", "ekf"), default="smoother")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--max-iter", type=int, metavar="N", help="most LM iterations")
    parser.add_argument("--out", required=True, help="output directory")
    many = parser.add_argument_group("many walks (a folder or several walks)")
    many.add_argument("--batch-size", type=int, default=8, metavar="N",
                      help="most walks per smoother call (default 8)")  # fmt: skip
    many.add_argument("--devices", type=int, default=1, metavar="N",
                      help="processes (GPUs) per node, sharded with Lightning Fabric")  # fmt: skip
    many.add_argument("--num-nodes", type=int, default=1, metavar="N", help="nodes (default 1)")
    many.add_argument("--no-resume", dest="resume", action="store_false",
                      help="redo walks whose outputs are already complete (old outputs stay "
                      "until each walk's new ones are written)")  # fmt: skip
    many.add_argument("--retry-unconverged", action="store_true",
                      help="redo the finished walks that did not converge (max_iterations, "
                      "failed)")  # fmt: skip


def _progress(info: IterationInfo) -> None:
    for b in range(info.cost.shape[0]):
        print(
            f"pdr smooth: iter {info.iteration:3d}  cost {float(info.cost[b]):.9e}  "
            f"step {float(info.step_norm[b]):.3e}  damping {float(info.damping[b]):.2e}  "
            f"{'accepted' if info.accepted[b] else 'rejected'}  {info.elapsed:7.1f} s",
            file=sys.stderr, flush=True,
        )  # fmt: skip


def _config(args: argparse.Namespace) -> SmootherConfig:
    from pdr.smooth.config import SmootherConfig

    cfg = load_config(SmootherConfig, args.config or config_path("smoother", "default.yaml"))
    if args.max_iter is None:
        return cfg
    if args.max_iter < 0:
        raise PdrError(f"--max-iter must be >= 0, got {args.max_iter}")
    return dataclasses.replace(
        cfg, solver=dataclasses.replace(cfg.solver, max_iterations=args.max_iter)
    )


def _run_many(args: argparse.Namespace, cfg: SmootherConfig) -> int:
    from pdr.scaleout import SUMMARY_FILE, smooth_many

    if args.method == "ekf":
        raise PdrError("--method ekf takes one walk at a time")
    if args.batch_size < 1:
        raise PdrError(f"--batch-size must be >= 1, got {args.batch_size}")
    rows = smooth_many(
        args.walk, args.out, stance=args.stance, config=cfg, soft=args.soft,
        batch_size=args.batch_size, device=args.device, devices=args.devices,
        num_nodes=args.num_nodes, accelerator=args.device, resume=args.resume,
        retry_unconverged=args.retry_unconverged,
    )  # fmt: skip
    return exit_status(rows, Path(args.out) / SUMMARY_FILE)


def exit_status(rows: list[dict], where: Path) -> int:
    """The exit status of a many-walk run (``docs/cli.md``), printing the walks at fault.

    0: every walk converged; 3: some walks smoothed, but a walk did not converge or is in
    error; 2: no walk could be smoothed at all.
    """
    from pdr.scaleout import FINISHED

    bad = [r for r in rows if r["status"] != "converged"]
    if not bad:
        return 0
    named = ", ".join(f"{r['name']} ({r['status']})" for r in bad[:20])
    more = f" and {len(bad) - 20} more" if len(bad) > 20 else ""
    if not any(r["status"] in FINISHED for r in rows):
        print(f"pdr: error: no walk could be smoothed: {named}{more}; see {where}",
              file=sys.stderr)  # fmt: skip
        return 2
    print(f"pdr: {len(bad)} of {len(rows)} walk(s) did not converge: {named}{more}; see {where}",
          file=sys.stderr)  # fmt: skip
    return 3


def _inputs(args: argparse.Namespace) -> list[Path]:
    """The files a single-walk ``pdr smooth`` reads."""
    from pdr.data.io import walk_files

    files = walk_files(args.walk[0])
    for path in (args.stance, args.config):
        if path is not None and Path(path).is_file():
            files.append(Path(path))
    return files


def run(args: argparse.Namespace) -> int:
    """Run ``pdr smooth``."""
    import torch

    from pdr.data.io import read_walk
    from pdr.pipeline import smooth_walk
    from pdr.scaleout import clean_leftovers, is_walk_dir

    cfg = _config(args)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise PdrError("--device cuda: no CUDA device is available")
    one = len(args.walk) == 1 and is_walk_dir(Path(args.walk[0]))
    if not one or args.devices > 1 or args.num_nodes > 1:
        return _run_many(args, cfg)
    walk_path = Path(args.walk[0])
    out = Path(args.out)
    check_output_dir(out)
    outputs = [out / name for name in ("trajectory.csv", "report.json", MANIFEST)]
    refuse_overwriting(outputs, _inputs(args))
    clean_leftovers([out])
    walk = read_walk(walk_path)
    res, _ = smooth_walk(walk, walk_path, out, stance=args.stance, soft=args.soft, config=cfg,
                         method=args.method, device=args.device, callback=_progress)  # fmt: skip
    if res is None:  # the EKF
        status = 0
    else:
        for name, c in res.robust.items():
            if c["overruled"]:
                print(f"pdr smooth: the robust loss overruled {c['overruled']} of {c['rows']} "
                      f"{name} rows (weight < 0.1; {c['down_weighted']} below 0.5): see "
                      "report.json \"robust\"", file=sys.stderr)  # fmt: skip
        status = 0 if res.status.name == "CONVERGED" else 3
        if status:
            why = res.status.name.lower()
            why += f": {res.reason}" if res.reason != why else " reached"
            print(f"pdr: 1 of 1 walk(s) did not converge: {walk.name} ({why}); see "
                  f"{out / 'report.json'}", file=sys.stderr)  # fmt: skip
    print(f"wrote {out / 'trajectory.csv'} and {out / 'report.json'}", file=sys.stderr)
    return status
