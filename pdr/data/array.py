"""Read and write ``array.json`` (the array geometry) and find the shipped presets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pdr.data.atomic import write_text_atomic
from pdr.data.walk import ArrayGeometry
from pdr.errors import WalkFormatError
from pdr.resources import config_path

PRESETS = ("mimu22bt", "mimu4444", "single")

# |det R - 1| and |RᵀR - I| above this are not a rotation (JSON round-off is ~1e-9).
_ROT_TOL = 1e-6
# Keys of a sensor's optional "range" (walk format v1.1): ± rad/s and ± m/s².
RANGE_KEYS = ("gyr", "acc")


def array_from_dict(data: dict, source: str = "array.json") -> ArrayGeometry:
    """Build and validate an :class:`ArrayGeometry` from the parsed ``array.json``."""
    sensors = data.get("sensors") if isinstance(data, dict) else None
    if not isinstance(sensors, list) or not sensors:
        raise WalkFormatError(source, "expected an object with a non-empty list 'sensors'")
    p_b, r_sb, ranges = [], [], []
    for i, s in enumerate(sensors):
        where = f"sensors[{i}]"
        if s.get("id", i) != i:
            raise WalkFormatError(
                source,
                f"{where}: id {s.get('id')} where {i} was expected "
                "(sensors are listed in order 0..K-1)",
            )
        try:
            p = np.asarray(s["p_B"], dtype=float)
            r = np.asarray(s["R_SB"], dtype=float)
        except KeyError as e:
            raise WalkFormatError(source, f"{where}: missing key {e.args[0]!r}") from None
        except (TypeError, ValueError):
            raise WalkFormatError(source, f"{where}: p_B and R_SB must be numbers") from None
        if p.shape != (3,) or r.shape != (3, 3):
            raise WalkFormatError(source, f"{where}: p_B must have 3 numbers and R_SB 3x3")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
            raise WalkFormatError(source, f"{where}: p_B and R_SB must be finite")
        if np.abs(r.T @ r - np.eye(3)).max() > _ROT_TOL or abs(np.linalg.det(r) - 1) > _ROT_TOL:
            raise WalkFormatError(
                source,
                f"{where}: R_SB is not a proper rotation (RᵀR = I, det R = +1): "
                f"det = {np.linalg.det(r):.6g}",
            )
        p_b.append(p)
        r_sb.append(r)
        ranges.append(_range(s.get("range"), f"{where}: range", source))
    rng = np.array(ranges) if np.isfinite(ranges).any() else None
    return ArrayGeometry(
        str(data.get("name", Path(source).stem)), np.stack(p_b), np.stack(r_sb), rng
    )


def _range(value, where: str, source: str) -> list[float]:
    """``[gyr, acc]`` of an optional ``"range": {"gyr": rad/s, "acc": m/s²}`` (NaN if absent)."""
    if value is None:
        return [np.nan, np.nan]
    if not isinstance(value, dict) or not value or set(value) - set(RANGE_KEYS):
        raise WalkFormatError(
            source, f"{where}: expected an object with 'gyr' (rad/s) and/or 'acc' (m/s²)"
        )
    out = []
    for key in RANGE_KEYS:
        v = value.get(key)
        ok = v is None or (
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0
        )
        if not ok:
            raise WalkFormatError(source, f"{where}.{key}: must be a positive number, found {v!r}")
        out.append(np.nan if v is None else float(v))
    return out


def array_to_dict(geo: ArrayGeometry, notes: str | None = None) -> dict:
    """The ``array.json`` form of ``geo``."""
    out: dict = {"name": geo.name}
    if notes:
        out["notes"] = notes
    out["sensors"] = [
        {"id": i, "p_B": geo.p_b[i].tolist(), "R_SB": geo.r_sb[i].tolist()}
        for i in range(geo.n_sensors)
    ]
    if geo.ranges is not None:
        for s, r in zip(out["sensors"], geo.ranges, strict=True):
            if given := {k: float(v) for k, v in zip(RANGE_KEYS, r, strict=True) if np.isfinite(v)}:
                s["range"] = given
    return out


def read_array(path: str | Path) -> ArrayGeometry:
    """Read an ``array.json`` file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise WalkFormatError(path, "file not found") from None
    except json.JSONDecodeError as e:
        raise WalkFormatError(path, f"not valid JSON: {e}") from None
    return array_from_dict(data, str(path))


def write_array(path: str | Path, geo: ArrayGeometry) -> None:
    """Write ``geo`` as ``array.json`` (atomically)."""
    write_text_atomic(path, json.dumps(array_to_dict(geo), indent=1) + "\n")


def load_array(name_or_path: str | Path) -> ArrayGeometry:
    """A preset by name (``mimu22bt``, ``mimu4444``, ``single``) or an ``array.json`` path."""
    if str(name_or_path) in PRESETS:
        return read_array(config_path("arrays", f"{name_or_path}.json"))
    path = Path(name_or_path)
    if not path.exists():
        raise WalkFormatError(
            path, f"no such array file, and not a preset (presets: {', '.join(PRESETS)})"
        )
    return read_array(path)
