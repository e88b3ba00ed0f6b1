"""Screens of a walk's sensor values: glitches, dead sensors, array geometry, clipping.

:func:`screen_values` runs them (with the unit checks of :mod:`pdr.data.validate`) in
:func:`pdr.data.io.frame_to_walk`, so every reader gets them. Readings a screen finds wrong are
set to NaN (not measured) with a :class:`~pdr.data.validate.WalkFormatWarning`; what cannot be
repaired is a :class:`~pdr.errors.WalkFormatError`. The numbers below are documented in
``docs/walk-format.md`` ("What readers check and do"). Every screen is vectorized, O(T·K).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from pdr.data.validate import AXES, WalkFormatWarning, check_units
from pdr.data.walk import ArrayGeometry
from pdr.detect.postprocess import runs
from pdr.errors import WalkFormatError

# Glitches: no MEMS gyroscope reports more than ±4000 °/s (69.8 rad/s) and no high-g
# accelerometer more than ±400 g (3923 m/s²); a foot reaches ~25 rad/s and ~15 g (the real walks:
# 9.8 rad/s, 136 m/s²). A reading beyond these limits is not a measurement.
LIMITS = {"gyr": 100.0, "acc": 4000.0}  # rad/s (≈ 5730 °/s), m/s² (≈ 408 g), per component
GLITCH_MAX_FRACTION = 0.02  # a sensor with more samples beyond the limits is refused
# Dead: a triple exactly unchanged for DEAD_MIN_S while another sensor's changes in at least
# half of those steps (noise changes a live reading every sample), or unchanged in
# DEAD_FRACTION of all steps, or never measured.
DEAD_MIN_S = 1.0
DEAD_FRACTION = 0.9
# Geometry: gyros rotated into B by R_SBᵀ see the same ω_B. Compared on samples where the
# sensors' median |ω| exceeds GEOMETRY_MOVING (at most GEOMETRY_SAMPLES of them, evenly
# spaced); a median angle above GEOMETRY_MAX_DEG is a wrong R_SB (biases and scale errors give
# ~1°; a swapped or mounted-wrong axis tens of degrees).
GEOMETRY_MOVING = 1.0  # rad/s
GEOMETRY_MAX_DEG = 10.0
GEOMETRY_MIN_SAMPLES = 50
GEOMETRY_SAMPLES = 20_000
# Gyro scale: each live gyro axis against what the other sensors see there (least squares
# through the origin over samples where that predicted rate exceeds GEOMETRY_MOVING); a factor
# further than GYRO_SCALE_MAX from 1 is a scale-factor error (calibrated MEMS gyros: ~0.1-0.5 %;
# a 2 % error on one of four sensors costs ~9x the ATE of a 30 s walk, docs/faults.md). With
# three or more live sensors the others outvote it and the factor is divided out; with two the
# data cannot tell which is wrong, so it is only reported.
GYRO_SCALE_MAX = 0.01
# Clipping: CLIP_MIN_RUN consecutive samples at exactly an axis's extreme value, where that
# extreme is at least a plausible range's size (the smallest ranges: ±125 °/s = 2.18 rad/s,
# ±2 g = 19.6 m/s²); with array.json's "range", any |value| >= CLIP_RANGE_FRACTION·range; in an
# array also a sample at the axis's extreme that the other sensors put beyond it by
# CLIP_ARRAY_MARGIN of its size.
CLIP_MIN_RUN = 3
CLIP_FLOOR = {"gyr": 2.0, "acc": 15.0}  # rad/s, m/s²
CLIP_RANGE_FRACTION = 0.999
CLIP_ARRAY_MARGIN = 0.1
UNITS = {"gyr": "rad/s", "acc": "m/s²"}
RANGE_COLUMN = {"gyr": 0, "acc": 1}  # in ArrayGeometry.ranges
_SHOWN = 5  # rows or spans named in a message


def _rows(idx: np.ndarray) -> str:
    """1-based data rows of 0-based indices: the first few and the count."""
    shown = ", ".join(str(i + 1) for i in idx[:_SHOWN])
    return shown + (f", … ({len(idx)} rows)" if len(idx) > _SHOWN else "")


def _extremes(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(K, 3)`` per column max and min over the finite values (NaN where there is none)."""
    return np.fmax.reduce(x, axis=0), np.fmin.reduce(x, axis=0)


