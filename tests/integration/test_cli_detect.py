import numpy as np
import pytest

from pdr.cli.main import main
from pdr.data import read_stance, read_walk, write_walk
from pdr.data.walk import ArrayGeometry, Walk


@pytest.fixture
def walk_dir(tmp_path):
    """A labelled 200 Hz single-IMU walk: rest, then 3 steps of 0.6 s swing / 0.4 s stance."""
    rng = np.random.default_rng(0)
    label = np.concatenate(
        [np.ones(100, bool)] + [np.r_[np.zeros(120, bool), np.ones(80, bool)]] * 3
    )
    n = len(label)
    acc = np.tile([0.0, 0.0, -9.81], (n, 1)) + rng.normal(scale=0.01, size=(n, 3))
    gyr = rng.normal(scale=0.002, size=(n, 3))
    acc[~label] += rng.normal(scale=4.0, size=((~label).sum(), 3))
    gyr[~label] += rng.normal(scale=3.0, size=((~label).sum(), 3))
    walk = Walk(t=np.arange(n) / 200.0, gyr=gyr[:, None], acc=acc[:, None],
                array=ArrayGeometry.single(), stance=label, meta={"name": "synthetic"})  # fmt: skip
    write_walk(walk, tmp_path / "walk")
    return tmp_path / "walk"


@pytest.mark.parametrize("detector", ["shoe", "ared", "amvd", "mbgtd"])
def test_detect_writes_stance_and_summary(walk_dir, tmp_path, capsys, detector):
    out = tmp_path / "stance.csv"
    assert main(["detect", str(walk_dir), "--detector", detector, "--out", str(out)]) == 0
    walk = read_walk(walk_dir)
    stance, p = read_stance(out, walk)
    assert p is None and stance.shape == (walk.n_samples,)
    text = capsys.readouterr().out
    assert f"synthetic: {detector}" in text and "4 phases" in text and "F1 " in text


def test_detect_postprocessing_and_threshold(walk_dir, tmp_path, capsys):
    out = tmp_path / "stance.csv"
    args = ["detect", str(walk_dir), "--detector", "shoe", "--out", str(out)]
    assert main([*args, "--min-stance", "0.45"]) == 0
    assert "1 phases" in capsys.readouterr().out  # only the initial 0.5 s rest is long enough
    assert main([*args, "--close-gaps", "0.7", "--window-mode", "pyshoe"]) == 0
    assert "1 phases" in capsys.readouterr().out  # every 0.6 s swing closed
    assert main([*args, "--threshold", "1e-6"]) == 0
    captured = capsys.readouterr()
    assert "0 phases" in captured.out
    assert "pdr: warning:" in captured.err and "no stance phase" in captured.err


def test_detect_reproduces_pyshoe(shared_data, tmp_path, capsys):
    import pandas as pd

    d = shared_data / "pyshoe_vicon" / "2017-11-22-11-22-03"
    out = tmp_path / "stance.csv"
    thr = "2750000"  # the trial's own SHOE threshold in meta.json
    argv = ["detect", str(d), "--window-mode", "pyshoe", "--threshold", thr, "--out", str(out)]
    assert main(argv) == 0
    stance, _ = read_stance(out)
    np.testing.assert_array_equal(stance, pd.read_csv(d / "zv_labels.csv")["zv_shoe"] == 1)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--detector", "glrt"], "unknown detector 'glrt'"),
        (["--detector", "missing.onnx"], "ONNX stance model not found"),
        (["--min-stance", "-1"], "--min-stance must be a duration"),
        (["--close-gaps", "nan"], "--close-gaps must be a duration"),
    ],
)
def test_detect_user_errors(walk_dir, tmp_path, capsys, extra, message):
    out = tmp_path / "stance.csv"
    assert main(["detect", str(walk_dir), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pdr: error:") and message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_learned_detector_on_a_100_hz_walk(tmp_path, capsys):
    import warnings

    import pandas as pd

    from pdr.sim import simulate_preset

    walk = simulate_preset("straight", duration=4.0, seed=0, rate=100.0, array="single")
    write_walk(walk, tmp_path / "w100")
    out = tmp_path / "stance.csv"
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        code = main(["detect", str(tmp_path / "w100"), "--detector", "learned", "--out", str(out)])
    assert code == 0
    assert "sampled at 100 Hz, the stance model at 200 Hz" in capsys.readouterr().err
    written = pd.read_csv(out)
    np.testing.assert_array_equal(written["t"].to_numpy(), walk.t)  # the walk's own t
    stance, p = read_stance(out, walk)
    assert p is not None and stance.shape == (walk.n_samples,) and stance.any()
