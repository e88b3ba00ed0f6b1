"""Tiny labelled walks written to a temporary folder, for the training tests."""

from __future__ import annotations

import numpy as np
import pytest

from pdr.data.io import write_walk
from pdr.data.walk import ArrayGeometry, Walk

RATE = 200.0


def toy_walk(seed: int, n: int = 1200) -> Walk:
    """A 1-Hz toy gait on one IMU whose z points down: stance 0.4 s, then a swing."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    stance = (t % 1.0) < 0.4
    swing = ~stance[:, None]
    gyr = swing * 4 * np.sin(2 * np.pi * t)[:, None] * [0.2, 1.0, 0.1]
    acc = swing * 6 * np.cos(3 * np.pi * t)[:, None] * [1.0, 0.3, 0.5] + [0.0, 0.0, -9.81]
    gyr = gyr + 0.01 * rng.standard_normal((n, 3))
    acc = acc + 0.05 * rng.standard_normal((n, 3))
    return Walk(
        t=t, gyr=gyr[:, None], acc=acc[:, None], array=ArrayGeometry.single(), stance=stance,
        meta={"name": f"toy{seed}", "source_best_detector": "shoe" if seed % 2 else "vicon"},
    )  # fmt: skip


@pytest.fixture(scope="session")
def toy_data_dir(tmp_path_factory):
    """Four toy walks; with ``val_positions=(0,)`` the first is the validation walk."""
    root = tmp_path_factory.mktemp("toy_walks")
    for seed in range(4):
        write_walk(toy_walk(seed), root / f"walk{seed}")
    return root
