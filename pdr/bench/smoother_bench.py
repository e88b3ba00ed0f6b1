"""Benchmark of the whole smoother: convergence time, baselines, scaling, batching, memory.

Run it as ``pdr bench`` (see :mod:`pdr.cli.cmd_bench`) or ``python -m pdr.bench.smoother_bench``.
Every timing is a median of repeats (one repeat where a case is long) with process CPU time
beside wall time, and every comparison is a ratio measured in the same run: the machine is
shared, a lone absolute time means little. Every case runs in a fresh process (``spawn``) that
reports its peak resident memory above what it held after building its input (``VmHWM`` minus
``VmRSS`` of ``/proc/self/status``, Linux; torch's allocations are invisible to tracemalloc).

Sections (``--only`` picks some; the default runs all but ``solve``, ``long``, ``profile`` and
``faults``, about 10 minutes on a 2-core machine; ``solve`` alone takes about 6 more):

* ``solve``: the block-tridiagonal solve against SuperLU and LAPACK's banded Cholesky on random
  systems (:mod:`pdr.bench.blocktri_bench`).
* ``cli``: ``pdr smooth`` on the acceptance walk as a user runs it (a fresh process: start-up,
  reading, initial guess, LM, marginals, writing), next to ``python -c "import torch"``,
  ``pdr smooth --help`` and ``pdr smooth --method ekf`` on the same walk (:func:`case_cli`).
* ``smoother``: :func:`pdr.smooth.api.smooth_batch` to convergence on the acceptance walk,
  ``simulate_preset("rectangle", laps=10, seed=1)`` (~103 s at 200 Hz, MIMU22BT, K = 4,
  n = 42, N ≈ 20,600), true stance labels, ``configs/smoother/default.yaml``; wall time to
  convergence (LM + uncertainty, the initial guess excluded and timed apart, next to the EKF
  start of ``initial: ekf``) and the time per LM
  iteration split into ``residuals_jacobians``, ``assembly``, ``linear_solve`` and the rest
  (trial costs, retraction), plus ``uncertainty`` once.
* ``baselines``:

  - ``sparse_gn``: Gauss-Newton iterations on a cut of the acceptance walk (the first
    ``cut_s`` seconds): at each, the same block-tridiagonal normal equations are solved by
    :func:`pdr.smooth.blocktri.blocktri_cholesky` and, as a generic library does, as a
    ``scipy.sparse`` CSC matrix with SuperLU (``splu``, ``permc_spec="NATURAL"``, the fastest
    ordering for a block-banded matrix; SuperLU runs out of its 32-bit work space from about
    N = 10,000 at n = 42, hence the cut). Ratio of the median solve times and max |δ - δ_lu|.
  - ``least_squares``: ``scipy.optimize.least_squares`` (``method="trf"``, finite-difference
    Jacobian with ``jac_sparsity`` from the block-tridiagonal pattern, ``x_scale="jac"``) on
    the first ``ls_cut_s`` seconds, against our LM from the same start: x is the tangent δ of
    every node around the start, residual(x) = the problem's whitened residuals at start ⊕ δ.
    Both final costs and the ratio of the times.
* ``array``: :func:`pdr.smooth.api.smooth` to convergence on a 40 s ``"random"`` walk of the
  32-IMU ``mimu4444`` array (K = 32, n = 210) and, as its in-run baseline, the same path with
  the 4-IMU array: wall, peak memory, iterations, ATE (:func:`case_converged`).
* ``long`` (only with ``--only long``): the same on a 30-minute 4-IMU walk (≈ 360,000 samples).
* ``scaling``: ``simulate_preset("random", duration=d, seed=2)`` walks, d = 10 s, 30 s, 2 min,
  10 min, a fixed number of LM iterations each (``max_iterations``): time per sample per
  iteration and the log-log slope of time per iteration against N (least squares fit).
* ``batch``: B = 1, 8, 32 walks of 10 s (``"random"``, seeds 0..B-1) through
  :func:`pdr.smooth.api.smooth` in one call against the same walks one call each: speed-up.
* ``profile``: ``torch.profiler`` table of one linearization and one damped solve on the
  acceptance walk (what bounds an iteration); printed, not in the JSON.
* ``faults``: ``pdr smooth`` on simulated walks with injected faults (dropped samples, jitter,
  a gap, an outlier, clipping, a dead sensor, a wrong ``R_SB``, a gyro scale error): ATE
  against the clean walk's, exit status, whether a warning named the fault
  (:mod:`pdr.bench.faults`, ``docs/faults.md``); its table under the JSON's ``"faults"`` key.
* ``online``: the fixed-lag smoother (:mod:`pdr.bench.online_bench`): real-time factor, update
  time and latency on the acceptance walk, and (not with ``--quick``) accuracy against lag on
  it and the shared real walks; under the JSON's ``"online"`` key (``docs/online.md``).

JSON written by ``--json FILE`` (schema ``"pdr-bench/2"``: ``pdr-bench/1`` of
:mod:`pdr.bench.blocktri_bench` plus the groups and keys below)::

    {"schema": "pdr-bench/2",
     "env": {... as pdr-bench/1 ..., "sections": [str], "cpu_count": int},
     "results": [                          # pdr-bench/1 records (section "solve") and
       {"group": "cli" | "smoother" | "sparse_gn" | "least_squares" | "array32" | "array4" |
                 "long" | "scaling" | "batch",
        "solver": str,                     # "lm", "blocktri", "superlu", "scipy_trf",
                                           # "batched", "one_by_one"; cli: "import_torch",
                                           # "help", "smooth", "ekf"
        "n": int, "n_nodes": int, "batch": int, "dtype": "float64", "repeats": int,
        "median_s": float, "min_s": float, "times_s": [float], "cpu_median_s": float,
        "cpu_times_s": [float],            # smoother/least_squares/batch: wall and CPU of the
                                           # whole run; sparse_gn: of one solve; scaling: of
                                           # one LM iteration
        "per_node_us": float,              # CPU cost / (batch · n_nodes) · 1e6 (per iteration
                                           # where the record is per iteration)
        "peak_rss_mb": float | null,       # peak resident MiB of the case's process above its
                                           # size after building the input
        "detail": {...},                   # per group, see the functions' docstrings
        "error": str | null, ...}],
     "summary": [                          # the targets of the issue (met: null with --quick
       {"name": str, "value": float | null, "target": str, "met": bool | null}],  # or absent)
     "faults": {"plan": {...}, "rows": [...]},  # the faults section: see pdr.bench.faults
     "online": {"speed": {...}, "accuracy": [...]}}  # see pdr.bench.online_bench
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import platform
import queue as queue_module
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict

import numpy as np
import scipy
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg
import torch

from pdr.bench import DEFAULT_SECTIONS, add_arguments, peak_rss_since, reset_peak_rss
from pdr.bench.blocktri_bench import (
    Record,
    format_record,
    run_all,
    solve_device,
    to_csc,
)
from pdr.data.atomic import write_text_atomic
from pdr.detect.registry import stance_mask
from pdr.errors import PdrError
from pdr.smooth.state import tangent_dim

ACCEPTANCE = {"preset": "rectangle", "laps": 10, "seed": 1}


@dataclasses.dataclass(frozen=True)
class Plan:
    """The sizes of one run (``full`` or ``quick``)."""

    acceptance_laps: int | None  # None: the acceptance walk cut to ``acceptance_s``
    acceptance_s: float | None
    smoother_repeats: int
    gn_cut_s: float
    gn_iterations: int
    gn_repeats: int
    ls_cut_s: float
    scaling_s: tuple[float, ...]
    scaling_iterations: int
    batch_sizes: tuple[int, ...]
    batch_s: float
    cli_repeats: int


FULL = Plan(10, None, 1, 20.0, 3, 3, 1.0, (10.0, 30.0, 120.0, 600.0), 2, (1, 8, 32), 10.0, 3)
QUICK = Plan(None, 5.0, 1, 2.0, 2, 2, 0.2, (4.0, 8.0, 16.0), 2, (1, 4), 2.0, 1)


# ---- shared pieces --------------------------------------------------------------------------


def default_config(max_iterations: int | None = None):
    """``configs/smoother/default.yaml``, optionally with another ``max_iterations``."""
    from pdr.config import load_config
    from pdr.resources import config_path
    from pdr.smooth.config import SmootherConfig

    cfg = load_config(SmootherConfig, config_path("smoother", "default.yaml"))
    if max_iterations is not None:
        cfg = dataclasses.replace(
            cfg, solver=dataclasses.replace(cfg.solver, max_iterations=max_iterations)
        )
    return cfg


def acceptance_walk(laps: int | None = 10, cut_s: float | None = None):
    """The acceptance walk (``laps`` laps), or its first ``cut_s`` seconds."""
    from pdr.data.resample import crop
    from pdr.sim import simulate_preset

    walk = simulate_preset(ACCEPTANCE["preset"], laps=laps or ACCEPTANCE["laps"],
                           seed=ACCEPTANCE["seed"])  # fmt: skip
    return walk if cut_s is None else crop(walk, None, float(walk.t[0]) + cut_s)


def setup(walks, config, stances=None):
    """``(batch, stance, gravity, x0, problem)`` exactly as :func:`smooth_batch` builds them.

    ``stances``: per walk ``(T,)`` stance weights in [0, 1]; None: the walks' labels.
    """
    from pdr.data.walk import to_batch
    from pdr.smooth.api import align_gauge, initial_state
    from pdr.smooth.problem import build_problem

    if stances is None:
        stances = [np.asarray(w.stance, dtype=np.float64) for w in walks]
    batch = to_batch(walks, stance=stances, dtype=torch.float64)
    gravity = torch.tensor([w.gravity(config.gravity) for w in walks], dtype=torch.float64)
    stance = batch.stance.to(batch.t) * batch.mask
    x0 = initial_state(batch, stance_mask(stance), gravity, config.initial)
    q_ref = align_gauge(x0).q_lb[:, 0]
    problem = build_problem(batch, stance, gravity, q_ref, config)
    return batch, stance, gravity, x0, problem


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(t: tuple[float, float]) -> tuple[float, float]:
    return time.perf_counter() - t[0], time.process_time() - t[1]


def _fill(rec: Record, wall: list[float], cpu: list[float], per: float) -> Record:
    """Times of ``rec``; ``per_node_us`` is the median CPU time over ``per`` node-units."""
    rec.repeats = len(wall)
    rec.times_s, rec.cpu_times_s = wall, cpu
    rec.median_s, rec.min_s = statistics.median(wall), min(wall)
    rec.cpu_median_s = statistics.median(cpu)
    rec.per_node_us = rec.cpu_median_s / per * 1e6
    return rec


def _in_child(fn: Callable, args: tuple, threads: int) -> list[Record]:
    """Run ``fn(*args) -> Record | list[Record]`` in a fresh process; its records or an error."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(fn, args, threads, queue))
    proc.start()
    out = None
    while out is None:
        try:
            out = queue.get(timeout=1.0)
        except queue_module.Empty:
            if not proc.is_alive():
                break
    proc.join()
    if isinstance(out, Record):
        return [out]
    if isinstance(out, list):
        return out
    message = out if isinstance(out, str) else f"process ended with status {proc.exitcode}"
    return [Record(fn.__name__, "error", 0, 0, 0, "float64", error=message)]


