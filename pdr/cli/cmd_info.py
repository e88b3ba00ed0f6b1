"""``pdr info WALK``: validate a walk directory, summarise it and say what to check.

Besides the reader's own checks (:func:`pdr.data.read_walk`, which refuses what it cannot use,
e.g. an accelerometer in g): the sampling (median rate, jitter, gaps), the units' plausibility
(|acc| at stance against gravity, the gyro's range), the stance share by the shipped learned
detector, and a list of suspected problems, then the command to run next.
"""

from __future__ import annotations

import argparse
import json
import shlex
import warnings

import numpy as np

from pdr.data.validate import GAP_FACTOR, JITTER_FRACTION
from pdr.data.walk import Walk
from pdr.detect.registry import detect_stance
from pdr.errors import PdrError

HELP = (
    "validate a walk and say what to check: rate, jitter, gaps, units, stance share by the "
    "learned detector, what the value screens repaired, suspected problems"
)
# |acc| at stance (the foot at rest) is gravity: the 38 pyshoe VICON and 5 koroglu walks read
# 9.80-9.86 m/s² there (median per walk, stance by the shipped detector). Further than this
# fraction from gravity is a scale error or wrong units.
ACC_STANCE_TOL = 0.02
GYRO_FOOT_MAX = 25.0  # rad/s, about the most a foot turns (sprinting); those walks: p99 <= 11.4
# The learned detector's stance share on those walks: 22-53 %; outside this range is unusual.
STANCE_SHARE = (0.1, 0.8)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the positional WALK, ``--json`` and ``--no-detect``."""
    parser.add_argument("walk", metavar="WALK", help="walk directory (imu.csv/parquet, array.json)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--no-detect",
        action="store_true",
        help="skip the learned detector (stance share; |acc| at stance then from the labels)",
    )


def _path_length(p: np.ndarray) -> float | None:
    """Sum of the steps between consecutive finite rows of ``p (N, d)`` (None under 2 rows)."""
    p = p[np.isfinite(p).all(axis=1)]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) >= 2 else None


def _floats(a) -> list[float | None]:
    """JSON-ready floats, None for NaN (a dropped sensor)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(a, dtype=float)]


def _sampling(t: np.ndarray) -> dict:
    """Median period, jitter (period std and largest deviation, fractions of the median), gaps."""
    dt = np.diff(t)
    med = float(np.median(dt))
    gaps = np.flatnonzero(dt > GAP_FACTOR * med)
    j = int(np.argmax(dt))
    return {
        "period_median_s": med,
        "jitter_std_fraction": float(np.std(dt) / med),
        "jitter_max_fraction": float(np.abs(dt / med - 1.0).max()),
        "gaps": int(gaps.size),
        "largest_gap_s": float(dt[j]) if gaps.size else None,
        "largest_gap_at_s": float(t[j + 1]) if gaps.size else None,
    }


def _detected(walk: Walk) -> dict:
    """The stance found by the shipped learned detector (its card's threshold, as pdr run)."""
    try:
        r = detect_stance(walk, "learned")
    except PdrError as e:
        return {"detector": "learned", "error": str(e)}
    return {
        "detector": "learned",
        "threshold": r.threshold,
        "fraction": r.fraction,
        "phases": r.n_phases,
        "mask": r.stance,
    }


