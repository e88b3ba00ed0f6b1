"""Read and write walk directories (``imu.csv`` or ``imu.parquet``, ``array.json``, ``meta.json``).

The format is ``docs/walk-format.md``. Reading validates (:mod:`pdr.data.validate`); writing
keeps full float64 precision (CSV floats are written as their shortest round-trip repr) and goes
file by file through :mod:`pdr.data.atomic`, so a failed write leaves every file either old and
whole or new and whole.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from pdr.data.array import read_array, write_array
from pdr.data.atomic import atomic_path, write_csv_atomic, write_text_atomic
from pdr.data.screen import screen_values
from pdr.data.validate import (
    AXES,
    REF_P,
    REF_Q,
    check_columns,
    check_values,
    known_columns,
    sensor_columns,
    warn_missing,
    warn_sampling,
)
from pdr.data.walk import ArrayGeometry, Walk
from pdr.errors import WalkFormatError
from pdr.extras import MissingExtraError

IMU_FILES = {"csv": "imu.csv", "parquet": "imu.parquet"}


def walk_columns(
    n_sensors: int,
    stance: bool = False,
    ref_p: bool = False,
    ref_q: bool = False,
    bias_g: bool = False,
    bias_a: bool = False,
) -> list[str]:
    """The format's columns in the order pdr writes them.

    ``t``, then per sensor ``gyr{i}_x..z, acc{i}_x..z``, then ``stance``, ``ref_px..pz``,
    ``ref_qw..qz``, then per sensor ``bg{i}_x..z, ba{i}_x..z`` (those present).
    """
    cols = ["t"]
    for i in range(n_sensors):
        cols += [f"{p}{i}_{a}" for p in ("gyr", "acc") for a in AXES]
    cols += ["stance"] * stance + list(REF_P) * ref_p + list(REF_Q) * ref_q
    for i in range(n_sensors):
        cols += [f"{p}{i}_{a}" for p, on in (("bg", bias_g), ("ba", bias_a)) if on for a in AXES]
    return cols


def walk_to_frame(walk: Walk) -> pd.DataFrame:
    """Return the walk's ``imu.csv`` table.

    One row per sample, the columns of :func:`walk_columns`, then the extra columns.
    """
    t_len, k = walk.n_samples, walk.array.n_sensors

    def shaped(name, a, shape):
        a = np.asarray(a)
        if a.shape != shape:
            raise ValueError(f"walk.{name} has shape {a.shape}, expected {shape}")
        return a

    data = {"t": shaped("t", walk.t, (t_len,)).astype(float)}
    gyr = shaped("gyr", walk.gyr, (t_len, k, 3))
    acc = shaped("acc", walk.acc, (t_len, k, 3))
    for i in range(k):
        for j, a in enumerate("xyz"):
            data[f"gyr{i}_{a}"] = gyr[:, i, j].astype(float)
        for j, a in enumerate("xyz"):
            data[f"acc{i}_{a}"] = acc[:, i, j].astype(float)
    if walk.stance is not None:
        s = shaped("stance", walk.stance, (t_len,))
        # labels become 0/1; anything else is kept so that the check names it
        data["stance"] = s.astype(np.int8) if np.isin(s, (0, 1)).all() else s.astype(float)
    if walk.ref_p is not None:
        data.update(
            zip(REF_P, shaped("ref_p", walk.ref_p, (t_len, 3)).astype(float).T, strict=True)
        )
    if walk.ref_q is not None:
        data.update(
            zip(REF_Q, shaped("ref_q", walk.ref_q, (t_len, 4)).astype(float).T, strict=True)
        )
    biases = [
        (p, shaped(n, b, (t_len, k, 3)))
        for p, n, b in (("bg", "bias_g", walk.bias_g), ("ba", "bias_a", walk.bias_a))
        if b is not None
    ]
    for i in range(k):
        for prefix, b in biases:
            for j, a in enumerate("xyz"):
                data[f"{prefix}{i}_{a}"] = b[:, i, j].astype(float)
    known = set(known_columns(k))
    for name, v in walk.extra.items():
        if name in known:
            raise ValueError(f"walk.extra column {name!r} is a column of the format")
        data[name] = shaped(f"extra[{name!r}]", v, (t_len,))
    return pd.DataFrame(data)


def frame_to_walk(df: pd.DataFrame, array: ArrayGeometry, meta: dict, source: str) -> Walk:
    """Validate a table of the format and build the :class:`Walk` (see :func:`read_walk`)."""
    k = array.n_sensors
    check_columns(list(df.columns), k, source)
    extras = [c for c in df.columns if c not in set(known_columns(k))]
    check_values(df, source, extras)
    t_len = len(df)

    def block(prefix):
        cols = sensor_columns(prefix, k)
        if cols[0] not in df:
            return None
        return df[cols].to_numpy(dtype=float).reshape(t_len, k, 3)

    def group(cols):
        return df[list(cols)].to_numpy(dtype=float) if cols[0] in df else None

    t = df["t"].to_numpy(dtype=float)
    gyr, acc, report = screen_values(t, block("gyr"), block("acc"), array, source)
    walk = Walk(
        t=t,
        gyr=gyr,
        acc=acc,
        array=array,
        stance=df["stance"].to_numpy(dtype=float) == 1 if "stance" in df else None,
        ref_p=group(REF_P),
        ref_q=group(REF_Q),
        bias_g=block("bg"),
        bias_a=block("ba"),
        meta=meta,
        extra={c: df[c].to_numpy() for c in extras},
        dropped_sensors=tuple(report["dropped"]),
        screen=report,
    )
    warn_sampling(walk.t, source)
    warn_missing(df, sensor_columns("gyr", k) + sensor_columns("acc", k), source)
    return walk


# Separators people use instead of the format's comma, named in the message.
_DELIMITERS = {";": "semicolon", "\t": "tab", "|": "vertical bar", " ": "space"}


def header_delimiter(header: str) -> str | None:
    """What separates a header line without a comma, e.g. ``"';' (semicolon)"``; else None."""
    if "," in header:
        return None
    for sep, name in _DELIMITERS.items():
        if sep in header:
            return f"{sep!r} ({name})"
    return None


def _check_delimiter(imu: Path) -> None:
    """Refuse a CSV whose header is separated by something other than commas."""
    with open(imu, encoding="utf-8", errors="replace") as f:
        sep = header_delimiter(f.readline().strip())
    if sep is not None:
        raise WalkFormatError(
            imu,
            f"the header is separated by {sep}, not commas: the walk format wants "
            "comma-separated values with '.' as decimal point (e.g. pandas to_csv(..., sep=','))",
            row=0,
        )


def _imu_file(path: Path) -> Path:
    found = [path / f for f in IMU_FILES.values() if (path / f).is_file()]
    if not path.is_dir():
        raise WalkFormatError(
            path,
            "not a walk directory (expected a folder with imu.csv or imu.parquet and array.json)",
        )
    if not found:
        raise WalkFormatError(path, "no imu.csv or imu.parquet in this walk directory")
    if len(found) > 1:
        raise WalkFormatError(path, "both imu.csv and imu.parquet: keep one")
    return found[0]


def read_meta(path: str | Path) -> dict:
    """``meta.json`` of a walk directory, ``{}`` where there is none; must be a JSON object."""
    file = Path(path) / "meta.json"
    if not file.is_file():
        return {}
    try:
        meta = json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise WalkFormatError(file, f"not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise WalkFormatError(file, f"must be a JSON object, found {type(meta).__name__}")
    g = meta.get("gravity")
    if g is not None and not (isinstance(g, (int, float)) and np.isfinite(g) and g > 0):
        raise WalkFormatError(file, f"'gravity' must be a positive number (m/s²), found {g!r}")
    return meta


def read_walk(path: str | Path) -> Walk:
    """Read and validate a walk directory.

    Args:
        path: folder with ``imu.csv`` or ``imu.parquet``, ``array.json`` and optionally
            ``meta.json``.

    Returns:
        The walk; ``meta["name"]`` defaults to the folder's name; columns that are not the
        format's are kept in ``extra``.

    Raises:
        WalkFormatError: naming the file, column and (1-based data) row of the first problem:
            a CSV not separated by commas, missing or misnamed columns, sensors that do not
            match array.json, non-numeric values, ±inf, NaN in t, t not strictly increasing,
            t in ms/µs/ns, stance not 0/1, a rotation that is not proper, gyroscopes in deg/s,
            accelerometers in g or mg, the value screens' refusals (:mod:`pdr.data.screen`:
            too many glitches, a dead single IMU or a dead array, a geometry the gyros
            contradict).

    Warns:
        WalkFormatWarning: irregular sampling (jitter, gaps), NaN sensor values (count per
            column), column names close to the format's, the value screens' repairs (glitches
            and clipped readings set to NaN, dead sensors of an array dropped).
    """
    path = Path(path)
    imu = _imu_file(path)
    array = read_array(path / "array.json")
    meta = read_meta(path)
    meta.setdefault("name", path.resolve().name)
    try:
        if imu.suffix == ".csv":
            _check_delimiter(imu)
            df = pd.read_csv(imu)
        else:
            df = _parquet(pd.read_parquet, imu)
    except (ValueError, OSError, pd.errors.ParserError) as e:
        raise WalkFormatError(imu, f"cannot be read as a table: {e}") from None
    return frame_to_walk(df, array, meta, str(imu))


def _parquet(call, *args, **kwargs):
    """``call`` (pandas' parquet reader or writer); without an engine, name the extra."""
    try:
        return call(*args, **kwargs)
    except ImportError:  # pandas: "Unable to find a usable engine" (pyarrow, fastparquet)
        if importlib.util.find_spec("pyarrow") is not None:
            raise  # installed but refused by pandas: the extra would not help
        raise MissingExtraError("pyarrow", "a walk in parquet") from None


def json_text(obj, name: str) -> str:
    """``obj`` as the text of the JSON file ``name``, numpy scalars and arrays as numbers, lists.

    Raises:
        TypeError: a value JSON cannot hold (the message names the file).
    """

    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(f"{name}: {type(o).__name__} is not JSON serializable")

    return json.dumps(obj, indent=1, default=default) + "\n"


def write_walk(walk: Walk, path: str | Path, fmt: Literal["csv", "parquet"] = "csv") -> None:
    """Write a walk directory: ``imu.csv`` (or ``imu.parquet``), ``array.json``, ``meta.json``.

    The table and meta.json are built and checked in memory first (shapes, ±inf, t, stance), so
    an invalid walk writes nothing. Then each file is written to a temporary file and renamed
    onto its name: an existing walk in ``path`` is replaced file by file, and an interruption
    leaves each file whole (old or new). Where ``fmt`` changes the table's format, the other
    table file is removed last. Other files in ``path`` (e.g. ``zv_labels.csv``) are left.

    Args:
        walk: the walk.
        path: the walk directory (created where missing).
        fmt: ``"csv"`` (floats with full round-trip precision, NaN as ``NaN``) or ``"parquet"``.
    """
    if fmt not in IMU_FILES:
        raise ValueError(f"fmt must be 'csv' or 'parquet', not {fmt!r}")
    path = Path(path)
    df = walk_to_frame(walk)
    name = IMU_FILES[fmt]
    extras = [c for c in df.columns if c not in set(known_columns(walk.array.n_sensors))]
    check_values(df, str(path / name), extras)
    meta_text = json_text(walk.meta, "meta.json")
    table = _parquet(df.to_parquet, None, index=False) if fmt == "parquet" else None
    path.mkdir(parents=True, exist_ok=True)
    if table is not None:
        with atomic_path(path / name) as tmp:
            Path(tmp).write_bytes(table)
    elif all(kind in "biuf" for kind in df.dtypes.map(lambda d: d.kind)):
        write_csv_atomic(path / name, {c: df[c].to_numpy() for c in df.columns})
    else:  # a text extra column
        with atomic_path(path / name) as tmp:
            df.to_csv(tmp, index=False, na_rep="NaN")
    write_array(path / "array.json", walk.array)
    write_text_atomic(path / "meta.json", meta_text)
    for other in IMU_FILES.values():
        if other != name:
            (path / other).unlink(missing_ok=True)


def walk_files(path: str | Path) -> list[Path]:
    """The files of the walk format in a walk directory: the tables, array.json, meta.json."""
    return [Path(path) / name for name in (*IMU_FILES.values(), "array.json", "meta.json")]


def walk_source(path: str | Path) -> Path:
    """The table file (``imu.csv`` or ``imu.parquet``) of the walk directory ``path``."""
    return _imu_file(Path(path))
