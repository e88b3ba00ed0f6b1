import errno
import os
import stat

import numpy as np
import pytest

from pdr.data.results import read_trajectory, write_trajectory
from pdr.data.trajectory import Trajectory
from pdr.ekf.filter import ekf_trajectory
from pdr.stream.writer import RowFile


def rows(traj: Trajectory, index: slice, drop_std=False) -> Trajectory:
    return Trajectory(
        t=traj.t[index], p_l=traj.p_l[index], q_lb=traj.q_lb[index], v_l=traj.v_l[index],
        b_g=traj.b_g[index], b_a=traj.b_a[index], stance=traj.stance[index],
        std={} if drop_std else {k: v[index] for k, v in traj.std.items()},
    )  # fmt: skip


@pytest.fixture(scope="module")
def traj(sim_walk):
    walk, _ = sim_walk
    traj = ekf_trajectory(walk, walk.stance)
    traj.p_l[3, 1] = np.nan  # NaN is written NaN
    return traj


def test_rows_appended_piece_by_piece_are_the_trajectory_writers_file(traj, tmp_path):
    write_trajectory(tmp_path / "whole.csv", traj)
    f = RowFile(tmp_path / "trajectory.csv")
    cuts = [0, 1, 40, 41, 300, len(traj.t)]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        f.append(rows(traj, slice(a, b)))
        # while streaming: only the .partial, holding whole lines up to the last estimate
        assert not f.path.exists()
        lines = f.partial.read_text().splitlines(keepends=True)
        assert len(lines) == b + 1 and lines[-1].endswith("\n")
    f.close()
    assert not f.partial.exists()
    assert f.path.read_bytes() == (tmp_path / "whole.csv").read_bytes()


def test_rows_without_a_std_column_get_nan_there(traj, tmp_path):
    f = RowFile(tmp_path / "trajectory.csv")
    f.append(rows(traj, slice(0, 10)))
    f.append(rows(traj, slice(10, 20), drop_std=True))  # e.g. an update without marginals
    f.close()
    back = read_trajectory(f.path)
    assert list(back.std) == list(traj.std)
    np.testing.assert_array_equal(back.std["std_yaw"][:10], traj.std["std_yaw"][:10])
    assert np.isnan(back.std["std_yaw"][10:]).all() and np.isnan(back.std["std_ba3_z"][10:]).all()
    np.testing.assert_array_equal(back.b_a, traj.b_a[:20])


def test_a_failed_append_names_the_file(traj, tmp_path):
    from pdr.data.atomic import WriteError

    f = RowFile(tmp_path / "trajectory.csv")
    f.append(rows(traj, slice(0, 2)))
    os.close(f._fd)  # the descriptor goes bad, as on a lost disk
    with pytest.raises(WriteError, match="cannot write .*trajectory.csv.partial"):
        f.append(rows(traj, slice(2, 4)))


def test_rows_are_checked_as_the_trajectory_writer_checks_them(traj, tmp_path):
    misnamed = rows(traj, slice(0, 5))
    misnamed.std = {"px": misnamed.std["std_px"]}
    short = rows(traj, slice(0, 5))
    short.v_l = short.v_l[:-1]
    for bad, why in ((misnamed, "std column names start with 'std_', got 'px'"),
                     (short, r"column 'vx' has shape \(4,\), not \(5,\)")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            write_trajectory(tmp_path / "whole.csv", bad)
        f = RowFile(tmp_path / "trajectory.csv")
        with pytest.raises(ValueError, match=why):
            f.append(bad)
        assert not f.partial.exists() and f.rows == 0  # refused before the file is opened


def test_a_folder_that_cannot_be_synced_is_passed_over_but_a_failed_sync_is_not(
    traj, tmp_path, monkeypatch
):
    from pdr.data.atomic import WriteError

    real, code = os.fsync, errno.EINVAL  # EINVAL: a file system that cannot sync a folder

    def fsync(fd):
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError(code, os.strerror(code))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    f = RowFile(tmp_path / "a.csv")
    f.append(rows(traj, slice(0, 2)))
    f.close()
    assert f.path.is_file()
    code = errno.EIO
    f = RowFile(tmp_path / "b.csv")
    f.append(rows(traj, slice(0, 2)))
    with pytest.raises(WriteError, match=f"cannot write .*b.csv: {os.strerror(errno.EIO)}"):
        f.close()
