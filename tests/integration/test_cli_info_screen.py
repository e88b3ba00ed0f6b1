"""``pdr info`` reports what the reader's value screens repaired, and refuses what they cannot."""

import json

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
