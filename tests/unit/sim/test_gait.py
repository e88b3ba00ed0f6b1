import numpy as np
import pytest

from pdr.sim import GaitConfig, gait_statistics, simulate_preset

# (stride m, clearance m, cycle s, stance fraction, toe-off pitch deg): the ranges the
# simulator promises per speed (walking: published foot-mounted IMU gait figures).
WALK = dict(
    stride=(1.0, 1.5),
    clearance=(0.05, 0.15),
    cycle=(1.0, 1.25),
    stance_fraction=(0.35, 0.5),
    toe_off_pitch_deg=(30.0, 50.0),
)
RANGES = {
    "slow": WALK,
    "normal": WALK,
    "fast": WALK,
    "run": dict(
        stride=(1.6, 2.6),
        clearance=(0.08, 0.25),
        cycle=(0.6, 0.85),
        stance_fraction=(0.2, 0.3),
        toe_off_pitch_deg=(40.0, 60.0),
    ),
}


@pytest.mark.parametrize("speed", list(RANGES))
def test_gait_statistics_per_speed(speed):
    walk = simulate_preset(
        "straight", speed=speed, duration=40.0, seed=7, array="single", biases="none"
    )
    stats = gait_statistics(walk)
    assert len(stats["stride"]) > 25
    for name, (lo, hi) in RANGES[speed].items():
        x = stats[name][np.isfinite(stats[name])]
        assert lo <= np.mean(x) <= hi, (name, np.mean(x))
        assert lo - 0.1 * (hi - lo) <= np.percentile(x, 5), name
        assert np.percentile(x, 95) <= hi + 0.1 * (hi - lo), name
    assert 5.0 < stats["heel_strike_pitch_deg"].mean() < 30.0
    assert stats["stride"].std() > 0.01 and stats["cycle"][:-1].std() > 0.005  # variability


def test_speeds_order():
    means = {
        s: {
            k: np.nanmean(v)
            for k, v in gait_statistics(
                simulate_preset(
                    "straight", speed=s, duration=20.0, seed=1, array="single", biases="none"
                )
            ).items()
        }
        for s in RANGES
    }
    order = ["slow", "normal", "fast", "run"]
    assert np.all(np.diff([means[s]["stride"] for s in order]) > 0)
    assert np.all(np.diff([means[s]["cycle"] for s in order]) < 0)
    assert np.all(np.diff([means[s]["stance_fraction"] for s in order]) < 0)


def test_stairs_rise_by_two_steps():
    walk = simulate_preset("stairs", laps=2, seed=0, array="single", biases="none")
    stats = gait_statistics(walk)
    rises = stats["rise"]
    np.testing.assert_allclose(rises[np.abs(rises) > 1e-9], 0.34, atol=1e-12)
    assert np.sum(rises > 0) == 12
    np.testing.assert_allclose(walk.ref_p[-1, 2], 2 * 12 * 0.17, atol=1e-12)
    # Step over step: two treads per stride, the first of a flight from the floor before it.
    climbs = stats["stride"][rises > 0].reshape(2, 6)
    np.testing.assert_allclose(climbs[:, 1:], 2 * 0.28, atol=1e-12)
    np.testing.assert_allclose(climbs[:, 0], 0.35 + 0.28 + 0.04, atol=1e-12)


def test_bad_gait():
    with pytest.raises(ValueError, match="toe_off"):
        GaitConfig(toe_off=0.5, pitch_peak=0.3)
