"""Fault-injection benchmark: what ``pdr smooth`` does with a walk that has one known fault.

Run it as ``pdr bench --only faults`` (``--quick``: 6 s walks, one seed; ``--json FILE``). Each
simulated walk (:func:`pdr.sim.simulate_preset`, ``"random"``, 30 s, seeds 0, 1, 2, for the
4-IMU ``mimu22bt`` array and for one IMU, ``single``) is written clean and with each fault of
:data:`FAULTS` (:func:`pdr.data.write_walk`), smoothed by the CLI in-process
(``pdr smooth WALK --stance labels --out OUT``: the default config, true stance), and scored:

* ``ate_m``: :func:`pdr.metrics.evaluate`'s ``ate_rmse_m`` against the simulated reference
  (rows kept by the fault), None where no trajectory was written;
* ``exit``: the command's exit status (an exception escaping it counts as 1, as a traceback
  would), ``status``: report.json's stopping status;
* ``named``: whether a ``pdr: warning:`` or ``pdr: error:`` line names the fault (matches every
  pattern of its :attr:`Fault.patterns`: the sensor, column or kind of fault); for the clean
  walk, whether any such line was printed (a false alarm).

The table has one row per fault and array: the medians over the seeds of the clean and the
faulted walk's ATE, their ratio, the exit statuses and how many seeds named the fault. JSON
(``--json``): ``{"faults": {"plan": {...}, "rows": [row]}}`` beside the other sections' keys,
each row ``{"fault", "array", "description", "seeds", "ate_clean_m": [per seed],
"ate_fault_m": [...], "median_clean_m", "median_fault_m", "ratio", "exit": [...],
"status": [...], "named": [...], "messages": [[str] per seed]}``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re
import statistics
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pdr.data import Walk, WalkFormatWarning, read_trajectory, write_walk
from pdr.metrics import evaluate
from pdr.sim import simulate_preset
from pdr.sim.sensors import STANDARD_G

CLEAN = "clean"
_CLIP_ACC = 2.0 * STANDARD_G  # m/s², ±2 g
_CLIP_GYR = float(np.deg2rad(2000.0))  # rad/s, ±2000 °/s
_RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _copy(walk: Walk, **arrays) -> Walk:
    return dataclasses.replace(walk, meta=dict(walk.meta), **arrays)


def _drop(walk: Walk, rng: np.random.Generator) -> Walk:
    keep = rng.random(walk.n_samples) >= 0.05
    keep[[0, -1]] = True
    return walk.select(keep)


def _jitter(walk: Walk, rng: np.random.Generator) -> Walk:
    return _copy(walk, t=walk.t + rng.uniform(-1e-3, 1e-3, walk.n_samples))


def _gap(walk: Walk, rng: np.random.Generator) -> Walk:
    start = walk.t[0] + walk.duration / 2
    return walk.select(~((walk.t >= start) & (walk.t < start + 1.0)))


def _reading(value: float) -> Callable[[Walk, np.random.Generator], Walk]:
    def apply(walk: Walk, rng: np.random.Generator) -> Walk:
        acc = walk.acc.copy()
        acc[walk.n_samples // 2, 0, 0] = value
        return _copy(walk, acc=acc)

    return apply


def _clip(walk: Walk, rng: np.random.Generator) -> Walk:
    gyr, acc = walk.gyr.copy(), walk.acc.copy()
    gyr[:, 0] = np.clip(gyr[:, 0], -_CLIP_GYR, _CLIP_GYR)
    acc[:, 0] = np.clip(acc[:, 0], -_CLIP_ACC, _CLIP_ACC)
    return _copy(walk, gyr=gyr, acc=acc)


def _dead(walk: Walk, rng: np.random.Generator) -> Walk:
    gyr, acc = walk.gyr.copy(), walk.acc.copy()
    i = _dead_sensor(walk.n_sensors)
    gyr[:, i] = acc[:, i] = 0.0
    return _copy(walk, gyr=gyr, acc=acc)


def _dead_sensor(n_sensors: int) -> int:
    return 1 if n_sensors > 1 else 0


def _wrong_r_sb(walk: Walk, rng: np.random.Generator) -> Walk:
    r_sb = walk.array.r_sb.copy()
    r_sb[2] = _RZ90 @ r_sb[2]
    return _copy(walk, array=dataclasses.replace(walk.array, r_sb=r_sb))


def _gyro_scale(walk: Walk, rng: np.random.Generator) -> Walk:
    gyr = walk.gyr.copy()
    gyr[:, 0] *= 1.02
    return _copy(walk, gyr=gyr)


@dataclasses.dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes:
        description: what is done to the walk (for the table).
        apply: ``(walk, rng) -> faulted walk`` (a copy; the reference rows follow the samples).
        patterns: regular expressions that one warning/error line must all match to name the
            fault; ``{dead}`` stands for the dead sensor's index.
        arrays_only: only for arrays (K > 1).
    """

    description: str
    apply: Callable[[Walk, np.random.Generator], Walk]
    patterns: tuple[str, ...]
    arrays_only: bool = False


