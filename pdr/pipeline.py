"""One walk, start to end: its stance → the smoother (or the EKF) → its output unit.

The stages, each used by ``pdr smooth WALK`` (:func:`smooth_walk`) and by the many-walk
scheduler (:mod:`pdr.scaleout`, which batches the middle stage):

* :func:`walk_stance`: the smoother's stance input (labels, a ``stance.csv``, a detector's mask
  or probabilities), with the smoother config's ``stance.learned_threshold`` and
  ``stance.learned_soft`` applied to a learned detector (:func:`pdr.detect.registry.detect_stance`).
* :func:`pdr.smooth.api.smooth` (or :func:`pdr.ekf.ekf_trajectory` with ``method="ekf"``).
* :func:`write_outputs`: ``trajectory.csv`` and ``report.json`` (:func:`smoother_report`),
  written as one unit with ``manifest.json`` (:func:`pdr.data.atomic.write_unit`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pdr.config import to_dict
from pdr.data.atomic import write_text_atomic, write_unit
from pdr.data.io import json_text
from pdr.data.results import read_stance, write_trajectory
from pdr.data.walk import Walk
from pdr.detect.registry import detect_stance, is_learned, stance_mask
from pdr.errors import PdrError
from pdr.smooth.api import SmoothResult, smooth
from pdr.smooth.config import SmootherConfig, StanceModel
from pdr.smooth.solver import IterationInfo


@dataclass(frozen=True)
class StanceInput:
    """What the smoother gets as a walk's stance.

    Attributes:
        weights: ``(T,)`` 0/1 mask, or stance probabilities with ``soft``.
        described: where it came from (``"labels"``, ``"detector shoe"``), for report.json.
        fraction: fraction of samples in stance.
        soft: whether ``weights`` are probabilities.
    """

    weights: np.ndarray
    described: str
    fraction: float
    soft: bool = False


def walk_stance(
    walk: Walk, stance: str | None, soft: bool, settings: StanceModel | None = None
) -> StanceInput:
    """Return the stance input of a walk for the smoother (as ``pdr smooth`` picks it).

    Args:
        walk: the walk.
        stance: ``"labels"`` (the walk's own), a ``stance.csv`` of this walk, a detector name
            or ``.onnx`` path, or None: labels where the walk has them, else ``"learned"``.
        soft: give the detector's stance probabilities instead of its mask.
        settings: the smoother config's ``stance`` (None: defaults): a learned detector's
            mask is at its ``learned_threshold`` (None: the card's; classical detectors keep
            theirs), and with ``learned_soft`` it gives its probabilities, as ``soft`` does.

    Raises:
        PdrError: labels asked for but absent, no stance sample at all, ``soft`` without
            probabilities, a detector error.
    """
    settings = settings or StanceModel()
    source = stance or ("labels" if walk.stance is not None else "learned")
    if source == "labels":
        if walk.stance is None:
            raise PdrError(f"{walk.name} has no stance labels: choose a stance detector")
        mask, p, described = np.asarray(walk.stance, bool), None, "labels"
    elif source.lower().endswith(".csv"):
        mask, p = read_stance(source, walk)
        described = f"file {source}"
    else:
        res = detect_stance(walk, source, learned_threshold=settings.learned_threshold)
        mask, p = res.stance, res.p_stance
        soft = soft or (settings.learned_soft and is_learned(source))
        described = f"detector {source} (threshold {res.threshold:.4g})"
    if not mask.any():
        raise PdrError(
            f"{walk.name}: the stance ({described}) holds no stance phase at all; the smoother "
            "needs zero-velocity samples"
        )
    if soft and p is None:
        raise PdrError(f"soft stance needs probabilities; {described} gives a 0/1 mask only")
    return StanceInput(p if soft else mask, described, float(mask.mean()), soft)


def smoother_report(
    walk_path: Path, result: SmoothResult, stance: StanceInput, config: SmootherConfig
) -> dict:
    """The content of a walk's ``report.json``."""
    return {
        "walk": str(walk_path), "method": "smoother", "stance": stance.described,
        "soft": stance.soft, "stance_fraction": stance.fraction,
        "status": result.status.name.lower(), "reason": result.reason,
        "iterations": result.iterations, "cost_history": result.cost_history,
        "timings_s": result.timings, "determined": result.determined, "robust": result.robust,
        "dropped_sensors": result.dropped_sensors, "unobserved_gaps": result.unobserved_gaps,
        "config": to_dict(config),
    }  # fmt: skip


def _json_writer(obj: dict, name: str) -> Callable[[Path], None]:
    """A writer of ``obj`` as the JSON file ``name``.

    The text is made now: a value JSON cannot hold stops the unit before any file is written.
    """
    text = json_text(obj, name)
    return lambda path: write_text_atomic(path, text)


def write_result_unit(
    out: Path, trajectory, report: dict, extra: Mapping[str, dict] | None = None
) -> None:
    """Write ``trajectory.csv``, ``report.json`` (and the ``extra`` JSON files) as one unit."""
    writers = {"trajectory.csv": lambda path: write_trajectory(path, trajectory),
               "report.json": _json_writer(report, "report.json")}  # fmt: skip
    writers.update({name: _json_writer(obj, name) for name, obj in (extra or {}).items()})
    write_unit(out, writers)


def write_outputs(
    out: Path,
    walk_path: Path,
    result: SmoothResult,
    stance: StanceInput,
    config: SmootherConfig,
    extra: Mapping[str, dict] | None = None,
) -> None:
    """Write one walk's smoother ``trajectory.csv`` and ``report.json`` as one unit."""
    write_result_unit(out, result.trajectory, smoother_report(walk_path, result, stance, config),
                      extra)  # fmt: skip


def smooth_walk(
    walk: Walk,
    walk_path: Path,
    out: Path,
    *,
    stance: str | None,
    soft: bool,
    config: SmootherConfig,
    method: str = "smoother",
    device: torch.device | str | None = None,
    callback: Callable[[IterationInfo], None] | None = None,
) -> tuple[SmoothResult | None, StanceInput]:
    """Smooth (or filter) one walk and write its output unit to ``out`` (``pdr smooth WALK``).

    Args:
        walk: the walk, read from ``walk_path`` (named in report.json).
        walk_path: its folder.
        out: the output folder.
        stance: see :func:`walk_stance`.
        soft: see :func:`walk_stance`.
        config: the smoother's settings (the EKF takes its ``gravity`` and ``stance``).
        method: ``"smoother"`` or ``"ekf"`` (:func:`pdr.ekf.ekf_trajectory`, status
            ``filtered``).
        device: torch device of the smoother.
        callback: called after every smoother iteration.

    Returns:
        The smoother's result (None for the EKF) and the stance input used.
    """
    stance_input = walk_stance(walk, stance, soft, config.stance)
    if method == "ekf":
        from pdr.ekf import ekf_trajectory

        w, soft = stance_input.weights, stance_input.soft
        traj = ekf_trajectory(
            walk, w if soft else stance_mask(w), gravity=walk.gravity(config.gravity), soft=soft
        )
        report = {"walk": str(walk_path), "method": "ekf", "stance": stance_input.described,
                  "stance_fraction": stance_input.fraction, "status": "filtered"}  # fmt: skip
        write_result_unit(out, traj, report)
        return None, stance_input
    (result,) = smooth([walk], [stance_input.weights], config, soft=stance_input.soft,
                       device=device, callback=callback)  # fmt: skip
    write_outputs(out, walk_path, result, stance_input, config)
    return result, stance_input