def find_glitches(data: dict[str, np.ndarray]) -> dict[str, np.ndarray | None]:
    """``(T, K, 3)`` bool per kind (``gyr``, ``acc``): readings beyond :data:`LIMITS` (or None)."""
    out = {}
    for kind, x in data.items():
        hi, lo = _extremes(x)
        cols = (hi > LIMITS[kind]) | (lo < -LIMITS[kind])
        out[kind] = None
        if cols.any():
            out[kind] = np.zeros(x.shape, dtype=bool)
            out[kind][:, cols] = np.abs(x[:, cols]) > LIMITS[kind]
    return out


def _glitch_report(glitch: dict, t_len: int, source: str) -> list[dict]:
    """Refuse sensors with too many glitches; the glitches per column otherwise."""
    out, per_sensor = [], {}
    for kind, mask in glitch.items():
        if mask is None:
            continue
        hit = mask.any(-1)
        for i in np.flatnonzero(hit.any(0)):
            per_sensor[i] = per_sensor.get(i, 0) | hit[:, i]
            for j in np.flatnonzero(mask[:, i].any(0)):
                out.append(
                    {"column": f"{kind}{i}_{AXES[j]}", "rows": np.flatnonzero(mask[:, i, j])}
                )
    for i, rows in sorted(per_sensor.items()):
        if (n := int(rows.sum())) > GLITCH_MAX_FRACTION * t_len:
            first = next(g for g in out if g["column"][3:].startswith(f"{i}_"))
            raise WalkFormatError(
                source,
                f"sensor {i}: {n} of {t_len} samples ({n / t_len:.1%}) hold readings beyond what "
                f"any sensor reports (|gyr| > {LIMITS['gyr']:g} rad/s, |acc| > "
                f"{LIMITS['acc']:g} m/s²): more than {GLITCH_MAX_FRACTION:.0%} is not a glitch "
                "but a broken or mis-scaled column",
                column=first["column"],
                row=int(first["rows"][0]) + 1,
            )
    return out


def find_dead(t: np.ndarray, data: dict[str, np.ndarray]) -> dict[int, str]:
    """Dead sensors (see :data:`DEAD_MIN_S`), sensor → reason."""
    k = data["gyr"].shape[1]
    dead: dict[int, str] = {}
    names = {"gyr": "gyroscope", "acc": "accelerometer"}
    min_steps = min(DEAD_FRACTION * (len(t) - 1), DEAD_MIN_S / np.diff(t).max())
    for kind, x in data.items():
        hi, _ = _extremes(x)
        same = x[1:, :, 0] == x[:-1, :, 0]  # (T-1, K): x unchanged, needed for a frozen triple
        count = same.sum(0)
        others = None
        for i in range(k):
            if i in dead:
                continue
            if np.isnan(hi[i]).all():
                dead[i] = f"its {names[kind]} has no reading"
                continue
            if count[i] < min_steps:
                continue
            frozen = (x[1:, i] == x[:-1, i]).all(-1)
            if frozen.mean() >= DEAD_FRACTION:
                dead[i] = (
                    f"its {names[kind]} reads the same values in {frozen.mean():.0%} of the samples"
                )
                continue
            if k == 1:
                continue
            if others is None:  # steps up to each sample in which another sensor's x changed
                changing = ~same & np.isfinite(x[1:, :, 0])
                moved = changing.sum(1, keepdims=True) - changing > 0
                others = np.concatenate([np.zeros((1, k)), np.cumsum(moved, axis=0)])
            s, e = runs(frozen)
            long = (t[e] - t[s] >= DEAD_MIN_S) & (others[e, i] - others[s, i] >= (e - s) / 2)
            if long.any():
                j = np.flatnonzero(long)[np.argmax((e - s)[long])]
                values = ", ".join(f"{v:.4g}" for v in x[s[j], i])
                dead[i] = (
                    f"its {names[kind]} reads exactly ({values}) for {t[e[j]] - t[s[j]]:.3g} s "
                    f"(t = {t[s[j]]:.6g} to {t[e[j]]:.6g} s) while the other sensors move"
                )
    return dict(sorted(dead.items()))


