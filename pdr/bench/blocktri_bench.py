"""Benchmark of the block-tridiagonal solve (:mod:`pdr.smooth.blocktri`) against SuperLU.

Run it as ``pdr bench --only solve`` (see :mod:`pdr.cli.cmd_bench`).
The test matrices are random SPD block-tridiagonal ones of the smoother's shape (``n`` = 18 + 6K
tangent dimensions per node, ``N`` nodes, ``B`` walks), strictly block diagonally dominant; the
time of a direct solve does not depend on the values. One "solve" is factorization plus one
right-hand side. Two generic baselines get the same matrix (one walk, float64):

* ``superlu``: ``scipy.sparse`` CSC factored by SuperLU (``splu``) with the natural ordering, the
  fastest ``permc_spec`` for a block-banded matrix (``spsolve``'s default COLAMD is slower). From
  about N = 10,000 at n = 42 SuperLU stops with "Not enough memory" (its 32-bit work space).
* ``banded``: LAPACK's banded Cholesky (``scipy.linalg.solveh_banded``, bandwidth ``2n - 1``).

Groups of cases (``--quick`` uses smaller N and fewer repeats):

* ``vs_scipy``: n = 42, B = 1, float64, N = 8,000 and 22,000: our methods and the baselines on
  the same matrix, the ratios of the medians and the largest difference of the solutions.
* ``scale_n_nodes``: n = 42, B = 1, N = 2,000, 22,000, 120,000 (per-node time should be flat).
* ``scale_batch``: n = 42, N = 2,000, B = 1, 8, 32, float64 and float32, both methods.
* the whole smoother is timed by :mod:`pdr.bench.smoother_bench` (``pdr bench`` runs both).
* ``memory``: peak resident memory and time of one solve in a fresh process, n = 42,
  N = 22,000 and the 32-IMU array n = 210, N = 1,000 (both grow linearly in N: the 40 s walk,
  N = 8,000, needs 8 times that); CPU on Linux only.

JSON written by ``--json FILE`` (schema ``"pdr-bench/1"``)::

    {"schema": "pdr-bench/1",
     "env": {"torch": str, "scipy": str, "threads": int, "device": str, "platform": str,
             "load_average": [float, float, float], "quick": bool},
     "results": [                          # one record per case
       {"group": "vs_scipy" | "scale_n_nodes" | "scale_batch" | "memory",
        "solver": "cr" | "seq" | "superlu" | "banded",
        "n": int, "n_nodes": int, "batch": int, "dtype": "float64" | "float32",
        "repeats": int,
        "median_s": float,                 # wall-clock seconds per solve (factor + 1 rhs)
        "min_s": float,                    # the fastest repeat
        "times_s": [float, ...],           # every repeat
        "cpu_median_s": float,             # process CPU seconds per solve (all threads)
        "cpu_times_s": [float, ...],
        "per_node_us": float,              # cost / (batch · n_nodes) · 1e6, where the cost is
                                           # cpu_median_s on CPU (robust to other processes
                                           # on a shared machine), median_s on a GPU
        "ratio_vs_superlu": float | null,  # superlu cost / this cost (vs_scipy only)
        "ratio_vs_banded": float | null,   # banded cost / this cost (vs_scipy only)
        "max_abs_diff": float | null,      # max |x - x_banded| (vs_scipy only)
        "peak_rss_mb": float | null,       # memory group only: peak resident size of the
                                           # process (problem + solve) minus its size before
        "input_mb": float | null,          # memory group only: diag + sub + rhs
        "detail": dict | null,             # unused here (see pdr.bench.smoother_bench)
        "error": str | null}]}             # set when the case could not run (e.g. out of memory)
"""

from __future__ import annotations

import multiprocessing
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
import torch

from pdr.bench import peak_rss_since, reset_peak_rss
from pdr.errors import PdrError
from pdr.smooth.blocktri import Method, blocktri_cholesky
from pdr.smooth.device import sync

