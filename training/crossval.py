"""Cross-validate a detector recipe on the pyshoe training walks: every walk scored once unseen.

``python -m training crossval --out DIR [--config configs/detector/tcn.yaml] [--jobs 2]
[--smoother-config FILE] [--estimators smoother,ekf] [--baseline OTHER_DIR] [-- FIT_ARGS ...]``

Model selection between recipes (look-ahead, width, augmentation, …) needs walks the models were
not trained on, and the 8 validation walks are for the final report only (issue 12). The 6 inner
validation walks alone are too few to tell recipes apart, so this command trains the recipe
:data:`~pdr.detect.scores.CROSSVAL_FOLDS` times, each time with one fold of the 30 training
walks held out (``--data.hold_out_fold I``, :func:`pdr.detect.scores.crossval_fold`), exports
each model (``python -m training export``: its threshold from its own training walks) and scores
its held-out walks downstream with the evaluation harness (``python -m pdr.bench.datasets
pyshoe --walks foldI --config SMOOTHER_CONFIG --detector DIR/foldI/model.onnx``). Every training
walk thus gets one error from a model that never saw it: 30 paired values per recipe.

``FIT_ARGS`` go to ``python -m training fit`` after the config (e.g. ``--model.lookahead 40``);
the config's logger and checkpoint callback are pointed at ``DIR/foldI`` (the config must keep
the last epoch in ``final.ckpt``, as ``configs/detector/tcn.yaml`` does). ``--jobs`` folds run
at once, each a process on one torch thread. ``DIR/crossval.json`` gets every held-out walk's
errors, the medians and means, the fit arguments and, with ``--baseline``, the paired
comparison against another crossval run (wins where this recipe's error is lower, and a
bootstrap 90 % interval of the median paired difference). ``DIR`` must not exist yet. Exit
status 0, 2 for bad arguments, 1 where a step failed (the message names its log).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pdr.bench.datasets import ESTIMATORS, parse_estimators
from pdr.data.atomic import write_text_atomic
from pdr.data.io import json_text
from pdr.detect.scores import CROSSVAL_FOLDS
from pdr.resources import config_path

#: Bootstrap resamples of the paired comparison.
BOOTSTRAP = 2000


def _run(cmd: list[str], log: Path) -> None:
    """Run ``cmd`` with its output in ``log``; a RuntimeError names the log if it fails."""
    with log.open("w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} … exited with {rc}: see {log}")


def run_fold(fold: int, out: Path, args: argparse.Namespace, fit_args: list[str]) -> dict:
    """Fit, export and score fold ``fold``; the harness's JSON of its held-out walks."""
    d = out / f"fold{fold}"
    d.mkdir(parents=True)
    py = [sys.executable, "-m"]
    _run(py + ["training", "fit", "--config", str(args.config),
               "--data.hold_out_fold", str(fold), "--data.folds", str(CROSSVAL_FOLDS),
               "--trainer.default_root_dir", str(d),
               "--trainer.logger.init_args.save_dir", str(d),
               "--trainer.callbacks.init_args.dirpath", str(d / "checkpoints"), *fit_args],
         d / "fit.log")  # fmt: skip
    model = d / "model.onnx"
    _run(py + ["training", "export", "--ckpt", str(d / "checkpoints" / "final.ckpt"),
               "--out", str(model)], d / "export.log")  # fmt: skip
    result = d / "heldout.json"
    _run(py + ["pdr.bench.datasets", "pyshoe", "--walks", f"fold{fold}", "--config",
               str(args.smoother_config), "--detector", str(model), "--estimators",
               args.estimators, "--json", str(result)], d / "heldout.log")  # fmt: skip
    return json.loads(result.read_text())


def _errors(rows: list[dict], key: str) -> dict[str, float]:
    """Walk name → error (inf where the estimator failed)."""
    return {r["walk"]: np.inf if r.get(key) is None else float(r[key]) for r in rows}