def body_gyro(gyr: np.ndarray, r_sb: np.ndarray) -> np.ndarray:
    """``(N, K, 3)`` each sensor's gyro rotated into B: ``R_SB,iᵀ y_i``."""
    return np.einsum("kji,nkj->nki", r_sb, gyr)


def check_geometry(gyr: np.ndarray, array: ArrayGeometry, live: list[int], source: str) -> None:
    """Refuse an array whose gyros, rotated into B by R_SBᵀ, disagree (see GEOMETRY_MAX_DEG)."""
    if len(live) < 2:
        return
    step = max(1, len(gyr) // GEOMETRY_SAMPLES)
    w = body_gyro(gyr[::step, live], array.r_sb[live])  # (N, K, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows
        moving = np.nanmedian(np.linalg.norm(w, axis=2), axis=1) > GEOMETRY_MOVING
        if moving.sum() < GEOMETRY_MIN_SAMPLES:
            return
        w = w[moving]
        # each against the others: the other one of a pair, else the array's median
        ref = w[:, ::-1] if len(live) == 2 else np.nanmedian(w, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = (w * ref).sum(-1) / (np.linalg.norm(w, axis=2) * np.linalg.norm(ref, axis=2))
        angle = np.degrees(np.nanmedian(np.arccos(np.clip(cos, -1.0, 1.0)), axis=0))
    bad = [(live[j], angle[j]) for j in np.flatnonzero(angle > GEOMETRY_MAX_DEG)]
    if not bad:
        return
    where = str(Path(source).with_name("array.json"))
    n = int(moving.sum())
    if len(live) == 2:
        raise WalkFormatError(
            where,
            f"sensors {live[0]} and {live[1]}: their gyros rotated by R_SB disagree by "
            f"{bad[0][1]:.0f}° (median over {n} moving samples): R_SB or the axes of one of them "
            "are wrong (with two sensors the data cannot tell which)",
        )
    raise WalkFormatError(
        where,
        "; ".join(
            f"sensor {i}: its gyro rotated by R_SB disagrees with the others by {a:.0f}°"
            for i, a in bad
        )
        + f" (median over {n} moving samples): R_SB or its axes are wrong",
    )


def find_gyro_scale(gyr: np.ndarray, array: ArrayGeometry, live: list[int]) -> dict[int, list]:
    """Gyro axes whose scale disagrees with the other sensors' by more than GYRO_SCALE_MAX.

    Args:
        gyr: ``(T, K, 3)`` rad/s, in each sensor's frame (NaN: not measured).
        array: the geometry.
        live: the sensors to compare (at least two).

    Returns:
        ``{sensor: [factor_x, factor_y, factor_z]}`` (1.0 where an axis agrees, NaN where it had
        too few moving samples) for every sensor with an axis off by more than GYRO_SCALE_MAX.
    """
    if len(live) < 2:
        return {}
    step = max(1, len(gyr) // GEOMETRY_SAMPLES)
    y = gyr[::step, live]
    w = body_gyro(y, array.r_sb[live])
    found = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN medians
        for j, i in enumerate(live):
            others = np.delete(w, j, axis=1)
            pred = np.nanmedian(others, axis=1) @ array.r_sb[i].T  # (N, 3) in S_i
            use = np.isfinite(pred) & np.isfinite(y[:, j]) & (np.abs(pred) > GEOMETRY_MOVING)
            num = np.where(use, y[:, j] * pred, 0.0).sum(0)
            den = np.where(use, pred * pred, 0.0).sum(0)
            factor = np.where(use.sum(0) >= GEOMETRY_MIN_SAMPLES, num / np.where(den > 0, den, 1),
                              np.nan)  # fmt: skip
            if (np.abs(factor - 1.0) > GYRO_SCALE_MAX).any():
                off = np.abs(factor - 1.0) > GYRO_SCALE_MAX
                found[i] = np.where(off, factor, np.where(np.isnan(factor), np.nan, 1.0)).tolist()
    return found


def _lever(omega: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` ``[α]× + [ω]×²``: the lever-arm acceleration of a point p is ``A p``."""

    def skew(v):
        z = np.zeros(v.shape[0])
        return np.stack(
            [z, -v[:, 2], v[:, 1], v[:, 2], z, -v[:, 0], -v[:, 1], v[:, 0], z], axis=1
        ).reshape(-1, 3, 3)

    w = skew(omega)
    return skew(alpha) + w @ w


def _predict(t, data, array, live, kind, i, rows):
    """``(n, 3)`` sensor i's readings at ``rows`` as the other live sensors see them (median).

    Gyro: ``R_SB,i ω_B``; accelerometer: ``R_SB,i (R_SB,jᵀ y_j + A (p_i - p_j))`` with the lever
    matrix ``A`` from the array's median ω_B and its finite difference α_B.
    """
    others = [j for j in live if j != i]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN medians
        if kind == "gyr":
            w = body_gyro(data["gyr"][rows][:, others], array.r_sb[others])
            return np.nanmedian(w, axis=1) @ array.r_sb[i].T
        near = np.unique(np.clip(np.concatenate([rows - 1, rows, rows + 1]), 0, len(t) - 1))
        omega = np.nanmedian(body_gyro(data["gyr"][near][:, live], array.r_sb[live]), axis=1)
        pos = np.searchsorted(near, rows)
        lo, hi = np.maximum(pos - 1, 0), np.minimum(pos + 1, len(near) - 1)
        dt = t[near[hi]] - t[near[lo]]
        alpha = (omega[hi] - omega[lo]) / np.where(dt > 0, dt, np.inf)[:, None]
        f_b = body_gyro(data["acc"][rows][:, others], array.r_sb[others])  # f_B + A p_j
        f_b += np.einsum("nab,kb->nka", _lever(omega[pos], alpha), array.p_b[i] - array.p_b[others])
        return np.nanmedian(f_b, axis=1) @ array.r_sb[i].T


Index = tuple[np.ndarray, np.ndarray, np.ndarray]  # rows, sensors, axes of (T, K, 3) readings


def _nonzero(mask: np.ndarray) -> Index:
    """``np.nonzero`` of a sparse ``(T, K, 3)`` mask, fast (rows with a hit first)."""
    rows = np.flatnonzero(mask.reshape(len(mask), -1).any(1))
    r, sensors, axes = np.nonzero(mask[rows])
    return rows[r], sensors, axes


def _in_runs(key: np.ndarray, n: int) -> np.ndarray:
    """Which of the sorted integer ``key`` lie in runs of ``n`` or more consecutive values."""
    start = np.flatnonzero(np.diff(key, prepend=key[:1] - 2) != 1)
    length = np.diff(np.append(start, len(key)))
    return np.repeat(length >= n, length)


def _set_nan(data: dict, found: dict[str, Index]) -> dict:
    out = {}
    for kind, x in data.items():
        if found[kind][0].size:
            x = x.copy()
            x[found[kind]] = np.nan
        out[kind] = x
    return out


def find_clipping(
    t: np.ndarray, data: dict[str, np.ndarray], array: ArrayGeometry, live: list[int]
) -> dict[str, Index]:
    """Readings stuck at the sensor's range, per kind (see :data:`CLIP_MIN_RUN`)."""
    t_len = len(t)
    found, candidates = {}, {}
    for kind, x in data.items():
        hi, lo = _extremes(x)
        hi = np.where(hi >= CLIP_FLOOR[kind], hi, np.nan)  # NaN never compares equal
        lo = np.where(-lo >= CLIP_FLOOR[kind], lo, np.nan)
        at = x == hi
        at |= x == lo
        rows, sensors, axes = _nonzero(at)
        del at
        key = (sensors * 3 + axes) * t_len + rows
        order = np.argsort(key, kind="stable")
        rows, sensors, axes, key = rows[order], sensors[order], axes[order], key[order]
        run = _in_runs(key, CLIP_MIN_RUN) if key.size else np.zeros(0, dtype=bool)
        hit = [(rows[run], sensors[run], axes[run])]
        candidates[kind] = (rows[~run], sensors[~run], axes[~run])
        if array.ranges is not None:
            col = RANGE_COLUMN[kind]
            for i in np.flatnonzero(np.isfinite(array.ranges[:, col])):
                with np.errstate(invalid="ignore"):
                    over = np.abs(x[:, i]) >= CLIP_RANGE_FRACTION * array.ranges[i, col]
                r, j = np.nonzero(over)
                hit.append((r, np.full_like(r, i), j))
        found[kind] = tuple(np.concatenate(parts) for parts in zip(*hit, strict=True))
    if len(live) >= 2:
        cleaned = _set_nan(data, found)
        for kind, (rows, sensors, axes) in candidates.items():
            v = data[kind][rows, sensors, axes]
            extra = []
            for i in set(sensors.tolist()) & set(live):
                sel = np.flatnonzero(sensors == i)
                p = _predict(t, cleaned, array, live, kind, i, rows[sel])[
                    np.arange(sel.size), axes[sel]
                ]
                sel = sel[np.sign(v[sel]) * p >= np.abs(v[sel]) * (1 + CLIP_ARRAY_MARGIN)]
                extra.append((rows[sel], sensors[sel], axes[sel]))
            found[kind] = tuple(
                np.concatenate(parts) for parts in zip(found[kind], *extra, strict=True)
            )
    return found


def _clip_report(t: np.ndarray, found: dict[str, Index], data: dict) -> list[dict]:
    out = []
    for kind, (rows, sensors, axes) in found.items():
        for i, j in sorted(set(zip(sensors.tolist(), axes.tolist(), strict=True))):
            r = np.unique(rows[(sensors == i) & (axes == j)])
            mask = np.zeros(len(t), dtype=bool)
            mask[r] = True
            s, e = runs(mask)
            out.append({
                "sensor": i, "column": f"{kind}{i}_{AXES[j]}", "samples": int(r.size),
                "level": float(np.abs(data[kind][r, i, j]).min()), "unit": UNITS[kind],
                "spans_s": [[float(t[a]), float(t[b - 1])] for a, b in zip(s, e, strict=True)],
            })  # fmt: skip
    return out


def screen_values(
    t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, array: ArrayGeometry, source: str
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Run the value screens and the unit checks; return the repaired readings and a report.

    Order: glitches are found and set to NaN; the unit checks run on the rest (a deg/s gyro or
    an mg accelerometer is refused as such, not as glitches); a sensor with more than
    :data:`GLITCH_MAX_FRACTION` glitches is refused; dead sensors are dropped (all readings NaN;
    a single dead IMU, or an array without a live sensor, is refused); the geometry is checked
    (refused where wrong: it corrupts every lever-arm term); clipped readings are set to NaN; a
    gyro whose scale disagrees with the others' is reported and, with three or more live
    sensors, rescaled to theirs (:data:`GYRO_SCALE_MAX`).

    Args:
        t: ``(T,)`` s.
        gyr: ``(T, K, 3)`` rad/s.
        acc: ``(T, K, 3)`` m/s².
        array: the geometry (and the optional ranges).
        source: the table file, for messages.

    Returns:
        ``gyr``, ``acc`` (copies where changed) and the report ``{"glitches": [{"column",
        "rows"}], "dropped": {sensor: reason}, "clipped": [{"sensor", "column", "samples",
        "level", "unit", "spans_s"}], "gyro_scale": {sensor: [factor x, y, z]},
        "gyro_scale_corrected": bool}`` (rows 0-based).
    """
    data = {"gyr": gyr, "acc": acc}
    glitch = find_glitches(data)
    data = {kind: x if glitch[kind] is None else np.where(glitch[kind], np.nan, x)
            for kind, x in data.items()}  # fmt: skip
    check_units(t, data["gyr"], data["acc"], source)
    glitches = _glitch_report(glitch, len(t), source)
    k = gyr.shape[1]
    dropped = find_dead(t, data)
    if len(dropped) == k:
        what = "the IMU" if k == 1 else f"every sensor of the array ({k})"
        reasons = "; ".join(f"sensor {i}: {r}" for i, r in dropped.items())
        raise WalkFormatError(source, f"{what} is dead: {reasons}", column="gyr0_x")
    if dropped:
        data = {kind: x.copy() for kind, x in data.items()}
        for x in data.values():
            x[:, list(dropped)] = np.nan
    live = [i for i in range(k) if i not in dropped]
    check_geometry(data["gyr"], array, live, source)
    clipped = find_clipping(t, data, array, live)
    report = {"glitches": glitches, "dropped": dropped, "clipped": _clip_report(t, clipped, data)}
    data = _set_nan(data, clipped)
    report["gyro_scale"] = scale = find_gyro_scale(data["gyr"], array, live)
    report["gyro_scale_corrected"] = corrected = len(live) >= 3 and bool(scale)
    if corrected:
        data["gyr"] = data["gyr"].copy()
        for i, factor in scale.items():
            data["gyr"][:, i] /= np.nan_to_num(np.asarray(factor), nan=1.0)
    _warn(report, source)
    return data["gyr"], data["acc"], report


def _warn(report: dict, source: str) -> None:
    """One WalkFormatWarning per kind of finding."""
    msgs = []
    if g := report["glitches"]:
        listed = "; ".join(f"{c['column']} row(s) {_rows(c['rows'])}" for c in g)
        msgs.append(
            f"readings beyond what any sensor reports (|gyr| > {LIMITS['gyr']:g} rad/s, |acc| > "
            f"{LIMITS['acc']:g} m/s²), a sensor glitch, set to NaN (not measured): {listed}"
        )
    for i, reason in report["dropped"].items():
        msgs.append(
            f"sensor {i} is dead and dropped (its readings are left out, its biases are not "
            f"estimated): {reason}"
        )
    if c := report["clipped"]:
        listed = "; ".join(
            f"{r['column']}: {r['samples']} sample(s) at ±{r['level']:.4g} {r['unit']} in "
            f"{len(r['spans_s'])} span(s), t = "
            + ", ".join(f"{a:.6g}–{b:.6g} s" for a, b in r["spans_s"][:_SHOWN])
            + (", …" if len(r["spans_s"]) > _SHOWN else "")
            for r in c
        )
        msgs.append(
            f"clipped readings (stuck at the sensor's range) set to NaN (not measured): {listed}"
        )
    for i, factor in report["gyro_scale"].items():
        axes = ", ".join(f"{a} {f - 1:+.1%}" for a, f in zip(AXES, factor, strict=True)
                         if np.isfinite(f) and f != 1.0)  # fmt: skip
        done = "kept as read (with two sensors the data cannot tell which one is off)"
        if report["gyro_scale_corrected"]:
            done = "divided out (the other sensors agree)"
        msgs.append(
            f"sensor {i}: its gyroscope reads another scale than the other sensors ({axes}; over "
            f"{GYRO_SCALE_MAX:.0%}): a scale-factor error, {done}; calibrate the sensor"
        )
    for m in msgs:
        warnings.warn(f"{source}: {m}", WalkFormatWarning, stacklevel=5)