def _units(walk: Walk, stance: np.ndarray | None) -> dict:
    """Per sensor: median |acc| (all samples, at stance), |gyr| 99th percentile and maximum."""
    acc = np.linalg.norm(walk.acc, axis=2)  # (T, K)
    gyr = np.linalg.norm(walk.gyr, axis=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns of dropped sensors
        at_rest = None if stance is None or not stance.any() else np.nanmedian(acc[stance], 0)
        return {
            "acc_norm_median_m_s2": _floats(np.nanmedian(acc, 0)),
            "acc_norm_at_stance_m_s2": None if at_rest is None else _floats(at_rest),
            "gyro_norm_p99_rad_s": _floats(np.nanpercentile(gyr, 99, 0)),
            "gyro_norm_max_rad_s": _floats(np.nanmax(gyr, 0)),
        }


def summarize(walk: Walk, path: str, detect: bool = True) -> dict:
    """The summary :func:`run` prints, as a JSON-ready dict (units in the key names).

    Args:
        walk: the walk.
        path: its table file, for the summary.
        detect: run the shipped learned detector (``detected_stance``; |acc| at its stance).
    """
    from pdr.data.io import walk_to_frame

    dt = np.diff(walk.t)
    ref = walk.ref_p
    nan = walk_to_frame(walk).isna().sum()
    detected = _detected(walk) if detect else None
    mask = None if detected is None else detected.pop("mask", None)
    stance, which = (mask, "detected") if mask is not None else (walk.stance, "labels")
    s = {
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
        **_sampling(walk.t),
        **_units(walk, stance),
        "units_stance": None if stance is None else which,
        "detected_stance": detected,
    }
    s["gravity_used_m_s2"] = walk.gravity()
    s["problems"] = problems(s)
    return s


def problems(s: dict) -> list[str]:
    """Suspected problems of a summary (:func:`summarize`), one sentence each."""
    found = []
    nan = {c: n for c, n in s["nan_counts"].items() if c.startswith(("gyr", "acc"))}
    if nan:
        cols = ", ".join(f"{c} {n}" for c, n in list(nan.items())[:6])
        found.append(
            f"NaN sensor readings ({cols}{', …' if len(nan) > 6 else ''}): samples "
            "not measured, which the estimators bridge"
        )
    if s["gaps"]:
        found.append(
            f"{s['gaps']} gap(s) longer than {GAP_FACTOR} periods, the largest "
            f"{s['largest_gap_s']:.4g} s before t = {s['largest_gap_at_s']:.6g} s"
        )
    if s["jitter_max_fraction"] > JITTER_FRACTION:
        found.append(
            f"irregular sampling: periods up to {s['jitter_max_fraction']:.0%} from the "
            f"median (std {s['jitter_std_fraction']:.1%}); the estimators use the "
            "actual time stamps"
        )
    screens = [f"{g['count']} glitch(es) in {g['column']}" for g in s["glitches"]]
    screens += [f"sensor {i} dead" for i in s["dropped_sensors"]]
    screens += [f"{c['column']} clipped" for c in s["clipped"]]
    screens += [f"sensor {i} gyro scale" for i in s["gyro_scale"]]
    if screens:
        found.append(f"the value screens repaired readings ({', '.join(screens)}): see above")
    g = s["gravity_used_m_s2"]
    for i, a in enumerate(s["acc_norm_at_stance_m_s2"] or []):
        if a is not None and abs(a / g - 1.0) > ACC_STANCE_TOL:
            found.append(
                f"accelerometer {i}: |acc| at stance is {a:.4g} m/s², gravity {g:.4g} "
                f"({a / g - 1:+.1%}): a scale error or wrong units"
            )
    for i, w in enumerate(s["gyro_norm_p99_rad_s"]):
        if w is not None and w > GYRO_FOOT_MAX:
            found.append(
                f"gyroscope {i}: 99th percentile of |gyr| {w:.4g} rad/s, faster than "
                f"a foot turns (~{GYRO_FOOT_MAX:g} rad/s): units or glitches?"
            )
    d = s["detected_stance"]
    if d is not None and "error" in d:
        found.append(f"the learned detector failed: {d['error']}")
    elif d is not None and d["phases"] == 0:
        found.append(
            "the learned detector finds no stance phase: the smoother needs them; is "
            "the IMU on the foot? (try pdr detect --detector shoe)"
        )
    elif d is not None and not STANCE_SHARE[0] <= d["fraction"] <= STANCE_SHARE[1]:
        found.append(
            f"the learned detector finds stance in {d['fraction']:.0%} of the samples: "
            "unusual for walking; check the stance with pdr detect and pdr plot"
        )
    return found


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
        f"{s['period_max_s'] * 1e3:.3f} ms, jitter {s['jitter_std_fraction']:.2%} (period std)",
        f"gaps:       {s['gaps']} longer than {GAP_FACTOR} periods, the largest "
        f"{s['largest_gap_s']:.4g} s"
        if s["gaps"]
        else "gaps:       none",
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
        *_check_lines(s),
    ]
    return "\n".join(line for line in lines if line is not None)


def _check_lines(s: dict) -> list[str]:
    """Units, detected stance, problems and the next command."""

    def per_sensor(values, fmt):
        return ", ".join("–" if v is None else format(v, fmt) for v in values)

    at = s["acc_norm_at_stance_m_s2"]
    acc = f"|acc| median {per_sensor(s['acc_norm_median_m_s2'], '.4g')} m/s²"
    if at is not None:
        acc += (
            f", at stance ({s['units_stance']}) {per_sensor(at, '.4g')} m/s² "
            f"(gravity {s['gravity_used_m_s2']:.4g})"
        )
    gyr = (
        f"|gyr| 99th percentile {per_sensor(s['gyro_norm_p99_rad_s'], '.3g')} rad/s, max "
        f"{per_sensor(s['gyro_norm_max_rad_s'], '.3g')} rad/s"
    )
    d = s["detected_stance"]
    if d is None:
        detected = "detected:   not run (--no-detect)"
    elif "error" in d:
        detected = f"detected:   the learned detector failed: {d['error']}"
    else:
        detected = (
            f"detected:   stance {d['fraction']:.1%} of samples, {d['phases']} phases "
            f"(learned detector, threshold {d['threshold']:.4g})"
        )
    found = s["problems"]
    return [
        f"units:      {acc}",
        f"            {gyr}",
        detected,
        "problems:   " + ("none found" if not found else f"{len(found)}"),
        *(f"  - {p}" for p in found),
        f"next:       {s['next']}",
    ]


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
    from pdr.data.io import read_walk, walk_source

    walk = read_walk(args.walk)
    s = summarize(walk, str(walk_source(args.walk)), detect=not args.no_detect)
    s["next"] = f"pdr run {shlex.quote(args.walk)} --out DIR"
    print(json.dumps(s, indent=1) if args.json else _text(s))
    return 0
