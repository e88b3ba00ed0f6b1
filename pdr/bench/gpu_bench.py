"""The smoother on a GPU against the CPU, in float64 and float32: one prepared run (issue 14).

On the GPU machine, from the source tree (no training extra; any Python with torch, numpy,
scipy, pandas, pyyaml)::

    PYTHONPATH=. python -m pdr.bench.gpu_bench --device cuda --json OUT/gpu.json

Sections, in this order, each the whole :func:`pdr.smooth.api.smooth` call (EKF start, LM,
marginals; the device synchronized before the clock stops), true stance:

1. ``check``: a 4 s MIMU22BT walk on the CPU in float64 (the reference) and on the device in
   float64 and float32: max position difference (m), relative cost difference, iterations.
2. ``acceptance``: the acceptance walk of ``pdr bench`` (10 laps, 103 s, MIMU22BT), float64
   and float32: wall s, iterations, ATE (m), peak device memory (MiB).
3. ``array32``: a 40 s walk of the 32-IMU MIMU4444 array, float64 and float32.
4. ``batch``: B walks of 120 s in one call. B comes from a memory model, not a search: the peak
   memory of one such walk (float64, measured first) into 60 % of the device's free memory,
   at most 64. Throughput in seconds of data per second of wall time, float64 and float32.

A section that would start after ``--budget-s`` (default 270 s) is skipped and listed under
``skipped`` (the whole run is meant to stay under 5 minutes). ``--quick`` shrinks every walk
(for a CPU smoke test: ``--device cpu --quick``). The JSON (``pdr-gpu-bench/1``) holds the
device name, torch version and one record per case.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from pdr.bench.smoother_bench import ACCEPTANCE, default_config
from pdr.data.atomic import atomic_path
from pdr.metrics import evaluate
from pdr.sim import simulate_preset
from pdr.smooth.api import smooth
from pdr.smooth.device import sync

SCHEMA = "pdr-gpu-bench/1"
DTYPES = {"float64": torch.float64, "float32": torch.float32}


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mib(device: torch.device) -> float | None:
    """Peak device memory since :func:`_reset_peak`, MiB (None on the CPU: not measured here)."""
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None


def timed_smooth(walks, device: torch.device, dtype: torch.dtype, config) -> dict:
    """Smooth ``walks`` in one call; wall s, iterations, statuses, ATE (m), peak MiB, results."""
    sync(device)
    _reset_peak(device)
    t0 = time.perf_counter()
    results = smooth(walks, None, config, device=device, dtype=dtype)
    sync(device)
    wall = time.perf_counter() - t0
    ate = [evaluate(w, r.trajectory)["ate_rmse_m"] for w, r in zip(walks, results, strict=True)]
    return {
        "wall_s": wall,
        "iterations": max(r.iterations for r in results),
        "status": sorted({r.status.name for r in results}),
        "ate_m": float(np.median(ate)),
        "peak_mib": _peak_mib(device),
        "results": results,
    }


def _record(case: str, dtype: str, walks, out: dict) -> dict:
    seconds = float(sum(w.duration for w in walks))
    rec = {k: v for k, v in out.items() if k != "results"}
    return {"case": case, "dtype": dtype, "walks": len(walks), "data_s": seconds,
            "data_s_per_wall_s": seconds / out["wall_s"], **rec}  # fmt: skip


def section_check(device, config, quick: bool) -> list[dict]:
    """The device against the CPU float64 reference on a short walk."""
    walk = simulate_preset("straight", duration=2.0 if quick else 4.0, seed=0)
    ref = timed_smooth([walk], torch.device("cpu"), torch.float64, config)
    p_ref = ref["results"][0].trajectory.p_l
    cost_ref = ref["results"][0].cost_history[-1]
    out = [_record("check/cpu", "float64", [walk], ref)]
    for name, dtype in DTYPES.items():
        run = timed_smooth([walk], device, dtype, config)
        res = run["results"][0]
        rec = _record(f"check/{device.type}", name, [walk], run)
        rec["max_dp_m"] = float(np.max(np.abs(res.trajectory.p_l - p_ref)))
        rec["cost_rel_diff"] = float(abs(res.cost_history[-1] - cost_ref) / abs(cost_ref))
        out.append(rec)
    return out


def section_walk(case: str, walks, device, config) -> list[dict]:
    """The same walks in float64 and float32 on the device."""
    return [
        _record(case, n, walks, timed_smooth(walks, device, d, config)) for n, d in DTYPES.items()
    ]


def batch_size(peak_one_mib: float | None, device: torch.device, cap: int = 64) -> int:
    """Walks per call from one walk's peak memory: 60 % of the device's free memory (CPU: 4)."""
    if device.type != "cuda" or not peak_one_mib:
        return 4
    free, _ = torch.cuda.mem_get_info(device)
    return int(max(1, min(cap, 0.6 * free / 2**20 // peak_one_mib)))


def section_batch(device, config, quick: bool) -> list[dict]:
    """One 120-s walk (the memory model), then a batch sized from it, float64 and float32."""
    duration = 6.0 if quick else 120.0
    one = [simulate_preset("random", duration=duration, seed=100)]
    first = timed_smooth(one, device, torch.float64, config)
    size = 2 if quick else batch_size(first["peak_mib"], device)
    walks = [simulate_preset("random", duration=duration, seed=100 + i) for i in range(size)]
    return [
        _record("batch/one", "float64", one, first),
        *section_walk("batch", walks, device, config),
    ]


def run(device: torch.device, quick: bool, budget_s: float, log: Callable[[str], None]) -> dict:
    """Every section within the budget; the JSON document."""
    config = default_config()
    start = time.perf_counter()
    sections = {
        "check": lambda: section_check(device, config, quick),
        "acceptance": lambda: section_walk(
            "acceptance",
            [
                simulate_preset(
                    ACCEPTANCE["preset"],
                    laps=1 if quick else ACCEPTANCE["laps"],
                    seed=ACCEPTANCE["seed"],
                )
            ],  # fmt: skip
            device,
            config,
        ),  # fmt: skip
        "array32": lambda: section_walk(
            "array32",
            [
                simulate_preset("random", duration=2.0 if quick else 40.0, seed=7, array="mimu4444")
            ],  # fmt: skip
            device,
            config,
        ),  # fmt: skip
        "batch": lambda: section_batch(device, config, quick),
    }
    records, skipped = [], []
    for name, fn in sections.items():
        if time.perf_counter() - start > budget_s:
            skipped.append(name)
            log(f"{name}: skipped (budget of {budget_s:.0f} s spent)")
            continue
        for rec in fn():
            records.append(rec)
            log(format_record(rec))
    return {
        "schema": SCHEMA,
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor(),
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "quick": quick,
        "records": records,
        "skipped": skipped,
        "total_s": time.perf_counter() - start,
    }


def format_record(r: dict) -> str:
    """One printed line per case."""
    extra = ""
    if "max_dp_m" in r:
        extra = f"  max|Δp| vs CPU float64 {r['max_dp_m']:.2e} m  cost rel {r['cost_rel_diff']:.1e}"
    peak = f"  peak {r['peak_mib']:.0f} MiB" if r["peak_mib"] is not None else ""
    return (
        f"{r['case']:<14} {r['dtype']:<8} {r['walks']:>3} walk(s) {r['data_s']:7.1f} s data  "
        f"{r['wall_s']:7.2f} s wall  {r['data_s_per_wall_s']:6.1f} s/s  it {r['iterations']:>2}  "
        f"ATE {r['ate_m'] * 1e3:7.2f} mm  {','.join(r['status'])}{peak}{extra}"
    )


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, run, print one line per case, write the JSON."""
    parser = argparse.ArgumentParser(
        prog="python -m pdr.bench.gpu_bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--device", default="cuda", help="torch device (default cuda)")
    parser.add_argument("--quick", action="store_true", help="tiny walks: a smoke test")
    parser.add_argument("--budget-s", type=float, default=270.0, help="start no section after")
    parser.add_argument("--json", metavar="FILE", help="write the results here")
    args = parser.parse_args(argv)
    try:
        device = torch.device(args.device)
    except RuntimeError as e:
        print(f"gpu_bench: error: --device {args.device}: {e}", file=sys.stderr)
        return 2
    if device.type == "cuda" and not torch.cuda.is_available():
        print("gpu_bench: error: --device cuda: no CUDA device is available", file=sys.stderr)
        return 2
    result = run(device, args.quick, args.budget_s, lambda s: print(s, flush=True))
    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
