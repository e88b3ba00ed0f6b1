"""Post-processing of stance masks: small pure steps composed with :func:`chain`.

Each step maps ``(t, stance) -> stance``, with ``t: (T,)`` s the walk's sample times and
``stance: (T,)`` bool. Durations use the actual timestamps: a run of samples i..j lasts
``t[j + 1] − t[i]`` (each sample stands for the interval up to the next one; the last sample of
the walk for one median sample period), so 20 samples at 200 Hz last 0.1 s.

Example::

    clean = chain(close_gaps(0.05), min_stance(0.1))
    stance = clean(walk.t, stance)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Postprocess = Callable[[np.ndarray, np.ndarray], np.ndarray]


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Find the runs of True in a boolean mask.

    Args:
        mask: ``(T,)`` bool.

    Returns:
        ``(starts, stops)``: index of each run's first sample and one past its last, in order.
    """
    d = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def run_durations(t: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """Return the durations (s) of the runs ``[starts, stops)`` (module docstring)."""
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    edges = np.append(t, t[-1] + dt)
    return edges[stops] - edges[starts]


def _fill(mask: np.ndarray, starts: np.ndarray, stops: np.ndarray, value: bool) -> np.ndarray:
    """Copy of ``mask`` with the (disjoint) runs ``[starts, stops)`` set to ``value``."""
    delta = np.zeros(len(mask) + 1, dtype=np.int64)
    np.add.at(delta, starts, 1)
    np.add.at(delta, stops, -1)
    out = np.array(mask, dtype=bool)
    out[np.cumsum(delta[:-1]) > 0] = value
    return out


def min_stance(seconds: float) -> Postprocess:
    """Make a step that drops stance runs shorter than ``seconds``.

    Args:
        seconds: minimum stance duration, s (≥ 0).
    """
    if seconds < 0:
        raise ValueError(f"min_stance needs a duration ≥ 0 s, got {seconds}")

    def step(t: np.ndarray, stance: np.ndarray) -> np.ndarray:
        starts, stops = runs(stance)
        short = run_durations(t, starts, stops) < seconds
        return _fill(stance, starts[short], stops[short], False)

    return step


def close_gaps(seconds: float) -> Postprocess:
    """Make a step that fills swing runs shorter than ``seconds`` between two stance runs.

    Swing at the start or the end of the walk is kept.

    Args:
        seconds: longest gap to close, s (≥ 0).
    """
    if seconds < 0:
        raise ValueError(f"close_gaps needs a duration ≥ 0 s, got {seconds}")

    def step(t: np.ndarray, stance: np.ndarray) -> np.ndarray:
        stance = np.asarray(stance, dtype=bool)
        starts, stops = runs(~stance)
        inner = (starts > 0) & (stops < len(stance))
        short = inner & (run_durations(t, starts, stops) < seconds)
        return _fill(stance, starts[short], stops[short], True)

    return step


def chain(*steps: Postprocess) -> Postprocess:
    """Compose post-processing steps, applied left to right."""

    def step(t: np.ndarray, stance: np.ndarray) -> np.ndarray:
        out = np.asarray(stance, dtype=bool)
        for s in steps:
            out = s(t, out)
        return out

    return step
