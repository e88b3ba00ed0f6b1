"""Smoothing many walks: discovery, batching, sharding, resume, failures, summary."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.csv
import pytest
import torch

import pdr.scaleout as so
from pdr.data.io import write_walk
from pdr.data.results import read_trajectory
from pdr.data.trajectory import Trajectory
from pdr.data.walk import ArrayGeometry, Walk
from pdr.detect.registry import detect_stance
from pdr.errors import PdrError
from pdr.metrics import evaluate
from pdr.pipeline import walk_stance
from pdr.sim import simulate_preset
from pdr.smooth import api
from pdr.smooth.api import SmoothResult
from pdr.smooth.config import SmootherConfig, SolverOptions, StanceModel
from pdr.smooth.solver import Status


def _walk(seed: int, duration: float = 2.0, array: str = "single", reference: bool = False) -> Walk:
    w = simulate_preset("straight", duration=duration, array=array, seed=seed)
    if not reference:
        w = dataclasses.replace(w, ref_p=None, ref_q=None, extra={})
    return w


@pytest.fixture(scope="module")
def walks() -> list[Walk]:
    """Four tiny single-IMU walks of 600 to 720 samples (3 to 3.6 s), without reference."""
    return [_walk(i).select(slice(0, 600 + 40 * i)) for i in range(4)]


def _write(w: Walk, path, fmt: str = "csv") -> None:
    """Write a walk under ``path`` with meta.json's name set to the folder's name."""
    write_walk(dataclasses.replace(w, meta={**w.meta, "name": path.name}), path, fmt=fmt)


@pytest.fixture
def walk_dir(tmp_path, walks):
    root = tmp_path / "walks"
    for i, w in enumerate(walks):
        _write(w, root / f"w{i}")
    return root


class FakeSmoother:
    """Stands in for :func:`pdr.smooth.api.smooth`: records each call, returns zero motion.

    ``status`` maps walk names to the status they end with (default converged); ``cost`` is
    every walk's final cost (and sets its position, so that outputs of two costs differ).
    """

    def __init__(self, fail_on_call: int | None = None, bad: str | None = None,
                 status: dict[str, Status] | None = None, cost: float = 2.5):  # fmt: skip
        self.calls: list[list[str]] = []
        self.stances: list[list[np.ndarray]] = []
        self.fail_on_call, self.bad = fail_on_call, bad
        self.status, self.cost = status or {}, cost

    def __call__(self, walks, stances=None, config=None, *, soft=False, device=None,
                 dtype=torch.float64, callback=None):  # fmt: skip
        self.calls.append([w.name for w in walks])
        self.stances.append(stances)
        if len(self.calls) == self.fail_on_call:
            raise RuntimeError("simulated crash")
        if self.bad in self.calls[-1]:
            raise PdrError(f"{self.bad}: simulated smoother error")
        return [self._result(w, s) for w, s in zip(walks, stances, strict=True)]

    def _result(self, w: Walk, stance) -> SmoothResult:
        n = w.n_samples
        q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        p = np.full((n, 3), self.cost - 2.5)  # zero motion; another place for another cost
        traj = Trajectory(t=w.t, p_l=p, q_lb=q, v_l=np.zeros((n, 3)),
                          stance=np.asarray(stance) > 0.5)  # fmt: skip
        status = self.status.get(w.name, Status.CONVERGED)
        return SmoothResult(traj, status, "ftol", 3, [10.0, self.cost], {"total": 0.1}, {}, {})


@pytest.fixture
def fake(monkeypatch):
    def install(**kwargs) -> FakeSmoother:
        f = FakeSmoother(**kwargs)
        monkeypatch.setattr(api, "smooth", f)
        return f

    return install


def test_discover_a_folder_of_walks(tmp_path, walks):
    root = tmp_path / "data"
    _write(walks[0], root / "lab" / "a")
    _write(walks[1], root / "lab" / "b")
    _write(walks[2], root / "field" / "a", fmt="parquet")
    _write(walks[3], root / ".hidden" / "c")
    (root / "notes").mkdir()
    jobs = so.discover(root, tmp_path / "out")
    assert [j.name for j in jobs] == ["field__a", "lab__a", "lab__b"]
    assert [j.out for j in jobs] == [tmp_path / "out" / j.name for j in jobs]
    assert [j.n_samples for j in jobs] == [walks[2].n_samples, walks[0].n_samples,
                                           walks[1].n_samples]  # fmt: skip


def test_discover_one_walk_and_a_list(tmp_path, walk_dir):
    [job] = so.discover(walk_dir / "w2", tmp_path / "out")
    assert (job.name, job.path) == ("w2", walk_dir / "w2")
    jobs = so.discover([walk_dir / "w1", walk_dir / "w0", walk_dir / "w1"], tmp_path / "out")
    assert [j.name for j in jobs] == ["w0", "w1"]


def test_names_of_walks_with_one_folder_name_are_flattened(tmp_path, walks):
    _write(walks[0], tmp_path / "a" / "run")
    _write(walks[1], tmp_path / "b" / "run")
    jobs = so.discover([tmp_path / "a" / "run", tmp_path / "b" / "run"], tmp_path / "out")
    assert [j.name for j in jobs] == ["a__run", "b__run"]


def test_discover_errors(tmp_path):
    with pytest.raises(PdrError, match="no such walk or folder"):
        so.discover(tmp_path / "nothing", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PdrError, match="no walk found"):
        so.discover(tmp_path / "empty", tmp_path / "out")


def _job(name: str, n: int, geometry: tuple = ("single",)) -> so.WalkJob:
    return so.WalkJob(Path(name), name, Path("out") / name, n, geometry)


def test_batches_share_a_geometry_and_are_sorted_by_length():
    jobs = [_job("a", 500), _job("b", 100, ("mimu",)), _job("c", 300), _job("d", 200),
            _job("e", 400, ("mimu",)), _job("f", 100)]  # fmt: skip
    batches = so.plan_batches(jobs, batch_size=2)
    assert [[j.name for j in b] for b in batches] == [["f", "d"], ["c", "a"], ["b", "e"]]
    with pytest.raises(PdrError, match="batch_size"):
        so.plan_batches(jobs, 0)


def test_smoother_is_called_once_per_batch_of_one_geometry(tmp_path, walks, fake):
    four = _walk(9, duration=2.0, array="mimu22bt")
    turned = ArrayGeometry("turned", np.zeros((1, 3)), np.diag([1.0, -1.0, -1.0])[None])
    upside_down = dataclasses.replace(walks[3], array=turned)
    for i, w in enumerate([*walks[:3], four, upside_down]):
        _write(w, tmp_path / "walks" / f"w{i}")
    jobs = so.discover(tmp_path / "walks", tmp_path / "out")
    assert len({j.geometry for j in jobs}) == 3
    f = fake()
    so.smooth_many(tmp_path / "walks", tmp_path / "out", batch_size=2, progress=False)
    assert f.calls == [["w0", "w1"], ["w2"], ["w3"], ["w4"]]


def test_shard_balances_samples_and_deals_every_walk_once():
    jobs = [_job(n, s) for n, s in zip("abcdefg", [900, 100, 500, 400, 300, 300, 100], strict=True)]
    shards = so.shard(jobs, 3)
    names = [j.name for s in shards for j in s]
    assert sorted(names) == list("abcdefg")
    loads = [sum(j.n_samples for j in s) for s in shards]
    assert max(loads) - min(loads) <= 100
    assert so.shard(jobs[:1], 2)[1] == []


def test_resume_skips_finished_walks(walk_dir, tmp_path, fake):
    out = tmp_path / "out"
    f = fake()
    so.smooth_many(walk_dir, out, batch_size=3, progress=False)
    assert sorted(n for c in f.calls for n in c) == ["w0", "w1", "w2", "w3"]
    f = fake()
    rows = so.smooth_many(walk_dir, out, batch_size=3, progress=False)
    assert f.calls == [] and len(rows) == 4
    (out / "w2" / "report.json").unlink()
    so.smooth_many(walk_dir, out, batch_size=3, progress=False)
    assert f.calls == [["w2"]]
    so.smooth_many(walk_dir, out, batch_size=3, progress=False, resume=False)
    assert sorted(n for c in f.calls[1:] for n in c) == ["w0", "w1", "w2", "w3"]


def test_a_crash_keeps_the_outputs_of_finished_batches(walk_dir, tmp_path, walks, fake):
    out = tmp_path / "out"
    fake(fail_on_call=2)
    with pytest.raises(RuntimeError, match="simulated crash"):
        so.smooth_many(walk_dir, out, batch_size=2, progress=False)
    done = [j for j in so.discover(walk_dir, out) if so.is_finished(j)]
    assert [j.name for j in done] == ["w0", "w1"]  # the shorter walks' batch ran first
    for j, w in zip(done, walks[:2], strict=True):
        np.testing.assert_array_equal(read_trajectory(j.out / "trajectory.csv").t, w.t)
        assert json.loads((j.out / "report.json").read_text())["status"] == "converged"
    assert not (out / "w2" / "report.json").exists()
    f = fake()
    rows = so.smooth_many(walk_dir, out, batch_size=2, progress=False)
    assert f.calls == [["w2", "w3"]]
    assert [r["status"] for r in rows] == ["converged"] * 4


def test_user_errors_fail_only_their_walk(walk_dir, tmp_path, walks, fake):
    _write(dataclasses.replace(walks[0], stance=None), walk_dir / "u")
    _write(dataclasses.replace(walks[0], stance=np.zeros(walks[0].n_samples, bool)), walk_dir / "z")
    f = fake(bad="w1")
    rows = {r["name"]: r for r in so.smooth_many(walk_dir, tmp_path / "out", progress=False)}
    assert rows["u"]["status"] == "error" and "no stance labels" in rows["u"]["reason"]
    assert rows["z"]["status"] == "error" and "no stance phase" in rows["z"]["reason"]
    assert rows["w1"]["status"] == "error" and "simulated smoother error" in rows["w1"]["reason"]
    assert [rows[n]["status"] for n in ("w0", "w2", "w3")] == ["converged"] * 3
    # the batch with the walk the smoother rejects is retried walk by walk
    assert f.calls == [["w0", "w1", "w2", "w3"], ["w0"], ["w1"], ["w2"], ["w3"]]
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert list(summary["status"]) == ["error", "converged", "error", "converged", "converged",
                                       "error"]  # fmt: skip


def test_stance_from_a_detector(walk_dir, tmp_path, walks, fake):
    f = fake()
    so.smooth_many(walk_dir / "w0", tmp_path / "out", stance="shoe", progress=False)
    np.testing.assert_array_equal(f.stances[0][0], detect_stance(walks[0], "shoe").stance)
    with pytest.raises(PdrError, match="unknown stance source"):
        so.smooth_many(walk_dir, tmp_path / "out", stance="magic", progress=False)
    with pytest.raises(PdrError, match="a stance file belongs to one walk"):
        so.smooth_many(walk_dir, tmp_path / "out", stance="stance.csv", progress=False)
    with pytest.raises(PdrError, match="soft stance needs probabilities"):
        so.smooth_many(walk_dir, tmp_path / "out", stance="shoe", soft=True, progress=False)


def test_stance_by_default_labels_else_the_learned_detector(walk_dir, walks, tmp_path, fake):
    _write(dataclasses.replace(walks[0], stance=None), walk_dir / "u")
    f = fake()
    so.smooth_many([walk_dir / "u", walk_dir / "w0"], tmp_path / "out", stance=None,
                   progress=False)  # fmt: skip
    learned, labels = f.stances[0]  # u and w0 have one length: u comes first
    np.testing.assert_array_equal(learned, detect_stance(walks[0], "learned").stance)
    np.testing.assert_array_equal(labels, walks[0].stance)
    report = json.loads((tmp_path / "out" / "u" / "report.json").read_text())
    card = detect_stance(walks[0], "learned").threshold
    assert report["stance"] == f"detector learned (threshold {card:.4g})"
    assert report["walk"] == str(walk_dir / "u")


def test_the_config_sets_the_learned_detectors_threshold(walk_dir, walks, tmp_path, fake):
    f = fake()
    cfg = SmootherConfig(stance=StanceModel(learned_threshold=0.9))
    so.smooth_many([walk_dir / "w0"], tmp_path / "out", stance="learned", config=cfg,
                   progress=False)  # fmt: skip
    (mask,) = f.stances[0]
    expected = detect_stance(walks[0], "learned", threshold=0.9).stance
    assert not np.array_equal(expected, detect_stance(walks[0], "learned").stance)
    np.testing.assert_array_equal(mask, expected)
    report = json.loads((tmp_path / "out" / "w0" / "report.json").read_text())
    assert report["stance"] == "detector learned (threshold 0.9)"
    # a classical detector keeps its own threshold (a probability is not a SHOE statistic)
    shoe = walk_stance(walks[0], "shoe", False, cfg.stance)
    np.testing.assert_array_equal(shoe.weights, detect_stance(walks[0], "shoe").stance)


def test_summary_of_a_real_run(tmp_path, capsys):
    w = _walk(0, duration=2.0, reference=True)
    _write(w, tmp_path / "walks" / "w0")
    _write(_walk(1, duration=2.0), tmp_path / "walks" / "w1")
    out = tmp_path / "out"
    cfg = SmootherConfig(solver=SolverOptions(max_iterations=2))
    rows = so.smooth_many(tmp_path / "walks", out, config=cfg, batch_size=2)
    captured = capsys.readouterr()
    assert "2/2 walks" in captured.err and "left" in captured.err
    assert "w0" in captured.out and "2 max_iterations" in captured.out
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.columns[:7]) == list(so.SUMMARY_COLUMNS)
    assert list(summary["name"]) == ["w0", "w1"]
    assert list(summary["samples"]) == [r["samples"] for r in rows]
    assert summary["samples"][0] == w.n_samples
    assert summary["duration_s"][0] == pytest.approx(w.duration)
    assert list(summary["status"]) == ["max_iterations"] * 2
    assert list(summary["iterations"]) == [2, 2]
    report = json.loads((out / "w0" / "report.json").read_text())
    assert summary["final_cost"][0] == pytest.approx(report["cost_history"][-1])
    assert (summary["batch_wall_s"] > 0).all() and summary["batch_wall_s"].nunique() == 1
    assert list(summary["out_dir"]) == [str(out / "w0"), str(out / "w1")]
    metrics = evaluate(w, read_trajectory(out / "w0" / "trajectory.csv"))
    for key in ("ate_rmse_m", "armse_2d_m", "final_error_m", "loop_closure_m", "heading_rmse_deg"):
        assert summary[key][0] == pytest.approx(metrics[key], rel=1e-9)
    assert summary["bias_g_rmse_rad_s_0"][0] == pytest.approx(metrics["bias_g_rmse_rad_s"][0])
    assert np.isnan(summary["ate_rmse_m"][1]) and np.isfinite(summary["loop_closure_m"][1])
    assert "align_t_m" not in summary and "ate_rmse_m" in captured.out
    np.testing.assert_array_equal(read_trajectory(out / "w0" / "trajectory.csv").t, w.t)


def test_several_devices_without_lightning(walk_dir, tmp_path, monkeypatch):
    for mod in ("lightning", "lightning.fabric", "lightning.fabric.strategies"):
        monkeypatch.setitem(sys.modules, mod, None)
    with pytest.raises(PdrError, match=r"install pdr\[train\]"):
        so.smooth_many(walk_dir, tmp_path / "out", devices=2, progress=False)


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_unconverged_walks_are_finished_and_retried_on_request(walk_dir, tmp_path, fake, capsys):
    out = tmp_path / "out"
    f = fake(status={"w1": Status.MAX_ITERATIONS, "w2": Status.FAILED})
    rows = so.smooth_many(walk_dir, out, batch_size=4)
    assert [r["status"] for r in rows] == ["converged", "max_iterations", "failed", "converged"]
    f = fake()
    capsys.readouterr()
    rows = so.smooth_many(walk_dir, out, batch_size=4)
    assert f.calls == []  # resume ends: walks that did not converge are not redone
    err = capsys.readouterr().err
    assert "4 already done: 2 converged, 1 failed, 1 max_iterations" in err
    assert "--retry-unconverged" in err
    assert [r["status"] for r in rows] == ["converged", "max_iterations", "failed", "converged"]
    rows = so.smooth_many(walk_dir, out, batch_size=4, retry_unconverged=True, progress=False)
    assert f.calls == [["w1", "w2"]]
    assert [r["status"] for r in rows] == ["converged"] * 4
    assert list(pd.read_csv(out / "summary.csv")["status"]) == ["converged"] * 4


def test_no_resume_keeps_old_outputs_until_each_is_replaced(walk_dir, tmp_path, fake, monkeypatch):
    out = tmp_path / "out"
    fake(cost=2.5)
    so.smooth_many(walk_dir, out, batch_size=2, progress=False)
    before = _files(out)
    monkeypatch.setattr(so, "_SUMMARY_EVERY_S", 0.0)
    fake(fail_on_call=2, cost=1.5)
    with pytest.raises(RuntimeError, match="simulated crash"):
        so.smooth_many(walk_dir, out, batch_size=2, progress=False, resume=False)
    after = _files(out)
    assert set(after) == set(before)  # nothing removed
    for name in ("w2", "w3"):  # the crashed batch: its old outputs, whole and complete
        assert {k: v for k, v in after.items() if k.startswith(name)} == {
            k: v for k, v in before.items() if k.startswith(name)
        }
    jobs = so.discover(walk_dir, out)
    assert all(so.is_finished(j) for j in jobs)
    # the summary shows what is on disk: the new rows of the first batch, the old of the rest
    assert list(pd.read_csv(out / "summary.csv")["final_cost"]) == [1.5, 1.5, 2.5, 2.5]


@pytest.mark.parametrize("fail_at", [0, 1, 2, 3])
def test_a_walk_interrupted_while_written_is_redone(walk_dir, tmp_path, fake, monkeypatch, fail_at):
    out = tmp_path / "out"
    fake(cost=2.5)
    so.smooth_many(walk_dir / "w0", out, progress=False)
    real, calls = os.replace, []

    def replace(src, dst):  # trajectory.csv, report.json, row.json, manifest.json
        calls.append(Path(dst).name)
        if len(calls) > fail_at:
            raise OSError(errno.EIO, "simulated crash")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    fake(cost=1.5)
    with pytest.raises(PdrError, match=r"cannot write .*w0.*simulated crash"):
        so.smooth_many(walk_dir / "w0", out, progress=False, resume=False)
    monkeypatch.undo()
    [job] = so.discover(walk_dir / "w0", out)
    # before its first file is replaced, the old unit is complete; after, it is redone
    complete = fail_at == 0
    assert so.is_finished(job) == complete
    f = fake(cost=1.5)
    rows = so.smooth_many(walk_dir / "w0", out, progress=False)
    assert f.calls == ([] if complete else [["w0"]])
    assert rows[0]["final_cost"] == (2.5 if complete else 1.5)
    assert so.is_finished(job)


def test_leftovers_of_a_killed_run_are_removed_and_named(walk_dir, tmp_path, fake):
    out = tmp_path / "out"
    fake()
    so.smooth_many(walk_dir / "w0", out, progress=False)
    leftover = out / "w0" / ".trajectory.csv.pdr-k1ll3d_x.tmp"
    leftover.write_text("t,px\n0.0,")
    with pytest.warns(UserWarning, match=r"removed 1 temporary file.*trajectory.csv.pdr-k1ll3d_x"):
        so.smooth_many(walk_dir / "w0", out, progress=False)
    assert not leftover.exists()


def test_an_unwritable_out_is_refused_before_any_work(walk_dir, tmp_path, fake):
    f = fake()
    (tmp_path / "file").write_text("")
    for out in (tmp_path / "file", tmp_path / "file" / "out"):
        with pytest.raises(PdrError, match="is a file, not a folder"):
            so.smooth_many(walk_dir, out, progress=False)
    assert f.calls == []


def test_a_full_disk_stops_the_run_with_a_clear_error(walk_dir, tmp_path, fake, monkeypatch):
    out = tmp_path / "out"
    fake()
    so.smooth_many(walk_dir / "w0", out, progress=False)
    before = _files(out)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    monkeypatch.setattr(pyarrow.csv, "write_csv", full)  # trajectory.csv's writer
    with pytest.raises(PdrError, match=r"cannot write .*w0/trajectory.csv: No space left"):
        so.smooth_many(walk_dir / "w0", out, progress=False, resume=False)
    assert _files(out) == before


def test_outputs_are_checked_against_the_walks_files(walk_dir, tmp_path):
    so.check_outputs(walk_dir, walk_dir)  # results beside the walks overwrite none of their files
    with pytest.raises(PdrError, match=r"w0/array.json is an input of this command"):
        so.refuse_overwriting([walk_dir / "w0" / "array.json"], so.walk_files(walk_dir / "w0"))