FAULTS: dict[str, Fault] = {
    "dropped": Fault("5 % of the rows dropped at random", _drop,
                     (r"irregular sampling|gap|missing",)),
    "jitter": Fault("time stamps ± 1 ms (uniform), readings at the true instants", _jitter,
                    (r"irregular sampling|jitter",)),
    "gap": Fault("1 s of rows removed mid-walk", _gap, (r"gap.*where the foot may move",)),
    "outlier": Fault("one reading acc0_x = 1e30 (mid-walk)", _reading(1e30), (r"acc0_x",)),
    "spike": Fault("one reading acc0_x = 150 m/s² (mid-walk; within ±16 g)", _reading(150.0),
                   (r"acc0_x",)),
    "clipped": Fault("sensor 0 clipped at ±2 g and ±2000 °/s", _clip,
                     (r"clip", r"(acc|gyr)0_|sensor 0\b")),
    "dead": Fault("sensor 1 (single: the IMU) reads 0 throughout", _dead,
                  (r"dead|constant|zero", r"(acc|gyr){dead}_|sensor {dead}\b")),
    "wrong_r_sb": Fault("sensor 2's R_SB in array.json turned 90° about z", _wrong_r_sb,
                        (r"(acc|gyr)2_|sensor 2\b",), arrays_only=True),
    "gyro_scale": Fault("sensor 0's gyro scaled by 1.02", _gyro_scale,
                        (r"gyr0_|sensor 0\b",)),
}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class FaultPlan:
    """The sizes of one run.

    Attributes:
        duration_s: s, length of each simulated walk. preset: its path preset.
        seeds: simulator seeds (the fault's random draws use the same seed).
        arrays: array presets (``configs/arrays``). faults: keys of :data:`FAULTS`.
    """

    duration_s: float = 30.0
    seeds: tuple[int, ...] = (0, 1, 2)
    arrays: tuple[str, ...] = ("mimu22bt", "single")
    faults: tuple[str, ...] = tuple(FAULTS)
    preset: str = "random"


FULL_FAULTS = FaultPlan()
QUICK_FAULTS = FaultPlan(duration_s=6.0, seeds=(0,))


def smooth_case(walk: Walk, workdir: Path) -> dict:
    """Write ``walk``, run ``pdr smooth`` on it in-process, score the result.

    Returns:
        ``{"exit": int, "status": str | None, "ate_m": float | None, "messages": [str]}``:
        the exit status, report.json's status, the ATE against the walk's reference, and the
        ``pdr: warning:``/``pdr: error:`` lines (or the escaping exception) of the run.
    """
    from pdr.cli.main import main

    walk_dir, out = workdir / "walk", workdir / "out"
    write_walk(walk, walk_dir)
    err = io.StringIO()
    argv = ["smooth", str(walk_dir), "--stance", "labels", "--out", str(out)]
    with (
        warnings.catch_warnings(),
        contextlib.redirect_stderr(err),
        contextlib.redirect_stdout(io.StringIO()),
    ):
        warnings.simplefilter("always", WalkFormatWarning)  # each run prints its own
        try:
            code = main(argv)
        except Exception as e:  # noqa: BLE001 (the CLI would exit 1 with a traceback)
            code = 1
            print(f"pdr: error: traceback: {type(e).__name__}: {e}", file=err)
    lines = err.getvalue().splitlines()
    messages = [m for m in lines if m.startswith(("pdr: warning:", "pdr: error:"))]
    traj, report = out / "trajectory.csv", out / "report.json"
    ate = evaluate(walk, read_trajectory(traj))["ate_rmse_m"] if traj.is_file() else None
    status = json.loads(report.read_text()).get("status") if report.is_file() else None
    return {"exit": code, "status": status, "ate_m": ate, "messages": messages}