def _child(fn: Callable, args: tuple, threads: int, queue) -> None:
    torch.set_num_threads(threads)
    try:
        queue.put(fn(*args))
    except Exception as e:  # reported as the case's error, the run goes on
        queue.put(f"{type(e).__name__}: {e}")


# ---- the smoother on the acceptance walk ----------------------------------------------------


def case_smoother(plan: Plan) -> Record:
    """The smoother to convergence on the acceptance walk (``plan.smoother_repeats`` runs).

    detail: ``timings_s`` (the median run's split, seconds), ``per_iteration_s`` (the same
    over its iterations, plus ``other``: trial costs and retraction), ``iterations``,
    ``status``, ``reason``, ``start_s`` (the initial guess of ``configs/smoother/default.yaml``,
    not in the times) and its in-run baseline ``ekf_start_s`` (``initial: ekf``, the guess until
    issue 14), ``final_cost``, ``duration_s`` of the walk.
    """
    from pdr.smooth.api import initial_state, smooth_batch

    walk = acceptance_walk(plan.acceptance_laps, plan.acceptance_s)
    cfg = default_config()
    batch, stance, gravity, _, _ = setup([walk], cfg)
    starts = {}
    for method in ("ekf", cfg.initial):  # x0: the configured one, last
        t = _clock()
        x0 = initial_state(batch, stance_mask(stance), gravity, method)
        starts[method] = _since(t)[0]
    base = reset_peak_rss()
    wall, cpu, outs = [], [], []
    for _ in range(plan.smoother_repeats):
        t = _clock()
        out = smooth_batch(batch, stance, cfg, gravity=gravity, initial=x0)
        w, c = _since(t)
        wall.append(w)
        cpu.append(c)
        outs.append(out)
    peak = peak_rss_since(base)
    out = outs[wall.index(statistics.median(wall))] if len(wall) % 2 else outs[0]
    n_nodes = walk.n_samples
    rec = Record("smoother", "lm", x0.dim, n_nodes, 1, "float64")
    _fill(rec, wall, cpu, n_nodes)
    rec.peak_rss_mb = peak
    it = max(out.iterations[0], 1)
    tm = out.timings
    lm_s = tm["total"] - tm["uncertainty"]
    parts = ("residuals_jacobians", "assembly", "linear_solve")
    per = {p: tm[p] / it for p in parts}
    per["other"] = (lm_s - sum(tm[p] for p in parts)) / it
    per["total"] = lm_s / it
    rec.detail = {
        "timings_s": dict(tm), "per_iteration_s": per, "iterations": out.iterations[0],
        "status": out.status[0].name, "reason": out.reason[0],
        "start_s": starts[cfg.initial], "ekf_start_s": starts["ekf"],
        "final_cost": out.cost_history[0][-1], "duration_s": float(walk.t[-1] - walk.t[0]),
    }  # fmt: skip
    return rec


