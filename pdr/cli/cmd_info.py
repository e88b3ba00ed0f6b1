"""``pdr info WALK``: validate a walk directory and summarise it."""

from __future__ import annotations

import argparse
import json

import numpy as np

from pdr.data.io import read_walk, walk_source, walk_to_frame
from pdr.data.walk import Walk

HELP = (
    "validate a walk directory and print a summary (samples, rate, sensors, reference, what the "
    "value screens repaired)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the positional WALK and ``--json``."""
    parser.add_argument("walk", metavar="WALK", help="walk directory (imu.csv/parquet, array.json)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _path_length(p: np.ndarray) -> float | None:
    """Sum of the steps between consecutive finite rows of ``p (N, d)`` (None under 2 rows)."""
    p = p[np.isfinite(p).all(axis=1)]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) >= 2 else None


def summarize(walk: Walk, path: str) -> dict:
    """The summary :func:`run` prints, as a JSON-ready dict (units in the key names)."""
    dt = np.diff(walk.t)
    ref = walk.ref_p
    nan = walk_to_frame(walk).isna().sum()
    return {
        "name": walk.name,
        "path": path,
        "samples": walk.n_samples,
        "duration_s": walk.duration,
        "rate_hz": walk.rate,
        "period_min_s": float(dt.min()),
        "period_max_s": float(dt.max()),
        "sensors": walk.n_sensors,
        "array": walk.array.name,
        "gravity_m_s2": walk.meta.get("gravity"),
        "stance_fraction": None if walk.stance is None else float(walk.stance.mean()),
        "ref_position": ref is not None,
        "ref_orientation": walk.ref_q is not None,
        "ref_position_fraction_2d": None
        if ref is None
        else float(np.isfinite(ref[:, :2]).all(axis=1).mean()),
        "ref_position_fraction_3d": None
        if ref is None
        else float(np.isfinite(ref).all(axis=1).mean()),
        "ref_orientation_fraction": None
        if walk.ref_q is None
        else float(np.isfinite(walk.ref_q).all(axis=1).mean()),
        "ref_distance_2d_m": None if ref is None else _path_length(ref[:, :2]),
        "ref_distance_3d_m": None if ref is None else _path_length(ref),
        "true_gyro_bias": walk.bias_g is not None,
        "true_accel_bias": walk.bias_a is not None,
        "extra_columns": list(walk.extra),
        "nan_counts": {c: int(n) for c, n in nan.items() if n},
        **_screen(walk.screen),
    }


def _screen(report: dict) -> dict:
    """The reader's value-screen findings, JSON-ready (rows 1-based, as in messages)."""
    return {
        "glitches": [
            {"column": g["column"], "count": len(g["rows"]), "rows": (g["rows"][:10] + 1).tolist()}
            for g in report.get("glitches", [])
        ],
        "dropped_sensors": {str(i): r for i, r in report.get("dropped", {}).items()},
        "clipped": report.get("clipped", []),
        "gyro_scale": {str(i): f for i, f in report.get("gyro_scale", {}).items()},
        "gyro_scale_corrected": report.get("gyro_scale_corrected", False),
    }


def _text(s: dict) -> str:
    def num(x, fmt):
        return "–" if x is None else format(x, fmt)

    ref = "none"
    if s["ref_position"]:
        ref = (
            f"position in {s['ref_position_fraction_2d']:.1%} of samples (2-D), "
            f"{s['ref_position_fraction_3d']:.1%} (3-D); distance along it "
            f"{num(s['ref_distance_2d_m'], '.2f')} m (2-D), "
            f"{num(s['ref_distance_3d_m'], '.2f')} m (3-D)"
        )
    if s["ref_orientation"]:
        ref += f"; orientation in {s['ref_orientation_fraction']:.1%} of samples"
    biases = [n for n, k in (("gyro", "true_gyro_bias"), ("accel", "true_accel_bias")) if s[k]]
    nan = ", ".join(f"{c} {n}" for c, n in s["nan_counts"].items()) or "none"
    lines = [
        f"name:       {s['name']}",
        f"path:       {s['path']}",
        f"samples:    {s['samples']}, {s['duration_s']:.3f} s",
        f"rate:       {s['rate_hz']:.3f} Hz median, period {s['period_min_s'] * 1e3:.3f} to "
        f"{s['period_max_s'] * 1e3:.3f} ms",
        f"sensors:    {s['sensors']} ({s['array']})",
        f"gravity:    {num(s['gravity_m_s2'], '.5g')} m/s²" if s["gravity_m_s2"] else None,
        f"stance:     {num(s['stance_fraction'], '.1%')} of samples"
        if s["stance_fraction"] is not None
        else "stance:     not labeled",
        f"reference:  {ref}",
        f"true biases: {', '.join(biases) or 'none'}",
        f"extras:     {', '.join(s['extra_columns'])}" if s["extra_columns"] else None,
        f"NaN:        {nan}",
        *_screen_lines(s),
    ]
    return "\n".join(line for line in lines if line is not None)


def _screen_lines(s: dict) -> list[str]:
    lines = [
        f"glitches:   {g['column']}: {g['count']} reading(s) set to NaN, rows "
        + ", ".join(map(str, g["rows"][:5]))
        + (", …" if g["count"] > 5 else "")
        for g in s["glitches"]
    ]
    lines += [f"dropped:    sensor {i}, {reason}" for i, reason in s["dropped_sensors"].items()]
    lines += [
        f"clipped:    {c['column']}: {c['samples']} sample(s) at ±{c['level']:.4g} {c['unit']} "
        f"in {len(c['spans_s'])} span(s), from t = {c['spans_s'][0][0]:.6g} s"
        for c in s["clipped"]
    ]
    done = "divided out" if s["gyro_scale_corrected"] else "kept as read"
    lines += [
        f"gyro scale: sensor {i}: "
        + ", ".join(
            f"{a} {f - 1:+.1%}" for a, f in zip("xyz", fs, strict=True) if f == f and f != 1
        )
        + f" against the other sensors ({done})"
        for i, fs in s["gyro_scale"].items()
    ]
    return lines or [
        "screens:    nothing to repair (no glitch, dead sensor, clipping or gyro scale error)"
    ]


def run(args: argparse.Namespace) -> int:
    """Read (and so validate) the walk, print its summary."""
    walk = read_walk(args.walk)
    s = summarize(walk, str(walk_source(args.walk)))
    print(json.dumps(s, indent=1) if args.json else _text(s))
    return 0
