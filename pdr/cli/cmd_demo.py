"""``pdr demo``: the whole pipeline on the paper's trial, simulated, in one command.

simulate (10 laps of a 3.5 m × 1.5 m rectangle, MIMU22BT array, large linearly trending biases)
→ detect (the shipped learned detector) → smooth (MAP smoother with bias states) and the EKF
baseline → evaluate → plots. Each stage is the ``pdr`` subcommand it prints, so every step can be
rerun or changed by hand; after the simulation they are ``pdr run``'s stages
(:func:`pdr.cli.cmd_run.run_stages`), with the EKF added.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pdr.cli.cmd_run import can_plot, run_stages, step
from pdr.data.atomic import check_output_dir
from pdr.errors import PdrError

HELP = "simulate the paper's trial and run every stage on it (detect, smooth, evaluate, plot)"

# Printed in the summary table: (metrics.json key, label, scale, unit).
_SUMMARY = (
    ("ate_rmse_m", "position RMSE (ATE)", 100.0, "cm"),
    ("final_error_pct", "final-position error", 1.0, "% of distance"),
    ("heading_rmse_deg", "heading RMSE", 1.0, "deg"),
    ("bias_g_rmse_rad_s", "gyro bias RMSE, per sensor", 1.0, "rad/s"),
    ("bias_a_rmse_m_s2", "accel bias RMSE, per sensor", 1.0, "m/s²"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr demo``."""
    parser.add_argument("--out", default="pdr-demo", help="output folder (default: pdr-demo)")
    parser.add_argument("--laps", type=int, default=10, help="laps of the rectangle (default 10)")
    parser.add_argument("--seed", type=int, default=1, help="simulation seed (default 1)")
    parser.add_argument(
        "--detector", default="learned",
        help="stance detector for the smoother (default: the shipped learned model)",
    )  # fmt: skip
    parser.add_argument("--max-iter", type=int, metavar="N", help="most smoother iterations")


def _fmt(value, scale: float) -> str:
    if value is None:
        return "–"
    if isinstance(value, list):
        return ", ".join(f"{v * scale:.2g}" for v in value)
    return f"{value * scale:.3g}"


def run(args: argparse.Namespace) -> int:
    """Run the demo pipeline into ``--out``."""
    if args.laps < 1:
        raise PdrError(f"--laps must be >= 1, got {args.laps}")
    out = Path(args.out)
    check_output_dir(out)
    walk, stance = str(out / "walk"), str(out / "stance.csv")
    smoothed, ekf = str(out / "smoother"), str(out / "ekf")
    step(["simulate", "--preset", "rectangle", "--laps", str(args.laps), "--seed",
          str(args.seed), "--out", walk])  # fmt: skip
    plotted = can_plot()
    status = run_stages(walk, smoothed, stance, detector=args.detector, max_iter=args.max_iter,
                        ekf=ekf, plot=plotted)  # fmt: skip
    metrics = {d: json.loads((Path(d) / "metrics.json").read_text()) for d in (smoothed, ekf)}
    print(f"\n{'':38s} {'smoother':>34s} {'EKF baseline':>34s}")
    for key, label, scale, unit in _SUMMARY:
        row = [_fmt(metrics[d].get(key), scale) for d in (smoothed, ekf)]
        print(f"{label + ' (' + unit + ')':38s} {row[0]:>34s} {row[1]:>34s}")
    figures = ", *.png" if plotted else ""
    print(f"\npdr demo wrote {out.resolve()}: walk/, stance.csv, smoother/ (trajectory.csv, "
          f"report.json, metrics.json{figures}), ekf/")  # fmt: skip
    if status:
        print("pdr demo: the smoother did not converge (exit status 3): see "
              f"{Path(smoothed) / 'report.json'}")  # fmt: skip
    return status