# ---- large arrays and long walks ------------------------------------------------------------


def case_converged(walk_args: dict, group: str) -> Record:
    """:func:`pdr.smooth.api.smooth` to convergence on ``simulate_preset(**walk_args)``.

    True stance, ``configs/smoother/default.yaml``; wall and CPU time of the whole call
    (initial guess, LM, marginals), its peak resident memory above the simulated walk;
    detail: ``walk`` (the arguments), ``duration_s``, ``iterations``, ``status``,
    ``timings_s`` (the LM's split) and ``ate_m`` (3-D RMSE after SE(2) alignment, m).
    """
    from pdr.metrics import evaluate
    from pdr.sim import simulate_preset
    from pdr.smooth.api import smooth

    walk = simulate_preset(**walk_args)
    base = reset_peak_rss()
    t = _clock()
    (res,) = smooth([walk], config=default_config())
    wall, cpu = _since(t)
    peak = peak_rss_since(base)
    rec = Record(group, "lm", tangent_dim(walk.n_sensors), walk.n_samples, 1, "float64")
    _fill(rec, [wall], [cpu], walk.n_samples)
    rec.peak_rss_mb = peak
    rec.detail = {
        "walk": walk_args, "duration_s": float(walk.t[-1] - walk.t[0]),
        "iterations": res.iterations, "status": res.status.name, "timings_s": res.timings,
        "ate_m": float(evaluate(walk, res.trajectory)["ate_rmse_m"]),
    }  # fmt: skip
    return rec


#: The 32-IMU case and its in-run baseline (the same 40 s path with the 4-IMU array).
ARRAY_CASES = {
    "array32": {"preset": "random", "duration": 40.0, "seed": 3, "array": "mimu4444"},
    "array4": {"preset": "random", "duration": 40.0, "seed": 3, "array": "mimu22bt"},
}
#: The long walk (``--only long``): 30 minutes of the 4-IMU array.
LONG_CASE = {"preset": "random", "duration": 1800.0, "seed": 4}


# ---- the whole command line call -----------------------------------------------------------


