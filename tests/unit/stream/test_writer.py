import os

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
