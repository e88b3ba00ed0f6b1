"""``pdr convert csv|xsens|xio|microstrain``: exit statuses, messages, inputs never overwritten."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pdr.cli.main import main
from pdr.data import read_walk

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "imu_export.csv"


def export(path: Path, n: int = 300, swap: bool = False) -> Path:
    """A small x-io style export (Time (s), deg/s, g) of a swinging foot at 100 Hz."""
    t = np.arange(n) / 100.0
    swing = np.where((t % 1.0) >= 0.5, np.sin(2 * np.pi * t), 0.0)
    df = pd.DataFrame({"Time (s)": t})
    for a, v in zip("XYZ", (0 * t, 250 * swing, 5 + 0 * t), strict=True):
        df[f"Gyroscope {a} (deg/s)"] = v
    for a, v in zip("XYZ", (0.3 * swing, 0 * t, 1 + 0 * t), strict=True):
        df[f"Accelerometer {a} (g)"] = v
    if swap:
        df = df.iloc[np.r_[0:10, 11, 10, 12:n]]
    df.to_csv(path, index=False)
    return path


def test_example_export_converts_with_no_flags(tmp_path, capsys):
    out = tmp_path / "my_walk"
    assert main(["convert", "csv", str(EXAMPLE), str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out}: ")
    walk = read_walk(out)
    assert walk.n_sensors == 1 and walk.rate == pytest.approx(100.0) and walk.duration > 30
    ref = pd.read_csv(REPO / "examples" / "imu_export_reference.csv")
    np.testing.assert_allclose(walk.t, ref["t"].to_numpy(), atol=1e-9)
    assert EXAMPLE.stat().st_size <= 400_000


@pytest.mark.filterwarnings("default::pdr.data.WalkFormatWarning")
def test_warnings_and_errors_name_file_column_row(tmp_path, capsys):
    bad = export(tmp_path / "bad.csv", swap=True)
    assert main(["convert", "csv", str(bad), str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pdr: error: {bad}, column 'Time (s)', row 12: rows out of time order")
    assert not (tmp_path / "w").exists()
    assert main(["convert", "csv", str(bad), str(tmp_path / "w"), "--sort"]) == 0
    assert (
        f"pdr: warning: {bad}: 1 step(s) back in time: 2 row(s) sorted" in capsys.readouterr().err
    )
    args = ["convert", "xio", str(bad), str(tmp_path / "w2"), "--sort", "--gyro-unit", "rad/s"]
    assert main(args) == 2
    assert "the header says deg/s, the flag says rad/s" in capsys.readouterr().err


def test_map_flags_and_yaml(tmp_path, capsys):
    src = pd.read_csv(export(tmp_path / "x.csv"))
    src.columns = ["clock", "p", "q", "r", "u", "v", "w"]
    src.to_csv(tmp_path / "plain.csv", index=False)
    flags = ["--map", "t=clock", "--map", "gyr_x=p", "--map", "gyr_y=-q", "--map", "gyr_z=r"]
    (tmp_path / "map.yaml").write_text("acc_x: u\nacc_y: v\nacc_z: w\n")
    flags += ["--map", str(tmp_path / "map.yaml"), "--gyro-unit", "deg/s", "--acc-unit", "g"]
    args = ["convert", "csv", str(tmp_path / "plain.csv"), str(tmp_path / "w"), *flags]
    assert main(args) == 0
    walk = read_walk(tmp_path / "w")
    np.testing.assert_allclose(walk.gyr[:, 0, 1], -np.radians(src["q"].to_numpy()))
    np.testing.assert_allclose(walk.acc[:, 0, 2], 9.80665 * src["w"].to_numpy())
    (tmp_path / "bad.yaml").write_text("- a list\n")
    assert main([*args[:4], "--map", str(tmp_path / "bad.yaml")]) == 2
    assert "bad.yaml: expected KEY: COLUMN lines" in capsys.readouterr().err


def test_never_writes_over_its_input(tmp_path, capsys):
    walk_dir = tmp_path / "w"
    walk_dir.mkdir()
    src = export(walk_dir / "imu.csv")
    before = src.read_bytes()
    assert main(["convert", "csv", str(src), str(walk_dir)]) == 2
    assert "is an input of this command" in capsys.readouterr().err
    assert src.read_bytes() == before and sorted(p.name for p in walk_dir.iterdir()) == ["imu.csv"]


def test_pyshoe_refuses_csv_options(tmp_path, capsys):
    assert main(["convert", "pyshoe", "x.mat", str(tmp_path / "o"), "--rate", "100"]) == 2
    assert "--rate: options of the CSV readers, not of pyshoe" in capsys.readouterr().err