Tensor = torch.Tensor

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class Record:
    """One benchmark case (see the module docstring for the meaning of each field)."""

    group: str
    solver: str
    n: int
    n_nodes: int
    batch: int
    dtype: str
    repeats: int = 0
    median_s: float | None = None
    min_s: float | None = None
    cpu_median_s: float | None = None
    cpu_times_s: list[float] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    per_node_us: float | None = None
    ratio_vs_superlu: float | None = None
    ratio_vs_banded: float | None = None
    max_abs_diff: float | None = None
    peak_rss_mb: float | None = None
    input_mb: float | None = None
    detail: dict | None = None
    error: str | None = None


def random_problem(
    batch: int, n_nodes: int, n: int, dtype: torch.dtype, generator: torch.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    """A random SPD block-tridiagonal system, built in pieces to need no temporary copies.

    ``H[k, k] = M_k M_kᵀ / n + (1 + ‖H[k, k-1]‖_F + ‖H[k+1, k]‖_F) I`` is strictly block
    diagonally dominant (the Frobenius norm bounds the spectral one), hence positive definite.

    Returns:
        ``diag (B, N, n, n)``, ``sub (B, N-1, n, n)`` (entries ~ N(0, 1/n)), ``rhs (B, N, n)``.
    """
    sub = torch.randn(batch, n_nodes - 1, n, n, generator=generator, dtype=dtype) / n**0.5
    norm = torch.zeros(batch, n_nodes + 1, dtype=dtype)
    norm[:, 1:-1] = torch.linalg.matrix_norm(sub)
    diag = torch.empty(batch, n_nodes, n, n, dtype=dtype)
    eye = torch.eye(n, dtype=dtype)
    for lo in range(0, n_nodes, 4096):
        hi = min(lo + 4096, n_nodes)
        m = torch.randn(batch, hi - lo, n, n, generator=generator, dtype=dtype)
        shift = 1.0 + norm[:, lo:hi] + norm[:, lo + 1 : hi + 1]
        diag[:, lo:hi] = m @ m.mT / n + shift[..., None, None] * eye
    rhs = torch.randn(batch, n_nodes, n, generator=generator, dtype=dtype)
    return diag, sub, rhs


def to_csc(diag: Tensor, sub: Tensor) -> scipy.sparse.csc_matrix:
    """The ``(N n) × (N n)`` matrix of one walk (``diag (N, n, n)``, ``sub (N-1, n, n)``)."""
    n_nodes, n = diag.shape[:2]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    k = np.arange(n_nodes)[:, None, None]
    rows = [(k * n + i).ravel(), (k[1:] * n + i).ravel(), (k[:-1] * n + j).ravel()]
    cols = [(k * n + j).ravel(), (k[:-1] * n + j).ravel(), (k[1:] * n + i).ravel()]
    s = sub.numpy().ravel()
    vals = [diag.numpy().ravel(), s, s]
    shape = (n_nodes * n, n_nodes * n)
    coo = scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape
    )
    return coo.tocsc()


def _timed(
    fn: Callable[[], object], repeats: int, device: torch.device
) -> tuple[list[float], list[float], object]:
    """Wall-clock and process CPU seconds of ``repeats`` calls (after a warm-up) and a result."""
    out = fn()
    wall, cpu = [], []
    for _ in range(repeats):
        sync(device)
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        sync(device)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu, out


def _ours(diag: Tensor, sub: Tensor, rhs: Tensor, method: Method) -> Tensor:
    factor = blocktri_cholesky(diag, sub, method)
    return factor.solve(rhs)


def _fill(rec: Record, wall: list[float], cpu: list[float], device: torch.device) -> Record:
    rec.repeats = len(wall)
    rec.times_s, rec.cpu_times_s = wall, cpu
    rec.median_s, rec.min_s = statistics.median(wall), min(wall)
    rec.cpu_median_s = statistics.median(cpu)
    rec.per_node_us = _cost(rec, device) / (rec.batch * rec.n_nodes) * 1e6
    return rec


def _cost(rec: Record, device: torch.device) -> float:
    """The time compared: CPU time on CPU (robust to other processes), else wall-clock."""
    return rec.cpu_median_s if device.type == "cpu" else rec.median_s


