"""No command writes over its own inputs, and an output that cannot be written is exit 2."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from pdr.cli.main import main
from pdr.data.io import write_walk
from pdr.sim import simulate_preset

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("walk") / "w"
    write_walk(simulate_preset("straight", duration=2.0, array="single", seed=0), path)
    return path


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_detect_refuses_to_overwrite_the_recording(walk, tmp_path, capsys, monkeypatch):
    before = _files(walk)
    (tmp_path / "link").symlink_to(walk)
    monkeypatch.chdir(walk.parent)
    for out in (walk / "imu.csv", Path("w/imu.csv"), tmp_path / "link" / "array.json"):
        assert main(["detect", str(walk), "--out", str(out)]) == 2
        assert "is an input of this command" in capsys.readouterr().err
    assert _files(walk) == before


def test_detect_refuses_an_output_that_is_a_folder_or_under_a_file(walk, tmp_path, capsys):
    assert main(["detect", str(walk), "--out", str(tmp_path)]) == 2
    assert "it is a folder, not a file" in capsys.readouterr().err
    (tmp_path / "f").write_text("")
    assert main(["detect", str(walk), "--out", str(tmp_path / "f" / "stance.csv")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_simulate_refuses_to_overwrite_its_array_file(walk, tmp_path, capsys):
    target = tmp_path / "w"
    write_walk(simulate_preset("straight", duration=1.0, array="single", seed=1), target)
    before = _files(target)
    argv = ["simulate", "--preset", "straight", "--duration", "1", "--array",
            str(target / "array.json"), "--out", str(target)]  # fmt: skip
    assert main(argv) == 2
    assert "array.json is an input of this command" in capsys.readouterr().err
    assert _files(target) == before


def test_convert_refuses_to_overwrite_its_recording(tmp_path, capsys):
    (tmp_path / "meta.json").write_text("{}")
    assert main(["convert", "pyshoe", str(tmp_path / "meta.json"), str(tmp_path)]) == 2
    assert "meta.json is an input of this command" in capsys.readouterr().err
    assert (tmp_path / "meta.json").read_text() == "{}"


def test_simulate_to_a_path_under_a_file_is_exit_2(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    argv = ["simulate", "--preset", "straight", "--duration", "1", "--out", str(tmp_path / "f")]
    assert main(argv) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_demo_to_a_path_under_a_file_is_refused_before_any_stage(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    assert main(["demo", "--out", str(tmp_path / "f" / "demo")]) == 2
    captured = capsys.readouterr()
    assert "is a file, not a folder" in captured.err and "$ pdr" not in captured.out


def test_evaluate_on_a_full_disk_is_exit_2(walk, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ekf"
    assert main(["smooth", str(walk), "--method", "ekf", "--out", str(out)]) == 0

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full)
    capsys.readouterr()
    assert main(["evaluate", str(walk), str(out)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out / 'metrics.json'}: No space left on device" in err
    assert not (out / "metrics.json").exists()
