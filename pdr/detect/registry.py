"""One entry point for every stance detector: :func:`detect_stance`.

Detector names: ``"shoe"``, ``"ared"``, ``"amvd"``, ``"mbgtd"`` (classical, numpy; see
:mod:`pdr.detect.classical`), ``"learned"`` (the shipped ONNX model
``models/stance_detector.onnx``) or the path of any ``.onnx`` stance model. Classical detectors
declare stance where their statistic is below the threshold, learned ones where the stance
probability reaches it. A learned detector's threshold is its model
card's unless the caller gives one (``threshold``, or ``learned_threshold``: the smoother
config's ``stance.learned_threshold``, which classical detectors ignore). Where the estimators
need a mask from stance weights (a 0/1 mask or probabilities), it is :func:`stance_mask`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pdr.detect.classical import (
    CLASSICAL_DETECTORS,
    DEFAULTS,
    PYSHOE,
    WINDOW_MODES,
    ClassicalConfig,
    WindowMode,
    classical_statistic,
)
from pdr.detect.postprocess import Postprocess, runs
from pdr.detect.scores import ThresholdChoice, best_threshold
from pdr.errors import PdrError

if TYPE_CHECKING:
    from pdr.data.walk import Walk
    from pdr.detect.onnx_detector import OnnxStanceDetector

DETECTORS: tuple[str, ...] = (*CLASSICAL_DETECTORS, "learned")
LEARNED_MODEL = "stance_detector.onnx"
#: A stance weight above this is stance where a mask is needed (the estimators' start, their
#: 0/1 input, the trajectory's ``stance`` column).
STANCE_CUT = 0.5


def stance_mask(weights):
    """Stance mask (bool) of stance weights (a 0/1 mask or probabilities; array or tensor).

    A sample is stance where its weight exceeds :data:`STANCE_CUT`.
    """
    return weights > STANCE_CUT


@dataclass(frozen=True)
class StanceResult:
    """What a detector found in one walk.

    Attributes:
        stance: ``(T,)`` bool, foot at rest (after any post-processing).
        p_stance: ``(T,)`` stance probability (learned detectors), else None.
        statistic: ``(T,)`` detector statistic (classical detectors), else None.
        detector: the detector's name (or ONNX path).
        threshold: the threshold applied.
    """

    stance: np.ndarray
    p_stance: np.ndarray | None
    statistic: np.ndarray | None
    detector: str
    threshold: float

    @property
    def n_phases(self) -> int:
        """Number of stance phases (runs of stance)."""
        return len(runs(self.stance)[0])

    @property
    def fraction(self) -> float:
        """Fraction of samples in stance."""
        return float(np.mean(self.stance)) if len(self.stance) else 0.0


def classical_config(detector: str, window_mode: WindowMode = "sliding") -> ClassicalConfig:
    """Return the default config of a classical detector in a window mode.

    ``"sliding"`` gives :data:`pdr.detect.classical.DEFAULTS`, ``"pyshoe"`` gives
    :data:`pdr.detect.classical.PYSHOE`.
    """
    if window_mode not in WINDOW_MODES:
        raise PdrError(f"unknown window mode {window_mode!r}; known: {', '.join(WINDOW_MODES)}")
    if detector not in CLASSICAL_DETECTORS:
        raise PdrError(
            f"{detector!r} is not a classical detector; known: {', '.join(CLASSICAL_DETECTORS)}"
        )
    return (DEFAULTS if window_mode == "sliding" else PYSHOE)[detector]


def is_learned(detector: str) -> bool:
    """Whether a detector name is a learned (ONNX) model: its threshold is a probability."""
    return detector == "learned" or detector.endswith(".onnx")


def onnx_path(detector: str) -> Path | None:
    """Return the ONNX model a detector name refers to, or None for a classical detector.

    Raises:
        PdrError: the model file is not there, or the name is no detector.
    """
    if detector == "learned":
        from pdr.resources import model_path

        path = model_path(LEARNED_MODEL)
        if not path.is_file():
            raise PdrError(
                f"the shipped learned stance model is missing ({path}); use a classical "
                "detector or pass the path of an .onnx model"
            )
        return path
    if detector.endswith(".onnx"):
        path = Path(detector)
        if not path.is_file():
            raise PdrError(f"ONNX stance model not found: {path}")
        return path
    if detector in CLASSICAL_DETECTORS:
        return None
    raise PdrError(
        f"unknown detector {detector!r}; use one of {', '.join(DETECTORS)} or a path to an "
        ".onnx model"
    )


def detect_stance(
    walk: Walk,
    detector: str,
    *,
    threshold: float | None = None,
    learned_threshold: float | None = None,
    window: int | None = None,
    window_mode: WindowMode = "sliding",
    config: ClassicalConfig | None = None,
    postprocess: Postprocess | None = None,
) -> StanceResult:
    """Detect the stance phases of a walk.

    Args:
        walk: the walk (any number of sensors).
        detector: ``"shoe"``, ``"ared"``, ``"amvd"``, ``"mbgtd"``, ``"learned"`` or a path
            ending in ``.onnx``.
        threshold: γ, overriding the detector's default (config, or the ONNX model's own).
        learned_threshold: the threshold of a learned detector where ``threshold`` is None
            (the smoother config's ``stance.learned_threshold``; None: the model card's);
            classical detectors ignore it.
        window: W in samples, overriding the config's ``window_s`` (classical detectors).
        window_mode: which default config a classical detector takes when ``config`` is None:
            ``"sliding"`` (pdr) or ``"pyshoe"`` (pyshoe's published detectors).
        config: full parameters of a classical detector (wins over ``window_mode``).
        postprocess: a step applied to the stance mask, e.g.
            ``chain(close_gaps(0.05), min_stance(0.1))`` from :mod:`pdr.detect.postprocess`.

    Returns:
        The :class:`StanceResult`; its ``stance`` may hold no stance at all (callers such as
        ``pdr detect`` warn: the smoother needs stance phases).

    Raises:
        PdrError: on an unknown detector, a missing model or a window longer than the walk.
    """
    if walk.n_samples < 2:
        raise PdrError(f"{walk.name}: a walk of {walk.n_samples} sample(s) is too short to detect")
    if threshold is not None and not np.isfinite(threshold):
        raise PdrError(f"threshold must be a finite number, got {threshold}")
    onnx = onnx_path(detector)
    if onnx is not None and (window is not None or config is not None):
        raise PdrError(f"window and config apply to classical detectors only, not {detector!r}")
    if onnx is not None:
        from pdr.detect.onnx_detector import OnnxStanceDetector

        model = OnnxStanceDetector(onnx)
        p = learned_proba(model, walk)
        given = learned_threshold if threshold is None else threshold
        thr = float(model.threshold if given is None else given)
        stance, statistic = p >= thr, None
    else:
        cfg = config if config is not None else classical_config(detector, window_mode)
        if threshold is not None:
            cfg = replace(cfg, threshold=float(threshold))
        w = cfg.window_samples(walk.rate) if window is None else int(window)
        try:
            statistic = classical_statistic(
                detector,
                walk.gyr,
                walk.acc,
                walk.array.r_sb,
                cfg,
                window=w,
                gravity=walk.gravity(cfg.gravity),
            )
        except ValueError as e:
            raise PdrError(f"{walk.name}: {detector}: {e}") from None
        thr, p = cfg.threshold, None
        with np.errstate(invalid="ignore"):
            stance = statistic < thr
    if postprocess is not None:
        stance = postprocess(walk.t, stance)
    return StanceResult(
        stance=np.asarray(stance, dtype=bool),
        p_stance=p,
        statistic=statistic,
        detector=detector,
        threshold=thr,
    )


def learned_proba(model: OnnxStanceDetector, walk: Walk) -> np.ndarray:
    """``(T,)`` a learned model's stance probability at every sample of ``walk``, at any rate.

    A walk whose median rate is more than :data:`~pdr.detect.onnx_detector.RATE_TOLERANCE` from
    the model's is resampled to the model's rate (:func:`pdr.data.resample.resample`: linear,
    anti-aliased when down-sampling), and the probabilities are interpolated linearly back onto
    the walk's own ``t``, with a warning saying so.
    """
    from pdr.detect.onnx_detector import RATE_TOLERANCE

    gravity = float(walk.meta["gravity"]) if "gravity" in walk.meta else None
    at = walk
    if abs(walk.rate / model.rate_hz - 1.0) > RATE_TOLERANCE:
        from pdr.data.resample import resample

        warnings.warn(
            f"{walk.name}: sampled at {walk.rate:.4g} Hz, the stance model at "
            f"{model.rate_hz:.4g} Hz: it runs on the walk resampled to {model.rate_hz:.4g} Hz "
            "(pdr.data.resample) and its output is interpolated back onto the walk's own t",
            stacklevel=3,
        )
        at = resample(walk, model.rate_hz)
    p = model.predict_proba(at.t, at.gyr, at.acc, walk.array.r_sb, gravity=gravity)
    return np.asarray(p if at is walk else np.interp(walk.t, at.t, p), dtype=np.float32)


def tune_threshold(
    walks: Sequence[Walk],
    detector: str,
    *,
    window: int | None = None,
    window_mode: WindowMode = "sliding",
    config: ClassicalConfig | None = None,
    grid: np.ndarray | None = None,
    n_grid: int = 200,
) -> ThresholdChoice:
    """Find a detector's single threshold that maximises the mean per-sample F1 over walks.

    The statistic (or probability) is computed once per walk; the F1 of every threshold of the
    grid follows from sorting (:func:`pdr.detect.scores.best_threshold`). No post-processing.

    Args:
        walks: labelled walks (``walk.stance`` not None).
        detector: as in :func:`detect_stance`.
        window: W in samples (classical detectors), as in :func:`detect_stance`.
        window_mode: as in :func:`detect_stance`.
        config: as in :func:`detect_stance`.
        grid: thresholds to try; default ``n_grid`` log-spaced values over the scores' range.
        n_grid: size of the default grid.
    """
    scores, labels = [], []
    for w in walks:
        if w.stance is None:
            raise PdrError(f"{w.name}: tune_threshold needs stance labels")
        r = detect_stance(w, detector, window=window, window_mode=window_mode, config=config)
        scores.append(r.statistic if r.statistic is not None else r.p_stance)
        labels.append(w.stance)
    below = onnx_path(detector) is None
    return best_threshold(scores, labels, stance_below=below, grid=grid, n_grid=n_grid)
