import dataclasses
import json

import numpy as np
import pytest
import torch

from pdr.bench import smoother_bench as sb
from pdr.smooth.api import smooth_batch

TINY = sb.Plan(None, 1.0, 1, 0.5, 1, 1, 0.2, (0.5, 1.0), 1, (2,), 0.5, 1)


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tiny_problem():
    walk = sb.acceptance_walk(None, 0.5)
    return sb.setup([walk], sb.default_config())


def test_sparse_baseline_gn_step_equals_ours(tiny_problem):
    _, _, _, x0, problem = tiny_problem
    res = sb.sparse_gn_steps(problem, x0, iterations=2, repeats=1)
    assert len(res["max_abs_diff"]) == 2 and len(res["superlu"][0]) == 2
    # To 1e-8: absolute below a unit-sized step, relative above (the first step is ~6).
    for diff, size in zip(res["max_abs_diff"], res["max_abs_delta"], strict=True):
        assert size > 0 and diff <= 1e-8 * max(size, 1.0)


def test_jacobian_sparsity_covers_the_finite_difference_jacobian(tiny_problem):
    _, _, _, x0, problem = tiny_problem
    fun = sb.residual_function(problem, x0)
    pattern = sb.jacobian_sparsity(problem)
    x = np.zeros(pattern.shape[1])
    r0 = fun(x)
    assert pattern.shape[0] == r0.shape[0]
    assert 0.5 * r0 @ r0 == pytest.approx(float(problem.cost(x0)[0]), rel=1e-12)
    rng = np.random.default_rng(0)
    for col in rng.choice(pattern.shape[1], 40, replace=False):
        x[col] = 1e-6
        changed = np.nonzero(fun(x) != r0)[0]
        x[col] = 0.0
        assert set(changed) <= set(pattern[:, col].nonzero()[0])


def test_least_squares_reaches_the_cost_of_our_lm():
    walk = sb.acceptance_walk(None, 0.2)
    cfg = sb.default_config()
    batch, stance, gravity, x0, problem = sb.setup([walk], cfg)
    out = smooth_batch(batch, stance, cfg, gravity=gravity, initial=x0)
    res = sb.run_least_squares(problem, x0)
    assert res.success
    assert res.cost == pytest.approx(out.cost_history[0][-1], rel=1e-9)


def test_quick_pieces_produce_the_schema_keys(tmp_path):
    records = [sb.case_smoother(TINY), *sb.case_sparse_gn(TINY), *sb.case_least_squares(TINY)]
    records += [sb.case_scaling(d, TINY.scaling_iterations) for d in TINY.scaling_s]
    records += [sb.case_batch(2, TINY.batch_s, batched) for batched in (False, True)]
    records += sb._in_child(sb.case_scaling, (0.5, 1), 1)  # the fresh-process path
    assert all(r.error is None for r in records), [r.error for r in records]
    groups = {(r.group, r.solver) for r in records}
    assert groups == {
        ("smoother", "lm"), ("sparse_gn", "blocktri"), ("sparse_gn", "superlu"),
        ("least_squares", "lm"), ("least_squares", "scipy_trf"), ("scaling", "lm"),
        ("batch", "one_by_one"), ("batch", "batched"),
    }  # fmt: skip
    keys = {f.name for f in dataclasses.fields(sb.Record)}
    for r in records:
        d = dataclasses.asdict(r)
        assert set(d) == keys and d["median_s"] > 0 and d["cpu_median_s"] > 0
        assert d["peak_rss_mb"] is not None and d["detail"]
        json.dumps(d)
    smoother = records[0].detail
    assert set(smoother["per_iteration_s"]) == {
        "residuals_jacobians", "assembly", "linear_solve", "other", "total",
    }  # fmt: skip
    summary = sb.summarize(records)  # no cli, array or long records here: those are None
    absent = ("pdr smooth", "start-up", "IMU", "30-min")
    judged = [s for s in summary if not any(a in s["name"] for a in absent)]
    assert len(judged) == 6 and all(s["value"] is not None for s in judged)
    assert all(isinstance(s["met"], bool) for s in judged)
    assert all(s["value"] is None and s["met"] is None for s in summary if s not in judged)
    ls = records[4].detail
    assert abs(ls["relative_cost_diff"]) <= 1e-9


def test_scaling_exponent_is_the_log_log_slope():
    n = [1000, 4000, 16000]
    assert sb.scaling_exponent(n, [2e-3 * x**1.25 for x in n]) == pytest.approx(1.25)


def test_cli_case_times_each_command_in_a_fresh_process():
    records = sb.case_cli(dataclasses.replace(TINY, acceptance_s=4.0))  # enough stance phases
    assert [r.solver for r in records] == ["import_torch", "help", "smooth", "ekf"]
    for r in records:
        assert r.error is None and r.detail["exit_status"] == [0]
        assert r.median_s > 0 and r.peak_rss_mb > 0
    smooth = records[2].detail
    assert smooth["report_timings_s"]["total"] > 0
    assert 0 < smooth["outside_lm_s"] < records[2].median_s
    summary = {s["name"]: s for s in sb.summarize(records, quick=True)}
    assert summary["whole pdr smooth wall s (acceptance walk)"]["value"] == records[2].median_s


def test_converged_case_reports_time_memory_and_accuracy():
    r = sb.case_converged({**sb.ARRAY_CASES["array4"], "duration": 2.0}, "array4")
    assert r.error is None and r.n == 42 and r.median_s > 0 and r.peak_rss_mb is not None
    assert r.detail["status"] == "CONVERGED" and r.detail["iterations"] >= 1
    assert 0 < r.detail["ate_m"] < 0.05  # a 3 s walk with true stance: millimetres
    assert "ATE" in sb.format_line(r)
