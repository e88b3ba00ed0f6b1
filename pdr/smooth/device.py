"""Device helpers shared by the smoother's timings and the benchmarks."""

from __future__ import annotations

import torch


def sync(device: torch.device) -> None:
    """Wait until the work queued on ``device`` is done (a no-op on CPU).

    CUDA runs asynchronously: a wall-clock time taken without this measures the launch, not the
    work. Call it before reading the clock on both sides of a timed region.
    """
    if device.type == "cuda":
        torch.cuda.synchronize(device)
