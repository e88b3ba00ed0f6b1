"""Small simulated walks for the stream tests, on disk as walk directories."""

from __future__ import annotations

from pathlib import Path

import pytest

from pdr.data.io import write_walk


@pytest.fixture(scope="session")
def sim_walk(tmp_path_factory) -> tuple[object, Path]:
    """A 4 s straight walk (MIMU22BT, 200 Hz, stance labels; starts standing) and its folder."""
    from pdr.sim import simulate_preset

    walk = simulate_preset("straight", duration=4.0, seed=4)
    path = tmp_path_factory.mktemp("stream") / "walk"
    write_walk(walk, path)
    return walk, path


@pytest.fixture(scope="session")
def sim_lines(sim_walk) -> list[str]:
    """The lines of ``sim_walk``'s imu.csv (the header first), newlines kept."""
    return (sim_walk[1] / "imu.csv").read_text().splitlines(keepends=True)
