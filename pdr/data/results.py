"""Estimator outputs: ``trajectory.csv`` and ``stance.csv`` (``docs/walk-format.md``).

Writes are atomic (:mod:`pdr.data.atomic`); floats keep full float64 precision.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from pdr.data.atomic import atomic_path, write_csv_atomic
from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk
from pdr.errors import WalkFormatError

POSE_COLUMNS = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz")
_BIAS = re.compile(r"^(bg|ba)(\d+)_([xyz])$")
# Times of a stance file and its walk agree to this (s): files of other programs may round t.
T_TOL = 1e-6


def _bias_columns(prefix: str, b: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{prefix}{i}_{a}": b[:, i, j] for i in range(b.shape[1]) for j, a in enumerate("xyz")}


def _labels(name: str, s: np.ndarray) -> np.ndarray:
    s = np.asarray(s)
    if not np.isin(s, (0, 1)).all():
        raise ValueError(f"{name} must be boolean or 0/1 labels")
    return s.astype(np.int8)


def trajectory_columns(traj: Trajectory) -> dict[str, np.ndarray]:
    """The columns of ``traj`` in the trajectory format, by name in the file's order.

    ``t, px..pz, qw..qz, vx..vz``, then ``bg{i}_x..z`` and ``ba{i}_x..z`` per sensor where
    estimated, ``stance`` (0/1) where given, then the ``std_*`` columns in ``traj.std``'s order.

    Raises:
        ValueError: stance not 0/1, a ``traj.std`` name not starting with ``std_``, a column
            without T rows.
    """
    t_len = len(traj.t)
    data = dict(
        zip(
            POSE_COLUMNS,
            [traj.t, *np.asarray(traj.p_l).T, *np.asarray(traj.q_lb).T, *np.asarray(traj.v_l).T],
            strict=True,
        )
    )
    if traj.b_g is not None:
        data.update(_bias_columns("bg", np.asarray(traj.b_g)))
    if traj.b_a is not None:
        data.update(_bias_columns("ba", np.asarray(traj.b_a)))
    if traj.stance is not None:
        data["stance"] = _labels("stance", traj.stance)
    for name, v in traj.std.items():
        if not name.startswith("std_"):
            raise ValueError(f"std column names start with 'std_', got {name!r}")
        data[name] = v
    for name, v in data.items():
        if np.shape(v) != (t_len,):
            raise ValueError(f"trajectory column {name!r} has shape {np.shape(v)}, not ({t_len},)")
    return data


def write_trajectory(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as ``trajectory.csv`` (atomically), the columns of :func:`trajectory_columns`.

    Args:
        path: the file to write (e.g. ``out/trajectory.csv``).
        traj: the trajectory; every array has T rows.
    """
    write_csv_atomic(path, trajectory_columns(traj))


def _read_table(path: Path, required: tuple[str, ...]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise WalkFormatError(path, "file not found") from None
    except (ValueError, pd.errors.ParserError) as e:
        raise WalkFormatError(path, f"cannot be read as a table: {e}") from None
    missing = [c for c in required if c not in df]
    if missing:
        raise WalkFormatError(path, f"missing column(s) {', '.join(missing)}", column=missing[0])
    for c in df.columns:
        if not (pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c])):
            num = pd.to_numeric(df[c], errors="coerce")
            row = int(np.flatnonzero((num.isna() & df[c].notna()).to_numpy())[0])
            raise WalkFormatError(path, f"not a number: {df[c].iloc[row]!r}", c, row + 1)
    return df


def _stance_values(df: pd.DataFrame, path: Path) -> np.ndarray:
    s = df["stance"].to_numpy(dtype=float)
    bad = ~np.isin(s, (0.0, 1.0))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise WalkFormatError(
            path, f"stance must be 0 or 1, found {float(s[row]):g}", "stance", row + 1
        )
    return s == 1


