"""The reader's value screens (pdr.data.screen) and the time-unit and delimiter checks."""

from __future__ import annotations

import dataclasses
import json
import re
import warnings

import numpy as np
import pytest
from conftest import gait_walk, write_raw

from pdr.data.array import array_to_dict, read_array, write_array
from pdr.data.io import read_walk, walk_to_frame, write_walk
from pdr.data.validate import WalkFormatWarning, _window_var
from pdr.data.walk import ArrayGeometry
from pdr.errors import WalkFormatError
from pdr.sim import SensorConfig, simulate_preset

G2 = 2 * 9.80665
NOTHING_FOUND = {"glitches": [], "dropped": {}, "clipped": [], "gyro_scale": {},
                 "gyro_scale_corrected": False}  # fmt: skip


def _read_quiet(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", WalkFormatWarning)
        return read_walk(path)


def _screen_warnings(path):
    """The walk and the value screens' warning messages (sampling and NaN counts left out)."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        w = read_walk(path)
    skip = ("irregular sampling", "missing sensor values")
    return w, [str(r.message) for r in rec if not any(s in str(r.message) for s in skip)]


# -- time units, delimiter ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("factor", "unit", "divide"),
    [(1e3, "milliseconds", "1000"), (1e6, "microseconds", "1e6"), (1e9, "nanoseconds", "1e9")],
)
def test_time_not_in_seconds_is_refused(tmp_path, frame, walk, factor, unit, divide):
    frame["t"] = frame["t"] * factor + 12345.0 * factor  # a clock that does not start at 0
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.raises(WalkFormatError, match=rf"t looks like {unit}, not seconds") as e:
        read_walk(tmp_path / "w")
    assert e.value.column == "t" and f"divide t by {divide}" in str(e.value)
    assert "as seconds no IMU's rate" in str(e.value)


def test_slow_rate_in_seconds_is_accepted(tmp_path, frame, walk):
    frame["t"] *= 10.0  # 10 Hz: slow, but seconds
    write_raw(tmp_path / "w", frame, walk.array)
    assert _read_quiet(tmp_path / "w").n_samples == walk.n_samples


@pytest.mark.parametrize(("sep", "name"), [(";", "semicolon"), ("\t", "tab")])
def test_delimiter_is_named(tmp_path, frame, walk, sep, name):
    write_raw(tmp_path / "w", frame, walk.array)
    frame.to_csv(tmp_path / "w" / "imu.csv", index=False, sep=sep)
    with pytest.raises(
        WalkFormatError, match=re.escape(f"separated by {sep!r} ({name}), not commas")
    ):
        read_walk(tmp_path / "w")


# -- glitches ----------------------------------------------------------------------------------


@pytest.mark.parametrize("column", ["gyr1_y", "acc0_x"])
def test_absurd_reading_is_a_glitch(tmp_path, frame, walk, column):
    frame.loc[100, column] = 1e30
    write_raw(tmp_path / "w", frame, walk.array)
    w, msgs = _screen_warnings(tmp_path / "w")
    assert len(msgs) == 1 and f"{column} row(s) 101" in msgs[0] and "set to NaN" in msgs[0]
    kind, i, axis = column[:3], int(column[3]), "xyz".index(column[-1])
    x = getattr(w, kind)
    assert np.isnan(x[100, i, axis]) and np.isfinite(x).sum() == x.size - 1
    assert [g["column"] for g in w.screen["glitches"]] == [column]


def test_many_glitches_are_refused(tmp_path, frame, walk):
    frame.loc[::40, "acc1_z"] = -1e7  # 2.5 % of the samples
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.raises(WalkFormatError, match=r"sensor 1: 15 of 600 samples \(2.5%\)") as e:
        read_walk(tmp_path / "w")
    assert e.value.column == "acc1_z" and e.value.row == 1


def test_deg_s_gyro_is_still_reported_as_deg_s(tmp_path, frame, walk):
    cols = [c for c in frame.columns if c.startswith("gyr")]
    frame[cols] = np.degrees(frame[cols]) * 3  # peaks of ~690 "rad/s": far beyond the limit
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.raises(WalkFormatError, match=r"gyroscope 0 looks like deg/s"):
        read_walk(tmp_path / "w")


def test_window_var_is_nan_safe_and_precise():
    rng = np.random.default_rng(0)
    x = 9.81 + 0.01 * rng.standard_normal((50, 3))
    x[7] = np.nan
    v = _window_var(x, 5)
    naive = np.array([x[j : j + 5].var(axis=0).sum() for j in range(46)])
    assert np.isnan(v[3:8]).all()
    np.testing.assert_allclose(v[8:], naive[8:], rtol=1e-9)


def test_nan_does_not_hide_deg_s_at_rest(tmp_path, rng):
    # Gentle motion (p99 below the limit even in deg/s), 3 deg/s at rest, one missing acc value.
    w = gait_walk(rng, swing_gyr=0.3, rest_bias=0.05)
    df = walk_to_frame(w)
    gyr = [c for c in df.columns if c.startswith("gyr")]
    df[gyr] = np.degrees(df[gyr])
    df.loc[2, "acc0_x"] = np.nan
    write_raw(tmp_path / "bad", df, w.array)
    with pytest.raises(WalkFormatError, match=r"gyroscope 0 looks like deg/s.*at rest"):
        _read_quiet(tmp_path / "bad")


# -- dead sensors ------------------------------------------------------------------------------


def test_frozen_sensor_of_an_array_is_dropped(tmp_path, frame, walk):
    frame.loc[200:420, ["gyr1_x", "gyr1_y", "gyr1_z"]] = [0.5, -0.25, 0.125]  # 2.2 s at 100 Hz
    write_raw(tmp_path / "w", frame, walk.array)
    w, msgs = _screen_warnings(tmp_path / "w")
    assert len(msgs) == 1 and "sensor 1 is dead and dropped" in msgs[0]
    assert "reads exactly (0.5, -0.25, 0.125) for 2.2 s" in msgs[0]
    assert w.dropped_sensors == (1,) and list(w.screen["dropped"]) == [1]
    assert np.isnan(w.gyr[:, 1]).all() and np.isnan(w.acc[:, 1]).all()
    np.testing.assert_array_equal(w.gyr[:, 0], walk.gyr[:, 0])


def test_short_freeze_and_common_rest_are_not_dead(tmp_path, frame, walk):
    frame.loc[200:250, ["gyr1_x", "gyr1_y", "gyr1_z"]] = 0.0  # 0.5 s: under the 1 s
    cols = [c for c in frame.columns if c[:3] in ("gyr", "acc")]
    frame.loc[300:450, cols] = frame.loc[300, cols].to_numpy()  # both still: noise-free data
    write_raw(tmp_path / "w", frame, walk.array)
    w, msgs = _screen_warnings(tmp_path / "w")
    assert msgs == [] and w.dropped_sensors == ()


@pytest.mark.parametrize("sensors", [2, 1])
def test_all_zero_data_is_refused(tmp_path, frame, walk, sensors):
    cols = [c for c in frame.columns if c[:3] in ("gyr", "acc")]
    frame[cols] = 0.0
    geo = walk.array
    if sensors == 1:
        frame = frame.drop(columns=[c for c in frame.columns if c.split("_")[0][-1:] == "1"])
        geo = ArrayGeometry.single()
    write_raw(tmp_path / "w", frame, geo)
    what = "the IMU is dead" if sensors == 1 else r"every sensor of the array \(2\) is dead"
    with pytest.raises(WalkFormatError, match=what + r": sensor 0: its gyroscope reads the same"):
        _read_quiet(tmp_path / "w")


# -- geometry ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim4():
    """A 4 s MIMU22BT walk (4 IMUs, two of them upside down)."""
    return simulate_preset("straight", array="mimu22bt", seed=5, duration=4.0)


def test_wrong_rotation_is_named(tmp_path, sim4):
    write_walk(sim4, tmp_path / "w")
    d = array_to_dict(sim4.array)
    d["sensors"][2]["R_SB"] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z: axes swapped
    (tmp_path / "w" / "array.json").write_text(json.dumps(d))
    with pytest.raises(WalkFormatError, match=r"sensor 2: its gyro rotated by R_SB disagrees") as e:
        _read_quiet(tmp_path / "w")
    assert e.value.path == str(tmp_path / "w" / "array.json")
    assert "sensor 0" not in str(e.value) and "R_SB or its axes are wrong" in str(e.value)


def test_wrong_rotation_of_a_pair_names_both(tmp_path, frame, walk):
    d = array_to_dict(walk.array)
    d["sensors"][1]["R_SB"] = np.eye(3).tolist()  # the data were made with diag(1, -1, -1)
    write_raw(tmp_path / "w", frame, d)
    with pytest.raises(WalkFormatError, match=r"sensors 0 and 1: their gyros rotated by R_SB"):
        _read_quiet(tmp_path / "w")


def test_right_geometry_passes(tmp_path, sim4):
    write_walk(sim4, tmp_path / "w")
    w, msgs = _screen_warnings(tmp_path / "w")
    assert msgs == [] and w.screen == NOTHING_FOUND


def test_gyro_scale_error_is_named_and_divided_out(tmp_path, sim4):
    gyr = sim4.gyr.copy()
    gyr[:, 1] *= 1.02  # a 2 % scale-factor error on every axis of sensor 1
    write_walk(dataclasses.replace(sim4, gyr=gyr), tmp_path / "w")
    w, msgs = _screen_warnings(tmp_path / "w")
    assert list(w.screen["gyro_scale"]) == [1] and w.screen["gyro_scale_corrected"]
    found = np.asarray(w.screen["gyro_scale"][1])
    assert np.all(np.isnan(found) | (np.abs(found - 1.02) < 2e-3)) and np.isfinite(found).any()
    assert len(msgs) == 1 and "sensor 1: its gyroscope reads another scale" in msgs[0]
    assert "divided out" in msgs[0]
    fixed = np.isfinite(found)
    err_before = np.abs(gyr[:, 1, fixed] - sim4.gyr[:, 1, fixed]).max()
    err_after = np.abs(w.gyr[:, 1, fixed] - sim4.gyr[:, 1, fixed]).max()
    assert err_after < 0.1 * err_before
    np.testing.assert_array_equal(w.gyr[:, [0, 2, 3]], sim4.gyr[:, [0, 2, 3]])


def test_gyro_scale_of_a_pair_is_reported_not_corrected(tmp_path, sim4):
    pair = ArrayGeometry("pair", sim4.array.p_b[:2], sim4.array.r_sb[:2])
    gyr = sim4.gyr[:, :2].copy()
    gyr[:, 0] *= 0.97
    walk = dataclasses.replace(sim4, array=pair, gyr=gyr, acc=sim4.acc[:, :2], bias_g=None,
                               bias_a=None)  # fmt: skip
    write_walk(walk, tmp_path / "w")
    w, msgs = _screen_warnings(tmp_path / "w")
    assert set(w.screen["gyro_scale"]) == {0, 1} and not w.screen["gyro_scale_corrected"]
    assert any("kept as read" in m for m in msgs)
    np.testing.assert_array_equal(w.gyr, gyr)


# -- clipping ----------------------------------------------------------------------------------


def test_clipped_single_imu(tmp_path):
    w = simulate_preset("straight", array="single", seed=5, duration=4.0,
                        sensors=SensorConfig(acc_range=G2))  # fmt: skip
    rail = np.abs(w.acc) >= G2 * (1 - 1e-12)
    write_walk(w, tmp_path / "w")
    r, msgs = _screen_warnings(tmp_path / "w")
    assert len(msgs) == 1 and "clipped readings (stuck at the sensor's range)" in msgs[0]
    assert "at ±19.61 m/s²" in msgs[0] and "t = " in msgs[0]
    # every run of 3 or more at the rail is found; nothing else is touched
    assert np.isnan(r.acc[rail]).sum() >= 0.9 * rail.sum()
    assert not np.isnan(r.acc[~rail]).any() and not np.isnan(r.gyr).any()


def test_range_in_array_json_makes_it_exact(tmp_path):
    w = simulate_preset("straight", array="single", seed=5, duration=4.0,
                        sensors=SensorConfig(acc_range=G2))  # fmt: skip
    write_walk(w, tmp_path / "w")
    d = array_to_dict(w.array)
    d["sensors"][0]["range"] = {"acc": G2}
    (tmp_path / "w" / "array.json").write_text(json.dumps(d))
    r = _read_quiet(tmp_path / "w")
    np.testing.assert_array_equal(np.isnan(r.acc), np.abs(w.acc) >= 0.999 * G2)


def test_short_clip_found_by_the_other_sensor(tmp_path, frame, walk):
    # A 2-sample spike of +8 rad/s about y that sensor 0 clips at 6 rad/s: too short for the
    # run rule, but sensor 1 (R_SB = diag(1, -1, -1)) reads it.
    peak = int(np.argmax(walk.gyr[:, 0, 1]))
    frame.loc[peak : peak + 1, "gyr0_y"] = 6.0
    frame.loc[peak : peak + 1, "gyr1_y"] -= 8.0
    write_raw(tmp_path / "w", frame, walk.array)
    w, msgs = _screen_warnings(tmp_path / "w")
    assert len(msgs) == 1 and "gyr0_y: 2 sample(s) at ±6 rad/s in 1 span(s)" in msgs[0]
    assert np.isnan(w.gyr[peak : peak + 2, 0, 1]).all() and np.isnan(w.gyr).sum() == 2


def test_range_round_trip_and_errors(tmp_path):
    geo = ArrayGeometry(
        "r", np.zeros((2, 3)), np.stack([np.eye(3)] * 2), np.array([[34.9, np.nan], [8.7, 156.9]])
    )
    write_array(tmp_path / "a.json", geo)
    sensors = json.loads((tmp_path / "a.json").read_text())["sensors"]
    assert sensors[0]["range"] == {"gyr": 34.9} and sensors[1]["range"] == {
        "gyr": 8.7,
        "acc": 156.9,
    }
    np.testing.assert_array_equal(read_array(tmp_path / "a.json").ranges, geo.ranges)
    for bad, message in (
        ({"gyro": 1.0}, "range: expected an object"),
        ({"acc": -2.0}, "range.acc: must"),
    ):
        sensors[1]["range"] = bad
        (tmp_path / "a.json").write_text(json.dumps({"sensors": sensors}))
        with pytest.raises(WalkFormatError, match=rf"sensors\[1\]: {message}"):
            read_array(tmp_path / "a.json")


# -- the public walks --------------------------------------------------------------------------


def test_public_walks_pass_every_screen(shared_data):
    for path in sorted(p.parent for p in shared_data.glob("*/*/array.json")):
        w, msgs = _screen_warnings(path)
        assert msgs == [] and w.screen == NOTHING_FOUND, path
