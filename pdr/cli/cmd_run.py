"""``pdr run WALK --out DIR``: the whole job on one walk: detect → smooth → evaluate → plot.

Every stage is the ``pdr`` subcommand it prints (``pdr detect``, ``pdr smooth``, ``pdr evaluate``,
``pdr plot``), run in this process, so each step can be rerun or changed by hand; ``pdr demo``
runs its stages through the same :func:`run_stages`. ``DIR`` gets ``stance.csv`` (unless
``--stance``), ``trajectory.csv``, ``report.json`` and ``manifest.json`` (as ``pdr smooth``),
``metrics.json`` where the walk has a position reference, and ``trajectory.png``,
``biases.png`` and, with a reference, ``errors.png`` (matplotlib, the ``plot`` extra).
Exit status (``docs/cli.md``): 0 done and converged, 2 bad input (nothing computed), 3 results
written but the smoother did not converge.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import warnings
from pathlib import Path

from pdr.config import load_config
from pdr.data.atomic import MANIFEST, check_output_dir, refuse_overwriting
from pdr.detect.registry import DETECTORS, is_learned
from pdr.errors import PdrError
from pdr.resources import config_path

HELP = "the whole job on one walk: detect stance, smooth, plot, evaluate where it has a reference"
FIGURES = ("trajectory.png", "errors.png", "biases.png")  # what pdr plot may write
# The summary's error lines: (metrics.json key, label, scale, unit).
ERRORS = (
    ("ate_rmse_m", "position RMSE (ATE, 3-D)", 100.0, "cm"),
    ("ate_rmse_2d_m", "position RMSE (ATE, 2-D)", 100.0, "cm"),
    ("final_error_pct", "final-position error", 1.0, "% of distance"),
    ("heading_rmse_deg", "heading RMSE", 1.0, "deg"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr run``."""
    parser.add_argument("walk", metavar="WALK", help="walk directory (imu.csv/parquet, array.json)")
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (not the walk's own folder)"
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--detector", default="learned", metavar="NAME",
        help=f"{'|'.join(DETECTORS)} or PATH.onnx: the stance detector, its output written to "
        "DIR/stance.csv (default: learned, the shipped model)",
    )  # fmt: skip
    source.add_argument(
        "--stance", metavar="labels|FILE.csv",
        help="smooth with the walk's own stance labels or a stance.csv instead of detecting",
    )  # fmt: skip
    parser.add_argument(
        "--config", metavar="FILE",
        help="smoother YAML (default: configs/smoother/default.yaml, as pdr smooth; its learned "
        "threshold and learned_soft apply to a learned --detector). For a real single-IMU walk "
        "with a learned detector, configs/smoother/real-single-imu-detected.yaml is the config "
        "tuned on real walks (docs/tuning.md)",
    )  # fmt: skip
    parser.add_argument("--max-iter", type=int, metavar="N", help="most smoother iterations")
    parser.add_argument("--no-plot", action="store_true", help="skip the figures")


def step(argv: list[str]) -> int:
    """Print one ``pdr`` subcommand as ``$ pdr ...`` and run it in this process.

    Its errors propagate (``pdr: error: ...``, exit 2, from the outer :func:`pdr.cli.main.main`).

    Returns:
        The stage's exit status: 0, or 3 (results written, the walk did not converge).
    """
    from pdr.cli.main import build_parser

    print(f"\n$ pdr {shlex.join(argv)}", flush=True)
    args = build_parser(argv[0]).parse_args(argv)
    status = int(args._run(args) or 0)
    if status not in (0, 3):
        raise PdrError(f"stage `pdr {argv[0]}` failed with status {status}")
    return status


@contextlib.contextmanager
def _each_warning_once():
    """Show each warning's text once: every stage reads the walk again, and warns again."""
    shown, show = set(), warnings.showwarning

    def once(message, category, *args, **kwargs):
        if (str(message), category) not in shown:
            shown.add((str(message), category))
            show(message, category, *args, **kwargs)

    with warnings.catch_warnings():
        warnings.showwarning = once
        yield


def run_stages(
    walk: str,
    out: str,
    stance: str,
    *,
    detector: str | None = None,
    detect_args: tuple[str, ...] = (),
    smooth_args: tuple[str, ...] = (),
    max_iter: int | None = None,
    ekf: str | None = None,
    evaluate: bool = True,
    plot: bool = True,
) -> int:
    """Run the stages on one walk, each printed as its ``pdr`` command; the one pipeline.

    Args:
        walk: the walk directory.
        out: the smoother's output folder (``trajectory.csv``, ``report.json``, metrics, PNGs).
        stance: ``pdr smooth --stance``: labels or a stance.csv (the one ``detector`` writes).
        detector: run ``pdr detect --detector DETECTOR --out STANCE`` first (None: do not).
        detect_args: more options of ``pdr detect`` (e.g. ``--threshold``).
        smooth_args: more options of both ``pdr smooth`` runs (``--config``, ``--soft``).
        max_iter: ``--max-iter`` of the smoother.
        ekf: also run the EKF baseline into this folder (evaluated beside the smoother).
        evaluate: run ``pdr evaluate`` (metrics.json) on each estimate.
        plot: run ``pdr plot`` on the smoother's estimate.

    Returns:
        The smoother's exit status: 0 converged, 3 not converged (results written).
    """
    with _each_warning_once():
        if detector is not None:
            step(["detect", walk, "--detector", detector, *detect_args, "--out", stance])
        common = ["--stance", stance, *smooth_args]
        limit = [] if max_iter is None else ["--max-iter", str(max_iter)]
        status = step(["smooth", walk, *common, "--out", out, *limit])
        estimates = [out]
        if ekf is not None:
            step(["smooth", walk, *common, "--method", "ekf", "--out", ekf])
            estimates.append(ekf)
        if evaluate:
            for d in estimates:
                step(["evaluate", walk, d])
        if plot:
            step(["plot", walk, out])
    return status