def read_trajectory(path: str | Path) -> Trajectory:
    """Read a ``trajectory.csv``.

    Returns:
        The trajectory; ``b_g``/``b_a`` are ``(T, K, 3)`` where the file has the bias columns of
        sensors 0..K-1, ``std`` holds every ``std_*`` column.

    Raises:
        WalkFormatError: a missing pose column, non-numeric values, an incomplete bias group,
            stance not 0/1.
    """
    path = Path(path)
    df = _read_table(path, POSE_COLUMNS)
    biases = {}
    for prefix in ("bg", "ba"):
        ids = {int(m.group(2)) for c in df.columns if (m := _BIAS.match(c)) and m[1] == prefix}
        if not ids:
            biases[prefix] = None
            continue
        cols = [f"{prefix}{i}_{a}" for i in range(max(ids) + 1) for a in "xyz"]
        missing = [c for c in cols if c not in df]
        if missing:
            raise WalkFormatError(
                path, f"incomplete bias columns: {', '.join(missing)} missing", column=missing[0]
            )
        biases[prefix] = df[cols].to_numpy(dtype=float).reshape(len(df), -1, 3)
    return Trajectory(
        t=df["t"].to_numpy(dtype=float),
        p_l=df[["px", "py", "pz"]].to_numpy(dtype=float),
        q_lb=df[["qw", "qx", "qy", "qz"]].to_numpy(dtype=float),
        v_l=df[["vx", "vy", "vz"]].to_numpy(dtype=float),
        b_g=biases["bg"],
        b_a=biases["ba"],
        stance=_stance_values(df, path) if "stance" in df else None,
        std={c: df[c].to_numpy(dtype=float) for c in df.columns if c.startswith("std_")},
    )


def write_stance(
    path: str | Path, t: np.ndarray, stance: np.ndarray, p_stance: np.ndarray | None = None
) -> None:
    """Write a detector's output as ``stance.csv`` (atomically).

    Args:
        path: the file to write.
        t: ``(T,)`` s, the walk's sample times.
        stance: ``(T,)`` bool (or 0/1) stance mask.
        p_stance: ``(T,)`` stance probability in [0, 1], or None.
    """
    t = np.asarray(t, dtype=float)
    data = {"t": t, "stance": _labels("stance", stance)}
    if p_stance is not None:
        data["p_stance"] = np.asarray(p_stance, dtype=float)
    for name, v in data.items():
        if v.shape != t.shape or t.ndim != 1:
            raise ValueError(f"stance column {name!r} has shape {v.shape}, t has {t.shape}")
    with atomic_path(path) as tmp:
        pd.DataFrame(data).to_csv(tmp, index=False)


def read_stance(path: str | Path, walk: Walk | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a ``stance.csv``.

    Args:
        path: the file.
        walk: where given, the file must have one row per sample of this walk with the same
            ``t`` (within ``T_TOL`` s).

    Returns:
        ``stance`` ``(T,)`` bool and ``p_stance`` ``(T,)`` in [0, 1] (None where the file has none).

    Raises:
        WalkFormatError: missing columns, non-numeric values, stance not 0/1, p_stance outside
            [0, 1] or NaN, rows or times that do not match ``walk``.
    """
    path = Path(path)
    df = _read_table(path, ("t", "stance"))
    stance = _stance_values(df, path)
    p = None
    if "p_stance" in df:
        p = df["p_stance"].to_numpy(dtype=float)
        bad = ~((p >= 0) & (p <= 1))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise WalkFormatError(
                path, f"p_stance must be in [0, 1], found {float(p[row])!r}", "p_stance", row + 1
            )
    if walk is not None:
        if len(df) != walk.n_samples:
            raise WalkFormatError(
                path,
                f"{len(df)} rows, but the walk {walk.name!r} has "
                f"{walk.n_samples} samples (one row per sample is needed)",
            )
        t = df["t"].to_numpy(dtype=float)
        off = ~(np.abs(t - walk.t) <= T_TOL)
        if off.any():
            row = int(np.flatnonzero(off)[0])
            raise WalkFormatError(
                path,
                f"t = {float(t[row])!r} s, but the walk {walk.name!r} has "
                f"t = {float(walk.t[row])!r} s at this sample (a stance file of another walk?)",
                "t",
                row + 1,
            )
    return stance, p
