"""Checks of a walk's columns and values against ``docs/walk-format.md``.

Errors (:class:`pdr.errors.WalkFormatError`) name the file, the column and the 1-based data row.
Irregular sampling and missing sensor values are legal and only warned about
(:class:`WalkFormatWarning`). The unit checks are heuristics that catch the two usual mistakes,
gyroscopes in deg/s and accelerometers in g or mg, and were tuned to pass every real walk of the
public datasets (running and crawling included).
"""

from __future__ import annotations

import difflib
import re
import warnings
from typing import TYPE_CHECKING

import numpy as np

from pdr.errors import WalkFormatError

if TYPE_CHECKING:
    import pandas as pd

AXES = ("x", "y", "z")
REF_P = ("ref_px", "ref_py", "ref_pz")
REF_Q = ("ref_qw", "ref_qx", "ref_qy", "ref_qz")
# Per-sensor column groups: prefix -> what it holds (for messages).
SENSOR_GROUPS = {
    "gyr": "gyroscope",
    "acc": "accelerometer",
    "bg": "true gyroscope bias",
    "ba": "true accelerometer bias",
}
SENSOR_COLUMN = re.compile(r"^(gyr|acc|bg|ba)(\d+)_([xyz])$")

# Sampling: a period further than this fraction from the median is jitter; a period longer than
# GAP_FACTOR median periods is a gap.
JITTER_FRACTION = 0.05
GAP_FACTOR = 1.5
# Units. A foot turns at up to ~15-25 rad/s (sprinting); the real walks reach 11 rad/s at the
# 99th percentile. In deg/s a normal walk's 99th percentile is several hundred.
GYR_P99_MAX = 40.0
# At rest (accelerometer vector steady for REST_WINDOW_S) a rad/s gyro reads its bias: median
# <= 0.11 rad/s on the real walks; in deg/s the same rest reads 0.5-6 (caught from ~1).
REST_WINDOW_S = 0.1
REST_STEADY = 0.02  # rms change of the acc vector in the window, fraction of its norm
REST_MIN_SAMPLES = 20
GYR_REST_MAX = 1.0
# Accelerometer norm (median over rest samples, else over all): ~9.8 in m/s², ~1 in g, ~1000 mg.
G_UNITS = (0.3, 3.0)
MG_UNITS = (300.0, 3000.0)
# The unit statistics use at most UNIT_ROWS samples: the whole walk up to that length (every
# public walk), else UNIT_BLOCKS evenly spaced contiguous blocks (rest windows stay whole).
UNIT_ROWS = 50_000
UNIT_BLOCKS = 50
# Time units: a median period above TIME_MAX_PERIOD s is no IMU's; where milli-, micro- or
# nanoseconds turn it into a rate of 10 Hz to 10 kHz, t is in that unit.
TIME_MAX_PERIOD = 0.5
TIME_UNITS = (("milliseconds", "1000"), ("microseconds", "1e6"), ("nanoseconds", "1e9"))
PLAUSIBLE_PERIOD = (1e-4, 0.1)  # s: 10 kHz to 10 Hz


class WalkFormatWarning(UserWarning):
    """A legal but suspicious walk.

    Irregular sampling, missing sensor values, a column name close to one of the format's.
    """


def sensor_columns(prefix: str, n_sensors: int) -> list[str]:
    """Column names ``{prefix}{i}_{x,y,z}`` for i = 0..K-1, sensor by sensor."""
    return [f"{prefix}{i}_{a}" for i in range(n_sensors) for a in AXES]


def known_columns(n_sensors: int) -> list[str]:
    """Every column name the format defines for K sensors."""
    names = ["t", "stance", *REF_P, *REF_Q]
    for prefix in SENSOR_GROUPS:
        names += sensor_columns(prefix, n_sensors)
    return names


def _close(name: str, candidates: list[str]) -> str | None:
    lower = {c.lower(): c for c in candidates}
    hit = difflib.get_close_matches(name.lower(), list(lower), n=1, cutoff=0.75)
    return lower[hit[0]] if hit else None


