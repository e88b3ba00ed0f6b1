"""``pdr detect``: find the stance phases of a walk and write them as ``stance.csv``."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from pdr.data.atomic import check_output_file, refuse_overwriting
from pdr.detect.classical import WINDOW_MODES
from pdr.detect.postprocess import chain, close_gaps, min_stance
from pdr.detect.registry import DETECTORS, detect_stance
from pdr.detect.scores import score_stance
from pdr.errors import PdrError

HELP = "detect the stance (zero-velocity) phases of a walk and write stance.csv"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr detect``."""
    parser.add_argument("walk", help="walk directory (imu.csv/imu.parquet + array.json)")
    parser.add_argument(
        "--detector",
        default="shoe",
        metavar="NAME",
        help=f"{'|'.join(DETECTORS)} or the path of an .onnx stance model (default: shoe)",
    )
    parser.add_argument(
        "--threshold",
        type=float,
        metavar="G",
        help="decision threshold (default: the detector's own)",
    )
    parser.add_argument(
        "--window-mode",
        choices=WINDOW_MODES,
        default="sliding",
        help="classical detectors: pdr's centred sliding window, or pyshoe's published "
        "detectors (default: sliding)",
    )
    parser.add_argument(
        "--min-stance", type=float, metavar="S", help="drop stance phases shorter than S seconds"
    )
    parser.add_argument(
        "--close-gaps",
        type=float,
        metavar="S",
        help="fill swing gaps shorter than S seconds between stance phases (applied first)",
    )
    parser.add_argument("--out", required=True, help="stance.csv to write")


def run(args: argparse.Namespace) -> int:
    """Run ``pdr detect``."""
    from pdr.data.io import read_walk, walk_files
    from pdr.data.results import write_stance

    for name in ("min_stance", "close_gaps"):
        value = getattr(args, name)
        if value is not None and not value >= 0:
            raise PdrError(f"--{name.replace('_', '-')} must be a duration ≥ 0 s, got {value}")
    steps = []
    if args.close_gaps is not None:
        steps.append(close_gaps(args.close_gaps))
    if args.min_stance is not None:
        steps.append(min_stance(args.min_stance))
    check_output_file(args.out)
    inputs = walk_files(args.walk) + [p for p in [Path(args.detector)] if p.is_file()]
    refuse_overwriting([args.out], inputs)
    walk = read_walk(args.walk)
    result = detect_stance(
        walk,
        args.detector,
        threshold=args.threshold,
        window_mode=args.window_mode,
        postprocess=chain(*steps) if steps else None,
    )
    write_stance(args.out, walk.t, result.stance, result.p_stance)
    line = (
        f"{walk.name}: {result.detector} (threshold {result.threshold:.4g}): "
        f"stance {result.fraction:.1%} of {walk.n_samples} samples, {result.n_phases} phases"
    )
    if walk.stance is not None:
        s = score_stance(walk.t, result.stance, walk.stance)
        line += (
            f"; vs labels: F1 {s.f1:.3f} (precision {s.precision:.3f}, recall {s.recall:.3f}), "
            f"onset error {s.onset_error_s * 1e3:.0f} ms, "
            f"offset error {s.offset_error_s * 1e3:.0f} ms"
        )
    print(line)
    print(f"wrote {args.out}")
    if result.n_phases == 0:
        warnings.warn(
            f"{result.detector} found no stance phase in {walk.name}: the smoother refuses a walk "
            "without stance; try another detector or --threshold",
            stacklevel=1,
        )
    return 0
