import json

import numpy as np
import pytest

from pdr.data.trajectory import Trajectory
from pdr.pipeline import write_result_unit


def _trajectory(n=5):
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    return Trajectory(t=np.arange(n) * 0.01, p_l=np.zeros((n, 3)), q_lb=q, v_l=np.zeros((n, 3)))


def test_reports_with_numpy_values_are_written_as_json_numbers_and_lists(tmp_path):
    report = {"iterations": np.int64(4), "cost": np.float64(2.5), "walks": np.arange(3)}
    write_result_unit(tmp_path / "out", _trajectory(), report, {"extra.json": {"x": np.float32(1)}})
    assert json.loads((tmp_path / "out" / "report.json").read_text()) == {
        "iterations": 4, "cost": 2.5, "walks": [0, 1, 2]
    }  # fmt: skip
    assert json.loads((tmp_path / "out" / "extra.json").read_text()) == {"x": 1.0}


def test_a_report_json_cannot_hold_names_its_file(tmp_path):
    with pytest.raises(TypeError, match=r"report\.json: object is not JSON serializable"):
        write_result_unit(tmp_path / "out", _trajectory(), {"bad": object()})
    assert not (tmp_path / "out").exists()  # nothing of the unit written, trajectory.csv neither
