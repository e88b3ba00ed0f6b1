"""The fault-injection harness on tiny walks: the faults, the table's structure, exit statuses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pdr.bench import faults, smoother_bench
from pdr.bench.faults import FAULTS, FaultPlan, run_faults, smooth_case
from pdr.cli.main import build_parser
from pdr.sim import simulate_preset

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")


@pytest.fixture(scope="module")
def walk():
    return simulate_preset("random", duration=3.0, seed=0)


def apply(name, walk):
    return FAULTS[name].apply(walk, np.random.default_rng(0))


def test_each_fault_changes_what_it_says_and_nothing_else(walk):
    dropped = apply("dropped", walk)
    assert 0.02 < 1 - dropped.n_samples / walk.n_samples < 0.08
    assert dropped.t[0] == walk.t[0] and dropped.t[-1] == walk.t[-1]
    rows = np.searchsorted(walk.t, dropped.t)
    np.testing.assert_array_equal(dropped.ref_p, walk.ref_p[rows])  # the reference follows
    jitter = apply("jitter", walk)
    assert np.abs(jitter.t - walk.t).max() <= 1e-3 and np.all(np.diff(jitter.t) > 0)
    np.testing.assert_array_equal(jitter.acc, walk.acc)
    gap = apply("gap", walk)
    assert 0.99 < np.diff(gap.t).max() < 1.02 and walk.n_samples - gap.n_samples == 200
    outlier = apply("outlier", walk)
    assert (outlier.acc != walk.acc).sum() == 1 and outlier.acc.max() == 1e30
    clipped = apply("clipped", walk)
    assert np.abs(clipped.acc[:, 0]).max() <= 2 * 9.80665 < np.abs(walk.acc[:, 0]).max()
    np.testing.assert_array_equal(clipped.acc[:, 1:], walk.acc[:, 1:])
    dead = apply("dead", walk)
    assert not dead.gyr[:, 1].any() and not dead.acc[:, 1].any()
    np.testing.assert_array_equal(dead.gyr[:, [0, 2, 3]], walk.gyr[:, [0, 2, 3]])
    wrong = apply("wrong_r_sb", walk)
    turned = wrong.array.r_sb[2] @ walk.array.r_sb[2].T
    np.testing.assert_allclose(turned, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_array_equal(np.delete(wrong.array.r_sb, 2, 0),
                                  np.delete(walk.array.r_sb, 2, 0))  # fmt: skip
    scaled = apply("gyro_scale", walk)
    np.testing.assert_allclose(scaled.gyr[:, 0], 1.02 * walk.gyr[:, 0])
    np.testing.assert_array_equal(scaled.gyr[:, 1:], walk.gyr[:, 1:])
    assert walk.acc.max() < 1e3 and not np.isnan(walk.acc).any()  # the walk itself untouched


def test_the_table_has_a_row_per_fault_and_array_with_exit_statuses(tmp_path):
    plan = FaultPlan(duration_s=3.0, seeds=(0,), arrays=("mimu22bt", "single"),
                     faults=("wrong_r_sb", "outlier"))  # fmt: skip
    lines = []
    out = run_faults(plan, lines.append)
    rows = out["rows"]
    assert out["plan"]["duration_s"] == 3.0
    assert [(r["fault"], r["array"]) for r in rows] == [
        ("clean", "mimu22bt"), ("wrong_r_sb", "mimu22bt"), ("outlier", "mimu22bt"),
        ("clean", "single"), ("outlier", "single"),  # no R_SB fault for one IMU
    ]  # fmt: skip
    for r in rows:
        assert len(r["exit"]) == len(r["ate_fault_m"]) == len(r["named"]) == 1
        assert r["exit"][0] in (0, 2, 3), r["messages"]
        if r["exit"][0] == 2:  # refused: no trajectory, the reason on stderr
            assert r["ate_fault_m"] == [None] and r["ratio"] is None
            assert any(m.startswith("pdr: error:") for m in r["messages"][0])
        else:
            assert r["ate_fault_m"][0] > 0 and r["status"][0] is not None
    clean = [r for r in rows if r["fault"] == "clean"]
    assert all(r["exit"] == [0] and r["median_clean_m"] < 0.05 for r in clean)
    assert all(r["ate_clean_m"] == r["ate_fault_m"] and r["ratio"] == 1.0 for r in clean)
    table = lines[-1].splitlines()
    assert table[0].startswith("| fault | array | ATE clean (m) |") and len(table) == 2 + len(rows)


def test_a_traceback_counts_as_exit_1(walk, tmp_path, monkeypatch):
    def broken(argv):
        raise RuntimeError("boom")

    monkeypatch.setattr("pdr.cli.main.main", broken)
    result = smooth_case(walk, tmp_path)
    assert result["exit"] == 1 and result["ate_m"] is None
    assert result["messages"] == ["pdr: error: traceback: RuntimeError: boom"]


def test_a_warning_names_the_fault_only_with_every_pattern():
    clip = FAULTS["clipped"].patterns
    assert faults.names_fault(["pdr: warning: x: clipped readings …: acc0_x: 3 sample(s)"], clip)
    assert not faults.names_fault(["pdr: warning: x: clipped readings …: acc1_x: 3"], clip)


def test_pdr_bench_only_faults_runs_the_faults_section(monkeypatch):
    args = build_parser("bench").parse_args(["bench", "--only", "faults", "--quick"])
    assert args.only == ["faults"]

    def fake(plan, log):
        return {"plan": dataclasses.asdict(plan), "rows": []}

    monkeypatch.setattr(faults, "run_faults", fake)
    result = smoother_bench.run(tuple(args.only), True, 1, lambda s: None)
    assert result["faults"]["plan"] == dataclasses.asdict(faults.QUICK_FAULTS)
    assert result["results"] == [] and result["env"]["sections"] == ["faults"]