def to_banded(diag: Tensor, sub: Tensor) -> np.ndarray:
    """Upper banded storage of one walk's matrix for ``scipy.linalg.solveh_banded``.

    ``ab[u + i - j, j] = H[i, j]`` for ``i <= j <= i + u``, bandwidth ``u = 2n - 1``.
    """
    n_nodes, n = diag.shape[:2]
    u = 2 * n - 1
    ab = np.zeros((u + 1, n_nodes * n))
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    k = np.arange(n_nodes)[:, None, None]
    upper = i <= j
    rows, cols = (k * n + i)[:, upper], (k * n + j)[:, upper]
    ab[u + rows - cols, cols] = diag.numpy()[:, upper]
    rows, cols = k[:-1] * n + j, (k[:-1] + 1) * n + i  # H[k, k+1][a, b] = sub[k][b, a]
    ab[u + rows - cols, cols] = sub.numpy()
    return ab


def bench_vs_scipy(
    n: int, n_nodes: int, repeats: int, device: torch.device, methods: tuple[Method, ...]
) -> list[Record]:
    """Our methods and the two baselines on the same float64 one-walk system."""
    gen = torch.Generator().manual_seed(0)
    diag, sub, rhs = random_problem(1, n_nodes, n, torch.float64, gen)
    b = rhs[0].reshape(-1).numpy()
    ab = to_banded(diag[0], sub[0])
    cpu = torch.device("cpu")
    wall, cpu_s, x_ref = _timed(lambda: scipy.linalg.solveh_banded(ab, b), repeats, cpu)
    banded = _fill(Record("vs_scipy", "banded", n, n_nodes, 1, "float64"), wall, cpu_s, cpu)
    superlu = Record("vs_scipy", "superlu", n, n_nodes, 1, "float64")
    a = to_csc(diag[0], sub[0])
    try:
        wall, cpu_s, _ = _timed(
            lambda: scipy.sparse.linalg.splu(a, permc_spec="NATURAL").solve(b), repeats, cpu
        )
        _fill(superlu, wall, cpu_s, cpu)
    except MemoryError as e:
        superlu.error = f"MemoryError {e}: SuperLU ran out of its work space"
    out = [banded, superlu]
    d, s, g = (t.to(device) for t in (diag, sub, rhs))
    for method in methods:
        wall, cpu_s, x = _timed(lambda m=method: _ours(d, s, g, m), repeats, device)
        rec = _fill(Record("vs_scipy", method, n, n_nodes, 1, "float64"), wall, cpu_s, device)
        # The baselines run on CPU: compare CPU times there, wall-clock against a GPU.
        rec.ratio_vs_banded = _cost(banded, device) / _cost(rec, device)
        if superlu.median_s is not None:
            rec.ratio_vs_superlu = _cost(superlu, device) / _cost(rec, device)
        rec.max_abs_diff = float(np.abs(x.cpu().reshape(-1).numpy() - x_ref).max())
        out.append(rec)
    return out


def bench_case(
    group: str,
    n: int,
    n_nodes: int,
    batch: int,
    dtype: str,
    method: Method,
    repeats: int,
    device: torch.device,
) -> Record:
    """Time one of our solves."""
    gen = torch.Generator().manual_seed(0)
    diag, sub, rhs = (t.to(device) for t in random_problem(batch, n_nodes, n, DTYPES[dtype], gen))
    wall, cpu, _ = _timed(lambda: _ours(diag, sub, rhs, method), repeats, device)
    return _fill(Record(group, method, n, n_nodes, batch, dtype), wall, cpu, device)


def _memory_child(n: int, n_nodes: int, method: Method, threads: int, queue) -> None:
    torch.set_num_threads(threads)
    base = reset_peak_rss()
    gen = torch.Generator().manual_seed(0)
    diag, sub, rhs = random_problem(1, n_nodes, n, torch.float64, gen)
    input_mb = sum(t.numel() * t.element_size() for t in (diag, sub, rhs)) / 2**20
    t0, c0 = time.perf_counter(), time.process_time()
    _ours(diag, sub, rhs, method)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    queue.put((elapsed, cpu, peak_rss_since(base), input_mb))


