"""smooth() on walks the reader repaired (dropped or clipped sensors) and on too little stance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pdr.data import WalkFormatWarning, read_walk, write_walk
from pdr.errors import PdrError
from pdr.metrics import align_estimate
from pdr.sim import SensorConfig, simulate_preset
from pdr.smooth.api import smooth, stance_phases, unobserved_gaps
from pdr.smooth.solver import Status

G2 = 2 * 9.80665


def _ate(result, ref_p: np.ndarray) -> float:
    """Horizontal position RMSE after SE(2) alignment, m."""
    p = result.trajectory.p_l
    err = align_estimate(p, ref_p).apply(p) - ref_p
    return float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))))


@pytest.fixture(scope="module")
def walk():
    return simulate_preset("straight", array="mimu22bt", seed=2, duration=4.0)


@pytest.mark.parametrize(
    ("phases", "found"),
    [([(100, 400)], 1), ([(100, 101)], 0), ([(100, 109), (300, 309)], 0)],
)
def test_too_little_stance_is_refused(walk, phases, found):
    stance = np.zeros(walk.n_samples, dtype=bool)
    for a, b in phases:
        stance[a:b] = True
    with pytest.raises(PdrError, match=rf"{found} stance phase\(s\) of at least 50 ms"):
        smooth([walk], [stance])


def test_stance_phases_count_their_duration():
    t = np.arange(100) / 200.0
    s = np.zeros(100, dtype=bool)
    s[10:20] = s[40:49] = s[60:80] = s[95:] = True  # 50 ms, 45 ms, 100 ms, 25 ms
    assert stance_phases(t, s) == 2


def test_dropped_sensor_has_nan_biases(walk):
    gyr, acc = walk.gyr.copy(), walk.acc.copy()
    gyr[:, 2] = acc[:, 2] = np.nan
    dropped = dataclasses.replace(walk, gyr=gyr, acc=acc, dropped_sensors=(2,))
    (res,) = smooth([dropped])
    assert res.status == Status.CONVERGED and res.dropped_sensors == [2]
    traj = res.trajectory
    assert np.isnan(traj.b_g[:, 2]).all() and np.isnan(traj.b_a[:, 2]).all()
    assert np.isfinite(traj.b_g[:, [0, 1, 3]]).all() and np.isfinite(traj.p_l).all()
    assert np.isnan(traj.std["std_bg2_x"]).all() and np.isfinite(traj.std["std_bg1_x"]).all()
    assert not [k for k in res.determined["ratio"] if k[2] == "2"]
    assert _ate(res, walk.ref_p) < 0.01


def test_one_clipped_sensor_keeps_the_ate(tmp_path):
    # Sensor 1 of the array is a ±2 g, ±300 °/s part: its heel strikes and fast swings clip.
    clean = simulate_preset("straight", array="mimu22bt", seed=1, duration=5.0,
                            sensors=SensorConfig(gyr_range=None, acc_range=None))  # fmt: skip
    low = SensorConfig(acc_range=G2, gyr_range=float(np.deg2rad(300.0)), clipped_sensors=(1,))
    clipped = simulate_preset("straight", array="mimu22bt", seed=1, duration=5.0, sensors=low)
    assert (np.abs(clipped.acc[:, 1]) >= G2).any() and (clipped.gyr != clean.gyr).any()
    write_walk(clipped, tmp_path / "w")
    with pytest.warns(WalkFormatWarning, match=r"clipped readings.*gyr1_x.*acc1_y"):
        screened = read_walk(tmp_path / "w")
    ate_clean = _ate(smooth([clean])[0], clean.ref_p)
    ate = _ate(smooth([screened])[0], clean.ref_p)
    assert ate <= max(1.1 * ate_clean, ate_clean + 1e-3)


def test_gap_outside_stance_is_warned_and_reported(walk):
    swing = np.flatnonzero(~walk.stance[200:]) + 200
    a = swing[0] + 5  # a 0.25 s gap that starts in a swing
    keep = np.r_[0:a, a + 50 : walk.n_samples]
    cut = _select(walk, keep)
    with pytest.warns(WalkFormatWarning, match=r"1 gap\(s\) in the samples longer than 0.1 s w"):
        (res,) = smooth([cut])
    assert res.unobserved_gaps == [[float(walk.t[a - 1]), float(walk.t[a + 50])]]


def test_gap_within_stance_is_not_warned(walk, recwarn):
    rest = np.flatnonzero(walk.stance[:200])
    assert len(rest) > 60
    a = rest[5]
    keep = np.r_[0:a, a + 30 : walk.n_samples]  # 0.15 s of rest left out
    (res,) = smooth([_select(walk, keep)])
    assert res.unobserved_gaps == []
    assert not [w for w in recwarn if "gap(s) in the samples" in str(w.message)]


def test_long_gap_between_stance_samples_is_warned():
    t = np.r_[np.arange(100), np.arange(100) + 300] / 200.0  # 1.5 s lost: a stride fits in it
    stance = np.ones(200, dtype=bool)
    assert unobserved_gaps(t, stance) == [[t[99], t[100]]]
    short = np.r_[np.arange(100), np.arange(100) + 140] / 200.0  # 0.2 s of rest lost
    assert unobserved_gaps(short, stance) == []
    assert unobserved_gaps(short, ~stance) == [[short[99], short[100]]]


def _select(walk, keep):
    """The walk at the samples ``keep`` (a gap where samples are left out)."""
    per_sample = {n: getattr(walk, n)[keep] for n in ("t", "gyr", "acc", "stance", "ref_p",
                                                        "ref_q", "bias_g", "bias_a")}  # fmt: skip
    return dataclasses.replace(walk, **per_sample)