def can_plot() -> bool:
    """Whether matplotlib imports; else one warning (the figures are skipped)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        warnings.warn(
            "matplotlib is not installed: no figures (install the 'plot' extra: "
            "pip install 'pdr[plot]')",
            stacklevel=2,
        )
        return False
    return True


def _check(args: argparse.Namespace) -> None:
    """Refuse bad options and outputs that would replace an input, before any work."""
    from pdr.data.io import walk_files

    if args.max_iter is not None and args.max_iter < 0:
        raise PdrError(f"--max-iter must be >= 0, got {args.max_iter}")
    if args.stance is not None and args.stance != "labels" and not args.stance.endswith(".csv"):
        raise PdrError(f"--stance takes labels or a stance .csv, not {args.stance!r}: use "
                       "--detector to detect")  # fmt: skip
    out = Path(args.out)
    if out.resolve() == Path(args.walk).resolve():
        raise PdrError(f"--out {out} is the walk's own folder: choose another output folder")
    check_output_dir(out)
    inputs = walk_files(args.walk) + [
        Path(p) for p in (args.stance, args.config, args.detector) if p and Path(p).is_file()
    ]
    outputs = [out / n for n in ("stance.csv", "trajectory.csv", "report.json", MANIFEST,
                                 "metrics.json", *FIGURES)]  # fmt: skip
    refuse_overwriting(outputs, inputs)


def _summary(walk, out: Path, detector: str | None, evaluated: bool) -> list[tuple[str, str]]:
    """The summary: duration, distance, stance, convergence, errors (where evaluated)."""
    from pdr.data.results import read_trajectory
    from pdr.metrics import evaluate

    report = json.loads((out / "report.json").read_text())
    if evaluated:
        metrics = json.loads((out / "metrics.json").read_text())
    else:
        metrics = evaluate(walk, read_trajectory(out / "trajectory.csv"))
    along = "reference" if evaluated else "estimate"
    source = report["stance"] if detector is None else f"detector {detector}, {report['stance']}"
    status = report["status"]
    solved = f"{status}, {report['iterations']} iterations"
    if status != "converged":
        solved = f"did not converge ({status}: {report['reason']}); see {out / 'report.json'}"
    lines = [
        ("duration", f"{walk.duration:.1f} s ({walk.n_samples} samples, {walk.rate:.4g} Hz)"),
        ("distance", f"{metrics['distance_m']:.2f} m (horizontal, along the {along})"),
        ("stance", f"{report['stance_fraction']:.1%} of samples ({source})"),
        ("smoother", solved),
        ("end to start", f"{metrics['loop_closure_m']:.2f} m (the estimate's last to first point)"),
    ]
    lines += [(label, f"{metrics[key] * scale:.3g} {unit}") for key, label, scale, unit in ERRORS
              if metrics.get(key) is not None]  # fmt: skip
    return lines


def run(args: argparse.Namespace) -> int:
    """Run ``pdr run``: check, read the walk, run the stages, print the summary."""
    from pdr.data.io import read_walk
    from pdr.smooth.config import SmootherConfig

    _check(args)
    cfg = load_config(SmootherConfig, args.config or config_path("smoother", "default.yaml"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the stages read it again and warn
        walk = read_walk(args.walk)
    out = Path(args.out)
    detector = None if args.stance else args.detector
    detect_args, smooth_args = [], ["--config", args.config] if args.config else []
    if detector is not None and is_learned(detector):
        # pdr smooth --stance learned would apply these; a stance.csv must carry them
        if cfg.stance.learned_threshold is not None:
            detect_args += ["--threshold", repr(cfg.stance.learned_threshold)]
        if cfg.stance.learned_soft:
            smooth_args.append("--soft")
    evaluated = walk.ref_p is not None
    plotted = not args.no_plot and can_plot()
    status = run_stages(
        args.walk, str(out), args.stance or str(out / "stance.csv"), detector=detector,
        detect_args=tuple(detect_args), smooth_args=tuple(smooth_args), max_iter=args.max_iter,
        evaluate=evaluated, plot=plotted,
    )  # fmt: skip
    lines = _summary(walk, out, detector, evaluated)
    width = max(len(label) for label, _ in lines) + 1
    print()
    for label, value in lines:
        print(f"{label + ':':<{width}} {value}")
    names = ["stance.csv"] if detector else []
    names += ["trajectory.csv", "report.json"] + (["metrics.json"] if evaluated else [])
    if plotted:
        names += [f for f in FIGURES if (out / f).is_file() and (evaluated or f != "errors.png")]
    print(f"\npdr run wrote {out.resolve()}: {', '.join(names)}")
    return status