def _timed_command(argv: list[str]) -> tuple[float, float, float, int]:
    """Run ``argv``; its ``(wall s, CPU s, peak resident MiB, exit status)`` (Linux ``wait4``)."""
    import subprocess

    t = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, proc.returncode


def case_cli(plan: Plan) -> list[Record]:
    """``pdr smooth`` on the acceptance walk as a user runs it, with its in-run baselines.

    Each command runs ``plan.cli_repeats`` times in a fresh process (``python -m pdr``):
    ``import_torch`` (``python -c "import torch"``: what bounds the start-up), ``help``
    (``pdr smooth --help``: the start-up), ``smooth`` (``pdr smooth WALK --stance labels
    --out DIR``: start-up, reading, initial guess, LM, marginals, writing) and ``ekf`` (the same
    with ``--method ekf``: the filter a user would otherwise pick). ``peak_rss_mb`` here is the
    process's whole peak resident memory. detail: ``exit_status``; for ``smooth`` also
    ``report_timings_s`` (report.json's LM and uncertainty split of the median run) and
    ``outside_lm_s`` (wall less LM and uncertainty: start-up, I/O and the initial guess).
    """
    import tempfile

    from pdr.data.io import write_walk

    walk = acceptance_walk(plan.acceptance_laps, plan.acceptance_s)
    py = [sys.executable, "-m", "pdr"]
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        write_walk(walk, os.path.join(tmp, "walk"))
        commands = {
            "import_torch": [sys.executable, "-c", "import torch"],
            "help": py + ["smooth", "--help"],
            "smooth": py + ["smooth", os.path.join(tmp, "walk"), "--stance", "labels", "--out"],
            "ekf": py + ["smooth", os.path.join(tmp, "walk"), "--stance", "labels",
                         "--method", "ekf", "--out"],
        }  # fmt: skip
        for name, argv in commands.items():
            runs, reports = [], []
            for i in range(plan.cli_repeats):
                out = os.path.join(tmp, f"{name}{i}")
                runs.append(_timed_command(argv + [out] if argv[-1] == "--out" else argv))
                if runs[-1][3] not in (0, 3):  # 3: written, not converged (a figure still)
                    raise PdrError(f"{' '.join(argv)} ended with exit status {runs[-1][3]}")
                if name == "smooth":
                    with open(os.path.join(out, "report.json")) as f:
                        reports.append(json.load(f)["timings_s"])
            wall = [r[0] for r in runs]
            rec = Record("cli", name, tangent_dim(walk.n_sensors), walk.n_samples, 1, "float64")
            _fill(rec, wall, [r[1] for r in runs], walk.n_samples)
            rec.peak_rss_mb = max(r[2] for r in runs)
            rec.detail = {"exit_status": [r[3] for r in runs]}
            if name == "smooth":
                median = sorted(range(len(wall)), key=wall.__getitem__)[len(wall) // 2]
                rec.detail["report_timings_s"] = reports[median]
                rec.detail["outside_lm_s"] = wall[median] - reports[median]["total"]
            records.append(rec)
    return records


# ---- baseline (a): the same Gauss-Newton steps solved by SuperLU ----------------------------


def sparse_gn_steps(problem, state, iterations: int, repeats: int, log=None) -> dict:
    """Gauss-Newton steps ``H δ = -g`` solved by both solvers; the state moves by ours.

    Returns:
        ``{"blocktri": (wall, cpu), "superlu": (wall, cpu), "csc_build": (wall, cpu),
        "linearize": (wall, cpu), "max_abs_diff": [per iteration], "max_abs_delta": [...],
        "cost": [per iteration]}``, every time a list of seconds (``repeats`` per iteration).
    """
    from pdr.smooth.blocktri import blocktri_cholesky

    times: dict[str, tuple[list[float], list[float]]] = {
        k: ([], []) for k in ("blocktri", "superlu", "csc_build", "linearize")
    }

    def add(key, wc):
        times[key][0].append(wc[0])
        times[key][1].append(wc[1])

    diffs, sizes, costs = [], [], []
    for _ in range(iterations):
        t = _clock()
        lin = problem.linearize(state)
        add("linearize", _since(t))
        costs.append(float(lin.cost[0]))
        rhs = -lin.grad
        for _ in range(repeats):
            t = _clock()
            delta = blocktri_cholesky(lin.diag, lin.sub).solve(rhs)
            add("blocktri", _since(t))
        for _ in range(repeats):
            t = _clock()
            a = to_csc(lin.diag[0], lin.sub.dense()[0])
            add("csc_build", _since(t))
            t = _clock()
            x = scipy.sparse.linalg.splu(a, permc_spec="NATURAL").solve(rhs[0].reshape(-1).numpy())
            add("superlu", _since(t))
        d = delta[0].reshape(-1).numpy()
        diffs.append(float(np.abs(d - x).max()))
        sizes.append(float(np.abs(d).max()))
        state = state.retract(delta)
        if log is not None:
            log(f"  GN step: cost {costs[-1]:.6e}, max|δ| {sizes[-1]:.2e}, "
                f"max|δ - δ_superlu| {diffs[-1]:.1e}")  # fmt: skip
    out: dict = {k: v for k, v in times.items()}
    out.update(max_abs_diff=diffs, max_abs_delta=sizes, cost=costs)
    return out


def case_sparse_gn(plan: Plan) -> list[Record]:
    """Baseline (a) on the first ``plan.gn_cut_s`` s of the acceptance walk.

    detail (blocktri record): ``cut_s``, ``iterations``; (superlu record): ``ratio_cpu``,
    ``ratio_wall`` (SuperLU / block-tridiagonal, median solve), ``csc_build_s`` (median),
    ``linearize_s`` (median), ``max_abs_diff``, ``max_abs_delta``, ``cost`` per iteration,
    ``cut_s``, ``permc_spec``.
    """
    walk = acceptance_walk(plan.acceptance_laps, plan.gn_cut_s)
    cfg = default_config()
    _, _, _, x0, problem = setup([walk], cfg)
    base = reset_peak_rss()
    res = sparse_gn_steps(problem, x0, plan.gn_iterations, plan.gn_repeats)
    peak = peak_rss_since(base)
    n_nodes = walk.n_samples
    ours = _fill(Record("sparse_gn", "blocktri", x0.dim, n_nodes, 1, "float64"),
                 *res["blocktri"], n_nodes)  # fmt: skip
    lu = _fill(Record("sparse_gn", "superlu", x0.dim, n_nodes, 1, "float64"),
               *res["superlu"], n_nodes)  # fmt: skip
    ours.peak_rss_mb = lu.peak_rss_mb = peak
    lu.ratio_vs_superlu = ours.ratio_vs_superlu = None
    ours.max_abs_diff = lu.max_abs_diff = max(res["max_abs_diff"])
    lu.detail = {
        "ratio_cpu": lu.cpu_median_s / ours.cpu_median_s,
        "ratio_wall": lu.median_s / ours.median_s,
        "csc_build_s": statistics.median(res["csc_build"][0]),
        "linearize_s": statistics.median(res["linearize"][0]),
        "max_abs_diff": res["max_abs_diff"], "max_abs_delta": res["max_abs_delta"],
        "cost": res["cost"], "cut_s": plan.gn_cut_s, "permc_spec": "NATURAL",
    }  # fmt: skip
    ours.ratio_vs_superlu = lu.detail["ratio_cpu"]
    ours.detail = {"cut_s": plan.gn_cut_s, "iterations": plan.gn_iterations}
    return [ours, lu]


# ---- baseline (b): scipy.optimize.least_squares on the same cost ----------------------------


def residual_function(problem, start) -> Callable[[np.ndarray], np.ndarray]:
    """``x (N n,) -> r (R,)``: the problem's whitened residuals at ``start ⊕ x`` (float64).

    ``½ ‖r‖²`` is the problem's cost (robust loss ``none``): ``r`` stacks every factor's rows
    ``r_m · w_m`` (rows of weight 0 are zero).
    """
    b, num, n = problem.batch, problem.nodes, problem.n
    if b != 1 or problem.robust.loss != "none":
        raise ValueError("the least_squares baseline needs one walk and robust loss 'none'")

    def fun(x: np.ndarray) -> np.ndarray:
        state = start.retract(torch.from_numpy(np.asarray(x, dtype=np.float64)).view(1, num, n))
        parts = [(problem._residual(f, state) * f.weight).reshape(-1) for f in problem.factors]
        return torch.cat(parts).numpy()

    return fun


def jacobian_sparsity(problem) -> scipy.sparse.csr_matrix:
    """The 0/1 pattern of ∂r/∂x for :func:`residual_function` (rows in its order).

    Row m of a factor (walk-major, node j of its span, sensor s for a per-sensor factor)
    depends on the 3 tangent entries of each variable it touches, at node ``j + offset``.
    """
    from pdr.smooth.state import SENSOR_VARIABLES, tangent_index

    num, n, k = problem.nodes, problem.n, problem.n_sensors
    rows, cols, offset = [], [], 0
    for f in problem.factors:
        m_nodes = problem._span_nodes(f)
        per = k if f.per_sensor else 1
        width = f.weight.shape[-1]
        m = np.arange(m_nodes * per)
        node, sensor = m // per, m % per
        col_parts = []
        for ref in f.variables:
            s = sensor if ref.name in SENSOR_VARIABLES else np.zeros_like(sensor)
            first = np.array([tangent_index(ref.name, k, i) for i in range(k)])[s]
            col_parts.append((node + ref.offset)[:, None] * n + first[:, None] + np.arange(3))
        c = np.concatenate(col_parts, axis=1)  # (M, D)
        r = offset + m[:, None] * width + np.arange(width)  # (M, R)
        rows.append(np.broadcast_to(r[:, :, None], (*r.shape, c.shape[1])).ravel())
        cols.append(np.broadcast_to(c[:, None, :], (c.shape[0], width, c.shape[1])).ravel())
        offset += m_nodes * per * width
    rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
    pattern = scipy.sparse.coo_matrix(
        (np.ones(len(rows_a), dtype=np.int8), (rows_a, cols_a)), shape=(offset, num * n)
    ).tocsr()
    pattern.data[:] = 1
    return pattern


def run_least_squares(problem, start, **options) -> scipy.optimize.OptimizeResult:
    """``scipy.optimize.least_squares`` (trf, sparse FD Jacobian, ``x_scale="jac"``) from start."""
    fun = residual_function(problem, start)
    x0 = np.zeros(problem.nodes * problem.n)
    # lsmr's default tolerances stall ~1e-4 above the minimum (thousands of tiny steps).
    lsmr = {"atol": 1e-14, "btol": 1e-14, "maxiter": 20000}
    kwargs = {"method": "trf", "jac_sparsity": jacobian_sparsity(problem), "x_scale": "jac",
              "ftol": 1e-10, "xtol": 1e-10, "gtol": 1e-10, "tr_options": lsmr}  # fmt: skip
    kwargs |= options
    return scipy.optimize.least_squares(fun, x0, **kwargs)


def case_least_squares(plan: Plan) -> list[Record]:
    """Baseline (b) on the first ``plan.ls_cut_s`` s of the acceptance walk, one run each.

    detail (scipy_trf record): ``cost_lm``, ``cost_scipy``, ``relative_cost_diff``
    (``(cost_scipy - cost_lm) / cost_lm``), ``ratio_cpu``, ``ratio_wall`` (scipy / LM),
    ``nfev``, ``njev``, ``status``, ``message``, ``cut_s``; lm record: ``iterations``, ``reason``.
    """
    from pdr.smooth.api import smooth_batch

    walk = acceptance_walk(plan.acceptance_laps, plan.ls_cut_s)
    cfg = default_config()
    batch, stance, gravity, x0, problem = setup([walk], cfg)
    base = reset_peak_rss()
    t = _clock()
    out = smooth_batch(batch, stance, cfg, gravity=gravity, initial=x0)
    lm_wc = _since(t)
    t = _clock()
    res = run_least_squares(problem, x0)
    ls_wc = _since(t)
    peak = peak_rss_since(base)
    n_nodes = walk.n_samples
    lm = _fill(Record("least_squares", "lm", x0.dim, n_nodes, 1, "float64"),
               [lm_wc[0]], [lm_wc[1]], n_nodes)  # fmt: skip
    ls = _fill(Record("least_squares", "scipy_trf", x0.dim, n_nodes, 1, "float64"),
               [ls_wc[0]], [ls_wc[1]], n_nodes)  # fmt: skip
    lm.peak_rss_mb = ls.peak_rss_mb = peak
    cost_lm = out.cost_history[0][-1]
    lm.detail = {"iterations": out.iterations[0], "reason": out.reason[0], "cost": cost_lm}
    ls.detail = {
        "cost_lm": cost_lm, "cost_scipy": float(res.cost),
        "relative_cost_diff": (float(res.cost) - cost_lm) / cost_lm,
        "ratio_cpu": ls_wc[1] / lm_wc[1], "ratio_wall": ls_wc[0] / lm_wc[0],
        "nfev": int(res.nfev), "njev": int(res.njev or 0), "status": int(res.status),
        "message": str(res.message), "cut_s": plan.ls_cut_s,
    }  # fmt: skip
    return [lm, ls]


# ---- scaling and batching -------------------------------------------------------------------


def case_scaling(duration: float, iterations: int) -> Record:
    """``iterations`` LM iterations on a ``"random"`` walk of ``duration`` s.

    Times are per LM iteration (``timings_s.total`` less ``uncertainty``, over the iterations);
    detail: ``timings_s``, ``iterations``, ``duration_s``, ``uncertainty_s``.
    """
    from pdr.sim import simulate_preset
    from pdr.smooth.api import smooth_batch

    walk = simulate_preset("random", duration=duration, seed=2)
    cfg = default_config(iterations)
    batch, stance, gravity, x0, _ = setup([walk], cfg)
    base = reset_peak_rss()
    t = _clock()
    out = smooth_batch(batch, stance, cfg, gravity=gravity, initial=x0)
    wall, cpu = _since(t)
    peak = peak_rss_since(base)
    tm = out.timings
    it = max(out.iterations[0], 1)
    frac = (tm["total"] - tm["uncertainty"]) / tm["total"] / it
    rec = Record("scaling", "lm", x0.dim, walk.n_samples, 1, "float64")
    _fill(rec, [wall * frac], [cpu * frac], walk.n_samples)
    rec.peak_rss_mb = peak
    rec.detail = {"timings_s": dict(tm), "iterations": out.iterations[0],
                  "duration_s": duration, "uncertainty_s": tm["uncertainty"]}  # fmt: skip
    return rec


def case_batch(size: int, duration: float, batched: bool) -> Record:
    """B walks of ``duration`` s through :func:`smooth` in one call or one call each.

    detail: ``iterations`` per walk, ``status`` per walk.
    """
    from pdr.sim import simulate_preset
    from pdr.smooth.api import smooth

    walks = [simulate_preset("random", duration=duration, seed=i) for i in range(size)]
    cfg = default_config()
    base = reset_peak_rss()
    t = _clock()
    if batched:
        results = smooth(walks, config=cfg)
    else:
        results = [r for w in walks for r in smooth([w], config=cfg)]
    wall, cpu = _since(t)
    peak = peak_rss_since(base)
    n_nodes = max(w.n_samples for w in walks)
    rec = Record("batch", "batched" if batched else "one_by_one", 18 + 6 * walks[0].n_sensors,
                 n_nodes, size, "float64")  # fmt: skip
    _fill(rec, [wall], [cpu], size * n_nodes)
    rec.peak_rss_mb = peak
    rec.detail = {"iterations": [r.iterations for r in results],
                  "status": [r.status.name for r in results]}  # fmt: skip
    return rec


def scaling_exponent(n_nodes: list[int], seconds: list[float]) -> float:
    """Least-squares slope of log(seconds) against log(N)."""
    return float(np.polyfit(np.log(n_nodes), np.log(seconds), 1)[0])


# ---- profile --------------------------------------------------------------------------------


def profile_iteration(plan: Plan, rows: int = 25) -> str:
    """``torch.profiler`` table (by self CPU time) of one linearization + one LM solve.

    As inside the smoother: the linearization refills the previous one's blocks and the
    factorization is the solver's choice (``"seq"`` in place for one walk on CPU).
    """
    from torch.profiler import ProfilerActivity, profile

    from pdr.smooth.blocktri import blocktri_cholesky, choose_method

    walk = acceptance_walk(plan.acceptance_laps, plan.acceptance_s)
    cfg = default_config()
    _, _, _, x0, problem = setup([walk], cfg)
    lin = problem.linearize(x0)  # the linear factors' Jacobians are cached after the first call
    method = choose_method(cfg.solver.linear_solver, lin.grad.device)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        lin = problem.linearize(x0, reuse=lin)  # as the solver does
        blocktri_cholesky(lin.diag, lin.sub, method, overwrite=True).solve(-lin.grad)
        problem.cost(x0)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


# ---- the run --------------------------------------------------------------------------------


def summarize(results: list[Record], quick: bool = False) -> list[dict]:
    """The issue's targets from the records present (value None where a case is missing).

    ``met`` is None where the value is missing or, with ``quick``, for every target: the quick
    sizes are too small to judge them.
    """

    def _target(name: str, value: float | None, target: str, ok: Callable[[float], bool]):
        met = None if value is None or quick else bool(ok(value))
        return {"name": name, "value": value, "target": target, "met": met}

    def find(group: str, solver: str, **match) -> list[Record]:
        return [r for r in results if r.group == group and r.solver == solver and r.error is None
                and all(getattr(r, k) == v for k, v in match.items())]  # fmt: skip

    out = []
    cli = {name: find("cli", name) for name in ("help", "smooth", "ekf")}
    whole = cli["smooth"][0].median_s if cli["smooth"] else None
    out.append(_target("whole pdr smooth wall s (acceptance walk)", whole, "<= 8",
                       lambda v: v <= 8.0))  # fmt: skip
    out.append(_target("start-up wall s (pdr smooth --help)",
                       cli["help"][0].median_s if cli["help"] else None, "<= 2",
                       lambda v: v <= 2.0))  # fmt: skip
    out.append(_target("whole pdr smooth / pdr smooth --method ekf (wall)",
                       whole / cli["ekf"][0].median_s if whole and cli["ekf"] else None,
                       "report", lambda v: True))  # fmt: skip
    sm = find("smoother", "lm")
    out.append(_target("LM + marginals wall s (acceptance walk)",
                       sm[0].median_s if sm else None, "<= 5", lambda v: v <= 5.0))  # fmt: skip
    out.append(_target("LM wall s per iteration (acceptance walk)",
                       sm[0].detail["per_iteration_s"]["total"] if sm else None, "<= 1",
                       lambda v: v <= 1.0))  # fmt: skip
    a32, a4 = find("array32", "lm"), find("array4", "lm")
    out.append(_target("32-IMU 40 s walk wall s (whole smooth)", a32[0].median_s if a32 else None,
                       "<= 60", lambda v: v <= 60.0))  # fmt: skip
    out.append(_target("32-IMU 40 s walk peak GiB", a32[0].peak_rss_mb / 1024 if a32 else None,
                       "<= 4", lambda v: v <= 4.0))  # fmt: skip
    out.append(_target("32-IMU / 4-IMU wall, same 40 s path",
                       a32[0].median_s / a4[0].median_s if a32 and a4 else None, "report",
                       lambda v: True))  # fmt: skip
    lw = find("long", "lm")
    out.append(_target("30-min 4-IMU walk converged (peak GiB)",
                       lw[0].peak_rss_mb / 1024 if lw else None, "completes",
                       lambda v: lw[0].detail["status"] == "CONVERGED"))  # fmt: skip
    sc = find("scaling", "lm")
    exp = (scaling_exponent([r.n_nodes for r in sc], [r.cpu_median_s for r in sc])
           if len(sc) >= 2 else None)  # fmt: skip
    out.append(_target("exponent of CPU time per iteration vs N", exp, "<= 1.1",
                       lambda v: v <= 1.1))  # fmt: skip
    big = max((r.batch for r in find("batch", "batched")), default=None)
    speed = None
    if big is not None:
        one, many = find("batch", "one_by_one", batch=big), find("batch", "batched", batch=big)
        if one and many:
            speed = one[0].median_s / many[0].median_s
    out.append(_target(f"batch speed-up, {big} walks (wall)", speed, ">= 2", lambda v: v >= 2))
    lu = find("sparse_gn", "superlu")
    out.append(_target("SuperLU / block-tridiagonal solve per iteration (CPU)",
                       lu[0].detail["ratio_cpu"] if lu else None, ">= 10",
                       lambda v: v >= 10))  # fmt: skip
    ls = find("least_squares", "scipy_trf")
    out.append(_target("least_squares vs LM |relative cost difference|",
                       abs(ls[0].detail["relative_cost_diff"]) if ls else None, "<= 1e-6",
                       lambda v: v <= 1e-6))  # fmt: skip
    return out


def run(
    sections: tuple[str, ...],
    quick: bool,
    threads: int,
    log: Callable[[str], None],
    device: torch.device | None = None,
) -> dict:
    """The chosen sections (see the module docstring); returns the JSON-ready result."""
    device = device or torch.device("cpu")
    plan = QUICK if quick else FULL
    env = {
        "torch": torch.__version__, "scipy": scipy.__version__, "threads": threads,
        "device": str(device), "platform": platform.platform(), "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()), "quick": quick, "sections": list(sections),
    }  # fmt: skip
    log(f"load average at start {env['load_average']}, torch threads {threads}")
    results: list[Record] = []

    def add(recs: Record | list[Record]) -> None:
        for r in recs if isinstance(recs, list) else [recs]:
            results.append(r)
            log(format_line(r))

    if "solve" in sections:
        solve = run_all(quick, threads, device, log)
        results += [Record(**r) for r in solve["results"]]
    if "cli" in sections:
        add(case_cli(plan))
    if "smoother" in sections:
        add(_in_child(case_smoother, (plan,), threads))
    if "baselines" in sections:
        add(_in_child(case_sparse_gn, (plan,), threads))
        add(_in_child(case_least_squares, (plan,), threads))
    if "array" in sections:
        for name, walk_args in ARRAY_CASES.items():
            add(_in_child(case_converged, (walk_args if not quick else {**walk_args,
                          "duration": 4.0}, name), threads))  # fmt: skip
    if "long" in sections:
        add(_in_child(case_converged, (LONG_CASE if not quick else {**LONG_CASE,
                      "duration": 20.0}, "long"), threads))  # fmt: skip
    if "scaling" in sections:
        for d in plan.scaling_s:
            add(_in_child(case_scaling, (d, plan.scaling_iterations), threads))
    if "batch" in sections:
        for size in plan.batch_sizes:
            for batched in (False, True):
                add(_in_child(case_batch, (size, plan.batch_s, batched), threads))
    if "profile" in sections:
        log(profile_iteration(plan))
    faults = None
    if "faults" in sections:
        from pdr.bench.faults import FULL_FAULTS, QUICK_FAULTS, run_faults

        faults = run_faults(QUICK_FAULTS if quick else FULL_FAULTS, log)
    online = None
    if "online" in sections:
        from pdr.bench import online_bench

        online = {"speed": online_bench.speed()}
        if not quick:
            online["accuracy"] = online_bench.accuracy(online_bench.LAGS)
    summary = summarize(results, quick)
    for s in summary if results else []:
        value = "n/a" if s["value"] is None else f"{s['value']:.4g}"
        met = {None: "not judged", True: "met", False: "MISSED"}[s["met"]]
        log(f"target: {s['name']}: {value} (target {s['target']}): {met}")
    out = {"schema": "pdr-bench/2", "env": env, "results": [asdict(r) for r in results],
           "summary": summary}  # fmt: skip
    if faults is not None:
        out["faults"] = faults
    if online is not None:
        out["online"] = online
    return out


def format_line(r: Record) -> str:
    """One printed line: the pdr-bench/1 line plus the group's key figures."""
    if r.group == "memory" or r.peak_rss_mb is None:
        line = format_record(r)
    else:
        line = format_record(dataclasses.replace(r, peak_rss_mb=None))
        line += f"  peak +{r.peak_rss_mb:.0f} MiB"
    d = r.detail or {}
    if r.error is not None:
        return line
    if r.group == "smoother":
        per = ", ".join(f"{k} {v:.3f}" for k, v in d["per_iteration_s"].items())
        line += (f"\n    {d['iterations']} iterations ({d['status']}, {d['reason']}), "
                 f"per iteration: {per} s; uncertainty {d['timings_s']['uncertainty']:.2f} s; "
                 f"initial guess {d['start_s']:.2f} s (EKF {d['ekf_start_s']:.2f} s)")  # fmt: skip
    elif r.group == "sparse_gn" and r.solver == "superlu":
        line += (
            f"\n    superlu/blocktri per solve: cpu {d['ratio_cpu']:.1f}×, wall "
            f"{d['ratio_wall']:.1f}×; csc build {d['csc_build_s']:.3f} s; linearize "
            f"{d['linearize_s']:.3f} s; max|δ-δ_lu| {max(d['max_abs_diff']):.1e}"
        )
    elif r.group == "least_squares" and r.solver == "scipy_trf":
        line += (
            f"\n    cost lm {d['cost_lm']:.10e}, scipy {d['cost_scipy']:.10e} "
            f"(rel {d['relative_cost_diff']:.1e}); scipy/lm: cpu {d['ratio_cpu']:.1f}×, "
            f"wall {d['ratio_wall']:.1f}×; nfev {d['nfev']}, njev {d['njev']}"
        )
    elif r.group == "cli" and r.solver == "smooth":
        t = d["report_timings_s"]
        line += (f"\n    LM {t['total'] - t['uncertainty']:.2f} s, uncertainty "
                 f"{t['uncertainty']:.2f} s, the rest (start-up, I/O, initial guess) "
                 f"{d['outside_lm_s']:.2f} s; exit {d['exit_status']}")  # fmt: skip
    elif r.group in ("array32", "array4", "long"):
        t = d["timings_s"]
        line += (f"  iterations {d['iterations']} ({d['status']}), ATE {d['ate_m'] * 1e3:.1f} mm, "
                 f"uncertainty {t['uncertainty']:.1f} s, walk {d['duration_s']:.0f} s")  # fmt: skip
    elif r.group in ("scaling", "batch"):
        line += f"  iterations {d['iterations']}"
    return line


def main(args: argparse.Namespace) -> int:
    """Run, print each case as it ends, write ``--json``."""
    if args.threads < 1:
        raise PdrError(f"--threads must be at least 1, not {args.threads}")
    device = solve_device(args.device)
    if not sys.platform.startswith("linux"):
        raise PdrError("pdr bench measures memory through /proc: Linux only")
    sections = tuple(args.only) if args.only else DEFAULT_SECTIONS
    result = run(sections, args.quick, args.threads, lambda s: print(s, flush=True), device)
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(main(p.parse_args()))
