"""Per-sample cost and memory of the streaming learned stance detector, float32 against int8.

``python -m pdr.bench.detector_bench [--models A.onnx B.onnx …] [--seconds 20]
[--memory-minutes 30] [--json OUT]``

One onnxruntime thread (``num_threads=1``; run it with ``OMP_NUM_THREADS=1``). The input is a
simulated 30-s walk at 200 Hz (``pdr.sim.simulate_preset("random")``; K = 1: one IMU, K = 4:
the MIMU22BT array), repeated end to end with continuous time stamps for longer streams.

* **Time**: first the network alone (path ``network``: one onnxruntime run on the feature rows
  that a push of 1 sample or of 0.1 s runs it on). Then for K = 1 and 4, pushes of 1 sample
  and of 0.1 s (20 samples), and two paths: ``uniform`` (regular time stamps:
  :class:`~pdr.detect.onnx_detector.StanceStream` on its own) and ``resampled`` (the time
  stamps jittered by up to 20 % of the period and one sample dropped at 0.5 s, which routes
  the stream through :class:`~pdr.detect.onnx_detector.ResampledStanceStream`). ``--seconds``
  of data with time stamps (``push(gyr, acc, t)``) go into one stream per model, the models
  taking turns push by push (in alternating order, so that all run under the same load of the
  machine). Every push is timed: the CPU time of the thread (``time.thread_time``: what the
  push costs, whatever else runs on the machine) and the wall time; the first second
  (warm-up, the switch to the resampled path) is left out. Printed per push (median, 99th
  percentile) and per sample (mean CPU time / samples per push), with the share of one core
  that a 200-Hz stream takes, and the ratio of each row's per-sample CPU time to the first
  model's (the baseline) in the same rows.
* **Memory**: for each model, K and path, a fresh Python process that imports numpy and
  :mod:`pdr.detect.onnx_detector` only (no torch: what a device runs) streams
  ``--memory-minutes`` of data in 0.1-s pushes and reads its resident set size
  (``/proc/self/statm``) after every minute of data: RSS before the model is loaded, after
  the first minute, at the end, the largest, and the growth from the first minute to the end
  and over the second half (flat: a bounded state); and the smallest and largest size of the
  stream's state (the bytes of the arrays it holds, :func:`state_bytes`) over the minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pdr.bench import rss_mib

RATE = 200.0
WALK_S = 30.0
CHUNKS = {"1 sample": 1, "0.1 s": 20}
PATHS = ("uniform", "resampled")
JITTER = 0.2  # of the period: the resampled path's time stamps


def default_models() -> list[Path]:
    """The shipped float32 model, then its int8 version where it is there."""
    from pdr.resources import model_path

    models = [model_path("stance_detector.onnx"), model_path("stance_detector_int8.onnx")]
    return [m for m in models if m.is_file()]


def simulated(k: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A 30-s walk at 200 Hz: ``t, gyr, acc, r_sb`` (K = 1: one IMU, 4: the MIMU22BT array)."""
    from pdr.sim import simulate_preset

    array = "single" if k == 1 else "mimu22bt"
    w = simulate_preset("random", duration=WALK_S, seed=seed, rate=RATE, array=array)
    if w.gyr.shape[1] != k:
        raise ValueError(f"the {array} preset has {w.gyr.shape[1]} IMUs, not {k}")
    return {"t": w.t - w.t[0], "gyr": w.gyr, "acc": w.acc, "r_sb": w.array.r_sb}


