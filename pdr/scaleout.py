r"""Smoothing many walks: discovery, batching, resume, progress, a summary, and sharding.

:func:`smooth_many` takes a directory of walks (every sub-directory holding ``imu.csv`` or
``imu.parquet`` and ``array.json``, at any depth; a directory that is itself a walk is one walk)
or a list of walk paths, and writes, for every walk, ``OUT/<name>/trajectory.csv`` and
``OUT/<name>/report.json`` (as ``pdr smooth WALK --out OUT/<name>`` does) plus
``OUT/<name>/row.json`` (its line of the summary), then ``OUT/summary.csv``.
Each walk goes through the stages of :mod:`pdr.pipeline` (its stance, the smoother, its output
unit); this module schedules them: the smoother call is batched over walks.

* Names: a walk's path relative to the deepest folder holding all the walks, with ``/`` written
  as ``__`` (``walks/lab/w01`` and ``walks/field/w01`` become ``lab__w01`` and ``field__w01``).
* Batches: walks of one array geometry, sorted by length, ``batch_size`` at a time: one
  smoother call per batch, padding kept small.
* Outputs: a walk's ``trajectory.csv``, ``report.json`` and ``row.json`` are one unit
  (:func:`pdr.data.atomic.write_unit`): written right after its batch, each atomically and
  fsynced, then ``manifest.json`` (their sizes and sha256) last. Old outputs are never removed
  first: each file is replaced by its complete new version, so an interrupted run (also with
  ``resume=False``) keeps every walk's old or new files, and a walk caught between two renames
  has files that do not match its manifest. Temporary files a killed run left are removed with
  a warning. ``summary.csv`` is rewritten as batches finish (at most every
  ``_SUMMARY_EVERY_S`` seconds, and at the end; a sharded run writes it at the end).
* Resume: a walk whose files match its manifest and whose status is ``converged``,
  ``max_iterations`` or ``failed`` is not redone (so resume ends: a walk that does not converge
  is not retried forever); ``retry_unconverged`` redoes the ``max_iterations`` and ``failed``
  ones. A walk whose files do not match its manifest is redone, with a warning. Walks that
  fail with a user error (no stance, a bad file: :class:`~pdr.errors.PdrError`) get a row with
  status ``error`` and are tried again on the next run; other exceptions stop the run.
* Inputs are never overwritten: before any work the outputs are checked against the walks'
  files (:func:`check_outputs`), and ``OUT`` must be a folder that can be written.
* Progress (stderr): walks done / total, elapsed time, and the time left estimated from the
  mean time per sample so far.

Several processes, GPUs or nodes (:func:`run_sharded`, needs the ``train`` extra, i.e.
Lightning): rank 0 lists the walks and deals the unfinished ones out to the ranks by length
(longest first, each to the least loaded rank); every rank runs the same batch loop on its own
device (``fabric.device``); after a barrier rank 0 writes ``summary.csv`` from the per-walk
``row.json`` files. ``OUT`` must therefore be a folder every node sees (a shared file system).

Launching (``pdr smooth`` hands a folder of walks, or several walks, to :func:`smooth_many`;
``--device`` picks the accelerator, ``--devices`` the processes per node)::

    # one machine, 4 GPUs: Fabric starts the other 3 processes itself by re-running the
    # same command (use --device cpu for 4 CPU processes)
    pdr smooth WALKS_DIR --device cuda --devices 4 --out OUT

    # 2 nodes x 8 GPUs: run the same command on every node, with the rendezvous in the
    # environment (NODE_RANK=0 on the node whose address is MASTER_ADDR, NODE_RANK=1 on the other)
    MASTER_ADDR=node0 MASTER_PORT=29500 NODE_RANK=0 \
        pdr smooth WALKS_DIR --device cuda --devices 8 --num-nodes 2 --out OUT

    # or let torchrun start every process (Fabric then starts none)
    torchrun --nnodes 2 --nproc-per-node 8 --rdzv-backend c10d --rdzv-endpoint node0:29500 \
        -m pdr smooth WALKS_DIR --device cuda --devices 8 --num-nodes 2 --out OUT

    # or SLURM, one task per GPU (Fabric reads SLURM_PROCID, SLURM_NTASKS, ...)
    srun --nodes 2 --ntasks-per-node 8 --gpus-per-node 8 \
        pdr smooth WALKS_DIR --device cuda --devices 8 --num-nodes 2 --out OUT

An interrupted run is resumed by running the same command again.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import timedelta
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import torch

from pdr.data.array import read_array
from pdr.data.atomic import (
    MANIFEST,
    atomic_path,
    check_output_dir,
    check_unit,
    refuse_overwriting,
    remove_leftovers,
    write_text_atomic,
)
from pdr.data.io import IMU_FILES, read_walk, walk_files
from pdr.data.walk import Walk
from pdr.detect.classical import CLASSICAL_DETECTORS
from pdr.detect.registry import DETECTORS
from pdr.errors import PdrError
from pdr.metrics import evaluate
from pdr.pipeline import walk_stance, write_outputs
from pdr.smooth import api as smooth_api
from pdr.smooth.api import SmoothResult
from pdr.smooth.config import SmootherConfig

# Statuses of walks that resume does not redo, and those of them that did not converge.
FINISHED = ("converged", "max_iterations", "failed")
UNCONVERGED = ("max_iterations", "failed")
ROW_FILE = "row.json"
# The files of a walk's output unit (besides manifest.json).
UNIT_FILES = ("trajectory.csv", "report.json", ROW_FILE)
# summary.csv is rewritten after a batch when this many seconds passed since it last was.
_SUMMARY_EVERY_S = 30.0
SUMMARY_FILE = "summary.csv"
# Columns of summary.csv before the metrics; ``reason`` and ``out_dir`` follow them.
SUMMARY_COLUMNS = (
    "name", "samples", "duration_s", "status", "iterations", "final_cost", "batch_wall_s",
)  # fmt: skip
# A rank that finishes early waits at the final barrier for the slowest one (torch's default,
# 30 min, is too short where one walk alone takes longer).
_BARRIER_TIMEOUT = timedelta(hours=24)
_NAME_SEP = "__"
# Keys of pdr.metrics.evaluate that describe the walk or the alignment, not an error.
# Metrics the printed summary shows where present.
_SHOWN_METRICS = ("ate_rmse_m", "armse_2d_m", "loop_closure_m")
_NOT_METRICS = ("walk", "n_samples", "duration_s", "align", "align_yaw_deg", "align_t_m",
                "time_offset_s")  # fmt: skip


@dataclass(frozen=True)
class WalkJob:
    """One walk to smooth.

    Attributes:
        path: the walk directory.
        name: unique name, the folder of its outputs.
        out: ``OUT/<name>``.
        n_samples: number of samples (rows of the imu table).
        geometry: hashable key of the array geometry (K, p_B, R_SB rounded to 1e-9).
    """

    path: Path
    name: str
    out: Path
    n_samples: int
    geometry: tuple


@dataclass(frozen=True)
class SmoothOptions:
    """How :func:`smooth_many` smooths every walk (checked when made).

    Attributes:
        stance: ``"labels"`` (each walk's stance column), a detector (``"shoe"``,
            ``"learned"``, an ``.onnx`` path, …: :func:`pdr.detect.registry.detect_stance`), or
            None: labels where a walk has them, else ``"learned"`` (as ``pdr smooth``;
            :func:`pdr.pipeline.walk_stance`).
        config: smoother settings; None = defaults.
        soft: soft stance weights (the detector's probabilities) instead of a 0/1 mask.
        batch_size: most walks per smoother call.
        device: torch device (default CPU; a sharded run: each rank's own).
        dtype: float64 (default) or float32.
        resume: skip walks whose outputs are complete and finished (:data:`FINISHED`).
        retry_unconverged: with ``resume``, redo the finished walks that did not converge
            (:data:`UNCONVERGED`: ``max_iterations``, ``failed``).
        progress: progress lines on stderr, and the summary table on stdout.

    Raises:
        PdrError: an unknown stance source, or ``soft`` with one that gives a 0/1 mask only.
    """

    stance: str | None = "labels"
    config: SmootherConfig | None = None
    soft: bool = False
    batch_size: int = 8
    device: torch.device | str | None = None
    dtype: torch.dtype = torch.float64
    resume: bool = True
    retry_unconverged: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.config is None:
            object.__setattr__(self, "config", SmootherConfig())
        stance, soft = self.stance, self.soft
        if stance is None or stance in ("labels", *DETECTORS) or stance.endswith(".onnx"):
            if soft and stance in ("labels", *CLASSICAL_DETECTORS):
                raise PdrError(f"soft stance needs probabilities; {stance} gives a 0/1 mask only")
            return
        hint = "a stance file belongs to one walk: " if stance.lower().endswith(".csv") else ""
        raise PdrError(
            f"unknown stance source {stance!r}; {hint}use 'labels', one of {', '.join(DETECTORS)} "
            "or the path of an .onnx model"
        )


def is_walk_dir(path: Path) -> bool:
    """Tell whether ``path`` holds ``array.json`` and ``imu.csv`` or ``imu.parquet``."""
    return (path / "array.json").is_file() and any((path / f).is_file() for f in IMU_FILES.values())


def find_walks(walks: str | Path | Sequence[str | Path]) -> list[Path]:
    """Return the walk directories in a folder (at any depth) or a list of paths, sorted.

    A path that is itself a walk is one walk; hidden folders are not searched; a walk given
    twice counts once.

    Raises:
        PdrError: a path that does not exist, or no walk at all.
    """
    roots = [Path(walks)] if isinstance(walks, (str, Path)) else [Path(p) for p in walks]
    found: dict[Path, Path] = {}
    for root in roots:
        if not root.exists():
            raise PdrError(f"{root}: no such walk or folder")
        if is_walk_dir(root):
            found.setdefault(root.resolve(), root)
            continue
        for folder, subdirs, _ in os.walk(root):
            here = Path(folder)
            if is_walk_dir(here):
                found.setdefault(here.resolve(), here)
                subdirs.clear()
            else:
                subdirs[:] = sorted(d for d in subdirs if not d.startswith("."))
    if not found:
        where = ", ".join(str(r) for r in roots)
        raise PdrError(f"no walk found in {where} (a walk is a folder with imu.csv and array.json)")
    return sorted(found.values(), key=lambda p: str(p.resolve()))


def walk_names(paths: Sequence[Path]) -> list[str]:
    """Return unique output names: each path relative to the deepest folder above them all.

    Path separators become ``__``; a name that still repeats gets ``-2``, ``-3``, … appended.
    """
    full = [p.resolve() for p in paths]
    base = Path(os.path.commonpath([p.parent for p in full]))
    names, seen = [], set()
    for p in full:
        name = _NAME_SEP.join(p.relative_to(base).parts)
        unique, i = name, 1
        while unique in seen:
            i += 1
            unique = f"{name}-{i}"
        seen.add(unique)
        names.append(unique)
    return names


def count_samples(path: Path) -> int:
    """Count the samples of a walk directory without reading its table."""
    parquet = path / IMU_FILES["parquet"]
    if parquet.is_file():
        import pyarrow.parquet as pq

        return int(pq.read_metadata(parquet).num_rows)
    lines, last = 0, b"\n"
    with open(path / IMU_FILES["csv"], "rb") as f:
        while chunk := f.read(1 << 20):
            lines += chunk.count(b"\n")
            last = chunk[-1:]
    return max(lines + (last != b"\n") - 1, 0)


def geometry_key(path: Path) -> tuple:
    """Hashable key of a walk's ``array.json``: walks with equal keys can share a batch."""
    geo = read_array(path / "array.json")
    return (geo.n_sensors, *np.round(geo.p_b, 9).ravel(), *np.round(geo.r_sb, 9).ravel())


def discover(walks: str | Path | Sequence[str | Path], out_dir: str | Path) -> list[WalkJob]:
    """List the walks to smooth (:func:`find_walks`) by name, with their output folders."""
    paths = find_walks(walks)
    out_dir = Path(out_dir)
    jobs = [
        WalkJob(p, name, out_dir / name, count_samples(p), geometry_key(p))
        for p, name in zip(paths, walk_names(paths), strict=True)
    ]
    return sorted(jobs, key=lambda j: j.name)


def plan_batches(jobs: Sequence[WalkJob], batch_size: int) -> list[list[WalkJob]]:
    """Group walks by array geometry, then cut each group, sorted by length, into batches.

    Args:
        jobs: the walks.
        batch_size: most walks per batch (>= 1).

    Returns:
        Batches in the order of the groups' first walk, each of one geometry, short walks first.
    """
    if batch_size < 1:
        raise PdrError(f"batch_size must be >= 1, got {batch_size}")
    groups: dict[tuple, list[WalkJob]] = {}
    for job in jobs:
        groups.setdefault(job.geometry, []).append(job)
    batches = []
    for group in groups.values():
        group = sorted(group, key=lambda j: (j.n_samples, j.name))
        batches += [group[i : i + batch_size] for i in range(0, len(group), batch_size)]
    return batches


def shard(jobs: Sequence[WalkJob], world_size: int) -> list[list[WalkJob]]:
    """Deal walks out to ``world_size`` ranks, balancing their total number of samples.

    Longest walk first, each to the rank with the fewest samples so far (ties: lowest rank).
    """
    shards: list[list[WalkJob]] = [[] for _ in range(world_size)]
    load = [0] * world_size
    for job in sorted(jobs, key=lambda j: (-j.n_samples, j.name)):
        r = min(range(world_size), key=lambda i: (load[i], i))
        shards[r].append(job)
        load[r] += job.n_samples
    return [sorted(s, key=lambda j: j.name) for s in shards]


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def finished_status(job: WalkJob) -> str | None:
    """The status of a walk that resume does not redo (:data:`FINISHED`), or None.

    Its files must match its manifest. Outputs that do not (an interrupted write, or outputs of
    a pdr older than the manifest) get a warning naming the walk.
    """
    row = _read_json(job.out / ROW_FILE)
    if row is None or row.get("status") == "error":
        return None
    problem = check_unit(job.out, UNIT_FILES)
    if problem is not None:
        warnings.warn(f"{job.out}: incomplete outputs ({problem}): {job.name} is smoothed again",
                      stacklevel=2)  # fmt: skip
        return None
    report = _read_json(job.out / "report.json") or {}
    status = report.get("status")
    return status if status in FINISHED and row.get("status") == status else None


def is_finished(job: WalkJob) -> bool:
    """Tell whether the walk's outputs are complete and its status is a finished one."""
    return finished_status(job) is not None


def walks_to_do(
    jobs: Sequence[WalkJob], resume: bool, retry_unconverged: bool = False
) -> tuple[list[WalkJob], dict[str, int]]:
    """The walks to smooth, and the statuses of those skipped as finished (status: count).

    Args:
        jobs: the walks.
        resume: skip the finished walks (:func:`finished_status`); False: redo all.
        retry_unconverged: redo the finished walks whose status is in :data:`UNCONVERGED`.
    """
    todo, skipped = [], {}
    for job in jobs:
        status = finished_status(job) if resume else None
        if status is None or (retry_unconverged and status in UNCONVERGED):
            todo.append(job)
        else:
            skipped[status] = skipped.get(status, 0) + 1
    return todo, skipped


def check_outputs(walks: str | Path | Sequence[str | Path], out_dir: str | Path) -> None:
    """Refuse, before any work, an output folder that cannot be written or would hold inputs.

    Raises:
        PdrError: ``out_dir`` is a file, under a file, or not writable; an output file of a
            walk (``OUT/<name>/...``, ``OUT/summary.csv``) is a file of a walk.
    """
    out_dir = Path(out_dir)
    check_output_dir(out_dir)
    paths = find_walks(walks)
    outputs = [out_dir / SUMMARY_FILE] + [
        out_dir / name / f for name in walk_names(paths) for f in (*UNIT_FILES, MANIFEST)
    ]
    refuse_overwriting(outputs, [f for p in paths for f in walk_files(p)])


def walk_metrics(walk: Walk, result: SmoothResult) -> dict[str, float]:
    """Errors of the estimate (:func:`pdr.metrics.evaluate`) as flat summary columns.

    Scalars keep their key (None is left out), per-sensor lists become ``key_0``, ``key_1``, …;
    the walk's bookkeeping and the alignment's parameters are left out. Without a reference only
    the loop closure and the distance remain. A walk that cannot be aligned gets a warning and
    no columns.
    """
    try:
        metrics = evaluate(walk, result.trajectory)
    except ValueError as e:
        warnings.warn(f"{walk.name}: no metrics: {e}", stacklevel=2)
        return {}
    out = {}
    for key, value in metrics.items():
        if key in _NOT_METRICS or value is None:
            continue
        if isinstance(value, list):
            out.update({f"{key}_{i}": float(v) for i, v in enumerate(value)})
        else:
            out[key] = float(value)
    return out


def _error_row(job: WalkJob, message: str) -> dict:
    return {"name": job.name, "samples": job.n_samples, "status": "error", "reason": message,
            "out_dir": str(job.out)}  # fmt: skip


def _write_row(job: WalkJob, row: dict) -> dict:
    write_text_atomic(job.out / ROW_FILE, json.dumps(row, indent=1) + "\n")
    return row


@dataclass
class _Progress:
    """Walks done / total, elapsed and estimated time left, printed to stderr."""

    total: int
    samples_left: int
    label: str = ""
    enabled: bool = True
    done: int = 0
    samples_done: int = 0

    def __post_init__(self) -> None:
        self.start = time.perf_counter()

    def update(self, walks: int, samples: int) -> None:
        self.done += walks
        self.samples_done += samples
        self.samples_left -= samples
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        left = elapsed / self.samples_done * self.samples_left if self.samples_done else math.nan
        print(f"pdr: {self.label}{self.done}/{self.total} walks, {_hms(elapsed)} elapsed, "
              f"~{_hms(left)} left", file=sys.stderr, flush=True)  # fmt: skip


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _smooth_batch(batch: list[WalkJob], options: SmoothOptions) -> dict[str, dict]:
    """Smooth one batch and write each walk's files; user errors become error rows.

    A :class:`PdrError` of the smoother makes every walk of the batch be tried alone, so that
    only the walks at fault fail.

    Returns:
        The summary row of each walk of the batch, by name.
    """
    config = options.config
    walks, stances, ok, rows = [], [], [], {}
    for job in batch:
        try:
            walk = read_walk(job.path)
            stance_input = walk_stance(walk, options.stance, options.soft, config.stance)
        except PdrError as e:
            rows[job.name] = _write_row(job, _error_row(job, str(e)))
            continue
        walks.append(walk)
        stances.append(stance_input)
        ok.append(job)
    if not ok:
        return rows
    start = time.perf_counter()
    try:
        weights = [s.weights for s in stances]
        any_soft = any(s.soft for s in stances)  # a 0/1 mask is the same as weights
        results = smooth_api.smooth(walks, weights, config, soft=any_soft, device=options.device,
                                    dtype=options.dtype)  # fmt: skip
    except PdrError as e:
        if len(ok) == 1:
            rows[ok[0].name] = _write_row(ok[0], _error_row(ok[0], str(e)))
            return rows
        for job in ok:
            rows.update(_smooth_batch([job], options))
        return rows
    wall = time.perf_counter() - start
    for job, walk, stance_input, result in zip(ok, walks, stances, results, strict=True):
        row = {
            "name": job.name,
            "samples": walk.n_samples,
            "duration_s": walk.duration,
            "status": result.status.name.lower(),
            "iterations": result.iterations,
            "final_cost": result.cost_history[-1] if result.cost_history else math.nan,
            "batch_wall_s": wall,
            **walk_metrics(walk, result),
            "reason": result.reason,
            "out_dir": str(job.out),
        }
        write_outputs(job.out, job.path, result, stance_input, config, {ROW_FILE: row})
        rows[job.name] = row
    return rows


def smooth_jobs(
    jobs: Sequence[WalkJob],
    options: SmoothOptions,
    *,
    label: str = "",
    on_batch: Callable[[dict[str, dict]], None] | None = None,
) -> None:
    """Smooth walks batch by batch (see :func:`plan_batches`), writing each walk's outputs.

    Args:
        jobs: the walks (from :func:`discover`).
        options: how (:class:`SmoothOptions`).
        label: prefix of the progress lines (e.g. the rank).
        on_batch: called with the rows of each batch once its walks' files are written.
    """
    clean_leftovers([j.out for j in jobs])
    todo, skipped = walks_to_do(jobs, options.resume, options.retry_unconverged)
    batches = plan_batches(todo, options.batch_size)
    bar = _Progress(len(jobs), sum(j.n_samples for j in todo), label, options.progress)
    bar.done = len(jobs) - len(todo)
    if options.progress:
        print(f"pdr: {label}{len(todo)} walks to smooth in {len(batches)} batch(es) "
              f"({_skipped_text(skipped)})", file=sys.stderr, flush=True)  # fmt: skip
    for batch in batches:
        rows = _smooth_batch(batch, options)
        if on_batch is not None:
            on_batch(rows)
        bar.update(len(batch), sum(j.n_samples for j in batch))


def _skipped_text(skipped: dict[str, int]) -> str:
    """``3 already done: 2 converged, 1 max_iterations (...)`` for the progress line."""
    done = sum(skipped.values())
    if not done:
        return "none already done"
    text = f"{done} already done: " + ", ".join(f"{n} {s}" for s, n in sorted(skipped.items()))
    if any(s in UNCONVERGED for s in skipped):
        text += "; --retry-unconverged redoes those not converged"
    return text


def clean_leftovers(folders: Sequence[Path]) -> None:
    """Remove the temporary files of a killed run from ``folders``, with a warning naming them."""
    removed = [p for folder in folders for p in remove_leftovers(folder)]
    if removed:
        names = ", ".join(str(p) for p in removed[:5])
        more = f" and {len(removed) - 5} more" if len(removed) > 5 else ""
        warnings.warn(f"removed {len(removed)} temporary file(s) of an interrupted run: "
                      f"{names}{more}", stacklevel=2)  # fmt: skip


class _Summary:
    """``summary.csv`` of every walk, rewritten as batches finish (every ``_SUMMARY_EVERY_S``)."""

    def __init__(self, path: Path, jobs: Sequence[WalkJob]):
        self.path = path
        self.rows = {job.name: row for job, row in zip(jobs, read_rows(jobs), strict=True)}
        self.written = time.perf_counter()

    def update(self, rows: dict[str, dict]) -> None:
        self.rows.update(rows)
        if time.perf_counter() - self.written >= _SUMMARY_EVERY_S:
            write_summary(self.path, list(self.rows.values()))
            self.written = time.perf_counter()


def read_rows(jobs: Sequence[WalkJob]) -> list[dict]:
    """Read the walks' summary rows from their ``row.json`` (status ``missing`` where absent)."""
    rows = []
    for job in jobs:
        row = _read_json(job.out / ROW_FILE)
        rows.append(row if row is not None else {**_error_row(job, ""), "status": "missing"})
    return rows


def write_summary(path: str | Path, rows: Sequence[dict]) -> None:
    """Write ``summary.csv`` (atomically): the fixed columns, the metrics, reason, out_dir."""
    fixed = (*SUMMARY_COLUMNS, "reason", "out_dir")
    metrics = list(dict.fromkeys(k for r in rows for k in r if k not in fixed))
    df = pd.DataFrame(list(rows), columns=[*SUMMARY_COLUMNS, *metrics, "reason", "out_dir"])
    df = df.astype({"samples": "Int64", "iterations": "Int64"})  # integers despite error rows
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False, na_rep="NaN")


def _cell(value, spec: str, width: int) -> str:
    missing = value is None or (isinstance(value, float) and math.isnan(value))
    return f"{'-' if missing else format(value, spec):>{width}}"


def format_summary(rows: Sequence[dict], max_rows: int = 30) -> str:
    """Format the summary compactly: the first ``max_rows`` walks and the status counts."""
    present = set().union(*rows)
    metrics = [k for k in _SHOWN_METRICS if k in present]
    head = f"{'walk':<32} {'samples':>7} {'status':<14} {'iter':>4} {'cost':>10} {'wall_s':>7}"
    lines = [head + "".join(f" {m:>14}" for m in metrics)]
    for r in rows[:max_rows]:
        cells = [f"{r['name'][:32]:<32}", _cell(r.get("samples"), "d", 7), f"{r['status']:<14}",
                 _cell(r.get("iterations"), "d", 4), _cell(r.get("final_cost"), ".4g", 10),
                 _cell(r.get("batch_wall_s"), ".1f", 7)]  # fmt: skip
        lines.append(" ".join(cells + [_cell(r.get(m), ".3g", 14) for m in metrics]))
    if len(rows) > max_rows:
        lines.append(f"... {len(rows) - max_rows} more walks")
    counts = pd.Series([r["status"] for r in rows]).value_counts()
    lines.append(f"{len(rows)} walks: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    return "\n".join(lines)


def _finish(out_dir: Path, jobs: Sequence[WalkJob], progress: bool) -> list[dict]:
    rows = read_rows(jobs)
    write_summary(out_dir / SUMMARY_FILE, rows)
    if progress:
        print(format_summary(rows))
        print(f"summary: {out_dir / SUMMARY_FILE}")
    return rows


def _import_fabric():
    """Import Lightning Fabric and its DDP strategy, or say how to install them (PdrError)."""
    try:
        from lightning.fabric import Fabric
        from lightning.fabric.strategies import DDPStrategy
    except ImportError:
        raise PdrError(
            "smoothing on several devices or nodes needs Lightning: install pdr[train] "
            "(pip install 'pdr[train]'), or use devices=1 and num_nodes=1"
        ) from None
    return Fabric, DDPStrategy


def _sharded_worker(fabric, walks, out_dir: Path, options: SmoothOptions) -> list[dict]:
    """Run one rank's share under :meth:`Fabric.launch`; rank 0 writes the summary."""
    rank, world = fabric.global_rank, fabric.world_size
    if fabric.device.type == "cpu" and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // fabric.local_world_size))
    plan = None
    if rank == 0:
        jobs = discover(walks, out_dir)
        clean_leftovers([out_dir])
        todo, skipped = walks_to_do(jobs, options.resume, options.retry_unconverged)
        plan = (jobs, shard(todo, world))
        if options.progress:
            print(f"pdr: {len(jobs)} walks ({_skipped_text(skipped)}), the others dealt out to "
                  f"{world} processes", file=sys.stderr, flush=True)  # fmt: skip
    jobs, shards = fabric.broadcast(plan, src=0)
    label = f"rank {rank}/{world} ({fabric.device}): "
    # the shard holds only walks to do: each rank smooths all of its share
    smooth_jobs(shards[rank], replace(options, device=fabric.device, resume=False), label=label)
    fabric.barrier()
    if rank == 0:
        return _finish(out_dir, jobs, options.progress)
    return read_rows(jobs)


def run_sharded(
    walk_paths: str | Path | Sequence[str | Path],
    out: str | Path,
    *,
    devices: int,
    num_nodes: int = 1,
    accelerator: Literal["auto", "cpu", "cuda", "gpu"] = "auto",
    strategy: Literal["ddp", "ddp_spawn"] = "ddp",
    **options,
) -> list[dict]:
    """Smooth walks sharded over ``devices`` × ``num_nodes`` processes with Lightning Fabric.

    Each rank smooths its share (see :func:`shard`) on ``fabric.device``; rank 0 then writes
    ``summary.csv``. With ``strategy="ddp"`` Fabric starts the other local processes by
    re-running the current command (``sys.argv``), so call this from a script or the ``pdr``
    command, not from an interactive session; ``"ddp_spawn"`` starts them with
    multiprocessing instead. See the module docstring for multi-node launches.

    Args:
        walk_paths: a folder of walks or a list of walk paths.
        out: the output folder (shared by all nodes).
        devices: processes (GPUs, or CPU processes) per node.
        num_nodes: nodes.
        accelerator: ``"cpu"``, ``"cuda"``/``"gpu"`` or ``"auto"``.
        strategy: ``"ddp"`` (subprocesses re-running the command) or ``"ddp_spawn"``.
        **options: the fields of :class:`SmoothOptions` (``device`` is each rank's own).

    Returns:
        The summary rows, on every rank.

    Raises:
        PdrError: Lightning is not installed; see :func:`check_outputs`.
    """
    return _run_sharded(walk_paths, out, SmoothOptions(**options), devices, num_nodes,
                        accelerator, strategy)  # fmt: skip


def _run_sharded(walk_paths, out, options: SmoothOptions, devices: int, num_nodes: int,
                 accelerator: str, strategy: str) -> list[dict]:  # fmt: skip
    check_outputs(walk_paths, out)
    if strategy not in ("ddp", "ddp_spawn"):
        raise PdrError(f"strategy must be 'ddp' or 'ddp_spawn', got {strategy!r}")
    Fabric, DDPStrategy = _import_fabric()
    start_method = "popen" if strategy == "ddp" else "spawn"
    fabric = Fabric(
        accelerator=accelerator, devices=devices, num_nodes=num_nodes,
        strategy=DDPStrategy(start_method=start_method, timeout=_BARRIER_TIMEOUT),
    )  # fmt: skip
    return fabric.launch(_sharded_worker, walk_paths, Path(out), options)


def smooth_many(
    walk_paths_or_dir: str | Path | Sequence[str | Path],
    out_dir: str | Path,
    *,
    devices: int = 1,
    num_nodes: int = 1,
    accelerator: Literal["auto", "cpu", "cuda", "gpu"] = "auto",
    **options,
) -> list[dict]:
    """Smooth many walks and write their outputs and ``OUT/summary.csv`` (module docstring).

    Args:
        walk_paths_or_dir: a folder of walks, one walk, or a list of walk paths.
        out_dir: the output folder; walk ``name`` goes to ``out_dir/name``.
        devices: processes per node; above 1 (or ``num_nodes`` above 1) the run is sharded
            with Lightning Fabric (:func:`run_sharded`) and ``device`` is ignored.
        num_nodes: nodes.
        accelerator: of a sharded run.
        **options: the fields of :class:`SmoothOptions` (``stance``, ``config``, ``soft``,
            ``batch_size``, ``device``, ``dtype``, ``resume``, ``retry_unconverged``,
            ``progress``).

    Returns:
        One row per walk (sorted by name): ``name``, ``samples``, ``duration_s``, ``status``
        (``converged``, ``max_iterations``, ``failed``, or ``error`` with the message in
        ``reason``), ``iterations``, ``final_cost``, ``batch_wall_s``, the metrics of
        :func:`walk_metrics` (reference errors where the walk has a reference, e.g.
        ``ate_rmse_m``, ``armse_2d_m``, ``final_error_m``; loop closure and distance for all),
        ``reason``, ``out_dir``.

    Raises:
        PdrError: no walk found, an unknown stance source, Lightning missing for a sharded run,
            an output folder that cannot be written or would overwrite a walk's file
            (:func:`check_outputs`), a write that fails
            (:class:`~pdr.data.atomic.WriteError`).
    """
    if devices < 1 or num_nodes < 1:
        raise PdrError(f"devices and num_nodes must be >= 1, got {devices} and {num_nodes}")
    options = SmoothOptions(**options)
    if devices > 1 or num_nodes > 1:
        return _run_sharded(walk_paths_or_dir, out_dir, options, devices, num_nodes,
                            accelerator, "ddp")  # fmt: skip
    check_outputs(walk_paths_or_dir, out_dir)
    out_dir = Path(out_dir)
    jobs = discover(walk_paths_or_dir, out_dir)
    clean_leftovers([out_dir])
    summary = _Summary(out_dir / SUMMARY_FILE, jobs)
    smooth_jobs(jobs, options, on_batch=summary.update)
    return _finish(out_dir, jobs, options.progress)