def paired(mine: dict[str, float], theirs: dict[str, float], seed: int = 0) -> dict:
    """Wins, losses, ties and the median paired difference (mine − theirs, m) with a 90 % CI.

    Over the walks in both; an error is inf where the estimator failed: a walk where one of the
    two failed counts ±1 km (the worse side), one where both failed a tie (0).
    """
    names = sorted(set(mine) & set(theirs))
    a = np.array([mine[n] for n in names])
    b = np.array([theirs[n] for n in names])
    with np.errstate(invalid="ignore"):  # inf − inf
        diff = np.where(np.isfinite(a) & np.isfinite(b), a - b,
                        np.where(a == b, 0.0, np.sign(a - b) * 1e3))  # fmt: skip
    rng = np.random.default_rng(seed)
    boot = np.median(diff[rng.integers(0, len(diff), (BOOTSTRAP, len(diff)))], axis=1)
    return {
        "walks": len(names), "wins": int((a < b).sum()), "losses": int((a > b).sum()),
        "ties": int((a == b).sum()), "median_difference_m": float(np.median(diff)),
        "median_difference_ci90_m": [float(np.quantile(boot, 0.05)),
                                     float(np.quantile(boot, 0.95))],
    }  # fmt: skip


def summarize(rows: list[dict], estimators: list[str]) -> dict:
    """Median (failures counted as inf), mean of the finite errors and failures, per estimator."""
    out = {}
    for est in estimators:
        e = np.array(list(_errors(rows, f"{est}_m").values()))
        ok = e[np.isfinite(e)]
        out[est] = {"median_m": float(np.median(e)),
                    "mean_m": float(ok.mean()) if ok.size else None,
                    "failed": int((~np.isfinite(e)).sum())}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    argv = sys.argv[1:] if argv is None else argv
    fit_args: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, fit_args = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(prog="python -m training crossval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--out", type=Path, required=True, help="folder for the folds (must be new)")
    ap.add_argument("--config", type=Path, default=config_path("detector", "tcn.yaml"))
    ap.add_argument("--smoother-config", type=Path,
                    default=config_path("smoother", "real-single-imu-detected.yaml"))  # fmt: skip
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument("--jobs", type=int, default=1, help="folds run at once (default 1)")
    ap.add_argument("--baseline", type=Path, help="another crossval folder to compare with")
    args = ap.parse_args(argv)
    try:
        estimators = parse_estimators(args.estimators)
    except ValueError as e:
        ap.error(str(e))
    if args.jobs < 1:
        ap.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.out.exists():
        ap.error(f"--out {args.out} exists: crossval writes a new folder")
    baseline = None
    if args.baseline is not None:
        if not (args.baseline / "crossval.json").is_file():
            ap.error(f"--baseline {args.baseline}: no crossval.json there")
        baseline = json.loads((args.baseline / "crossval.json").read_text())
    args.out.mkdir(parents=True)
    try:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            folds = list(pool.map(lambda f: run_fold(f, args.out, args, fit_args),
                                  range(CROSSVAL_FOLDS)))  # fmt: skip
    except RuntimeError as e:
        print(f"python -m training crossval: error: {e}", file=sys.stderr)
        return 1
    rows = sorted((r for f in folds for r in f["rows"]), key=lambda r: r["walk"])
    result = {"fit_args": fit_args, "config": str(args.config),
              "smoother_config": str(args.smoother_config), "rows": rows,
              "summary": summarize(rows, estimators)}  # fmt: skip
    print(f"{len(rows)} held-out walks, fit args: {' '.join(fit_args) or '(none)'}")
    for est, s in result["summary"].items():
        print(f"{est}: median {s['median_m']:.4f} m, mean {s['mean_m']:.4f} m, "
              f"failed {s['failed']}")  # fmt: skip
    if baseline is not None:
        result["baseline"] = {"folder": str(args.baseline), "fit_args": baseline["fit_args"]}
        for est in estimators:
            key = f"{est}_m"
            cmp = paired(_errors(rows, key), _errors(baseline["rows"], key))
            result["baseline"][est] = cmp
            lo, hi = cmp["median_difference_ci90_m"]
            print(f"{est} vs {args.baseline}: {cmp['wins']} wins, {cmp['losses']} losses, "
                  f"{cmp['ties']} ties; median difference {1e3 * cmp['median_difference_m']:+.1f}"
                  f" mm (90 % CI {1e3 * lo:+.1f} … {1e3 * hi:+.1f})")  # fmt: skip
    path = args.out / "crossval.json"
    write_text_atomic(path, json_text(result, str(path)))
    return 0