def tiled(walk: dict[str, np.ndarray], i: int, n: int, jitter: float = 0.0):
    """Samples ``i .. i + n`` of the walk repeated end to end: ``(gyr, acc, t)``.

    ``jitter`` (a fraction of the period): the time stamps get a fixed pseudo-random offset of
    up to that much, and from 0.5 s on they are one period later (a dropped sample, which
    switches a :class:`~pdr.detect.onnx_detector.StanceStream` to the resampled path).
    """
    m = len(walk["t"])
    idx = np.arange(i, i + n)
    t = idx / RATE
    if jitter:
        t = t + (jitter * np.sin(idx * 2.3999632297286535) + (idx >= RATE // 2)) / RATE
    return walk["gyr"][idx % m], walk["acc"][idx % m], t


def _summary(cpu: list[float], wall: list[float], sizes: list[int], warm: int) -> dict:
    cpu_a, wall_a, n = np.array(cpu[warm:]), np.array(wall[warm:]), np.array(sizes[warm:])
    per_sample = float(cpu_a.sum() / n.sum())
    return {
        "pushes": int(len(cpu_a)),
        "push_cpu_median_ms": 1e3 * float(np.median(cpu_a)),
        "push_cpu_p99_ms": 1e3 * float(np.quantile(cpu_a, 0.99)),
        "push_wall_median_ms": 1e3 * float(np.median(wall_a)),
        "per_sample_cpu_us": 1e6 * per_sample,
        "core_share_at_200hz": per_sample * RATE,
    }


def time_streams(dets: Sequence, walk: dict, chunk: int, path: str, seconds: float) -> list[dict]:
    """Stream ``seconds`` of the walk in pushes of ``chunk`` samples into one stream per model.

    The models take turns push by push (in alternating order), so that they run under the same
    conditions of the machine; the first second (warm-up) is left out of the timings.
    """
    n = int(seconds * RATE)
    streams = [d.stream(walk["r_sb"], rate_hz=RATE) for d in dets]
    jitter = JITTER if path == "resampled" else 0.0
    cpu, wall, sizes = [[] for _ in dets], [[] for _ in dets], []
    for j, i in enumerate(range(0, n, chunk)):
        g, a, t = tiled(walk, i, min(chunk, n - i), jitter)
        sizes.append(len(t))
        order = range(len(dets)) if j % 2 == 0 else reversed(range(len(dets)))
        for m in order:
            c0, w0 = time.thread_time(), time.perf_counter()
            streams[m].push(g, a, t)
            cpu[m].append(time.thread_time() - c0)
            wall[m].append(time.perf_counter() - w0)
    rows = []
    for m, s in enumerate(streams):
        s.flush()
        if s.resampled != (path == "resampled"):
            raise RuntimeError(f"the {path} run did not take the {path} path")
        rows.append({**_summary(cpu[m], wall[m], sizes, int(RATE // chunk)),
                     "latency_s": float(s.latency_s)})  # fmt: skip
    return rows


def time_network(dets: Sequence, chunk: int, seconds: float) -> list[dict]:
    """The network alone, as a push of ``chunk`` samples runs it; models in turns.

    It runs on ``receptive_field - 1 + chunk`` feature rows (random values: its cost does not
    depend on them).
    """
    rng = np.random.default_rng(0)
    x = rng.standard_normal((dets[0].receptive_field - 1 + chunk, 8)).astype(np.float32)
    pushes = int(seconds * RATE / chunk)
    cpu, wall = [[] for _ in dets], [[] for _ in dets]
    for j in range(pushes):
        for m in range(len(dets)) if j % 2 == 0 else reversed(range(len(dets))):
            c0, w0 = time.thread_time(), time.perf_counter()
            dets[m].run(x)
            cpu[m].append(time.thread_time() - c0)
            wall[m].append(time.perf_counter() - w0)
    warm = int(RATE // chunk)
    return [{**_summary(cpu[m], wall[m], [chunk] * pushes, warm), "latency_s": None}
            for m in range(len(dets))]  # fmt: skip


def timing(models: Sequence[Path], seconds: float) -> list[dict]:
    """The timing rows (see the module docstring), the first model the baseline."""
    from pdr.detect.onnx_detector import OnnxStanceDetector

    dets = [OnnxStanceDetector(m, num_threads=1) for m in models]
    rows = []

    def add(k: int | None, path: str, chunk_name: str, results: list[dict]) -> None:
        base = results[0]["per_sample_cpu_us"]
        for model, r in zip(models, results, strict=True):
            rows.append({"model": model.name, "K": k, "path": path, "push": chunk_name, **r,
                         "ratio_to_baseline": r["per_sample_cpu_us"] / base})  # fmt: skip

    for chunk_name, chunk in CHUNKS.items():
        add(None, "network", chunk_name, time_network(dets, chunk, seconds))
    for k in (1, 4):
        walk = simulated(k)
        for path in PATHS:
            for chunk_name, chunk in CHUNKS.items():
                add(k, path, chunk_name, time_streams(dets, walk, chunk, path, seconds))
    return rows


def state_bytes(obj) -> int:
    """Bytes of the arrays a stream holds (its own state and its parts', not the model's)."""
    total = 0
    for key, v in vars(obj).items():
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif key != "_det" and type(v).__module__ == "pdr.detect.onnx_detector":
            total += state_bytes(v)
    return total


def memory_child(model: str, walk_npz: str, minutes: float, path: str = "uniform") -> dict:
    """In a fresh process: stream ``minutes`` of the walk in 0.1-s pushes, RSS each minute."""
    from pdr.detect.onnx_detector import OnnxStanceDetector

    with np.load(walk_npz) as z:
        walk = {k: z[k] for k in z.files}
    rss = [rss_mib("VmRSS")]  # before the model is loaded
    det = OnnxStanceDetector(model, num_threads=1)
    s = det.stream(walk["r_sb"], rate_hz=RATE)
    chunk, per_min = CHUNKS["0.1 s"], int(60 * RATE)
    n = int(minutes * 60 * RATE)
    jitter = JITTER if path == "resampled" else 0.0
    out = 0
    state = []
    for i in range(0, n, chunk):
        out += len(s.push(*tiled(walk, i, min(chunk, n - i), jitter)))
        if (i + chunk) % per_min == 0:
            rss.append(rss_mib("VmRSS"))
            state.append(state_bytes(s))
    out += len(s.flush())
    if out != n or s.resampled != (path == "resampled"):
        raise RuntimeError(f"{out} probabilities for {n} samples, resampled: {s.resampled}")
    return {
        "minutes": minutes,
        "samples": n,
        "rss_before_model_mib": rss[0],
        "rss_after_1_min_mib": rss[1],
        "rss_end_mib": rss[-1],
        "rss_max_mib": max(rss),
        "growth_after_1_min_mib": rss[-1] - rss[1],
        "growth_second_half_mib": rss[-1] - rss[(len(rss) + 1) // 2],
        "rss_per_minute_mib": rss[1:],
        "state_bytes_min_max": [min(state), max(state)],
    }


def memory(models: Sequence[Path], minutes: float) -> list[dict]:
    """One fresh process per model, K and path (see the module docstring)."""
    rows = []
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        for k in (1, 4):
            npz = Path(tmp) / f"walk{k}.npz"
            np.savez(npz, **simulated(k))
            for path in PATHS:
                for model in models:
                    cmd = [sys.executable, "-m", "pdr.bench.detector_bench", "--memory-child",
                           str(model), str(npz), str(minutes), path]  # fmt: skip
                    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
                    if res.returncode != 0:
                        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr}")
                    rows.append({"model": model.name, "K": k, "path": path,
                                 **json.loads(res.stdout)})  # fmt: skip
    return rows


def format_timing(rows: list[dict]) -> str:
    """The timing rows as a table."""
    lines = [f"{'model':<28} {'K':>2} {'path':<10} {'push':<9} {'CPU/push med':>12} {'p99':>8} "
             f"{'wall med':>9} {'CPU/sample':>11} {'core@200Hz':>10} {'ratio':>6}"]  # fmt: skip
    for r in rows:
        lines.append(
            f"{r['model']:<28} {r['K'] or '-':>2} {r['path']:<10} {r['push']:<9} "
            f"{r['push_cpu_median_ms']:>9.3f} ms {r['push_cpu_p99_ms']:>5.3f} ms "
            f"{r['push_wall_median_ms']:>6.3f} ms {r['per_sample_cpu_us']:>8.1f} us "
            f"{100 * r['core_share_at_200hz']:>9.1f}% {r['ratio_to_baseline']:>6.2f}"
        )
    return "\n".join(lines)


def format_memory(rows: list[dict]) -> str:
    """The memory rows as a table."""
    lines = [f"{'model':<28} {'K':>2} {'path':<10} {'min':>4} {'RSS no model':>12} "
             f"{'RSS 1 min':>10} {'RSS end':>9} {'max':>9} {'growth':>8} "
             f"{'2nd half':>9} {'state bytes':>13}"]  # fmt: skip
    for r in rows:
        lines.append(
            f"{r['model']:<28} {r['K']:>2} {r['path']:<10} {r['minutes']:>4g} "
            f"{r['rss_before_model_mib']:>8.1f} MiB"
            f" {r['rss_after_1_min_mib']:>6.1f} MiB {r['rss_end_mib']:>5.1f} MiB"
            f" {r['rss_max_mib']:>5.1f} MiB {r['growth_after_1_min_mib']:>+4.1f} MiB"
            f" {r['growth_second_half_mib']:>+5.1f} MiB"
            f" {r['state_bytes_min_max'][0]:>6d}-{r['state_bytes_min_max'][1]:<6d}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m pdr.bench.detector_bench", description=__doc__)
    ap.add_argument("--models", type=Path, nargs="+", help="the first is the baseline "
                    "(default: models/stance_detector.onnx, then its int8 version)")  # fmt: skip
    ap.add_argument("--seconds", type=float, default=20.0, help="data streamed per timing row")
    ap.add_argument("--memory-minutes", type=float, default=30.0, help="0: no memory runs")
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--memory-child", nargs=4, metavar=("MODEL", "NPZ", "MIN", "PATH"),
                    help=argparse.SUPPRESS)  # fmt: skip
    args = ap.parse_args(argv)
    if args.memory_child:
        model, npz, minutes, path = args.memory_child
        print(json.dumps(memory_child(model, npz, float(minutes), path)))
        return 0
    models = args.models or default_models()
    if not models:
        ap.error("no model: pass --models")
    missing = [str(m) for m in models if not Path(m).is_file()]
    if missing:
        ap.error(f"no such model file: {', '.join(missing)}")
    if not args.seconds > 1.0:
        ap.error(f"--seconds must be > 1 (the first second warms up), got {args.seconds:g}")
    if 0.0 < args.memory_minutes < 1.0:
        ap.error(
            f"--memory-minutes must be 0 (no memory runs) or >= 1, got {args.memory_minutes:g}"
        )
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text()
                .splitlines() if ln.startswith("model name")), "?")  # fmt: skip
    print(f"{started}, {cpu}, {os.cpu_count()} cores, one onnxruntime thread")
    rows = timing(models, args.seconds)
    print(f"\nper push, {args.seconds:g} s of 200-Hz data per row (ratio: per-sample CPU time "
          f"against {models[0].name}, same K, path and push)")  # fmt: skip
    print(format_timing(rows))
    mem = []
    if args.memory_minutes > 0:
        mem = memory(models, args.memory_minutes)
        print(f"\nmemory: {args.memory_minutes:g} min of data in 0.1-s pushes, fresh process each")
        print(format_memory(mem))
    if args.json is not None:
        from pdr.data.atomic import write_text_atomic

        result = {"schema": "pdr-detector-bench/1", "started": started, "cpu": cpu,
                  "models": [str(m) for m in models], "timing": rows, "memory": mem}  # fmt: skip
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
