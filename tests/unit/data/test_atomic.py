"""Safe output files: fsync, write errors, units with a manifest, leftovers, checks before work."""

from __future__ import annotations

import errno
import os
import stat
import sys

import numpy as np
import pandas as pd
import pytest

from pdr.data import atomic
from pdr.data.atomic import (
    WriteError,
    atomic_path,
    check_output_dir,
    check_output_file,
    check_unit,
    refuse_overwriting,
    remove_leftovers,
    write_csv_atomic,
    write_text_atomic,
    write_unit,
)
from pdr.errors import PdrError


def test_a_write_is_fsynced_file_and_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def record(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(os, "fsync", record)
    write_text_atomic(tmp_path / "a.txt", "hello")
    assert synced == [False, True]  # the file before its rename, its folder after
    assert (tmp_path / "a.txt").read_text() == "hello"


def test_a_full_disk_is_a_clear_error_naming_the_file(tmp_path):
    target = tmp_path / "out" / "trajectory.csv"
    write_text_atomic(target, "old")
    with pytest.raises(WriteError, match=r"trajectory.csv: No space left on device") as info:
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert isinstance(info.value, PdrError) and isinstance(info.value, OSError)
    assert str(target) in str(info.value)
    assert target.read_text() == "old"
    assert [p.name for p in target.parent.iterdir()] == ["trajectory.csv"]


def test_a_path_under_a_file_is_a_clear_error(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(WriteError, match=r"cannot write .*f/x/y.json"):
        write_text_atomic(tmp_path / "f" / "x" / "y.json", "{}")


def _writers(texts: dict[str, str]):
    return {name: (lambda path, t=text: write_text_atomic(path, t)) for name, text in texts.items()}


def test_a_unit_is_complete_until_one_of_its_files_changes(tmp_path):
    write_unit(tmp_path, _writers({"a.csv": "1,2\n", "b.json": "{}\n"}))
    assert check_unit(tmp_path, ("a.csv", "b.json")) is None
    assert check_unit(tmp_path, ("c.json",)) == "c.json is not in manifest.json"
    (tmp_path / "a.csv").write_text("1,3\n")
    assert check_unit(tmp_path) == "a.csv differs from manifest.json"
    (tmp_path / "a.csv").unlink()
    assert check_unit(tmp_path) == "a.csv is missing"
    assert check_unit(tmp_path / "nothing") == "no manifest.json"
    (tmp_path / "manifest.json").write_text("{")
    assert check_unit(tmp_path) == "manifest.json cannot be read"


@pytest.mark.parametrize("fail_at", [0, 1, 2])
def test_a_unit_interrupted_at_any_rename_is_incomplete(tmp_path, monkeypatch, fail_at):
    old = {"a.csv": "old a\n", "b.json": "old b\n"}
    new = {"a.csv": "new a\n", "b.json": "new b\n"}
    write_unit(tmp_path, _writers(old))
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) > fail_at:
            raise OSError(errno.EIO, "simulated crash")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(WriteError, match="simulated crash"):
        write_unit(tmp_path, _writers(new))
    monkeypatch.undo()
    files = {n: (tmp_path / n).read_text() for n in old}
    assert all(files[n] in (old[n], new[n]) for n in old)  # every file old or new, whole
    # the old unit stays complete until its first file is replaced; after that it is incomplete
    assert (check_unit(tmp_path) is None) == (fail_at == 0)
    assert not list(tmp_path.glob(".*.tmp"))


def test_leftover_temporary_files_are_removed(tmp_path):
    (tmp_path / ".trajectory.csv.pdr-ab12cd_3.tmp").write_text("half")
    (tmp_path / ".notes.tmp").write_text("someone else's")
    (tmp_path / "report.json").write_text("{}")
    removed = remove_leftovers(tmp_path)
    assert [p.name for p in removed] == [".trajectory.csv.pdr-ab12cd_3.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".notes.tmp", "report.json"]
    assert remove_leftovers(tmp_path / "missing") == []
    # the temporary files atomic_path makes are those remove_leftovers recognizes
    with atomic_path(tmp_path / "x.csv") as tmp:
        assert atomic._LEFTOVER.match(tmp.name)


def test_output_folders_and_files_are_checked_before_any_work(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    check_output_dir(tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists()  # nothing created by the check
    with pytest.raises(WriteError, match=r"file is a file, not a folder \(the output folder\)"):
        check_output_dir(tmp_path / "file")
    with pytest.raises(WriteError, match=r"file is a file, not a folder \(.*x would be under it"):
        check_output_dir(tmp_path / "file" / "x")
    with pytest.raises(WriteError, match="it is a folder, not a file"):
        check_output_file(tmp_path)
    check_output_file(tmp_path / "new" / "stance.csv")

    def denied(**kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(atomic.tempfile, "mkstemp", denied)  # root ignores chmod: simulate
    with pytest.raises(WriteError, match="Permission denied"):
        check_output_dir(tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_outputs_that_are_inputs_are_refused(tmp_path, monkeypatch):
    walk = tmp_path / "walk"
    walk.mkdir()
    (walk / "imu.csv").write_text("t\n")
    (tmp_path / "link").symlink_to(walk)
    monkeypatch.chdir(tmp_path)
    inputs = [walk / "imu.csv", walk / "array.json"]
    for out in ("walk/imu.csv", "link/imu.csv", "walk/../walk/imu.csv", walk / "array.json"):
        with pytest.raises(PdrError, match="is an input of this command"):
            refuse_overwriting([tmp_path / "ok.csv", out], inputs)
    refuse_overwriting(["walk/stance.csv", "imu.csv"], inputs)


def test_csv_writer_round_trips_float64_and_writes_nan_as_in_the_format(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.standard_normal(50) * 10.0 ** rng.integers(-20, 20, 50)
    x[[3, 7]] = np.nan
    stance = (rng.random(50) > 0.5).astype(np.int8)
    write_csv_atomic(tmp_path / "a.csv", {"t": np.arange(50) * 0.005, "x": x, "stance": stance})
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0] == "t,x,stance" and lines[4].split(",")[1] == "NaN"
    back = pd.read_csv(tmp_path / "a.csv")
    np.testing.assert_array_equal(back["x"].to_numpy(), x)  # bit for bit, NaN where NaN
    assert back["stance"].dtype.kind == "i" and (back["stance"].to_numpy() == stance).all()


def test_csv_writer_refuses_text_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"numbers only; column\(s\) \['name'\]"):
        write_csv_atomic(tmp_path / "a.csv", {"t": [0.0], "name": ["a"]})
    assert list(tmp_path.iterdir()) == []


def _csv_columns(n: int = 20000) -> dict[str, np.ndarray]:
    """Columns across every regime of the float formats: tiny, huge, integral, NaN, ±inf, ±0."""
    rng = np.random.default_rng(2)
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-30, 30, n)
    x[rng.random(n) < 0.02] = np.nan
    x[:8] = [np.inf, -np.inf, 0.0, -0.0, 1e10, -1e10, 9999999999.0, 1e-6]
    whole = np.round(rng.standard_normal(n) * 10.0 ** rng.integers(0, 17, n))
    return {
        "t": np.arange(n) * 0.005,
        "x": x,
        "whole": whole,
        "negative": -whole,
        "small": rng.integers(-10, 10, n) * 10.0 ** rng.integers(-8, -3, n),
        "single": x.astype(np.float32),
        "i8": rng.integers(-5, 5, n).astype(np.int8),
        "u64": np.arange(n, dtype=np.uint64) * 2**40,
        "flag": rng.random(n) > 0.5,
    }


def test_csv_writer_without_pyarrow_writes_the_same_text(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")
    columns = _csv_columns()
    write_csv_atomic(tmp_path / "arrow.csv", columns)
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow raises ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.csv", None)
    write_csv_atomic(tmp_path / "fallback.csv", columns)
    text = (tmp_path / "fallback.csv").read_text()
    assert text == (tmp_path / "arrow.csv").read_text()
    assert text.splitlines()[1].split(",")[1] == "inf" and "NaN" in text and "nan" not in text
    back = pd.read_csv(tmp_path / "fallback.csv")
    np.testing.assert_array_equal(back["x"].to_numpy(), columns["x"])  # round trips
    np.testing.assert_array_equal(back["single"].to_numpy(np.float32), columns["single"])
    with pytest.raises(ValueError, match="1-D columns of one length"):
        write_csv_atomic(tmp_path / "b.csv", {"t": [0.0, 1.0], "x": [0.0]})


@pytest.mark.parametrize(
    ("value", "text"),
    [(1.0, "1"), (-0.0, "-0"), (1e-6, "0.000001"), (1.5e-7, "1.5e-7"), (1e10, "1e+10"),
     (9999999999.0, "9999999999"), (12345678901.5, "1.23456789015e+10"), (1e16, "1e+16"),
     (0.1, "0.1"), (float("nan"), "NaN"), (-float("inf"), "-inf")],
)  # fmt: skip
def test_float_text_is_arrows_shortest_form(value, text):
    assert atomic._float_text(repr(value)) == text