def check_columns(columns: list[str], n_sensors: int, source: str) -> None:
    """Check the header against the format for an array of ``n_sensors`` sensors.

    Raises:
        WalkFormatError: duplicated names; columns of sensors array.json does not list; sensors
            of array.json without columns; missing required columns (naming a close, misnamed
            column where there is one); incomplete ref_p/ref_q/bias groups.
    """
    seen = set()
    for c in columns:
        base = re.sub(r"\.\d+$", "", c)
        if c in seen or (base != c and base in columns):
            raise WalkFormatError(source, "column name appears twice", column=base)
        seen.add(c)
    ids = {}
    for c in columns:
        m = SENSOR_COLUMN.match(c)
        if m:
            ids.setdefault(int(m.group(2)), []).append(c)
    beyond = sorted(i for i in ids if i >= n_sensors)
    if beyond:
        cols = [c for i in beyond for c in ids[i]]
        raise WalkFormatError(
            source,
            f"columns for sensor(s) {', '.join(map(str, beyond))} ({', '.join(cols[:3])}"
            f"{', …' if len(cols) > 3 else ''}) but array.json lists {n_sensors} sensor(s) "
            f"(ids 0..{n_sensors - 1})",
            column=cols[0],
        )
    known = set(known_columns(n_sensors))
    unknown = [c for c in columns if c not in known]
    required = ["t"]
    for i in range(n_sensors):
        required += [f"{p}{i}_{a}" for p in ("gyr", "acc") for a in AXES]
    missing = [c for c in required if c not in seen]
    hints = [f"'{s}' → '{c}'" for c in missing if (s := _close(c, unknown))]
    no_columns = [
        i
        for i in range(n_sensors)
        if all(f"{p}{i}_{a}" not in seen for p in ("gyr", "acc") for a in AXES)
    ]
    if no_columns and not hints and len(no_columns) < n_sensors:
        have = [i for i in range(n_sensors) if i not in no_columns]
        raise WalkFormatError(
            source,
            f"array.json lists {n_sensors} sensors but the file has columns for sensor(s) "
            f"{', '.join(map(str, have))} only (none for {', '.join(map(str, no_columns))})",
            column=f"gyr{no_columns[0]}_x",
        )
    if missing:
        msg = f"missing required column(s) {', '.join(repr(c) for c in missing)}"
        if hints:
            msg += f"; misnamed? rename {', '.join(hints)}"
        raise WalkFormatError(source, msg, column=missing[0])
    for group, what in ((REF_P, "reference position"), (REF_Q, "reference orientation")):
        present = [c for c in group if c in seen]
        if present and len(present) < len(group):
            lost = [c for c in group if c not in seen]
            raise WalkFormatError(
                source,
                f"incomplete {what}: {', '.join(present)} without {', '.join(lost)}",
                column=lost[0],
            )
    for prefix in ("bg", "ba"):
        group = sensor_columns(prefix, n_sensors)
        present = [c for c in group if c in seen]
        if present and len(present) < len(group):
            lost = [c for c in group if c not in seen]
            raise WalkFormatError(
                source,
                f"incomplete {SENSOR_GROUPS[prefix]} columns: {', '.join(lost)} missing "
                f"({prefix}{{i}}_x..z are needed for every sensor)",
                column=lost[0],
            )
    absent = sorted(known - seen)  # a typo is close to a name the file lacks
    for c in unknown:
        if hit := _close(c, absent):
            warnings.warn(
                f"{source}: column {c!r} is not in the walk format and is kept as an extra "
                f"column (did you mean {hit!r}?)",
                WalkFormatWarning,
                stacklevel=4,
            )


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def check_values(df: pd.DataFrame, source: str, extras: list[str]) -> None:
    """Check the values of a frame whose header passed :func:`check_columns`.

    Args:
        df: the columns, one row per sample.
        source: the file, for messages.
        extras: the columns that are not the format's (non-numeric values allowed there).

    Raises:
        WalkFormatError: no samples; non-numeric values; ±inf anywhere; NaN in t; t not strictly
            increasing; t in ms, µs or ns; stance not 0/1; a reference quaternion that is not
            unit norm.
    """
    import pandas as pd  # only here: importing this module (its constants) stays light

    if len(df) < 2:
        raise WalkFormatError(source, f"a walk needs at least 2 samples, found {len(df)}")
    for c in df.columns:
        col = df[c]
        if pd.api.types.is_bool_dtype(col):
            continue
        if not pd.api.types.is_numeric_dtype(col):
            if c in extras:
                continue
            num = pd.to_numeric(col, errors="coerce")
            row = _first((num.isna() & col.notna()).to_numpy())
            raise WalkFormatError(source, f"not a number: {col.iloc[row]!r}", column=c, row=row + 1)
        x = col.to_numpy(dtype=float)
        if np.isinf(x).any():
            row = _first(np.isinf(x))
            raise WalkFormatError(source, f"{x[row]} is not valid (±inf never is)", c, row + 1)
    t = df["t"].to_numpy(dtype=float)
    if np.isnan(t).any():
        raise WalkFormatError(
            source, "t is NaN (sample times are required)", "t", _first(np.isnan(t)) + 1
        )
    bad = ~(np.diff(t) > 0)
    if bad.any():
        i = _first(bad) + 1
        raise WalkFormatError(
            source,
            f"t must be strictly increasing: t = {float(t[i])!r} s is not after "
            f"t = {float(t[i - 1])!r} s of the row before",
            column="t",
            row=i + 1,
        )
    check_time_unit(t, source)
    if "stance" in df:
        s = df["stance"].to_numpy(dtype=float)
        bad = ~np.isin(s, (0.0, 1.0))
        if bad.any():
            row = _first(bad)
            raise WalkFormatError(
                source, f"stance must be 0 or 1, found {float(s[row]):g}", "stance", row + 1
            )
    if "ref_qw" in df:
        q = df[list(REF_Q)].to_numpy(dtype=float)
        err = np.abs(np.linalg.norm(q, axis=1) - 1.0)
        bad = err > 1e-3
        if bad.any():
            row = _first(bad)
            raise WalkFormatError(
                source,
                f"reference quaternion has norm {np.linalg.norm(q[row]):.6g}, not 1",
                column="ref_qw",
                row=row + 1,
            )


