"""Loader of the pyshoe processed trials (University of Toronto foot-mounted INS dataset).

The dataset is that of Wagstaff, Peretroukhin, Kelly, IEEE Sensors J. 2020.
Each trial is a MATLAB file with ``ts (1, T)`` s, ``imu (T, 6)`` = [specific force m/s² |
angular rate rad/s] of one foot-mounted IMU (sensor z down), ``gt (T, 3)`` m VICON position of
the foot resampled to the IMU times, the zero-velocity outputs ``zv_{shoe,ared,amvd,mbgtd,vicon}
_opt (1, T)`` of five detectors at thresholds ``G_*_opt`` grid-searched per trial against VICON,
``best_detector``, ``best_error`` and ``trial_error`` (m).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from pdr.data.walk import ArrayGeometry, Walk
from pdr.errors import WalkFormatError

DETECTORS = ("shoe", "ared", "amvd", "mbgtd", "vicon")
SOURCE = (
    'utiasSTARS/pyshoe VICON dataset (Wagstaff, Peretroukhin, Kelly, "Robust Data-Driven '
    'Zero-Velocity Detection for Foot-Mounted Inertial Navigation", IEEE Sensors J. 2020), '
    "processed trial {file}"
)
LICENSE = (
    "No license file in github.com/utiasSTARS/pyshoe (dataset published open-access on IEEE "
    'DataPort, "University of Toronto Foot-Mounted Inertial Navigation Dataset"); treat as '
    "research use and cite Wagstaff et al. 2020."
)
NOTES = (
    "Converted by `pdr convert pyshoe`. Single foot-mounted IMU, K = 1, sensor z down. t = ts - "
    "ts[0]; acc = imu[:, 0:3] (m/s²), gyr = imu[:, 3:6] (rad/s), unchanged. ref_px/py/pz = "
    "[gt_x, -gt_y, gt_z]: the source gt is mirrored relative to the IMU-derived trajectory, its "
    "y axis is negated here. gt is the VICON position of the foot (not the IMU origin; lever arm "
    "unknown); no reference orientation. stance = zero-velocity output of the source's best "
    "detector for this trial ({best}); the outputs of all five detectors are the extra columns "
    "zv_shoe, zv_ared, zv_amvd, zv_mbgtd, zv_vicon. Median rate {rate:.2f} Hz."
)


def _get(mat: dict, key: str, path: Path, shape: tuple[int | None, ...]) -> np.ndarray:
    if key not in mat:
        raise WalkFormatError(path, f"not a pyshoe processed trial: no variable {key!r}")
    a = np.asarray(mat[key])
    a = a.reshape(-1) if len(shape) == 1 else a
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        raise WalkFormatError(path, f"variable {key!r} has shape {a.shape}, expected {shape}")
    return a


def read_pyshoe_mat(path: str | Path) -> Walk:
    """Read a pyshoe processed trial ``.mat`` as a single-IMU walk.

    Returns:
        The walk (array ``single``): ``t`` from 0 s, ``acc``/``gyr`` unchanged,
        ``ref_p = [gt_x, -gt_y, gt_z]`` (the source gt is mirrored), ``stance`` = the
        zero-velocity output of the trial's best detector, ``extra`` = the five detectors'
        outputs ``zv_<detector>`` (0/1), ``meta`` with the source, license, notes,
        ``source_best_error_m``, ``source_best_detector`` and ``source_thresholds``.

    Raises:
        WalkFormatError: not a readable MAT file, or a variable missing or of the wrong shape.
    """
    path = Path(path)
    try:
        mat = scipy.io.loadmat(path)
    except (OSError, ValueError, NotImplementedError, scipy.io.matlab.MatReadError) as e:
        raise WalkFormatError(path, f"cannot be read as a MATLAB file: {e}") from None
    ts = _get(mat, "ts", path, (None,)).astype(float)
    t_len = len(ts)
    imu = _get(mat, "imu", path, (t_len, 6)).astype(float)
    gt = _get(mat, "gt", path, (t_len, 3)).astype(float)
    zv = {d: _get(mat, f"zv_{d}_opt", path, (t_len,)).astype(np.int8) for d in DETECTORS}
    best = str(_get(mat, "best_detector", path, (1,))[0]).strip()
    if best not in DETECTORS:
        raise WalkFormatError(path, f"best_detector {best!r} is not one of {DETECTORS}")
    t = ts - ts[0]
    meta = {
        "name": path.stem,
        "source": SOURCE.format(file=path.name),
        "license": LICENSE,
        "notes": NOTES.format(best=best, rate=1.0 / np.median(np.diff(t))),
        "source_best_error_m": float(_get(mat, "best_error", path, (1,))[0]),
        # the thresholds are grid points stored with round-off (0.020000000000000004)
        "source_thresholds": {
            d: float(f"{_get(mat, f'G_{d}_opt', path, (1,))[0]:.12g}") for d in DETECTORS
        },
        "source_best_detector": best,
    }
    return Walk(
        t=t,
        gyr=imu[:, None, 3:6].copy(),
        acc=imu[:, None, 0:3].copy(),
        array=ArrayGeometry.single(),
        stance=zv[best] == 1,
        ref_p=gt * np.array([1.0, -1.0, 1.0]),
        meta=meta,
        extra={f"zv_{d}": zv[d] for d in DETECTORS},
    )
