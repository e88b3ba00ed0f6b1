"""Cost of the smoother's implicit gradient against its solve, on one walk, in one run.

``python -m pdr.bench.implicit_bench WALK [--config FILE]`` smooths the walk with soft stance
weights (its labels, or the learned detector's probability, scaled into [0.05, 0.95]), then
times :func:`pdr.smooth.implicit.stance_weight_gradient` of a position loss at the optimum and
prints the CPU seconds of the solve, per LM iteration and of the gradient, and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np
import torch

from pdr.bench.smoother_bench import setup
from pdr.config import load_config
from pdr.data.io import read_walk
from pdr.errors import PdrError
from pdr.resources import config_path
from pdr.smooth.config import SmootherConfig
from pdr.smooth.implicit import stance_weight_gradient
from pdr.smooth.solver import levenberg_marquardt


def measure(walk, config: SmootherConfig) -> dict:
    """CPU seconds of the solve and of the gradient at its optimum (one torch thread)."""
    if walk.stance is not None:
        p = np.asarray(walk.stance, dtype=np.float64)
    else:
        from pdr.detect import detect_stance

        p = detect_stance(walk, "learned").p_stance.astype(np.float64)
    w = 0.05 + 0.9 * p
    t0 = time.process_time()
    _, weights, _, x0, problem = setup([walk], config, [w])
    res = levenberg_marquardt(problem, x0, config.solver)
    solve = time.process_time() - t0
    t0 = time.process_time()
    p_l = res.state.p_l.detach().clone().requires_grad_(True)
    ((p_l - p_l.detach().mean(1, keepdim=True)) ** 2).sum().backward()
    grad = stance_weight_gradient(problem, res.state, weights, p_l.grad)
    gradient = time.process_time() - t0
    return {
        "samples": walk.n_samples,
        "iterations": res.iterations[0],
        "status": res.status[0].name,
        "solve_s": solve,
        "per_iteration_s": solve / max(res.iterations[0], 1),
        "gradient_s": gradient,
        "finite": bool(torch.isfinite(grad).all()),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the solve's and the gradient's CPU time on one walk."""
    parser = argparse.ArgumentParser(prog="python -m pdr.bench.implicit_bench", description=__doc__)
    parser.add_argument("walk", help="walk directory")
    parser.add_argument(
        "--config",
        default=str(config_path("smoother", "real-single-imu.yaml")),
        help="smoother YAML (no robust loss; default real-single-imu.yaml)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            walk = read_walk(args.walk)
        r = measure(walk, load_config(SmootherConfig, args.config))
    except (PdrError, ValueError) as e:  # a bad walk or config; a robust loss (ValueError)
        print(f"implicit_bench: error: {e}", file=sys.stderr)
        return 2
    print(
        f"{walk.name}: {r['samples']} samples, {r['iterations']} LM iterations ({r['status']}): "
        f"solve {r['solve_s']:.2f} s CPU, {r['per_iteration_s']:.2f} s per iteration; implicit "
        f"gradient {r['gradient_s']:.2f} s = {r['gradient_s'] / r['per_iteration_s']:.2f} "
        f"iterations, {r['gradient_s'] / r['solve_s']:.3f} of the solve"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
