import numpy as np
import pytest
import scipy.io

from pdr.data import read_pyshoe_mat, read_walk
from pdr.errors import WalkFormatError

TRIALS = ["2017-11-22-11-22-03", "2017-11-22-11-22-46"]


@pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")
@pytest.mark.parametrize("trial", TRIALS)
def test_matches_shipped_copy(shared_data, trial):
    w = read_pyshoe_mat(shared_data / "pyshoe_vicon_mat" / f"{trial}.mat")
    ref = read_walk(shared_data / "pyshoe_vicon" / trial)
    assert w.n_samples == ref.n_samples and w.n_sensors == 1 and w.array.name == "single"
    # the shipped imu.csv has 7 significant digits
    np.testing.assert_allclose(w.t, ref.t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(w.gyr, ref.gyr, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(w.acc, ref.acc, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(w.ref_p, ref.ref_p, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(w.stance, ref.stance)
    zv = np.genfromtxt(
        shared_data / "pyshoe_vicon" / trial / "zv_labels.csv", delimiter=",", names=True
    )
    for d in ("shoe", "ared", "amvd", "mbgtd", "vicon"):
        np.testing.assert_array_equal(w.extra[f"zv_{d}"], zv[f"zv_{d}"])
    for key in ("source_best_error_m", "source_thresholds", "source_best_detector"):
        assert w.meta[key] == ref.meta[key], key
    assert w.meta["name"] == trial and "Wagstaff" in w.meta["source"] and w.meta["license"]


def _fake_mat(path, n=20, **drop):
    data = {
        "ts": np.arange(n)[None] / 200.0,
        "imu": np.ones((n, 6)),
        "gt": np.zeros((n, 3)),
        "best_detector": np.array(["ared"]),
        "best_error": np.array([[0.05]]),
        "trial_error": np.zeros((1, 5)),
    }
    for d in ("shoe", "ared", "amvd", "mbgtd", "vicon"):
        data[f"zv_{d}_opt"] = np.ones((1, n), dtype=int)
        data[f"G_{d}_opt"] = np.array([[1.0]])
    for k, v in drop.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    scipy.io.savemat(path, data)
    return path


def test_synthetic_mat(tmp_path):
    w = read_pyshoe_mat(_fake_mat(tmp_path / "x.mat"))
    assert w.meta["source_best_detector"] == "ared" and w.stance.all() and w.n_samples == 20
    np.testing.assert_array_equal(w.ref_p, 0.0)


def test_errors(tmp_path):
    with pytest.raises(WalkFormatError, match="no variable 'imu'"):
        read_pyshoe_mat(_fake_mat(tmp_path / "a.mat", imu=None))
    with pytest.raises(WalkFormatError, match=r"'gt' has shape \(20, 2\), expected \(20, 3\)"):
        read_pyshoe_mat(_fake_mat(tmp_path / "b.mat", gt=np.zeros((20, 2))))
    with pytest.raises(WalkFormatError, match="best_detector 'lstm' is not one of"):
        read_pyshoe_mat(_fake_mat(tmp_path / "c.mat", best_detector=np.array(["lstm"])))
    (tmp_path / "d.mat").write_text("not a mat file")
    with pytest.raises(WalkFormatError, match="cannot be read as a MATLAB file"):
        read_pyshoe_mat(tmp_path / "d.mat")
