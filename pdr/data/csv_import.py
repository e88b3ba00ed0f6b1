"""Import a CSV/TSV export of one IMU (or, with a mapping, of an array) as a walk.

The policy is that of ``docs/walk-format.md``, section "Importing a CSV export": the delimiter is
sniffed, columns are found from their names (or given by a mapping), units come from the header,
the flags or a vendor layout (:mod:`pdr.data.vendors`) and are checked against the data's
magnitudes, time comes from a time column, a sample counter and a rate, or a rate alone. Exact
duplicate rows are dropped, a repeated timestamp keeps its first row, rows out of time order are
refused (or sorted), gaps are kept; each is counted in one warning. Errors are
:class:`~pdr.errors.WalkFormatError` naming the file, column and 1-based data row.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pdr.data.array import load_array
from pdr.data.validate import AXES, WalkFormatWarning
from pdr.data.walk import ArrayGeometry, Walk
from pdr.errors import WalkFormatError

STANDARD_G = 9.80665
# Unit name -> factor to SI (rad/s, m/s², s); the header's spellings are normalized first.
GYR_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
ACC_UNITS = {"m/s2": 1.0, "g": STANDARD_G, "mg": STANDARD_G / 1000.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "100us": 1e-4}
_UNIT_ALIASES = {
    "rad/s": "rad/s", "rads": "rad/s", "rad/sec": "rad/s", "deg/s": "deg/s", "°/s": "deg/s",
    "dps": "deg/s", "degs": "deg/s", "deg/sec": "deg/s", "m/s2": "m/s2", "m/s^2": "m/s2",
    "m/s²": "m/s2", "ms2": "m/s2", "ms^-2": "m/s2", "m/s/s": "m/s2", "mps2": "m/s2", "g": "g",
    "mg": "mg", "s": "s", "sec": "s", "ms": "ms", "us": "us", "µs": "us", "μs": "us", "ns": "ns",
}  # fmt: skip
# Plausible magnitudes of a foot-mounted walk, in SI: the 99th percentile of |gyr| (a foot
# turns at 3-25 rad/s in swing) and the median |acc| (gravity, ±a factor 2). The candidate
# units put these ranges at disjoint raw values, so at most one unit fits.
GYR_P99_RANGE = (1.0, 40.0)
ACC_MEDIAN_RANGE = (0.5 * STANDARD_G, 2.0 * STANDARD_G)
# A sample period from 0.1 ms to 0.1 s (10 kHz to 10 Hz).
PERIOD_RANGE = (1e-4, 0.1)
# Column names (lower case, only letters and digits kept) and what they hold.
_GYR = re.compile(
    r"^(?:gyr|gyro|gyroscope|scaledgyro|angularrate|angularvelocity|angvel|omega|rate|w|g)"
    r"(x|y|z)(?:axis)?$"
)
_ACC = re.compile(
    r"^(?:acc|accel|accelerometer|acceleration|scaledaccel|specificforce|a|f)(x|y|z)(?:axis)?$"
)
_TIME = re.compile(r"^(?:t|time|timestamp|times|sampletime|elapsed|elapsedtime|timesec)$")
_COUNTER = re.compile(
    r"^(?:packetcounter|counter|samplecounter|packetnumber|packetno|sample|samplenumber|"
    r"sampleindex|index|frame|framenumber|count|seq|sequence|sequencenumber)$"
)
_SENSOR_KEY = re.compile(r"^(gyr|acc)(\d*)_([xyz])$")
_COMMENTS = ("//", "#", "%")


@dataclass(frozen=True)
class Table:
    """A delimited text export as read: the table, the lines above its header, where it is."""

    path: Path
    df: pd.DataFrame
    preamble: list[str]
    header_line: int  # 1-based line number of the header in the file


@dataclass(frozen=True)
class Layout:
    """How one export is read.

    Attributes:
        name: the reader, for messages and meta.json (``csv``, ``xsens``, …).
        columns: key -> column name, for the keys ``t``, ``counter``, ``gyr{i}_{x,y,z}``,
            ``acc{i}_{x,y,z}``; a name ``-NAME`` negates that column. Keys not given are found
            from the header (one IMU only).
        units: ``gyr``, ``acc``, ``t`` -> unit the vendor documents (overridden by a flag,
            not by the header).
        valid: key -> a 0/1 column; the key's value is NaN where it is 0.
        time_wrap: the raw time column counts modulo this (vendor clocks), or None.
        rate: Hz, the sample rate the export states (for a counter), or None.
        source: the vendor's published column description (URL), for meta.json.
    """

    name: str = "csv"
    columns: dict[str, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    valid: dict[str, str] = field(default_factory=dict)
    time_wrap: float | None = None
    rate: float | None = None
    source: str | None = None


def normalize_unit(text: str) -> str | None:
    """The unit name of ``GYR_UNITS``/``ACC_UNITS``/``TIME_UNITS`` a header spelling means."""
    return _UNIT_ALIASES.get(text.strip().lower().replace(" ", "").replace("sec^-1", "/s"))


def split_name(column: str) -> tuple[str, str | None]:
    """``"Gyroscope X (deg/s)"`` -> ``("gyroscopex", "deg/s")``: a matchable name and its unit.

    The unit is the text in ``()`` or ``[]`` at the end, or a last ``_``-separated token that
    is a unit (``time_ms``); a ``node:`` prefix (MicroStrain) is dropped.
    """
    name, unit = column.strip().split(":")[-1], None
    if m := re.match(r"^(.*?)\s*[(\[]([^)\]]*)[)\]]\s*$", name):
        name, unit = m.group(1), normalize_unit(m.group(2)) or m.group(2).strip()
    elif m := re.match(r"^(.+)[_ ]([^_ ]+)$", name):
        if (u := normalize_unit(m.group(2))) is not None:
            name, unit = m.group(1), u
    return re.sub(r"[^0-9a-z]", "", name.lower()), unit


def _key_of(name: str) -> str | None:
    """The key (``gyr0_x``, ``acc0_z``, ``t``, ``counter``) a normalized name stands for."""
    if m := _GYR.match(name):
        return f"gyr0_{m.group(1)}"
    if m := _ACC.match(name):
        return f"acc0_{m.group(1)}"
    if _TIME.match(name):
        return "t"
    if _COUNTER.match(name):
        return "counter"
    return None


def _sniff(header: str, first_row: str) -> tuple[str, str]:
    """(separator, decimal point) of a header line and the line after it."""
    counts = {sep: header.count(sep) for sep in (",", ";", "\t")}
    sep = max(counts, key=counts.get)
    if counts[sep] == 0:
        return r"\s+", "."
    decimal = "," if sep == ";" and "," in first_row and "." not in first_row else "."
    return sep, decimal


def read_table(path: str | Path) -> Table:
    """Read a delimited export; the delimiter (comma, semicolon, tab, whitespace) is sniffed.

    Comment lines (``//``, ``#``, ``%``) and a ``DATA_START`` preamble are skipped.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            head = [f.readline() for _ in range(200)]
    except OSError as e:
        raise WalkFormatError(path, f"cannot be read: {e.strerror or e}") from None
    lines = [s.rstrip("\r\n") for s in head]
    start = next((i + 1 for i, s in enumerate(lines) if s.strip() == "DATA_START"), 0)
    skip = start
    while skip < len(lines) and (not lines[skip].strip() or lines[skip].startswith(_COMMENTS)):
        skip += 1
    if skip >= len(lines) or not lines[skip].strip():
        raise WalkFormatError(path, "no header line found (an empty file, or only comments)")
    first = lines[skip + 1] if skip + 1 < len(lines) else ""
    sep, decimal = _sniff(lines[skip], first)
    try:
        df = pd.read_csv(
            path, sep=sep, decimal=decimal, skiprows=skip, header=0, index_col=False,
            skipinitialspace=sep in (",", ";"), encoding="utf-8-sig", encoding_errors="replace",
        )  # fmt: skip
    except (ValueError, pd.errors.ParserError) as e:
        raise WalkFormatError(path, f"cannot be read as a table: {e}") from None
    df.columns = [str(c).strip() for c in df.columns]
    empty = [c for c in df.columns if c.startswith("Unnamed:") and df[c].isna().all()]
    return Table(path, df.drop(columns=empty), lines[:skip], skip + 1)


def parse_mapping(items: dict[str, str]) -> dict[str, str]:
    """Mapping keys as the importer uses them: ``gyr_x`` -> ``gyr0_x``, ``time`` -> ``t``."""
    out = {}
    for key, col in items.items():
        k = key.strip().lower()
        k = {"time": "t", "timestamp": "t"}.get(k, k)
        if m := _SENSOR_KEY.match(k):
            k = f"{m.group(1)}{m.group(2) or 0}_{m.group(3)}"
        elif k not in ("t", "counter") and not re.match(r"^t\d+$", k):
            raise WalkFormatError(
                "--map",
                f"unknown key {key!r}: keys are t, counter, gyr_x..z, acc_x..z (one IMU) or "
                "gyr{i}_x..z, acc{i}_x..z (sensor i of an array)",
            )
        out[k] = str(col)
    return out


def _resolve(table: Table, layout: Layout) -> dict[str, tuple[str, float]]:
    """Key -> (column, sign) from the layout, then the header (one IMU)."""
    cols = list(table.df.columns)
    given = dict(layout.columns)
    clocks = sorted(k for k in given if re.match(r"^t\d+$", k))
    if clocks:
        raise WalkFormatError(
            table.path,
            f"the mapping gives the sensors their own clocks ({', '.join(clocks)}): pdr does "
            "not align the clocks of separate devices; convert each device into its own walk "
            "(pdr convert csv FILE OUT --map ...), or export the array on one clock",
        )
    found: dict[str, tuple[str, float]] = {}
    for key, col in given.items():
        sign = -1.0 if col.startswith("-") and col not in cols else 1.0
        name = col[1:] if sign < 0 else col
        if name not in cols:
            raise WalkFormatError(
                table.path, f"no column {name!r} (for {key}); the header has: {_listed(cols)}"
            )
        found[key] = (name, sign)
    n_sensors = max((int(m.group(2)) + 1 for k in found if (m := _SENSOR_KEY.match(k))), default=1)
    if n_sensors == 1:
        used = {c for c, _ in found.values()} | set(layout.valid.values())
        auto: dict[str, list[str]] = {}
        for c in cols:
            if c not in used and (key := _key_of(split_name(c)[0])) and key not in found:
                auto.setdefault(key, []).append(c)
        for key, hits in auto.items():
            if len(hits) > 1:
                raise WalkFormatError(
                    table.path,
                    f"columns {_listed(hits)} could all be {key}: say which with "
                    f"--map {key.replace('0_', '_')}=COLUMN",
                    column=hits[0],
                )
            found[key] = (hits[0], 1.0)
    need = [f"{p}{i}_{a}" for i in range(n_sensors) for p in ("gyr", "acc") for a in AXES]
    missing = [k for k in need if k not in found]
    if missing:
        raise WalkFormatError(
            table.path,
            f"no column found for {', '.join(missing)}; the header has: {_listed(cols)}; name "
            "them with --map KEY=COLUMN (e.g. --map gyr_x='Gyro X') or a mapping YAML",
        )
    return found


def _listed(names: list[str], most: int = 12) -> str:
    shown = ", ".join(repr(n) for n in names[:most])
    return shown + (f", … ({len(names)} in all)" if len(names) > most else "")


def _numeric(table: Table, column: str, rows: np.ndarray) -> np.ndarray:
    """The column as float64; a value that is not a number is refused, naming its row."""
    col = table.df[column]
    if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
        return col.to_numpy(dtype=float)
    num = pd.to_numeric(col, errors="coerce")
    bad = (num.isna() & col.notna() & (col.astype(str).str.strip() != "")).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise WalkFormatError(
            table.path,
            f"not a number: {col.iloc[i]!r} (line {table.header_line + 1 + i})",
            column=column,
            row=int(rows[i]),
        )
    return num.to_numpy(dtype=float)


def _unit(
    table: Table, group: str, columns: list[str], flag: str | None, layout: Layout
) -> tuple[str | None, str]:
    """(unit, where it came from) of a group's columns: header, else flag, else the layout.

    A header unit that the flag contradicts, or axes with different units, are refused.
    """
    known = {"gyr": GYR_UNITS, "acc": ACC_UNITS, "t": TIME_UNITS}[group]
    header = {c: split_name(c)[1] for c in columns}
    stated = {c: u for c, u in header.items() if u is not None}
    for c, u in stated.items():
        if u not in known:
            raise WalkFormatError(
                table.path,
                f"unit {u!r} in the header is not one pdr reads (known: {', '.join(known)})",
                column=c,
            )
    if len(set(stated.values())) > 1:
        raise WalkFormatError(
            table.path, f"the {group} columns have different units: {stated}", column=columns[0]
        )
    if stated:
        c, u = next(iter(stated.items()))
        if flag is not None and flag != u:
            raise WalkFormatError(
                table.path, f"the header says {u}, the flag says {flag}: drop one", column=c
            )
        return u, "header"
    if flag is not None:
        return flag, "flag"
    if group in layout.units:
        return layout.units[group], f"the {layout.name} layout"
    return None, "inferred"


def _pick_unit(
    table: Table, stat: float, units: dict[str, float], unit: str | None, how: str,
    plausible: tuple[float, float], what: str, column: str, flag: str,
) -> str:  # fmt: skip
    """The unit of a group, checked against the data.

    ``unit`` is kept where its SI ``stat`` is plausible or where no other unit makes it so,
    and refused otherwise; where none was stated, the one unit that makes it plausible.
    """
    fits = [u for u, f in units.items() if plausible[0] <= stat * f <= plausible[1]]
    if unit is not None:
        if unit in fits or not fits:
            return unit
        raise WalkFormatError(
            table.path,
            f"{what} is {stat:.4g} in the file: in {unit} (from the {how}) that is "
            f"{stat * units[unit]:.4g} SI, outside {plausible[0]:.3g}-{plausible[1]:.3g} for a "
            f"foot-mounted walk; the data look like {fits[0]} (set {flag} {fits[0]} or fix "
            "the header)",
            column=column,
        )
    if len(fits) == 1:
        return fits[0]
    raise WalkFormatError(
        table.path,
        f"no unit in the header and none given, and {what} ({stat:.4g}) does not tell "
        f"({', '.join(units)}): set {flag}",
        column=column,
    )


def _unwrap(x: np.ndarray, modulus: float) -> np.ndarray:
    """Undo a counter's wrap-around: a drop by more than half the modulus is one wrap."""
    steps = np.diff(x)
    wraps = np.concatenate([[0.0], np.cumsum(np.where(steps < -modulus / 2, modulus, 0.0))])
    return x + wraps


def _time(
    table: Table, found: dict, layout: Layout, time_unit: str | None, rate: float | None,
    rows: np.ndarray, notes: list[str],
) -> tuple[np.ndarray, str]:  # fmt: skip
    """Raw sample times in s (first sample 0) and the column that gave them (for messages)."""
    user_rate, rate = rate, rate if rate is not None else layout.rate
    if "t" in found:
        col = found["t"][0]
        if user_rate is not None:
            raise WalkFormatError(
                table.path,
                f"--rate is for files without a time column, and this one has {col!r}: drop "
                "--rate (or --map t=COLUMN to use another column)",
                column=col,
            )
        raw = table.df[col]
        if not pd.api.types.is_numeric_dtype(raw):
            stamps = pd.to_datetime(raw, errors="coerce", format="mixed")
            if stamps.notna().all():
                notes.append(f"t from the date-times in {col!r}")
                return (stamps - stamps.iloc[0]).dt.total_seconds().to_numpy(), col
        x = _numeric(table, col, rows)
        if np.isnan(x).any():
            i = int(np.flatnonzero(np.isnan(x))[0])
            raise WalkFormatError(table.path, "no time in this row", column=col, row=int(rows[i]))
        if layout.time_wrap is not None:
            x = _unwrap(x, layout.time_wrap)
        unit, how = _unit(table, "t", [col], time_unit, layout)
        steps = np.diff(x)
        dt = float(np.median(steps[steps > 0])) if (steps > 0).any() else 0.0
        fits = [u for u, f in TIME_UNITS.items() if PERIOD_RANGE[0] <= dt * f <= PERIOD_RANGE[1]]
        if unit is None:
            if not fits:
                raise WalkFormatError(
                    table.path,
                    f"median time step {dt:.6g}: no unit (s, ms, us, ns) makes it a rate of "
                    "10 Hz-10 kHz; set --time-unit",
                    column=col,
                )
            unit, how = fits[0], "inferred: the first of s, ms, us, ns giving 10 Hz-10 kHz"
        elif unit not in fits and fits:
            raise WalkFormatError(
                table.path,
                f"median time step {dt:.6g} {unit} (from the {how}) is a rate of "
                f"{1 / (dt * TIME_UNITS[unit]):.4g} Hz; the data look like {fits[0]} "
                f"(set --time-unit {fits[0]} or fix the header)",
                column=col,
            )
        notes.append(f"t from {col!r} ({unit}, {how}), from 0")
        if raw.dtype.kind in "iu" and layout.time_wrap is None:  # exact for epoch ns
            ints = raw.to_numpy(dtype=np.int64)
            return (ints - ints[0]).astype(float) * TIME_UNITS[unit], col
        return (x - x[0]) * TIME_UNITS[unit], col
    if rate is None:
        raise WalkFormatError(
            table.path,
            "no time column (t, time, timestamp …) found: give the sample rate with --rate HZ "
            "(with a sample counter column, if there is one, it counts the samples), or name "
            "the time column with --map t=COLUMN",
        )
    if not np.isfinite(rate) or rate <= 0:
        raise WalkFormatError(table.path, f"--rate must be a positive number of Hz, not {rate}")
    if "counter" in found:
        col = found["counter"][0]
        x = _numeric(table, col, rows)
        if np.isnan(x).any():
            i = int(np.flatnonzero(np.isnan(x))[0])
            raise WalkFormatError(table.path, "no counter value", column=col, row=int(rows[i]))
        modulus = next((2.0**k for k in (8, 16, 32) if x.max() < 2.0**k), None)
        x = _unwrap(x, modulus) if modulus else x
        notes.append(f"t from the counter {col!r} at {rate:g} Hz, from 0")
        return (x - x[0]) / rate, col
    notes.append(f"t from the row number at {rate:g} Hz (no time or counter column)")
    return np.arange(len(rows)) / rate, "row number"


def _warn(table: Table, message: str) -> None:
    warnings.warn(f"{table.path}: {message}", WalkFormatWarning, stacklevel=3)


def import_table(
    table: Table,
    layout: Layout | None = None,
    *,
    array: str | Path | ArrayGeometry = "single",
    gyro_unit: str | None = None,
    acc_unit: str | None = None,
    time_unit: str | None = None,
    rate: float | None = None,
    sort: bool = False,
    left_handed: str | None = None,
) -> Walk:
    """Build a walk from a read export (see the module docstring for the policy).

    Args:
        table: from :func:`read_table`.
        layout: which columns and units (:mod:`pdr.data.vendors`); None: found from the header.
        array: the array geometry (a preset name, an ``array.json`` path or an
            :class:`ArrayGeometry`); its sensor count must be that of the columns.
        gyro_unit: ``rad/s`` or ``deg/s`` where the header does not say (refused where it
            says otherwise); likewise
        acc_unit: ``m/s2``, ``g`` or ``mg``, and
        time_unit: ``s``, ``ms``, ``us`` or ``ns``.
        rate: Hz, for a file without a time column (counter + rate, or rate alone).
        sort: sort rows out of time order instead of refusing them.
        left_handed: ``x``, ``y`` or ``z``: the sensor frame is left-handed; this axis of
            every gyroscope and accelerometer is negated (rates by the right-hand rule about
            each sensor axis), which makes the frame right-handed.

    Returns:
        The walk, ``t`` from 0 s, gyr rad/s, acc m/s², in each sensor's (right-handed) frame;
        ``meta`` names the source and the column/unit/time choices in ``notes``.
    """
    layout = layout or Layout()
    geo = array if isinstance(array, ArrayGeometry) else load_array(array)
    found = _resolve(table, layout)
    k = max(int(m.group(2)) + 1 for key in found if (m := _SENSOR_KEY.match(key)))
    if geo.n_sensors != k:
        raise WalkFormatError(
            table.path,
            f"the columns hold {k} sensor(s) but the array {geo.name!r} has {geo.n_sensors}: "
            "give --array NAME|FILE with the array the file was recorded with",
        )
    df = table.df
    notes: list[str] = []
    # exact duplicate rows of the file (every column equal): dropped
    dup = df.duplicated(keep="first").to_numpy()
    if dup.any():
        _warn(table, f"{int(dup.sum())} exact duplicate row(s) dropped (first: row "
                     f"{int(np.flatnonzero(dup)[0]) + 1})")  # fmt: skip
        notes.append(f"{int(dup.sum())} exact duplicate rows dropped")
    keep = ~dup
    table = dataclasses.replace(table, df=df[keep].reset_index(drop=True))
    rows = np.flatnonzero(keep) + 1  # 1-based data rows of the file
    t, tcol = _time(table, found, layout, time_unit, rate, rows, notes)
    back = np.flatnonzero(np.diff(t) < 0)
    order = np.arange(len(t))
    if back.size:
        i = int(back[0]) + 1
        if not sort:
            raise WalkFormatError(
                table.path,
                f"rows out of time order: t = {t[i]:.9g} s is before t = {t[i - 1]:.9g} s of "
                f"the row before ({back.size} such step(s)); pass --sort to sort the rows by "
                "time",
                column=tcol,
                row=int(rows[i]),
            )
        order = np.argsort(t, kind="stable")
        moved = int((order != np.arange(len(t))).sum())
        _warn(table, f"{back.size} step(s) back in time: {moved} row(s) sorted into time order")
        notes.append(f"{moved} rows sorted into time order")
    t = t[order]
    first = np.concatenate([[True], np.diff(t) > 0])
    if not first.all():
        j = int(np.flatnonzero(~first)[0])
        _warn(table, f"{int((~first).sum())} row(s) repeat the timestamp of the row before with "
                     f"other values: the first row of each timestamp is kept (first dropped: "
                     f"row {int(rows[order][j])})")  # fmt: skip
        notes.append(f"{int((~first).sum())} rows with a repeated timestamp dropped (first kept)")
    take = order[first]
    data = {}
    for key, (col, sign) in found.items():
        if _SENSOR_KEY.match(key):
            x = sign * _numeric(table, col, rows)
            if key in layout.valid:
                x[_numeric(table, layout.valid[key], rows) == 0] = np.nan
            data[key] = x[take]
    gyr = np.stack([[data[f"gyr{i}_{a}"] for a in AXES] for i in range(k)]).transpose(2, 0, 1)
    acc = np.stack([[data[f"acc{i}_{a}"] for a in AXES] for i in range(k)]).transpose(2, 0, 1)
    g_cols = [found[f"gyr{i}_{a}"][0] for i in range(k) for a in AXES]
    a_cols = [found[f"acc{i}_{a}"][0] for i in range(k) for a in AXES]
    with np.errstate(invalid="ignore"):
        g_norm = np.linalg.norm(gyr, axis=2)
        a_norm = np.linalg.norm(acc, axis=2)
    g_stat = float(np.nanpercentile(g_norm, 99)) if np.isfinite(g_norm).any() else np.nan
    a_stat = float(np.nanmedian(a_norm)) if np.isfinite(a_norm).any() else np.nan
    units = {}
    for group, cols, flag, stat, table_units, plausible, what, opt in (
        ("gyr", g_cols, gyro_unit, g_stat, GYR_UNITS, GYR_P99_RANGE, "the 99th percentile of "
         "|gyr|", "--gyro-unit"),
        ("acc", a_cols, acc_unit, a_stat, ACC_UNITS, ACC_MEDIAN_RANGE, "the median |acc|",
         "--acc-unit"),
    ):  # fmt: skip
        unit, how = _unit(table, group, cols, flag, layout)
        if np.isfinite(stat):
            picked = _pick_unit(table, stat, table_units, unit, how, plausible, what, cols[0], opt)
            how = how if picked == unit else f"inferred from {what} = {stat:.4g}"
            unit = picked
        elif unit is None:
            raise WalkFormatError(table.path, "no value measured", column=cols[0])
        units[group] = (unit, how)
    gyr = gyr * GYR_UNITS[units["gyr"][0]]
    acc = acc * ACC_UNITS[units["acc"][0]]
    inferred = [f"{g} {u}" for g, (u, how) in units.items() if how.startswith("inferred")]
    if inferred:
        _warn(table, f"no unit in the header or flags: read {', '.join(inferred)} from the "
                     "magnitudes (a walk's gyro 99th percentile 1-40 rad/s, median |acc| ≈ 1 g); "
                     "state them with --gyro-unit/--acc-unit")  # fmt: skip
    if left_handed is not None:
        j = AXES.index(left_handed)
        gyr[..., j] *= -1.0
        acc[..., j] *= -1.0
        notes.append(f"left-handed sensor frame: the {left_handed} axis negated")
    used = {c for c, _ in found.values()} | set(layout.valid.values())
    extra = [c for c in table.df.columns if c not in used]
    if extra:
        _warn(table, f"{len(extra)} column(s) ignored (not a gyroscope, accelerometer, time or "
                     f"counter of the walk): {_listed(extra)}")  # fmt: skip
    mapped = ", ".join(
        f"{key}={'-' if sign < 0 else ''}{col!r}"
        for key, (col, sign) in found.items()
        if _SENSOR_KEY.match(key)
    )
    notes[:0] = [
        f"Converted by `pdr convert {layout.name}` from {table.path.name}",
        f"columns {mapped}",
        *(f"{g} in {u} ({how})" for g, (u, how) in units.items()),
    ]
    meta = {
        "name": table.path.stem,
        "source": table.path.name + (f" ({layout.name} export, {layout.source})" if
                                     layout.source else ""),
        "notes": "; ".join(notes) + ".",
    }  # fmt: skip
    return Walk(t=t[first], gyr=gyr, acc=acc, array=geo, meta=meta)


def import_csv(path: str | Path, mapping: dict[str, str] | None = None, **options) -> Walk:
    """Read a generic CSV/TSV export (no vendor detection: :func:`pdr.data.vendors.read_export`).

    ``mapping`` is key -> column (:func:`parse_mapping`), ``options`` those of
    :func:`import_table`.
    """
    layout = Layout(columns=parse_mapping(mapping or {}))
    return import_table(read_table(path), layout, **options)
