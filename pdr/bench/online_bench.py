"""Benchmark of the fixed-lag smoother: accuracy against lag, real-time factor, flat memory.

Run it as ``python -m pdr.bench.online_bench [--only accuracy,speed,long] [--lags 0,0.5,1,2,5]
[--long-minutes 180] [--json OUT] [--plot OUT.png]``. Walks are played back as fast as possible,
in chunks of 0.1 s (:func:`play`), on one torch thread.

* ``accuracy``: on the acceptance walk (``simulate_preset("rectangle", laps=10, seed=1)``,
  MIMU22BT, true stance, ``default.yaml``; metric: ATE), the 8 pyshoe validation walks (the
  shipped learned detector at ``real-single-imu-detected.yaml``'s threshold, that config;
  pyshoe's 2-D ARMSE) and the 5 koroglu hallway walks (same; RMSE at the footprints): per lag
  (strides), the final and the head estimates' errors (medians over walks), next to the batch
  smoother and the EKF with the same stance, and the real-time factor. The datasets are skipped,
  saying so, without the shared data.
* ``speed``: the acceptance walk at the default settings: real-time factor (seconds of data per
  second of wall time), time per update, latency from a sample's arrival to its first estimate
  (in data time: the input that had come in by then, plus the update's compute time).
* ``long`` (only with ``--only long``): a walk of ``--long-minutes`` minutes streamed as
  repeats of a 10-minute simulated walk (it starts and ends standing, so the repeats are one
  continuous walk of the same foot): time per second of data and resident memory per block of
  10 minutes; the last block against the first.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pdr.bench import rss_mib
from pdr.data.trajectory import Trajectory, concatenate
from pdr.data.walk import Walk
from pdr.smooth.config import SmootherConfig
from pdr.smooth.fixed_lag import FixedLagSmoother

LAGS = (0.0, 0.5, 1.0, 2.0, 5.0)
CHUNK_S = 0.1


@dataclasses.dataclass
class Played:
    """A walk streamed through the fixed-lag smoother (:func:`play`).

    Attributes:
        head, final: the estimates at their first update and when they left the window.
        wall_s: wall time of all pushes and the finish.
        latency_s: per sample, data time from its arrival to its first estimate plus the
            compute time of that update.
        update_s: wall time of every push that ran an update.
        status: the estimator's summary status.
    """

    head: Trajectory
    final: Trajectory
    wall_s: float
    latency_s: np.ndarray
    update_s: np.ndarray
    status: str


def play(walk: Walk, stance: np.ndarray, cfg: SmootherConfig, chunk_s: float = CHUNK_S) -> Played:
    """Stream ``walk`` with ``stance`` through a :class:`FixedLagSmoother` in ``chunk_s`` chunks."""
    fl = FixedLagSmoother(walk.array, walk.gravity(cfg.gravity), cfg)
    step = max(1, int(round(chunk_s * walk.rate)))
    heads, finals, latency, updates = [], [], [], []
    total = 0.0
    for i in range(0, walk.n_samples + step, step):
        last = i >= walk.n_samples
        sl = slice(i, min(i + step, walk.n_samples))
        t0 = time.perf_counter()
        if last:
            out = fl.finish()
        else:
            out = fl.push(walk.t[sl], walk.gyr[sl], walk.acc[sl], stance[sl])
        wall = time.perf_counter() - t0
        total += wall
        if out.head is not None:
            heads.append(out.head)
            arrived = walk.t[min(sl.stop, walk.n_samples) - 1]
            latency.append(arrived - out.head.t + wall)
            updates.append(wall)
        if out.final is not None:
            finals.append(out.final)
        if last:
            break
    return Played(concatenate(heads), concatenate(finals), total, np.concatenate(latency),
                  np.asarray(updates), fl.summary().status)  # fmt: skip


def _with_lag(cfg: SmootherConfig, lag: float) -> SmootherConfig:
    return dataclasses.replace(cfg, online=dataclasses.replace(cfg.online, lag=lag))


def _acceptance():
    from pdr.bench.smoother_bench import acceptance_walk

    return acceptance_walk()


def _dataset_walks(dataset: str) -> tuple[list[Walk], list[np.ndarray], SmootherConfig, str]:
    from pdr.bench.datasets import METRIC, load_walks, walk_names, walk_stances
    from pdr.config import load_config
    from pdr.resources import config_path

    cfg = load_config(SmootherConfig, config_path("smoother", "real-single-imu-detected.yaml"))
    names = walk_names(dataset, "val" if dataset == "pyshoe" else "all")
    walks = load_walks(dataset, names)
    masks, _ = walk_stances(walks, "learned", cfg.stance.learned_threshold)
    return walks, [m.astype(np.float64) for m in masks], cfg, METRIC[dataset]


def accuracy(lags: Sequence[float]) -> list[dict]:
    """Per data set and lag: errors of the final and head estimates, batch and EKF beside."""
    from pdr.bench.datasets import median, run_ekf, run_smoother
    from pdr.metrics import evaluate
    from pdr.resources import shared_data_root

    sets = []
    walk = _acceptance()
    sets.append(("acceptance", [walk], [walk.stance.astype(np.float64)], SmootherConfig(),
                 "ate_rmse_m"))  # fmt: skip
    for dataset in ("pyshoe", "koroglu"):
        try:
            sets.append((dataset, *_dataset_walks(dataset)))
        except FileNotFoundError as e:
            print(f"{dataset}: skipped, no shared data ({e}; root {shared_data_root()})")
    rows = []
    for name, walks, stances, cfg, metric in sets:
        batch = run_smoother(walks, stances, cfg, metric)
        ekf = run_ekf(walks, [s > 0.5 for s in stances], metric)
        base = {"data": name, "walks": len(walks), "metric": metric, "ekf_m": median(ekf),
                "batch_m": median([b["smoother_m"] for b in batch]), "ekf_per_walk_m": ekf,
                "batch_per_walk_m": [b["smoother_m"] for b in batch]}  # fmt: skip
        for lag in lags:
            finals, heads, wall, data_s, status = [], [], 0.0, 0.0, []
            for w, s in zip(walks, stances, strict=True):
                p = play(w, s, _with_lag(cfg, lag))
                finals.append(evaluate(w, p.final)[metric])
                heads.append(evaluate(w, p.head)[metric])
                wall += p.wall_s
                data_s += w.duration
                status.append(p.status)
            rows.append({**base, "lag_strides": lag, "final_m": median(finals),
                         "head_m": median(heads), "final_per_walk_m": finals,
                         "realtime_factor": data_s / wall,
                         "not_converged": sum(s != "converged" for s in status)})  # fmt: skip
            r = rows[-1]
            print(f"{name:10s} lag {lag:3g}: final {r['final_m']:.4f} head {r['head_m']:.4f} "
                  f"batch {r['batch_m']:.4f} ekf {r['ekf_m']:.4f} m, "
                  f"{r['realtime_factor']:.1f}x real time", flush=True)  # fmt: skip
    return rows


def speed() -> dict:
    """The acceptance walk at the default settings: real-time factor, update time, latency."""
    walk = _acceptance()
    p = play(walk, walk.stance.astype(np.float64), SmootherConfig())
    out = {"data_s": walk.duration, "wall_s": p.wall_s, "realtime_factor": walk.duration / p.wall_s,
           "updates": len(p.update_s), "update_s_median": float(np.median(p.update_s)),
           "update_s_max": float(p.update_s.max()),
           "latency_s_median": float(np.median(p.latency_s)),
           "latency_s_max": float(p.latency_s.max()), "status": p.status}  # fmt: skip
    print(json.dumps(out, indent=1))
    return out


def long(minutes: float) -> dict:
    """Time per second of data and resident memory per 10-minute block of a long stream."""
    from pdr.sim import simulate_preset

    piece = simulate_preset("random", duration=600.0, seed=4)
    period = piece.t[-1] - piece.t[0] + 1.0 / piece.rate
    cfg = SmootherConfig()
    fl = FixedLagSmoother(piece.array, piece.gravity(), cfg)
    step = int(round(CHUNK_S * piece.rate))
    blocks = []
    repeats = int(np.ceil(minutes / 10.0))
    for r in range(repeats):
        t = piece.t + r * period
        t0 = time.perf_counter()
        for i in range(0, piece.n_samples, step):
            sl = slice(i, i + step)
            fl.push(t[sl], piece.gyr[sl], piece.acc[sl], piece.stance[sl].astype(np.float64))
        wall = time.perf_counter() - t0
        blocks.append({"block": r, "ms_per_s_of_data": 1e3 * wall / period,
                       "rss_mb": rss_mib("VmRSS"), "window": int(fl._n_window)})  # fmt: skip
        print(json.dumps(blocks[-1]), flush=True)
    fl.finish()
    first, last = blocks[0], blocks[-1]
    out = {"minutes": repeats * period / 60.0, "blocks": blocks, "status": fl.summary().status,
           "time_ratio_last_first": last["ms_per_s_of_data"] / first["ms_per_s_of_data"],
           "rss_ratio_last_first": last["rss_mb"] / first["rss_mb"]}  # fmt: skip
    print(json.dumps({k: v for k, v in out.items() if k != "blocks"}))
    return out


def plot(rows: list[dict], path: Path) -> None:
    """Error against lag per data set, the batch smoother and the EKF as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["data"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        rs = [r for r in rows if r["data"] == name]
        lags = [r["lag_strides"] for r in rs]
        ax.plot(lags, [r["final_m"] for r in rs], "o-", label="fixed-lag, final")
        ax.plot(lags, [r["head_m"] for r in rs], "s--", label="fixed-lag, head")
        ax.axhline(rs[0]["batch_m"], color="k", lw=1, label="batch smoother")
        ax.axhline(rs[0]["ekf_m"], color="r", lw=1, label="EKF")
        ax.set(title=f"{name} ({rs[0]['walks']} walk(s))", xlabel="lag (strides)",
               ylabel=f"median {rs[0]['metric']} (m)", yscale="log")  # fmt: skip
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m pdr.bench.online_bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--only", default="accuracy,speed", help="sections, comma-separated")
    ap.add_argument("--lags", default=",".join(f"{x:g}" for x in LAGS), help="strides")
    ap.add_argument("--long-minutes", type=float, default=180.0)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--plot", type=Path, help="error-against-lag figure (PNG)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sections = args.only.split(",")
    unknown = set(sections) - {"accuracy", "speed", "long"}
    if unknown:
        ap.error(f"unknown section(s) {', '.join(sorted(unknown))}")
    out: dict = {"schema": "pdr-online-bench/1"}
    if "accuracy" in sections:
        out["accuracy"] = accuracy([float(x) for x in args.lags.split(",")])
        if args.plot:
            plot(out["accuracy"], args.plot)
    if "speed" in sections:
        out["speed"] = speed()
    if "long" in sections:
        out["long"] = long(args.long_minutes)
    if args.json:
        from pdr.data.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