def check_time_unit(t: np.ndarray, source: str) -> None:
    """Refuse a ``t`` whose median period says milli-, micro- or nanoseconds (see TIME_UNITS)."""
    med = float(np.median(np.diff(t)))
    if med <= TIME_MAX_PERIOD:
        return
    for unit, per_s in TIME_UNITS:
        if PLAUSIBLE_PERIOD[0] <= med / float(per_s) <= PLAUSIBLE_PERIOD[1]:
            raise WalkFormatError(
                source,
                f"t looks like {unit}, not seconds: the median period is {med:.4g}, as seconds "
                f"no IMU's rate ({1 / med:.3g} Hz), as {unit} {float(per_s) / med:.4g} Hz; "
                f"divide t by {per_s}",
                column="t",
            )


def _window_var(x: np.ndarray, n: int) -> np.ndarray:
    """Variance summed over the last axis, of each window x[j:j+n] (T-n+1 windows).

    NaN where the window holds a NaN (only those windows). The data are centred on their median
    first, so that the running sums keep their precision.
    """
    bad = np.isnan(x).any(axis=1)
    x = np.where(bad[:, None], 0.0, x - np.nanmedian(x, axis=0))
    zero = np.zeros((1, 3))
    c1 = np.cumsum(np.concatenate([zero, x]), axis=0)
    c2 = np.cumsum(np.concatenate([zero, x * x]), axis=0)
    nbad = np.cumsum(np.concatenate([[0], bad]))
    mean = (c1[n:] - c1[:-n]) / n
    var = ((c2[n:] - c2[:-n]) / n - mean * mean).sum(axis=1)
    return np.where(nbad[n:] - nbad[:-n] > 0, np.nan, var)


