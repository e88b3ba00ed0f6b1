"""Small synthetic walks for the data tests (built in memory, written to tmp_path)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pdr.data.array import array_to_dict
from pdr.data.io import walk_to_frame
from pdr.data.walk import ArrayGeometry, Walk

G = 9.81


def two_imu_array() -> ArrayGeometry:
    """Sensor 0 as the body, sensor 1 upside down (R_SB = diag(1, -1, -1)) 1 cm along x."""
    return ArrayGeometry(
        "test2",
        np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]),
        np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])]),
    )


def gait_walk(
    rng: np.random.Generator,
    n: int = 600,
    rate: float = 100.0,
    swing_gyr: float = 4.0,
    rest_bias: float = 0.01,
) -> Walk:
    """A 2-IMU walk: 0.5 s stance / 0.5 s swing, plausible SI units, every optional part.

    Swing: rotation up to ``swing_gyr`` rad/s about y and a forward acceleration; stance:
    gravity (+G on the body z axis) and a gyro bias of ``rest_bias`` rad/s, plus noise.
    """
    t = np.arange(n) / rate
    phase = (t % 1.0) / 0.5
    swing = phase >= 1.0
    s = np.where(swing, np.sin(np.pi * (phase - 1.0)), 0.0)
    omega_b = np.zeros((n, 3))
    omega_b[:, 1] = swing_gyr * s
    f_b = np.tile([0.0, 0.0, G], (n, 1))
    f_b[:, 0] = 5.0 * np.where(swing, np.sin(2 * np.pi * (phase - 1.0)), 0.0)
    geo = two_imu_array()
    gyr = np.einsum("kij,tj->tki", geo.r_sb, omega_b) + rest_bias
    acc = np.einsum("kij,tj->tki", geo.r_sb, f_b)
    gyr += 0.005 * rng.standard_normal(gyr.shape)
    acc += 0.02 * rng.standard_normal(acc.shape)
    yaw = 0.1 * t
    return Walk(
        t=t,
        gyr=gyr,
        acc=acc,
        array=geo,
        stance=~swing,
        ref_p=np.stack([0.5 * t, np.sin(t), np.zeros(n)], axis=1),
        ref_q=np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1),
        bias_g=np.full((n, 2, 3), rest_bias),
        bias_a=0.01 * rng.standard_normal((n, 2, 3)),
        meta={"name": "synthetic", "gravity": G},
        extra={"speed": rng.standard_normal(n), "step": (t // 1.0).astype(np.int64)},
    )


def write_raw(path: Path, df: pd.DataFrame, geo: ArrayGeometry | dict, meta=None) -> Path:
    """Write a (possibly broken) walk directory from a table and an array as they are."""
    path.mkdir(parents=True, exist_ok=True)
    df.to_csv(path / "imu.csv", index=False, na_rep="NaN")
    data = geo if isinstance(geo, dict) else array_to_dict(geo)
    (path / "array.json").write_text(json.dumps(data))
    if meta is not None:
        (path / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture
def walk(rng) -> Walk:
    return gait_walk(rng)


@pytest.fixture
def frame(walk) -> pd.DataFrame:
    return walk_to_frame(walk)
