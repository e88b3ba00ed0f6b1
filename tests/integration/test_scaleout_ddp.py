"""Smoothing walks sharded over 2 CPU processes (Lightning Fabric, DDP, gloo)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import pandas as pd
import pytest

from pdr.data.io import write_walk
from pdr.sim import simulate_preset

pytest.importorskip("lightning")

# Fabric's "ddp" launcher starts rank 1 by re-running the command, so the run gets a script of
# its own; it logs, per process, the walks of every smoother call.
SCRIPT = textwrap.dedent(
    """
    import os, sys
    from pathlib import Path

    from pdr.scaleout import run_sharded
    from pdr.smooth import api
    from pdr.smooth.config import SmootherConfig, SolverOptions

    walks, out, log = sys.argv[1:4]
    smooth = api.smooth

    def logged(walks_, *args, **kwargs):
        with open(Path(log) / f"calls-{os.getpid()}.txt", "a") as f:
            f.writelines(w.name + "\\n" for w in walks_)
        return smooth(walks_, *args, **kwargs)

    api.smooth = logged
    cfg = SmootherConfig(solver=SolverOptions(max_iterations=1))
    rows = run_sharded(walks, out, devices=2, accelerator="cpu", strategy="ddp", config=cfg,
                       batch_size=2)
    assert len(rows) == 4, rows
    """
)


def test_two_processes_share_the_walks(tmp_path):
    names = [f"w{i}" for i in range(4)]
    for i, name in enumerate(names):
        w = simulate_preset("straight", duration=3, array="single", seed=i)
        w = dataclasses.replace(w, ref_p=None, ref_q=None, extra={}, meta={"name": name})
        write_walk(w.select(slice(0, 500 + 20 * i)), tmp_path / "walks" / name)
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    log = tmp_path / "log"
    log.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "walks"), str(tmp_path / "out"), str(log)],
        capture_output=True, text=True, timeout=170, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    calls = {f.name: f.read_text().split() for f in log.iterdir()}
    assert len(calls) == 2  # two processes smoothed
    done = [n for c in calls.values() for n in c]
    assert sorted(done) == names  # every walk once
    assert all(len(c) == 2 for c in calls.values())
    assert "rank 0/2" in proc.stderr and "rank 1/2" in proc.stderr
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert list(summary["name"]) == names
    assert list(summary["status"]) == ["max_iterations"] * 4
    assert list(summary["iterations"]) == [1] * 4
    for name in names:
        assert (tmp_path / "out" / name / "trajectory.csv").is_file()
        assert (tmp_path / "out" / name / "report.json").is_file()