def check_units(t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, source: str) -> None:
    """Reject gyroscopes that look like deg/s and accelerometers that look like g or mg.

    Per sensor i (over at most ``UNIT_ROWS`` samples): the 99th percentile of |gyr_i| must stay
    below ``GYR_P99_MAX`` rad/s; on rest-like samples (accelerometer vector steady within
    ``REST_STEADY`` of its norm over ``REST_WINDOW_S``) the median |gyr_i| must stay below
    ``GYR_REST_MAX`` rad/s; the median |acc_i| (over rest samples where there are
    ``REST_MIN_SAMPLES``, else over all) must not be ≈ 1 (g) or ≈ 1000 (mg).

    Args:
        t: ``(T,)`` s.
        gyr: ``(T, K, 3)`` claimed rad/s.
        acc: ``(T, K, 3)`` claimed m/s².
        source: the file, for messages.
    """
    if len(t) > UNIT_ROWS:
        size = UNIT_ROWS // UNIT_BLOCKS
        starts = np.linspace(0, len(t) - size, UNIT_BLOCKS).astype(int)
        rows = (starts[:, None] + np.arange(size)).ravel()
        t, gyr, acc = t[rows], gyr[rows], acc[rows]
    n = max(3, int(round(REST_WINDOW_S / np.median(np.diff(t)))))
    gyr, acc = (np.ascontiguousarray(x.transpose(1, 0, 2)) for x in (gyr, acc))  # (K, T, 3)
    for i in range(gyr.shape[0]):
        g = np.linalg.norm(gyr[i], axis=1)
        a = np.linalg.norm(acc[i], axis=1)
        g_ok, a_ok = g[np.isfinite(g)], a[np.isfinite(a)]
        if g_ok.size and (p99 := np.percentile(g_ok, 99)) > GYR_P99_MAX:
            raise WalkFormatError(
                source,
                f"gyroscope {i} looks like deg/s, not rad/s: 99th percentile of |gyr| "
                f"is {p99:.4g} (a foot turns at most ~25 rad/s); multiply by π/180",
                column=f"gyr{i}_x",
            )
        if not a_ok.size:
            continue
        rest = np.zeros(len(t), dtype=bool)
        if len(t) >= n:
            with np.errstate(invalid="ignore"):
                steady = _window_var(acc[i], n) < (REST_STEADY * np.median(a_ok)) ** 2
            rest[n // 2 : n // 2 + steady.size] = steady
        rest &= np.isfinite(g) & np.isfinite(a)
        if rest.sum() >= REST_MIN_SAMPLES:
            if (g_rest := np.median(g[rest])) > GYR_REST_MAX:
                raise WalkFormatError(
                    source,
                    f"gyroscope {i} looks like deg/s, not rad/s: at rest (accelerometer "
                    f"steady) the median |gyr| is {g_rest:.4g}, a rad/s gyro reads ≈ 0 there; "
                    "multiply by π/180",
                    column=f"gyr{i}_x",
                )
            a_norm = float(np.median(a[rest]))
        else:
            a_norm = float(np.median(a_ok))
        for (lo, hi), unit, factor in ((G_UNITS, "g", "9.80665"), (MG_UNITS, "mg", "0.00980665")):
            if lo <= a_norm <= hi:
                raise WalkFormatError(
                    source,
                    f"accelerometer {i} looks like {unit}, not m/s²: the norm of a "
                    f"sample at rest is {a_norm:.4g} (m/s²: ≈ 9.81); multiply by {factor}",
                    column=f"acc{i}_x",
                )


def warn_sampling(t: np.ndarray, source: str) -> None:
    """Warn about jitter (a period more than 5 % from the median) and gaps (> 1.5 periods)."""
    dt = np.diff(t)
    med = float(np.median(dt))
    dev = np.abs(dt / med - 1.0)
    gaps = dt > GAP_FACTOR * med
    if dev.max() <= JITTER_FRACTION:
        return
    msg = (
        f"{source}: irregular sampling: median period {med * 1e3:.4g} ms "
        f"({1 / med:.5g} Hz), periods {dt.min() * 1e3:.4g} to {dt.max() * 1e3:.4g} ms, "
        f"std {np.std(dt) / med:.2%} of the median"
    )
    if gaps.any():
        j = int(np.argmax(dt))
        msg += (
            f"; {int(gaps.sum())} gap(s) longer than {GAP_FACTOR} periods, the largest "
            f"{dt[j]:.4g} s before row {j + 2} (t = {t[j + 1]:.6g} s)"
        )
    warnings.warn(msg + " (estimators use the actual timestamps)", WalkFormatWarning, stacklevel=4)


def warn_missing(df: pd.DataFrame, columns: list[str], source: str) -> None:
    """Warn with the number of NaN (not measured) values per sensor column."""
    counts = df[columns].isna().sum()
    counts = counts[counts > 0]
    if len(counts):
        listed = ", ".join(f"{c}: {n}" for c, n in counts.items())
        warnings.warn(
            f"{source}: missing sensor values (NaN, left out by estimators) in {len(df)} "
            f"samples: {listed}",
            WalkFormatWarning,
            stacklevel=4,
        )
