"""What an online estimator offers the stream driver (``pdr stream``): samples in, estimates out.

An online estimator takes the readings of one walk in time order, a chunk at a time, with the
stance of every sample (the detector's look-ahead is the driver's business: it pushes a sample
once its stance is known). Each call returns the estimates that became available:

* ``head``: samples whose estimate is available for the first time (each sample once, in time
  order), e.g. the newest samples of a fixed-lag window after an update, or every sample of a
  filter;
* ``final``: samples whose estimate is final (they left the window; for a filter the same rows
  as ``head``), each sample once, in time order.

Both are :class:`pdr.data.trajectory.Trajectory` rows (L frame, z up; the standard deviations
by their column names of the trajectory format) or None when there is nothing new. numpy only:
the torch-free core runs the EKF through this interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pdr.data.trajectory import Trajectory


@dataclass
class OnlineUpdate:
    """Estimates that became available in one call (see the module docstring)."""

    head: Trajectory | None = None
    final: Trajectory | None = None


@dataclass
class OnlineSummary:
    """How an online run went, for report.json.

    Attributes:
        status: ``"converged"`` when every update met its stopping rule, ``"max_iterations"``
            when some update stopped at its iteration bound, ``"failed"`` on a non-finite
            estimate (the driver exits with the non-convergence status for these two,
            docs/cli.md); ``"filtered"`` for a filter (no iterations), as ``pdr smooth
            --method ekf`` reports it.
        updates: number of updates (estimator solves).
        details: further counts by name (iterations, unconverged updates, ...).
    """

    status: str = "converged"
    updates: int = 0
    details: dict = field(default_factory=dict)


class OnlineEstimator(Protocol):
    """An estimator fed sample chunks of one walk in time order."""

    def push(
        self, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, stance: np.ndarray
    ) -> OnlineUpdate:
        """Add samples; returns the estimates that became available.

        ``t (n,)`` s strictly increasing (after the previous chunk's), ``gyr``/``acc``
        ``(n, K, 3)`` rad/s, m/s² in S_i (NaN = not measured), ``stance (n,)`` in [0, 1] (a 0/1
        mask or a probability).
        """
        ...

    def finish(self) -> OnlineUpdate:
        """End of input: every sample not yet final comes out as final (head too if pending)."""
        ...

    def summary(self) -> OnlineSummary:
        """The run's status and counts so far."""
        ...
