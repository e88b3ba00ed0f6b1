"""``pdr simulate --preset P --out DIR``: write a simulated foot-mounted IMU-array walk.

The simulator (torch) is imported in :func:`run`; the choices below are its names, kept here so
that ``pdr simulate --help`` starts fast (``tests/integration/test_cli_startup.py`` checks them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pdr.data.atomic import check_output_dir, refuse_overwriting
from pdr.errors import PdrError

HELP = "simulate a foot-mounted IMU-array walk (exact reference, stance labels, true biases)"
PATHS = ("rectangle", "straight", "figure8", "random", "stairs")  # pdr.sim.paths.PATHS
SPEEDS = ("slow", "normal", "fast", "run")  # pdr.sim.gait.SPEEDS
BIASES = ("paper-like", "calibrated", "none")  # pdr.sim.sensors.BIAS_PRESETS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the preset, gait, sensor-error and output options."""
    parser.add_argument("--preset", required=True, choices=PATHS, help="the path walked")
    parser.add_argument(
        "--biases",
        choices=BIASES,
        help="sensor bias preset (default: paper-like for rectangle, else calibrated)",
    )
    parser.add_argument("--speed", choices=SPEEDS, default="normal", help="gait speed")
    parser.add_argument("--laps", type=int, help="laps of a closed path, flights of stairs")
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="about this many seconds of walk (overrides --laps)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=200.0,
        metavar="HZ",
        help="sample rate, 100 to 1000 Hz (default 200)",
    )
    parser.add_argument(
        "--array",
        default="mimu22bt",
        metavar="NAME|FILE",
        help="array preset (mimu22bt, mimu4444, single) or array.json",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--jitter",
        type=float,
        default=0.0,
        metavar="S",
        help="standard deviation of the sampling instants, s",
    )
    parser.add_argument(
        "--drop",
        type=float,
        default=0.0,
        metavar="P",
        help="probability that a sample (row) is lost",
    )
    parser.add_argument(
        "--format",
        choices=("csv", "parquet"),
        default="csv",
        help="table format of the walk (default csv)",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="walk directory to write")


def run(args: argparse.Namespace) -> int:
    """Simulate the walk, write it to ``--out`` and print a one-line summary."""
    from pdr.data.array import load_array
    from pdr.data.io import walk_files, write_walk
    from pdr.sim.presets import default_biases, simulate_preset
    from pdr.sim.sensors import SensorConfig

    check_output_dir(args.out)
    refuse_overwriting(walk_files(args.out), [p for p in [Path(args.array)] if p.is_file()])
    try:
        sensors = SensorConfig(jitter=args.jitter, drop=args.drop)
        if args.laps is not None and args.laps < 1:
            raise ValueError(f"--laps must be >= 1, got {args.laps}")
        walk = simulate_preset(
            args.preset,
            laps=args.laps,
            speed=args.speed,
            biases=args.biases,
            rate=args.rate,
            array=load_array(args.array),
            seed=args.seed,
            duration=args.duration,
            sensors=sensors,
        )
    except ValueError as e:
        raise PdrError(str(e)) from None
    write_walk(walk, args.out, args.format)
    p = walk.ref_p
    dist = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    biases = args.biases or default_biases(args.preset)
    print(f"wrote {args.out}")
    print(
        f"{walk.name}: {walk.n_samples} samples, {walk.duration:.1f} s at {args.rate:g} Hz, "
        f"{walk.n_sensors} sensors ({walk.array.name}), {dist:.1f} m walked, "
        f"stance {100 * walk.stance.mean():.0f} %, biases {biases}, "
        f"end-start {np.linalg.norm(p[-1] - p[0]):.2f} m"
    )
    return 0
