import json

import numpy as np
import pytest

from pdr.cli.main import main
from pdr.data import read_pyshoe_mat, read_walk, write_walk

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


def test_info_every_shared_walk(shared_data, capsys):
    walks = sorted(p.parent for p in shared_data.glob("*/*/array.json"))
    assert len(walks) == 43  # 38 pyshoe_vicon + 5 koroglu_gx5_raw
    for path in walks:
        assert main(["info", str(path), "--json"]) == 0, path
        s = json.loads(capsys.readouterr().out)
        assert s["sensors"] == 1 and 195 < s["rate_hz"] < 205 and s["ref_position"], path
        if path.parent.name == "pyshoe_vicon":
            assert s["ref_distance_3d_m"] > 0 and 0 < s["stance_fraction"] < 1, path
        else:
            assert s["ref_distance_3d_m"] is None and s["ref_distance_2d_m"] > 10, path


def test_info_text(shared_data, capsys):
    assert main(["info", str(shared_data / "koroglu_gx5_raw" / "exp31")]) == 0
    out = capsys.readouterr().out
    assert "samples:    8549, 42.739 s" in out
    assert "distance along it 47.85 m (2-D), – m (3-D)" in out  # meta.json: 47.9 m
    assert "NaN:        ref_px 8515, ref_py 8515, ref_pz 8549" in out


def test_info_bad_walk_exits_2(tmp_path, shared_data, capsys):
    walk = read_walk(shared_data / "pyshoe_vicon" / "2017-11-22-11-22-03")
    walk.gyr = np.degrees(walk.gyr)
    write_walk(walk, tmp_path / "deg")
    assert main(["info", str(tmp_path / "deg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pdr: error: {tmp_path / 'deg' / 'imu.csv'}, column 'gyr0_x': ")
    assert "looks like deg/s" in err
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "not a walk directory" in capsys.readouterr().err


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_convert_pyshoe(tmp_path, shared_data, capsys, fmt):
    mat = shared_data / "pyshoe_vicon_mat" / "2017-11-22-11-22-46.mat"
    out = tmp_path / "walk"
    assert main(["convert", "pyshoe", str(mat), str(out), "--format", fmt]) == 0
    assert "6753 samples" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["array.json", f"imu.{fmt}", "meta.json"]
    back, src = read_walk(out), read_pyshoe_mat(mat)
    for name in ("t", "gyr", "acc", "ref_p", "stance"):
        np.testing.assert_array_equal(getattr(back, name), getattr(src, name), err_msg=name)
    np.testing.assert_array_equal(back.extra["zv_ared"], src.extra["zv_ared"])
    assert back.meta == src.meta
    assert main(["info", str(out)]) == 0


def test_convert_bad_file_exits_2(tmp_path, capsys):
    (tmp_path / "x.mat").write_text("nope")
    assert main(["convert", "pyshoe", str(tmp_path / "x.mat"), str(tmp_path / "out")]) == 2
    assert "cannot be read as a MATLAB file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
