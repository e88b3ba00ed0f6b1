"""The core install (no extras) runs convert, info, detect, evaluate, stream; the rest say why.

The default-suite test runs the commands in a child interpreter where the extras' packages
(torch, pyarrow, matplotlib, …) cannot be imported: a meta-path finder refuses them, as if they
were not installed. The walk is simulated here, in the parent (the simulator needs torch). The
slow test does it for real: a fresh virtual environment, ``pip install`` (not editable) of a copy
of the source tree without extras (the core dependencies from the package registry), the copy
then removed, the same commands
(``python -m pytest -m slow tests/integration/test_torch_free.py``; under a minute with pip's
cache).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pdr.cli.main import _subcommand_names, main
from pdr.data import (
    Trajectory,
    read_stance,
    read_trajectory,
    read_walk,
    write_trajectory,
    write_walk,
)
from pdr.detect import detect_stance
from pdr.geometry import quat_mul
from pdr.metrics import evaluate
from pdr.sim import simulate_preset

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "imu_export.csv"
# The extras' top-level packages (pyproject.toml), all refused in the child.
EXTRAS = ("torch", "threadpoolctl", "pyarrow", "matplotlib", "lightning", "onnx", "jsonargparse")
SMOOTH_HINT = "torch, in the 'smooth' extra: pip install 'pdr[smooth]'"

# Refuses EXTRAS, then runs each argv of the JSON list argv[1] through pdr's main in turn and
# prints {"runs": [{rc, out, err}], "imports": {module: error}, "loaded": [...]}.
CHILD = """
import contextlib, importlib, io, json, sys, traceback

BLOCKED = {blocked!r}


class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (refused)", name=name)
        return None


sys.meta_path.insert(0, Refuse())
from pdr.cli.main import main

runs = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
        except BaseException:
            rc = "traceback"
            traceback.print_exc()
    runs.append({{"argv": argv, "rc": rc, "out": out.getvalue(), "err": err.getvalue()}})
imports = {{}}
for module in ("pdr.geometry", "pdr.smooth"):
    try:
        importlib.import_module(module)
        imports[module] = None
    except ImportError as e:
        imports[module] = f"{{type(e).__name__}}: {{e}}"
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
print(json.dumps({{"runs": runs, "imports": imports, "loaded": loaded}}))
"""


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """A 6 s simulated walk, an estimate of it (its reference, moved), the commands' outputs."""
    root = tmp_path_factory.mktemp("torch_free")
    walk = simulate_preset("straight", duration=6.0, seed=0)
    write_walk(walk, root / "walk")
    walk = read_walk(root / "walk")
    yaw, move = 0.3, np.array([1.0, -2.0, 0.5])  # the estimate's frame: turned and shifted
    r = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1]])
    q_turn = torch.tensor([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], dtype=torch.float64)
    q = quat_mul(q_turn.expand(walk.n_samples, 4), torch.as_tensor(walk.ref_q)).numpy()
    p = walk.ref_p @ r.T + move
    est = Trajectory(t=walk.t, p_l=p, q_lb=q, v_l=np.gradient(p, walk.t, axis=0))
    (root / "est").mkdir()
    write_trajectory(root / "est" / "trajectory.csv", est)
    assert main(["convert", "csv", str(EXAMPLE), str(root / "converted_here")]) == 0
    return root, walk, est


