import json
import warnings

import numpy as np
import pyarrow.csv
import pytest
from conftest import gait_walk, two_imu_array, write_raw

from pdr.data import WalkFormatWarning, read_walk, walk_columns, write_walk
from pdr.data.array import array_to_dict
from pdr.data.io import walk_to_frame
from pdr.errors import WalkFormatError


def assert_walks_equal(a, b):
    for name in ("t", "gyr", "acc", "stance", "ref_p", "ref_q", "bias_g", "bias_a"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)  # exact, NaN == NaN
    assert a.extra.keys() == b.extra.keys()
    for k in a.extra:
        np.testing.assert_array_equal(a.extra[k], b.extra[k], err_msg=k)
    np.testing.assert_array_equal(a.array.p_b, b.array.p_b)
    np.testing.assert_array_equal(a.array.r_sb, b.array.r_sb)
    assert a.array.name == b.array.name
    assert a.meta == b.meta


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_round_trip_exact(tmp_path, walk, fmt):
    walk.gyr[5, 1, 2] = np.nan  # a missing value is kept, and warned about
    walk.ref_p[10:20] = np.nan
    walk.extra["speed"][3] = np.nan
    walk.extra["label"] = np.array(["a", "b"] * (walk.n_samples // 2), dtype=object)
    walk.gyr[7, 0, 0] = 1 / 3  # not representable in a few digits
    write_walk(walk, tmp_path / "w", fmt=fmt)
    with pytest.warns(WalkFormatWarning, match=r"gyr1_z: 1"):
        back = read_walk(tmp_path / "w")
    assert_walks_equal(walk, back)
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == sorted(
        ["array.json", "meta.json", f"imu.{fmt}"]
    )


def test_column_order(tmp_path, walk):
    write_walk(walk, tmp_path / "w")
    header = (tmp_path / "w" / "imu.csv").read_text().splitlines()[0].split(",")
    expected = walk_columns(2, stance=True, ref_p=True, ref_q=True, bias_g=True, bias_a=True)
    assert header == [*expected, "speed", "step"]
    assert expected[:13] == [
        "t",
        "gyr0_x",
        "gyr0_y",
        "gyr0_z",
        "acc0_x",
        "acc0_y",
        "acc0_z",
        "gyr1_x",
        "gyr1_y",
        "gyr1_z",
        "acc1_x",
        "acc1_y",
        "acc1_z",
    ]
    assert expected[13:21] == [
        "stance",
        "ref_px",
        "ref_py",
        "ref_pz",
        "ref_qw",
        "ref_qx",
        "ref_qy",
        "ref_qz",
    ]
    assert expected[21:27] == ["bg0_x", "bg0_y", "bg0_z", "ba0_x", "ba0_y", "ba0_z"]


def test_minimal_walk_defaults(tmp_path, walk):
    df = walk_to_frame(walk)[walk_columns(2)]
    write_raw(tmp_path / "mini", df, walk.array)
    back = read_walk(tmp_path / "mini")
    assert back.stance is None and back.ref_p is None and back.bias_g is None
    assert back.extra == {} and back.meta == {"name": "mini"}


def test_format_change_removes_other_table(tmp_path, walk):
    write_walk(walk, tmp_path / "w", fmt="csv")
    write_walk(walk, tmp_path / "w", fmt="parquet")
    assert not (tmp_path / "w" / "imu.csv").exists()
    assert_walks_equal(walk, read_walk(tmp_path / "w"))


# -- errors: one case per message the user can see -----------------------------------------------


def _drop(col):
    return lambda df, arr: (df.drop(columns=[col]), arr)


def _rename(old, new):
    return lambda df, arr: (df.rename(columns={old: new}), arr)


def _set(col, row, value):
    def f(df, arr):
        df = df.astype({col: object}) if isinstance(value, str) else df
        df.loc[row, col] = value
        return df, arr

    return f


def _array(k):
    def f(df, arr):
        d = array_to_dict(two_imu_array())
        d["sensors"] = [dict(s, id=i) for i, s in enumerate((d["sensors"] * 2)[:k])]
        return df, d

    return f


def _mirror(df, arr):
    d = array_to_dict(arr)
    d["sensors"][1]["R_SB"] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]
    return df, d


def _t_repeat(df, arr):
    df.loc[10, "t"] = df.loc[9, "t"]
    return df, arr


def _scale(prefix, factor):
    def f(df, arr):
        cols = [c for c in df.columns if c.startswith(prefix) and c[len(prefix)].isdigit()]
        df[cols] *= factor
        return df, arr

    return f


def _dup(df, arr):
    df = df.copy()
    df.insert(1, "x", df["gyr0_x"])
    return df.rename(columns={"x": "gyr0_x"}), arr


CASES = {
    "missing column": (_drop("acc1_z"), r"missing required column\(s\) 'acc1_z'$", "acc1_z", None),
    "misnamed column": (
        _rename("gyr0_x", "gyro0_x"),
        r"'gyr0_x'; misnamed\? rename 'gyro0_x' → "
        "'gyr0_x'",
        "gyr0_x",
        None,
    ),
    "sensor without columns": (
        _array(3),
        r"array.json lists 3 sensors but the file has columns "
        r"for sensor\(s\) 0, 1 only \(none for 2\)",
        "gyr2_x",
        None,
    ),
    "columns of unknown sensor": (
        _array(1),
        r"columns for sensor\(s\) 1 \(gyr1_x, gyr1_y, "
        r"gyr1_z, …\) but array.json lists 1 sensor",
        "gyr1_x",
        None,
    ),
    "+inf": (_set("gyr1_y", 4, np.inf), r"inf is not valid", "gyr1_y", 5),
    "-inf": (_set("ref_px", 8, -np.inf), r"-inf is not valid", "ref_px", 9),
    "NaN t": (_set("t", 3, np.nan), r"t is NaN", "t", 4),
    "non-increasing t": (
        _t_repeat,
        r"t must be strictly increasing: t = 0.09 s is not after "
        r"t = 0.09 s",
        "t",
        11,
    ),
    "improper rotation": (_mirror, r"sensors\[1\]: R_SB is not a proper rotation", None, None),
    "gyro deg/s": (
        _scale("gyr", 180 / np.pi),
        r"gyroscope 0 looks like deg/s, not rad/s: 99th "
        "percentile",
        "gyr0_x",
        None,
    ),
    "accel g": (
        _scale("acc", 1 / 9.80665),
        r"accelerometer 0 looks like g, not m/s²",
        "acc0_x",
        None,
    ),
    "accel mg": (_scale("acc", 1000 / 9.80665), r"accelerometer 0 looks like mg", "acc0_x", None),
    "stance not 0/1": (_set("stance", 6, 2), r"stance must be 0 or 1, found 2", "stance", 7),
    "non-numeric": (_set("acc0_x", 6, "12,5"), r"not a number: '12,5'", "acc0_x", 7),
    "duplicate column": (_dup, r"column name appears twice", "gyr0_x", None),
    "incomplete reference": (
        _drop("ref_pz"),
        r"incomplete reference position: ref_px, ref_py "
        "without ref_pz",
        "ref_pz",
        None,
    ),
    "incomplete bias": (
        _drop("ba1_y"),
        r"incomplete true accelerometer bias columns: ba1_y "
        "missing",
        "ba1_y",
        None,
    ),
    "reference quaternion": (_set("ref_qw", 2, 2.0), r"reference quaternion has norm", "ref_qw", 3),
    "one sample": (lambda df, arr: (df.iloc[:1], arr), r"at least 2 samples, found 1", None, None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_error(tmp_path, frame, walk, case):
    edit, message, column, row = CASES[case]
    df, arr = edit(frame.copy(), walk.array)
    write_raw(tmp_path / "bad", df, arr)
    with pytest.raises(WalkFormatError, match=message) as e:
        read_walk(tmp_path / "bad")
    assert e.value.column == column and e.value.row == row
    name = "array.json" if case == "improper rotation" else "imu.csv"
    assert e.value.path == str(tmp_path / "bad" / name)
    assert str(e.value).startswith(e.value.path)


def test_gyro_deg_s_at_rest(tmp_path, rng):
    # Gentle motion (p99 below the limit even in deg/s), but 3 deg/s at rest.
    w = gait_walk(rng, swing_gyr=0.3, rest_bias=0.05)
    df = walk_to_frame(w)
    gyr = [c for c in df.columns if c.startswith("gyr")]
    df[gyr] = np.degrees(df[gyr])
    write_raw(tmp_path / "bad", df, w.array)
    with pytest.raises(WalkFormatError, match=r"gyroscope 0 looks like deg/s.*at rest"):
        read_walk(tmp_path / "bad")


@pytest.mark.parametrize(
    ("meta", "message"),
    [
        ("[1, 2]", r"meta.json: must be a JSON object, found list"),
        ("{'name': 1}", r"meta.json: not valid JSON"),
        ('{"gravity": "9.8"}', r"meta.json: 'gravity' must be a positive number"),
    ],
)
def test_meta_errors(tmp_path, frame, walk, meta, message):
    write_raw(tmp_path / "bad", frame, walk.array, meta=meta)
    with pytest.raises(WalkFormatError, match=message):
        read_walk(tmp_path / "bad")


def test_directory_errors(tmp_path, frame, walk):
    with pytest.raises(WalkFormatError, match="not a walk directory"):
        read_walk(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(WalkFormatError, match="no imu.csv or imu.parquet"):
        read_walk(tmp_path / "empty")
    write_raw(tmp_path / "both", frame, walk.array)
    frame.to_parquet(tmp_path / "both" / "imu.parquet")
    with pytest.raises(WalkFormatError, match="both imu.csv and imu.parquet"):
        read_walk(tmp_path / "both")
    write_raw(tmp_path / "noarray", frame, walk.array)
    (tmp_path / "noarray" / "array.json").unlink()
    with pytest.raises(WalkFormatError, match=r"array.json: file not found"):
        read_walk(tmp_path / "noarray")


# -- warnings: legal walks that still load -------------------------------------------------------


def test_gap_and_jitter_warn(tmp_path, frame, walk):
    frame.loc[100:, "t"] += 0.05  # a 60 ms gap before row 101
    frame.loc[200, "t"] += 0.002  # jitter
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.warns(WalkFormatWarning) as record:
        w = read_walk(tmp_path / "w")
    msg = str(record[0].message)
    assert "irregular sampling: median period 10 ms (100 Hz), periods 8 to 60 ms" in msg
    assert "1 gap(s) longer than 1.5 periods, the largest 0.06 s before row 101 (t = 1.05 s)" in msg
    assert w.n_samples == walk.n_samples


def test_regular_walk_does_not_warn(tmp_path, walk):
    write_walk(walk, tmp_path / "w")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_walk(tmp_path / "w")


def test_nan_counts_warn(tmp_path, frame, walk):
    frame.loc[[3, 4, 50], "gyr0_x"] = np.nan
    frame.loc[7, "acc1_z"] = np.nan
    frame.loc[:, "ref_px"] = np.nan  # reference may be NaN: not reported
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.warns(WalkFormatWarning, match=r"in 600 samples: gyr0_x: 3, acc1_z: 1$"):
        w = read_walk(tmp_path / "w")
    assert np.isnan(w.gyr[[3, 4, 50], 0, 0]).all() and np.isnan(w.acc[7, 1, 2])


def test_close_extra_name_warns(tmp_path, frame, walk):
    frame = frame.rename(columns={"stance": "stanse"})
    write_raw(tmp_path / "w", frame, walk.array)
    with pytest.warns(WalkFormatWarning, match=r"'stanse' is not in the walk format.*'stance'"):
        w = read_walk(tmp_path / "w")
    assert w.stance is None and "stanse" in w.extra


# -- atomic writes -------------------------------------------------------------------------------


def _leftovers(path):
    return [p.name for p in path.iterdir() if p.name.endswith(".tmp")]


def test_failed_write_keeps_old_walk(tmp_path, walk, monkeypatch):
    write_walk(walk, tmp_path / "w")
    before = {p.name: p.read_bytes() for p in (tmp_path / "w").iterdir()}
    real = pyarrow.csv.write_csv

    def half_then_fail(table, sink, options):
        real(table.slice(0, 10), sink, options)
        raise OSError("disk full")

    monkeypatch.setattr(pyarrow.csv, "write_csv", half_then_fail)
    changed = gait_walk(np.random.default_rng(1))
    with pytest.raises(OSError, match="disk full"):
        write_walk(changed, tmp_path / "w")
    assert {p.name: p.read_bytes() for p in (tmp_path / "w").iterdir()} == before
    assert _leftovers(tmp_path / "w") == []


def test_invalid_walk_writes_nothing(tmp_path, walk):
    walk.acc[3, 0, 1] = np.inf
    with pytest.raises(WalkFormatError, match=r"imu.csv, column 'acc0_y', row 4: inf"):
        write_walk(walk, tmp_path / "w")
    assert not (tmp_path / "w").exists()
    walk.acc[3, 0, 1] = 0.0
    walk.meta["bad"] = object()
    with pytest.raises(TypeError, match="not JSON serializable"):
        write_walk(walk, tmp_path / "w")
    assert not (tmp_path / "w").exists()


def test_stance_probabilities_are_not_labels(tmp_path, walk):
    walk.stance = np.where(walk.stance, 0.9, 0.1)
    with pytest.raises(WalkFormatError, match=r"'stance', row 1: stance must be 0 or 1, found 0.9"):
        write_walk(walk, tmp_path / "w")


def test_written_meta_is_json(tmp_path, walk):
    walk.meta["source_thresholds"] = {"shoe": np.float64(2.5e6)}
    write_walk(walk, tmp_path / "w")
    assert json.loads((tmp_path / "w" / "meta.json").read_text())["source_thresholds"] == {
        "shoe": 2.5e6
    }