def bench_memory(n: int, n_nodes: int, method: Method, threads: int) -> Record:
    """One float64 solve in a fresh process: its time and peak resident memory (Linux only)."""
    rec = Record("memory", method, n, n_nodes, 1, "float64")
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_memory_child, args=(n, n_nodes, method, threads, queue))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        rec.error = f"the process ended with status {proc.exitcode} (out of memory?)"
        return rec
    elapsed, cpu, rec.peak_rss_mb, rec.input_mb = queue.get()
    return _fill(rec, [elapsed], [cpu], torch.device("cpu"))


def run_all(quick: bool, threads: int, device: torch.device, log: Callable[[str], None]) -> dict:
    """Every case of the module docstring; returns the JSON-ready result."""
    torch.set_num_threads(threads)
    methods: tuple[Method, ...] = ("cr", "seq") if device.type == "cpu" else ("cr",)
    reps = 3
    results: list[Record] = []

    def add(recs: list[Record]) -> None:
        for r in recs:
            results.append(r)
            log(format_record(r))

    for n_nodes in (2000,) if quick else (8000, 22000):
        add(bench_vs_scipy(42, n_nodes, reps, device, methods))
    for n_nodes in (500, 2000, 8000) if quick else (2000, 22000, 120000):
        r = 1 if n_nodes > 50000 else reps
        add([bench_case("scale_n_nodes", 42, n_nodes, 1, "float64", "cr", r, device)])
    for dtype in ("float64", "float32"):
        for batch in (1, 4) if quick else (1, 8, 32):
            for method in methods:
                n_nodes = 500 if quick else 2000
                r = 1 if batch * n_nodes > 50000 else reps
                add([bench_case("scale_batch", 42, n_nodes, batch, dtype, method, r, device)])
    if device.type == "cpu" and sys.platform.startswith("linux"):
        mem_cases = [(42, 2000, "cr")]
        if not quick:
            mem_cases = [
                (42, 22000, "cr"),
                (42, 22000, "seq"),
                (210, 1000, "cr"),
                (210, 1000, "seq"),
            ]
        add([bench_memory(n, n_nodes, m, threads) for n, n_nodes, m in mem_cases])
    env = {
        "torch": torch.__version__,
        "scipy": scipy.__version__,
        "threads": threads,
        "device": str(device),
        "platform": platform.platform(),
        "load_average": list(os.getloadavg()),
        "quick": quick,
    }
    return {"schema": "pdr-bench/1", "env": env, "results": [asdict(r) for r in results]}


def format_record(r: Record) -> str:
    """One line of the printed table."""
    head = f"{r.group:14s} {r.solver:8s} n={r.n:<4d} N={r.n_nodes:<7d} B={r.batch:<3d} {r.dtype}"
    if r.error is not None:
        return f"{head}  error: {r.error}"
    line = (
        f"{head}  wall {r.median_s:7.3f} s (min {r.min_s:7.3f})  cpu {r.cpu_median_s:7.3f} s"
        f"  {r.per_node_us:6.1f} µs/node"
    )
    if r.ratio_vs_banded is not None:
        line += f"  banded/this {r.ratio_vs_banded:5.2f}×"
    if r.ratio_vs_superlu is not None:
        line += f"  superlu/this {r.ratio_vs_superlu:5.2f}×"
    if r.max_abs_diff is not None:
        line += f"  max|Δx| {r.max_abs_diff:.1e}"
    if r.peak_rss_mb is not None:
        line += f"  peak {r.peak_rss_mb:8.0f} MiB (input {r.input_mb:.0f} MiB)"
    return line


def solve_device(name: str) -> torch.device:
    """``--device`` as a torch device; PdrError where it is unknown or absent."""
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise PdrError(f"--device {name!r}: {e}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise PdrError("--device cuda: no CUDA device is available")
    return device
