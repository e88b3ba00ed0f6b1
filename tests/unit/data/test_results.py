import numpy as np
import pandas as pd
import pytest

from pdr.data import Trajectory, read_stance, read_trajectory, write_stance, write_trajectory
from pdr.errors import WalkFormatError


def make_traj(rng, n=50, k=2):
    q = rng.standard_normal((n, 4))
    return Trajectory(
        t=np.arange(n) / 100 + 1 / 3,
        p_l=rng.standard_normal((n, 3)),
        q_lb=q / np.linalg.norm(q, axis=1, keepdims=True),
        v_l=rng.standard_normal((n, 3)),
        b_g=rng.standard_normal((n, k, 3)),
        b_a=rng.standard_normal((n, k, 3)),
        stance=rng.random(n) < 0.5,
        std={"std_px": rng.random(n), "std_yaw": rng.random(n), "std_bg1_z": rng.random(n)},
    )


def test_trajectory_round_trip(tmp_path, rng):
    traj = make_traj(rng)
    traj.p_l[3, 1] = np.nan
    write_trajectory(tmp_path / "trajectory.csv", traj)
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:11] == ["t", "px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz"]
    assert header[11:14] == ["bg0_x", "bg0_y", "bg0_z"] and header[-4:] == [
        "stance",
        "std_px",
        "std_yaw",
        "std_bg1_z",
    ]
    back = read_trajectory(tmp_path / "trajectory.csv")
    for name in ("t", "p_l", "q_lb", "v_l", "b_g", "b_a", "stance"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name), err_msg=name)
    assert back.std.keys() == traj.std.keys()
    for k in traj.std:
        np.testing.assert_array_equal(back.std[k], traj.std[k])


def test_trajectory_without_optional_columns(tmp_path, rng):
    traj = make_traj(rng)
    traj.b_g = traj.b_a = traj.stance = None
    traj.std = {}
    write_trajectory(tmp_path / "t.csv", traj)
    back = read_trajectory(tmp_path / "t.csv")
    assert back.b_g is None and back.b_a is None and back.stance is None and back.std == {}


def test_trajectory_errors(tmp_path, rng):
    traj = make_traj(rng)
    with pytest.raises(ValueError, match="std column names start with 'std_'"):
        write_trajectory(
            tmp_path / "t.csv",
            Trajectory(traj.t, traj.p_l, traj.q_lb, traj.v_l, std={"px": traj.t}),
        )
    with pytest.raises(ValueError, match=r"column 'vx' has shape \(49,\)"):
        write_trajectory(tmp_path / "t.csv", Trajectory(traj.t, traj.p_l, traj.q_lb, traj.v_l[:-1]))
    assert not (tmp_path / "t.csv").exists()
    write_trajectory(tmp_path / "t.csv", traj)
    df = pd.read_csv(tmp_path / "t.csv")
    df.drop(columns=["qz"]).to_csv(tmp_path / "noq.csv", index=False)
    with pytest.raises(WalkFormatError, match=r"noq.csv, column 'qz': missing column\(s\) qz"):
        read_trajectory(tmp_path / "noq.csv")
    df.drop(columns=["ba1_x"]).to_csv(tmp_path / "nob.csv", index=False)
    with pytest.raises(WalkFormatError, match=r"incomplete bias columns: ba1_x missing"):
        read_trajectory(tmp_path / "nob.csv")
    with pytest.raises(WalkFormatError, match="file not found"):
        read_trajectory(tmp_path / "none.csv")


def test_stance_round_trip_and_walk_check(tmp_path, walk):
    p = np.linspace(0, 1, walk.n_samples)
    write_stance(tmp_path / "stance.csv", walk.t, walk.stance, p)
    s, p_back = read_stance(tmp_path / "stance.csv", walk)
    np.testing.assert_array_equal(s, walk.stance)
    np.testing.assert_array_equal(p_back, p)
    write_stance(tmp_path / "s2.csv", walk.t, walk.stance.astype(int))
    assert read_stance(tmp_path / "s2.csv")[1] is None


def test_stance_errors(tmp_path, walk):
    short = walk.select(slice(0, 100))
    write_stance(tmp_path / "short.csv", short.t, short.stance)
    with pytest.raises(WalkFormatError, match=r"100 rows, but the walk 'synthetic' has 600"):
        read_stance(tmp_path / "short.csv", walk)
    write_stance(tmp_path / "shift.csv", walk.t + 0.5, walk.stance)
    with pytest.raises(WalkFormatError, match=r"column 't', row 1: t = 0.5 s, but the walk"):
        read_stance(tmp_path / "shift.csv", walk)
    df = pd.DataFrame({"t": walk.t, "stance": walk.stance.astype(int), "p_stance": 0.5})
    df.loc[4, "p_stance"] = 1.5
    df.to_csv(tmp_path / "p.csv", index=False)
    with pytest.raises(WalkFormatError, match=r"'p_stance', row 5: p_stance must be in \[0, 1\]"):
        read_stance(tmp_path / "p.csv")
    df.loc[4, "p_stance"] = 0.5
    df.loc[2, "stance"] = 3
    df.to_csv(tmp_path / "s.csv", index=False)
    with pytest.raises(WalkFormatError, match=r"'stance', row 3: stance must be 0 or 1, found 3"):
        read_stance(tmp_path / "s.csv")
    df.astype({"stance": object}).assign(stance="yes").to_csv(tmp_path / "y.csv", index=False)
    with pytest.raises(WalkFormatError, match=r"'stance', row 1: not a number: 'yes'"):
        read_stance(tmp_path / "y.csv")


def test_stance_write_needs_labels(tmp_path, walk):
    with pytest.raises(ValueError, match="stance must be boolean or 0/1 labels"):
        write_stance(tmp_path / "s.csv", walk.t, np.full(walk.n_samples, 0.5))


def test_failed_stance_write_keeps_old(tmp_path, walk, monkeypatch):
    write_stance(tmp_path / "stance.csv", walk.t, walk.stance)
    before = (tmp_path / "stance.csv").read_bytes()

    def fail(self, path, **kw):
        open(path, "w").write("t,sta")
        raise OSError("killed")

    monkeypatch.setattr(pd.DataFrame, "to_csv", fail)
    with pytest.raises(OSError, match="killed"):
        write_stance(tmp_path / "stance.csv", walk.t, ~walk.stance)
    assert (tmp_path / "stance.csv").read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["stance.csv"]