def names_fault(messages: list[str], patterns: tuple[str, ...]) -> bool:
    """Whether one of ``messages`` matches every pattern."""
    return any(all(re.search(p, m) for p in patterns) for m in messages)


def _median(values: list[float | None]) -> float | None:
    ok = [v for v in values if v is not None]
    return statistics.median(ok) if ok else None


def run_faults(plan: FaultPlan, log: Callable[[str], None] = print) -> dict:
    """Every fault of ``plan`` on every array and seed; returns ``{"plan", "rows"}`` (JSON-ready).

    Logs one line per case and the table at the end (:func:`format_table`).
    """
    rows = []
    for array in plan.arrays:
        clean, cases, k = [], {name: [] for name in plan.faults}, 1
        for seed in plan.seeds:
            walk = simulate_preset(plan.preset, duration=plan.duration_s, seed=seed, array=array)
            k = walk.n_sensors
            for name in (CLEAN, *plan.faults):
                if name != CLEAN and FAULTS[name].arrays_only and k == 1:
                    continue
                rng = np.random.default_rng(seed)
                case = walk if name == CLEAN else FAULTS[name].apply(walk, rng)
                with tempfile.TemporaryDirectory(prefix="pdr-faults-") as tmp:
                    result = smooth_case(case, Path(tmp))
                (clean if name == CLEAN else cases[name]).append(result)
                ate = "—" if result["ate_m"] is None else f"{result['ate_m']:.4g} m"
                n_msg = len(result["messages"])
                log(f"faults: {array} seed {seed} {name}: exit {result['exit']}, "
                    f"{result['status']}, ATE {ate}, {n_msg} message(s)")  # fmt: skip
        ate_clean = [c["ate_m"] for c in clean]
        rows.append(_row(CLEAN, "no fault", array, plan.seeds, ate_clean, clean, None))
        for name, results in cases.items():
            if results:
                f = FAULTS[name]
                patterns = tuple(p.format(dead=_dead_sensor(k)) for p in f.patterns)
                rows.append(_row(name, f.description, array, plan.seeds, ate_clean, results,
                                 patterns))  # fmt: skip
    out = {"plan": dataclasses.asdict(plan), "rows": rows}
    log(format_table(rows))
    return out


def _row(name, description, array, seeds, ate_clean, results, patterns) -> dict:
    fault = [r["ate_m"] for r in results]
    med_clean, med_fault = _median(ate_clean), _median(fault)
    named = [bool(r["messages"]) if patterns is None else names_fault(r["messages"], patterns)
             for r in results]  # fmt: skip
    return {
        "fault": name, "array": array, "description": description, "seeds": list(seeds),
        "ate_clean_m": ate_clean, "ate_fault_m": fault, "median_clean_m": med_clean,
        "median_fault_m": med_fault,
        "ratio": None if med_clean is None or med_fault is None else med_fault / med_clean,
        "exit": [r["exit"] for r in results], "status": [r["status"] for r in results],
        "named": named, "messages": [r["messages"] for r in results],
    }  # fmt: skip


def format_table(rows: list[dict]) -> str:
    """The fault table as Markdown (medians over the seeds; ``named``: seeds that named it)."""

    def num(v: float | None) -> str:
        return "—" if v is None else f"{v:.3g}"

    lines = ["| fault | array | ATE clean (m) | ATE faulted (m) | ratio | exit | named |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        exits = ", ".join(map(str, r["exit"]))
        same = r["fault"] == CLEAN
        named = f"{sum(r['named'])}/{len(r['named'])}" + (" (any message)" if same else "")
        lines.append(
            f"| {r['fault']} | {r['array']} | {num(r['median_clean_m'])} | "
            f"{'—' if same else num(r['median_fault_m'])} | {'—' if same else num(r['ratio'])} "
            f"| {exits} | {named} |"
        )
    return "\n".join(lines)
