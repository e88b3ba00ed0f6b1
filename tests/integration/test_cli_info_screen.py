"""``pdr info`` reports what the reader's value screens repaired, and refuses what they cannot."""

import json

import numpy as np
import pytest

from pdr.cli.main import main
from pdr.data import write_walk
from pdr.sim import SensorConfig, simulate_preset

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


@pytest.fixture(scope="module")
def repaired(tmp_path_factory):
    """A 4 s MIMU22BT walk: sensor 1 a ±2 g part, sensor 3 frozen, one glitch in acc0_x."""
    low = SensorConfig(acc_range=2 * 9.80665, clipped_sensors=(1,))
    walk = simulate_preset("straight", array="mimu22bt", seed=4, duration=4.0, sensors=low)
    walk.gyr[:, 3] = walk.gyr[0, 3]
    walk.acc[50, 0, 0] = 1e30
    path = tmp_path_factory.mktemp("info") / "w"
    write_walk(walk, path)
    return path


def test_info_reports_screens(repaired, capsys):
    assert main(["info", str(repaired)]) == 0
    out = capsys.readouterr().out
    assert "glitches:   acc0_x: 1 reading(s) set to NaN, rows 51" in out
    assert "dropped:    sensor 3, its gyroscope reads the same values in 100% of the samples" in out
    assert "clipped:    acc1_" in out and "at ±19.61 m/s²" in out
    assert main(["info", str(repaired), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["glitches"] == [{"column": "acc0_x", "count": 1, "rows": [51]}]
    assert list(s["dropped_sensors"]) == ["3"]
    assert {c["sensor"] for c in s["clipped"]} == {1} and all(c["spans_s"] for c in s["clipped"])


def test_info_clean_walk_says_nothing_to_repair(tmp_path, capsys):
    write_walk(simulate_preset("straight", array="single", seed=4, duration=3.0), tmp_path / "w")
    assert main(["info", str(tmp_path / "w")]) == 0
    assert "screens:    nothing to repair" in capsys.readouterr().out


def test_info_time_in_ms_exits_2(tmp_path, capsys):
    write_walk(simulate_preset("straight", array="single", seed=4, duration=3.0), tmp_path / "w")
    csv = tmp_path / "w" / "imu.csv"
    lines = csv.read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    for r in rows:
        r[0] = repr(float(r[0]) * 1000)
    csv.write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
    assert main(["info", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pdr: error: {csv}, column 't': t looks like milliseconds")
    assert "divide t by 1000" in err


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A 5 s single-IMU figure-eight walk, nothing wrong with it."""
    path = tmp_path_factory.mktemp("info") / "w"
    write_walk(simulate_preset("figure8", array="single", seed=2, duration=5.0), path)
    return path


def test_info_says_what_to_check(clean, capsys):
    assert main(["info", str(clean)]) == 0
    out = capsys.readouterr().out
    for line in ("gaps:       none", "units:      |acc| median", "at stance (detected)",
                 "detected:   stance", "(learned detector, threshold", "problems:   "):  # fmt: skip
        assert line in out, line
    assert out.rstrip().endswith(f"next:       pdr run {clean} --out DIR")
    assert main(["info", str(clean), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["jitter_max_fraction"] < 0.05 and s["gaps"] == 0
    assert abs(s["acc_norm_at_stance_m_s2"][0] / 9.81 - 1) < 0.02  # the foot at rest: gravity
    assert 0 < s["gyro_norm_p99_rad_s"][0] <= s["gyro_norm_max_rad_s"][0] < 25
    assert 0.1 < s["detected_stance"]["fraction"] < 0.9 and s["detected_stance"]["phases"] > 0
    assert s["units_stance"] == "detected" and s["next"] == f"pdr run {clean} --out DIR"
    assert not any("accelerometer" in p or "NaN" in p for p in s["problems"])


def test_info_no_detect_uses_the_labels(clean, capsys):
    assert main(["info", str(clean), "--no-detect", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["detected_stance"] is None and s["units_stance"] == "labels"
    assert main(["info", str(clean), "--no-detect"]) == 0
    assert "detected:   not run (--no-detect)" in capsys.readouterr().out


def test_info_flags_nan_rows_gaps_and_an_accelerometer_scale_error(tmp_path, capsys):
    walk = simulate_preset("figure8", array="single", seed=2, duration=5.0)
    walk.acc *= 1.05  # a 5 % scale error: not refused by the reader, off gravity at stance
    walk.gyr[100:110] = np.nan
    walk.acc[100:110] = np.nan
    keep = np.ones(walk.n_samples, bool)
    keep[300:320] = False  # a 0.1 s gap
    write_walk(walk.select(keep), tmp_path / "w")
    assert main(["info", str(tmp_path / "w"), "--json"]) == 0
    found = json.loads(capsys.readouterr().out)["problems"]
    assert any(p.startswith("NaN sensor readings (gyr0_x 10,") for p in found), found
    assert any(p.startswith("1 gap(s) longer than 1.5 periods, the largest 0.1") for p in found)
    assert any(p.startswith("accelerometer 0: |acc| at stance is 10.3") and "+5." in p
               for p in found), found  # fmt: skip
    assert main(["info", str(tmp_path / "w")]) == 0
    assert "\n  - accelerometer 0: |acc| at stance" in capsys.readouterr().out


def test_info_accelerometer_in_g_exits_2(tmp_path, capsys):
    walk = simulate_preset("figure8", array="single", seed=2, duration=5.0)
    walk.acc /= 9.80665
    write_walk(walk, tmp_path / "w")
    assert main(["info", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert "column 'acc0_x'" in err and "accelerometer 0 looks like g" in err
    assert "multiply by 9.80665" in err
