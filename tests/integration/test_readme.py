"""The README's examples run as written: its Python API example, its "Bring your own recording"
commands on the shipped vendor-style CSV, and its links and size."""

import importlib.util
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pdr.data import read_trajectory
from pdr.metrics import align_rigid

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
# Horizontal position RMSE of the README's `pdr run` on examples/imu_export.csv (33 s, one IMU,
# the shipped learned detector, the default config) against examples/imu_export_reference.csv
# after an SE(2) alignment: 7.5 mm measured on 2026-12-17; the bound is twice that.
MAX_RUN_ERROR_M = 0.015
README_MAX_BYTES = 11_000


def section(title: str) -> str:
    """The README's text under the ``## title`` heading, up to the next ``## `` heading."""
    text = README.read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert m, f"README.md has no section '## {title}'"
    return m[1]


def fenced(title: str, lang: str) -> str:
    """The first ```lang block of the README's section ``title``."""
    m = re.search(rf"^```{lang}\n(.*?)^```", section(title), re.M | re.S)
    assert m, f"README.md, '## {title}': no ```{lang} block"
    return m[1]


def test_the_api_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = fenced("Python API", "python")
    exec(compile(code, "README.md (Python API)", "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert "CONVERGED" in out
    rmse_mm = float(re.search(r"position RMSE ([0-9.]+) mm", out)[1])
    assert rmse_mm < 10.0  # 3.4 mm measured: a 4 s simulated walk, SHOE stance


def run_block(lines: list[str], cwd: Path) -> None:
    """Run each ``pdr …`` line with this interpreter's pdr, as a user would in ``cwd``."""
    for line in lines:
        args = shlex.split(line, comments=True)
        assert args[0] == "pdr", f"README command {line!r} is not a pdr command"
        proc = subprocess.run(
            [sys.executable, "-m", "pdr", *args[1:]], cwd=cwd, capture_output=True, text=True
        )
        assert proc.returncode == 0, f"{line}\n{proc.stdout}\n{proc.stderr}"


def test_bring_your_own_recording_runs_on_the_example_export(tmp_path):
    if not (ROOT / "examples" / "imu_export.csv").exists():
        pytest.fail("examples/imu_export.csv is missing (the README's own-recording example)")
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    block = fenced("Bring your own recording", "bash")
    lines = [ln for ln in block.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    run_block(lines, tmp_path)
    out = tmp_path / shlex.split(lines[-1])[shlex.split(lines[-1]).index("--out") + 1]
    if importlib.util.find_spec("matplotlib") is not None:
        assert (out / "trajectory.png").is_file()
    traj = read_trajectory(out / "trajectory.csv")
    ref = pd.read_csv(tmp_path / "examples" / "imu_export_reference.csv")
    # The reference's true positions at the trajectory's times (the export may start or end
    # at other rows; NaN outside the reference's span).
    ref_p = np.column_stack(
        [np.interp(traj.t, ref["t"], ref[c], left=np.nan, right=np.nan) for c in "xyz"]
    )
    al = align_rigid(traj.p_l, ref_p, "se2")
    err = al.apply(traj.p_l)[:, :2] - ref_p[:, :2]
    err = err[np.isfinite(err).all(1)]
    assert len(err) > 0.9 * len(traj.t)
    rmse = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    assert rmse < MAX_RUN_ERROR_M, f"horizontal RMSE {rmse:.4f} m"


def test_readme_is_a_short_guide_whose_links_resolve():
    text = README.read_text(encoding="utf-8")
    assert len(text.encode("utf-8")) <= README_MAX_BYTES
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert links
    for link in links:
        if re.match(r"[a-z]+:", link):
            continue
        path, _, anchor = link.partition("#")
        target = ROOT / path
        assert target.exists(), f"README.md links to {link}: no such file"
        if anchor:
            headings = re.findall(r"^#+ (.+)$", target.read_text(encoding="utf-8"), re.M)
            slugs = {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}
            assert anchor in slugs, f"README.md links to {link}: no such heading"


def test_ci_runs_the_readmes_install_and_test_commands():
    ci = (ROOT / ".ci" / "run").read_text().split("README")[-1].splitlines()[1:]
    commands = [ln for ln in ci if ln.strip() and not ln.startswith("#")]
    block = fenced("Install and test", "bash").splitlines()
    assert commands == block