def run_without_extras(argvs: list[list[str]], cwd: Path) -> dict:
    """Run ``argvs`` in a child interpreter that cannot import the extras' packages."""
    script = CHILD.format(blocked=EXTRAS)
    proc = subprocess.run([sys.executable, "-c", script, json.dumps(argvs)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_core_commands_run_without_the_extras_and_the_others_name_theirs(case):
    root, walk, est = case
    w = str(root / "walk")
    helps = [["--help"]] + [[c, "--help"] for c in _subcommand_names()]
    work = [
        ["detect", w, "--detector", "learned", "--out", "learned.csv"],
        ["detect", w, "--detector", "shoe", "--out", "shoe.csv"],
        ["info", "--json", w],
        ["convert", "csv", str(EXAMPLE), "converted"],
        ["evaluate", w, "est"],
        ["convert", "csv", str(EXAMPLE), "parquet", "--format", "parquet"],
        ["smooth", w, "--out", "smoothed"],
        ["simulate", "--preset", "straight", "--out", "simulated"],
        ["run", w, "--out", "ran"],
    ]
    got = run_without_extras(helps + work, cwd=root)
    assert got["loaded"] == []  # no module of an extra was imported
    runs = {" ".join(r["argv"]): r for r in got["runs"]}
    for argv in helps:
        r = runs[" ".join(argv)]
        assert r["rc"] == 0 and r["out"].startswith("usage: pdr"), r
    ok = {k: r for k, r in runs.items() if r["rc"] == 0}
    assert len(ok) == len(helps) + 5, [(r["argv"], r["rc"], r["err"]) for r in runs.values()]

    for name in ("learned", "shoe"):  # the same stance as with everything installed
        stance, _ = read_stance(root / f"{name}.csv", walk)
        np.testing.assert_array_equal(stance, detect_stance(walk, name).stance)
    info = json.loads(runs[f"info --json {w}"]["out"])
    assert info["samples"] == walk.n_samples and info["problems"] == []
    assert info["detected_stance"]["fraction"] == detect_stance(walk, "learned").fraction
    # the CSV writer without pyarrow writes the text pyarrow's writes
    for f in ("imu.csv", "array.json", "meta.json"):
        assert (root / "converted" / f).read_bytes() == (root / "converted_here" / f).read_bytes()
    metrics = json.loads((root / "est" / "metrics.json").read_text())
    want = evaluate(walk, est)
    assert metrics["ate_rmse_m"] < 1e-9 and metrics["heading_rmse_deg"] < 1e-6
    for key in ("ate_rmse_m", "align_yaw_deg", "heading_rmse_deg", "distance_m"):
        assert metrics[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12)

    def refused(argv: str, hint: str) -> None:
        r = runs[argv]
        r["err"] = "\n" + r["err"]  # the error line ends it, after the command's warnings
        assert r["rc"] == 2 and "Traceback" not in r["err"], r
        assert r["err"].endswith(f"\npdr: error: pdr {argv.split()[0]} needs {hint}\n")

    refused(f"smooth {w} --out smoothed", SMOOTH_HINT)
    refused("simulate --preset straight --out simulated", SMOOTH_HINT)
    refused(f"run {w} --out ran", SMOOTH_HINT)
    refused(
        f"convert csv {EXAMPLE} parquet --format parquet",
        "pyarrow, in the 'parquet' extra: pip install 'pdr[parquet]'",
    )
    for out in ("parquet", "smoothed", "simulated", "ran"):
        assert not (root / out).exists()  # refused before writing anything
    assert got["imports"]["pdr.geometry"] == (
        f"MissingExtraError: pdr.geometry needs {SMOOTH_HINT}"
    )
    assert got["imports"]["pdr.smooth"] == (
        f"MissingExtraError: pdr.smooth (the smoother) needs {SMOOTH_HINT}"
    )


@pytest.mark.skipif("stream" not in _subcommand_names(), reason="no pdr stream command yet")
def test_stream_with_the_ekf_runs_without_the_extras(case):
    root, walk, _ = case
    w = str(root / "walk")
    argvs = [["stream", w, "--method", "ekf", "--out", "streamed"], ["evaluate", w, "streamed"]]
    got = run_without_extras(argvs, cwd=root)
    assert got["loaded"] == []
    for r in got["runs"]:
        assert r["rc"] == 0, r
    assert read_trajectory(root / "streamed" / "trajectory.csv").t.shape == walk.t.shape
    metrics = json.loads((root / "streamed" / "metrics.json").read_text())
    assert metrics["ate_rmse_m"] < 0.5  # the EKF on a 6 s walk: centimetres


def _pip(venv: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / "python"), "-m", "pip", *args],
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


@pytest.mark.slow
def test_a_fresh_venv_without_extras_runs_the_core_commands(case, tmp_path):
    root, walk, _ = case
    src = tmp_path / "src"  # a copy: building in the working tree would write into it
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "runs", "out", "build", "dist", "*.egg-info", "__pycache__",
        ".pytest_cache", ".ruff_cache"))  # fmt: skip
    venv = tmp_path / "venv"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    probe = _pip(venv, "index", "versions", "onnxruntime", timeout=120)
    if probe.returncode != 0:
        pytest.skip(f"the package registry is unreachable: {probe.stderr.strip()[-300:]}")
    install = _pip(venv, "install", str(src))  # not editable: the models come with the wheel
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    shutil.rmtree(src)  # the models and configs must come with the installed package
    freeze = _pip(venv, "list", "--format", "json").stdout
    installed = {p["name"].lower() for p in json.loads(freeze)}
    assert {"numpy", "pandas", "scipy", "pyyaml", "onnxruntime"} <= installed
    assert not installed & set(EXTRAS)
    pdr = str(venv / "bin" / "pdr")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PDR_HOME")}

    def run(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([pdr, *argv], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)  # fmt: skip

    w = str(root / "walk")
    assert run("--help").returncode == 0
    for argv in (
        ("detect", w, "--detector", "learned", "--out", "learned.csv"),
        ("detect", w, "--detector", "shoe", "--out", "shoe.csv"),
        ("info", w),
        ("convert", "csv", str(EXAMPLE), "converted"),
    ):
        r = run(*argv)
        assert r.returncode == 0, (argv, r.stdout, r.stderr)
    stance, _ = read_stance(tmp_path / "learned.csv", walk)
    np.testing.assert_array_equal(stance, detect_stance(walk, "learned").stance)
    converted = (tmp_path / "converted" / "imu.csv").read_bytes()
    assert converted == (root / "converted_here" / "imu.csv").read_bytes()
    if "stream" in _subcommand_names():
        r = run("stream", w, "--method", "ekf", "--out", "streamed")
        assert r.returncode == 0 and (tmp_path / "streamed" / "trajectory.csv").is_file(), r
    r = run("smooth", w, "--out", "smoothed")
    assert r.returncode == 2 and r.stderr == f"pdr: error: pdr smooth needs {SMOOTH_HINT}\n"
    print(f"fresh venv: install and commands in {time.perf_counter() - start:.0f} s")
