"""The generic CSV/TSV importer (docs/walk-format.md, "Importing a CSV export")."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from conftest import gait_walk, two_imu_array

from pdr.data.array import write_array
from pdr.data.csv_import import STANDARD_G, import_csv
from pdr.data.validate import WalkFormatWarning
from pdr.errors import WalkFormatError

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")
XYZ = ("x", "y", "z")


@pytest.fixture
def imu(rng):
    """One IMU of a 3 s, 100 Hz gait walk: t (s), gyr (rad/s), acc (m/s²)."""
    w = gait_walk(rng, n=300)
    return w.t, w.gyr[:, 0], w.acc[:, 0]


def write(path, columns: dict, sep=",", preamble="") -> str:
    """A CSV of ``columns`` (name -> values, written at full precision) under ``preamble``."""
    df = pd.DataFrame(columns)
    text = df.to_csv(index=False, sep=" " if sep == "ws" else sep)
    path.write_text(preamble + text)
    return str(path)


def table(t, gyr, acc, names, gyr_scale=1.0, acc_scale=1.0, time_scale=1.0) -> dict:
    """Columns named ``names`` = (time, gx, gy, gz, ax, ay, az) holding the readings / scales."""
    cols = {names[0]: t / time_scale}
    cols.update({n: gyr[:, j] / gyr_scale for j, n in enumerate(names[1:4])})
    cols.update({n: acc[:, j] / acc_scale for j, n in enumerate(names[4:7])})
    return cols


@pytest.mark.parametrize("sep", [",", ";", "\t", "ws"])
@pytest.mark.parametrize(
    "names, scales",
    [
        (("t", "gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"), (1, 1, 1)),
        (("Time (s)", "Gyroscope X (deg/s)", "Gyroscope Y (deg/s)", "Gyroscope Z (deg/s)",
          "Accelerometer X (g)", "Accelerometer Y (g)", "Accelerometer Z (g)"),
         (np.pi / 180, STANDARD_G, 1)),
        (("timestamp_ms", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"),
         (1, 1, 1e-3)),
        (("T", "Gyr_X", "Gyr_Y", "Gyr_Z", "Acc_X", "Acc_Y", "Acc_Z"), (1, 1, 1)),
        (("time[us]", "gx", "gy", "gz", "ax", "ay", "az"), (1, 1, 1e-6)),
        (("Time", "wx", "wy", "wz", "Acceleration_X[m/s^2]", "Acceleration_Y[m/s^2]",
          "Acceleration_Z[m/s^2]"), (1, 1, 1)),
    ],
)  # fmt: skip
def test_header_variants_and_delimiters(tmp_path, imu, names, scales, sep):
    t, gyr, acc = imu
    if sep == "ws":
        names = tuple(n.replace(" ", "_") for n in names)
    cols = table(t, gyr, acc, names, *scales)
    walk = import_csv(write(tmp_path / "x.csv", cols, sep))
    np.testing.assert_allclose(walk.gyr[:, 0], gyr, rtol=1e-15, atol=0)
    np.testing.assert_allclose(walk.acc[:, 0], acc, rtol=1e-15, atol=0)
    np.testing.assert_allclose(walk.t, t - t[0], rtol=1e-12, atol=1e-15)
    assert walk.array.name == "single" and walk.meta["name"] == "x"


def test_comments_data_start_and_decimal_comma(tmp_path, imu):
    t, gyr, acc = imu
    cols = table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"))
    text = pd.DataFrame(cols).to_csv(index=False, sep=";", decimal=",", float_format="%.12g")
    (tmp_path / "x.csv").write_text("FILE_INFO\nsomething,else\nDATA_START\n" + text)
    (tmp_path / "y.csv").write_text("// exported by a logger\n# rate 100 Hz\n\n" + text)
    for name in ("x.csv", "y.csv"):
        walk = import_csv(tmp_path / name)
        np.testing.assert_allclose(walk.gyr[:, 0], gyr, rtol=1e-11)


def test_units_from_header_and_from_flags_agree(tmp_path, imu):
    t, gyr, acc = imu
    named = table(t, gyr, acc, ("t (s)", "gx (deg/s)", "gy (deg/s)", "gz (deg/s)", "ax (g)",
                                "ay (g)", "az (g)"), np.pi / 180, STANDARD_G)  # fmt: skip
    bare = table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"), np.pi / 180, STANDARD_G)
    a = import_csv(write(tmp_path / "a.csv", named))
    b = import_csv(write(tmp_path / "b.csv", bare), gyro_unit="deg/s", acc_unit="g")
    np.testing.assert_array_equal(a.gyr, b.gyr)
    np.testing.assert_array_equal(a.acc, b.acc)
    assert "gyr in deg/s (header)" in a.meta["notes"] and "gyr in deg/s (flag)" in b.meta["notes"]
    with pytest.raises(WalkFormatError, match="the header says deg/s, the flag says rad/s"):
        import_csv(tmp_path / "a.csv", gyro_unit="rad/s")


def test_units_inferred_without_header_or_flag_warn(tmp_path, imu):
    t, gyr, acc = imu
    bare = table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"), np.pi / 180, STANDARD_G)
    with pytest.warns(WalkFormatWarning, match=r"read gyr deg/s, acc g from the magnitudes"):
        walk = import_csv(write(tmp_path / "a.csv", bare))
    np.testing.assert_allclose(walk.gyr[:, 0], gyr, rtol=1e-14)
    np.testing.assert_allclose(walk.acc[:, 0], acc, rtol=1e-14)


@pytest.mark.parametrize(
    "names, scales, flags, pattern",
    [
        # header says rad/s, the numbers are deg/s
        (("t", "gx (rad/s)", "gy (rad/s)", "gz (rad/s)", "ax", "ay", "az"), (np.pi / 180, 1),
         {}, r"column 'gx \(rad/s\)'.*look like deg/s"),
        # header says g, the numbers are m/s²
        (("t", "gx", "gy", "gz", "ax (g)", "ay (g)", "az (g)"), (1, 1), {},
         r"column 'ax \(g\)'.*look like m/s2"),
        # the flag says g, the numbers are m/s²
        (("t", "gx", "gy", "gz", "ax", "ay", "az"), (1, 1), {"acc_unit": "g"},
         r"column 'ax'.*median \|acc\| is 9\.8.*from the flag.*look like m/s2"),
        # the flag says deg/s, the numbers are rad/s
        (("t", "gx", "gy", "gz", "ax", "ay", "az"), (1, 1), {"gyro_unit": "deg/s"},
         r"column 'gx'.*look like rad/s"),
    ],
)  # fmt: skip
def test_unit_that_the_magnitudes_contradict_is_refused(tmp_path, imu, names, scales, flags,
                                                        pattern):  # fmt: skip
    t, gyr, acc = imu
    path = write(tmp_path / "x.csv", table(t, gyr, acc, names, *scales))
    with pytest.raises(WalkFormatError, match=pattern) as e:
        import_csv(path, **flags)
    assert str(e.value).startswith(f"{path}, column ")


def test_unit_that_the_data_cannot_tell_is_asked_for(tmp_path, imu):
    t, gyr, acc = imu
    still = table(t, 0.01 * gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"))
    with pytest.raises(WalkFormatError, match=r"column 'gx'.*does not tell.*--gyro-unit"):
        import_csv(write(tmp_path / "x.csv", still))
    walk = import_csv(tmp_path / "x.csv", gyro_unit="rad/s")  # at rest: stated, accepted
    np.testing.assert_allclose(walk.gyr[:, 0], 0.01 * gyr, rtol=1e-15)


def test_time_units_inferred_stated_and_refused(tmp_path, imu):
    t, gyr, acc = imu
    names = ("time", "gx", "gy", "gz", "ax", "ay", "az")
    ns = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)  # epoch ns
    cols = table(t, gyr, acc, names) | {"time": ns}
    walk = import_csv(write(tmp_path / "ns.csv", cols))
    np.testing.assert_array_equal(walk.t, (ns - ns[0]) * 1e-9)
    assert "(ns, inferred" in walk.meta["notes"]
    ms = write(tmp_path / "ms.csv", table(t, gyr, acc, names, time_scale=1e-3))
    with pytest.raises(WalkFormatError, match=r"column 'time'.*look like ms.*--time-unit ms"):
        import_csv(ms, time_unit="s")
    np.testing.assert_allclose(import_csv(ms, time_unit="ms").t, t, rtol=1e-12)


def test_date_time_column(tmp_path, imu):
    t, gyr, acc = imu
    stamps = pd.Timestamp("2024-05-01 10:00:00") + pd.to_timedelta(np.round(t * 1e3), unit="ms")
    cols = table(t, gyr, acc, ("Timestamp", "gx", "gy", "gz", "ax", "ay", "az"))
    cols["Timestamp"] = stamps.strftime("%Y-%m-%d %H:%M:%S.%f")
    walk = import_csv(write(tmp_path / "x.csv", cols))
    np.testing.assert_allclose(walk.t, np.round(t * 1e3) / 1e3, atol=1e-9)


def test_counter_and_rate_unwraps_and_keeps_gaps(tmp_path, imu):
    t, gyr, acc = imu
    counter = (65_500 + np.arange(len(t))) % 65_536  # wraps after 36 samples
    keep = np.ones(len(t), dtype=bool)
    keep[[50, 51, 120]] = False  # lost packets: gaps
    cols = table(t, gyr, acc, ("drop", "gx", "gy", "gz", "ax", "ay", "az"))
    cols = {k: np.asarray(v)[keep] for k, v in cols.items() if k != "drop"}
    walk = import_csv(write(tmp_path / "x.csv", {"PacketCounter": counter[keep]} | cols), rate=100)
    np.testing.assert_allclose(walk.t, np.flatnonzero(keep) / 100.0, rtol=1e-15)
    assert "t from the counter 'PacketCounter' at 100 Hz" in walk.meta["notes"]
    alone = import_csv(write(tmp_path / "y.csv", cols), rate=50)
    np.testing.assert_allclose(alone.t, np.arange(keep.sum()) / 50.0)
    with pytest.raises(WalkFormatError, match=r"y\.csv: no time column.*--rate HZ"):
        import_csv(tmp_path / "y.csv")
    timed = write(tmp_path / "z.csv", table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az")))
    with pytest.raises(WalkFormatError, match=r"column 't'.*--rate is for files without a time"):
        import_csv(timed, rate=100)


def test_duplicates_repeated_timestamps_and_order(tmp_path, imu):
    t, gyr, acc = imu
    df = pd.DataFrame(table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az")))
    dup = pd.concat([df.iloc[:10], df.iloc[[9, 9]], df.iloc[10:]], ignore_index=True)
    with pytest.warns(
        WalkFormatWarning, match=r"2 exact duplicate row\(s\) dropped \(first: row 11\)"
    ):
        walk = import_csv(write(tmp_path / "dup.csv", dup))
    np.testing.assert_array_equal(walk.gyr[:, 0], gyr)
    rep = df.copy()
    rep.loc[[20, 40], "t"] = rep.loc[[19, 39], "t"].to_numpy()  # same time, other values
    with pytest.warns(WalkFormatWarning, match=r"2 row\(s\) repeat the timestamp.*first row of "
                      r"each timestamp is kept \(first dropped: row 21\)"):  # fmt: skip
        walk = import_csv(write(tmp_path / "rep.csv", rep))
    np.testing.assert_array_equal(walk.gyr[:, 0], np.delete(gyr, [20, 40], axis=0))
    swapped = df.iloc[np.r_[0:30, 31, 30, 32 : len(df)]]
    path = write(tmp_path / "order.csv", swapped)
    with pytest.raises(WalkFormatError, match="rows out of time order.*--sort") as e:
        import_csv(path)
    assert str(e.value).startswith(f"{path}, column 't', row 32: ")
    with pytest.warns(WalkFormatWarning, match=r"1 step\(s\) back in time: 2 row\(s\) sorted"):
        walk = import_csv(path, sort=True)
    np.testing.assert_array_equal(walk.gyr[:, 0], gyr)


def test_extra_columns_ignored_with_one_warning(tmp_path, imu):
    t, gyr, acc = imu
    cols = table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"))
    cols |= {"mag_x": 1.0, "temperature": 25.0, "q0": 1.0, "Roll": 0.0, "note": "ok"}
    with pytest.warns(WalkFormatWarning) as record:
        import_csv(write(tmp_path / "x.csv", cols))
    ignored = [str(w.message) for w in record if "column(s) ignored" in str(w.message)]
    assert len(ignored) == 1
    assert "5 column(s) ignored" in ignored[0] and "'mag_x', 'temperature', 'q0'" in ignored[0]


def test_left_handed_frame_and_negated_columns(tmp_path, imu):
    t, gyr, acc = imu
    path = write(tmp_path / "x.csv", table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az")))
    walk = import_csv(path, left_handed="z")
    np.testing.assert_array_equal(walk.gyr[:, 0], gyr * [1, 1, -1])
    np.testing.assert_array_equal(walk.acc[:, 0], acc * [1, 1, -1])
    assert "left-handed sensor frame: the z axis negated" in walk.meta["notes"]
    walk = import_csv(path, mapping={"gyr_y": "-gy", "acc_y": "-ay"})
    np.testing.assert_array_equal(walk.gyr[:, 0], gyr * [1, -1, 1])
    np.testing.assert_array_equal(walk.acc[:, 0], acc * [1, -1, 1])


def test_bad_values_are_named_by_file_column_and_row(tmp_path, imu):
    t, gyr, acc = imu
    df = pd.DataFrame(table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az")))
    df["gy"] = df["gy"].astype(object)
    df.loc[4, "gy"] = "n/a?"
    df.loc[7, "gx"] = np.nan  # an empty cell: not measured
    path = write(tmp_path / "x.csv", df)
    with pytest.raises(WalkFormatError, match=re.escape(f"{path}, column 'gy', row 5: not a "
                                                        "number: 'n/a?' (line 6)")):  # fmt: skip
        import_csv(path)
    df.loc[4, "gy"] = 0.0
    walk = import_csv(write(tmp_path / "y.csv", df))
    assert np.isnan(walk.gyr[7, 0, 0]) and np.isfinite(walk.gyr[8, 0]).all()


def test_missing_and_ambiguous_columns(tmp_path, imu):
    t, gyr, acc = imu
    cols = table(t, gyr, acc, ("t", "gx", "gy", "gz", "ax", "ay", "az"))
    cols["gyro_x"] = cols["gx"]
    with pytest.raises(WalkFormatError, match=r"'gx', 'gyro_x' could all be gyr0_x.*--map gyr_x="):
        import_csv(write(tmp_path / "x.csv", cols))
    np.testing.assert_array_equal(
        import_csv(tmp_path / "x.csv", mapping={"gyr_x": "gx"}).gyr[:, 0], gyr
    )
    cols = {k: v for k, v in cols.items() if k not in ("gx", "gyro_x")}
    cols["spin"] = gyr[:, 0]
    with pytest.raises(WalkFormatError, match=r"no column found for gyr0_x.*--map"):
        import_csv(write(tmp_path / "y.csv", cols))
    np.testing.assert_array_equal(
        import_csv(tmp_path / "y.csv", mapping={"gyr_x": "spin"}).gyr[:, 0], gyr
    )
    with pytest.raises(WalkFormatError, match=r"no column 'nope' \(for gyr0_x\)"):
        import_csv(tmp_path / "y.csv", mapping={"gyr_x": "nope"})
    with pytest.raises(WalkFormatError, match=r"unknown key 'magnet_x'"):
        import_csv(tmp_path / "y.csv", mapping={"magnet_x": "spin"})


def test_array_with_a_mapping_and_its_checks(tmp_path, rng):
    w = gait_walk(rng, n=300)
    cols = {"time": w.t}
    mapping = {"t": "time"}
    for i in range(2):
        for j, a in enumerate(XYZ):
            cols[f"G{i}{a}"], cols[f"A{i}{a}"] = w.gyr[:, i, j], w.acc[:, i, j]
            mapping |= {f"gyr{i}_{a}": f"G{i}{a}", f"acc{i}_{a}": f"A{i}{a}"}
    path = write(tmp_path / "x.csv", cols)
    write_array(tmp_path / "array.json", two_imu_array())
    walk = import_csv(path, mapping=mapping, array=tmp_path / "array.json",
                      gyro_unit="rad/s", acc_unit="m/s2")  # fmt: skip
    np.testing.assert_array_equal(walk.gyr, w.gyr)
    np.testing.assert_array_equal(walk.acc, w.acc)
    with pytest.raises(WalkFormatError, match=r"hold 2 sensor\(s\) but the array 'single' has 1"):
        import_csv(path, mapping=mapping)
    clocks = mapping | {"t0": "time", "t1": "time"}
    with pytest.raises(WalkFormatError, match=r"own clocks \(t0, t1\).*convert each device"):
        import_csv(path, mapping=clocks, array=tmp_path / "array.json")
