"""Scores of stance detectors against labels, and the choice of a single best threshold.

Per-sample scores count samples: precision = TP / (TP + FP), recall = TP / (TP + FN),
F1 = 2 TP / (2 TP + FP + FN), stance being the positive class. Where neither the prediction nor
the labels hold any stance, all three are 1; where only one of them does, the undefined ratio is
0. Timing: each labelled stance phase is matched to the predicted phase that overlaps it most;
the onset (offset) error is the time of the predicted phase's first (last) sample minus that of
the labelled one, s. Strides (:func:`stride_recall`): a reference stride time (e.g. the end of a
zero-velocity interval, koroglu's ``strides.csv``) is found where a detected stance sample lies
within :data:`STRIDE_TOLERANCE_S` of it.

``PYSHOE_VALIDATION`` fixes the split of the 38 pyshoe VICON walks used for every detector
comparison in pdr: the walks at positions 0, 5, 10, …, 35 of the sorted directory names.
Calibration (:func:`calibration`): the reliability curve bins the predicted probabilities; the
expected calibration error is the count-weighted mean over bins of |mean p − stance fraction|.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pdr.detect.postprocess import runs

#: Directory names of the pyshoe VICON walks (``shared/data/pyshoe_vicon/*``), sorted.
PYSHOE_WALKS: tuple[str, ...] = tuple(
    sorted(
        """
        2017-11-22-11-22-03 2017-11-22-11-22-46 2017-11-22-11-25-20 2017-11-22-11-26-05
        2017-11-22-11-27-30 2017-11-22-11-28-03 2017-11-22-11-30-14 2017-11-22-11-35-59
        2017-11-22-11-37-47 2017-11-22-11-38-45 2017-11-22-11-40-44 2017-11-22-11-44-47
        2017-11-22-11-49-03 2017-11-22-11-49-29 2017-11-22-11-51-23 2017-11-22-11-52-02
        2017-11-27-11-11-53 2017-11-27-11-12-18 2017-11-27-11-13-10 2017-11-27-11-13-41
        2017-11-27-11-14-52 2017-11-27-11-17-28 2017-11-27-11-19-16 2017-11-27-11-22-22
        2017-11-27-11-24-07 2017-11-27-11-25-12 2017-12-15-17-59-50 2017-12-15-18-00-13
        2017-12-15-18-01-18 2017-12-15-18-01-51 2017-12-15-18-03-05 2018-02-09-11-16-53
        2018-02-09-11-19-39 2018-02-09-11-22-01 2018-02-09-11-32-01 2018-02-22-10-08-52
        2018-02-22-10-10-29 2018-02-22-10-10-56
        """.split()
    )
)
#: s: a reference stride counts as found where a detected stance sample lies this close to it.
STRIDE_TOLERANCE_S = 0.1
#: Validation walks: positions 0, 5, …, 35 of :data:`PYSHOE_WALKS`.
PYSHOE_VALIDATION: tuple[str, ...] = PYSHOE_WALKS[::5]
#: Training walks: the other 30.
PYSHOE_TRAIN: tuple[str, ...] = tuple(n for n in PYSHOE_WALKS if n not in PYSHOE_VALIDATION)
#: Folds of the cross-validation over the training walks (``python -m training crossval``).
CROSSVAL_FOLDS = 5


def crossval_fold(names: Sequence[str], fold: int, folds: int = CROSSVAL_FOLDS) -> tuple[str, ...]:
    """Fold ``fold`` (0 … folds − 1) of the sorted ``names``: every ``folds``-th from ``fold``."""
    if not 0 <= fold < folds:
        raise ValueError(f"fold {fold} is not one of 0 … {folds - 1}")
    return tuple(sorted(names)[fold::folds])


#: The inner validation split of the 30 training walks (fold 2 of 5): model selection of the
#: trajectory fine-tuning (``training/trajectory.py``); never trained on there.
PYSHOE_INNER_VALIDATION: tuple[str, ...] = crossval_fold(PYSHOE_TRAIN, 2)


@dataclass(frozen=True)
class StanceScores:
    """Scores of one predicted stance mask against labels.

    Attributes:
        precision: per-sample precision of stance.
        recall: per-sample recall of stance.
        f1: per-sample F1 of stance.
        onset_error_s: mean |onset error| over matched labelled phases, s (NaN if none).
        offset_error_s: mean |offset error| over matched labelled phases, s (NaN if none).
        n_label_phases: number of labelled stance phases.
        n_pred_phases: number of predicted stance phases.
        n_missed_phases: labelled phases that no predicted phase overlaps.
    """

    precision: float
    recall: float
    f1: float
    onset_error_s: float
    offset_error_s: float
    n_label_phases: int
    n_pred_phases: int
    n_missed_phases: int


def stride_recall(
    t: np.ndarray, stance: np.ndarray, stride_t: np.ndarray, tolerance: float = STRIDE_TOLERANCE_S
) -> tuple[int, int]:
    """``(found, total)``: reference strides with a detected stance sample within ``tolerance``.

    Args:
        t: ``(T,)`` s, the walk's sample times.
        stance: ``(T,)`` bool, the detection.
        stride_t: ``(S,)`` s, the reference stride times.
        tolerance: s.
    """
    ts = np.asarray(t, dtype=float)[np.asarray(stance, dtype=bool)]
    stride_t = np.asarray(stride_t, dtype=float)
    if ts.size == 0:
        return 0, int(stride_t.size)
    i = np.searchsorted(ts, stride_t)
    nearest = np.minimum(np.abs(ts[np.clip(i - 1, 0, ts.size - 1)] - stride_t),
                         np.abs(ts[np.clip(i, 0, ts.size - 1)] - stride_t))  # fmt: skip
    return int(np.sum(nearest <= tolerance)), int(stride_t.size)


def _ratio(num: float, den: float, both_empty: bool) -> float:
    return 1.0 if both_empty else (num / den if den > 0 else 0.0)


def score_stance(t: np.ndarray, stance: np.ndarray, label: np.ndarray) -> StanceScores:
    """Score a predicted stance mask against labels (module docstring).

    Args:
        t: ``(T,)`` s sample times.
        stance: ``(T,)`` bool, predicted stance.
        label: ``(T,)`` bool, labelled stance.
    """
    t = np.asarray(t, dtype=float)
    pred, lab = np.asarray(stance, dtype=bool), np.asarray(label, dtype=bool)
    if not (len(t) == len(pred) == len(lab)):
        raise ValueError(f"lengths differ: t {len(t)}, stance {len(pred)}, label {len(lab)}")
    tp, n_pred, n_lab = float(np.sum(pred & lab)), float(pred.sum()), float(lab.sum())
    empty = n_pred == 0 and n_lab == 0
    precision = _ratio(tp, n_pred, empty)
    recall = _ratio(tp, n_lab, empty)
    f1 = _ratio(2 * tp, n_pred + n_lab, empty)

    ps, pe = runs(pred)
    ls, le = runs(lab)
    onset, offset = [], []
    for s, e in zip(ls, le, strict=True):
        # predicted phases overlapping [s, e): pe > s and ps < e
        i0, i1 = np.searchsorted(pe, s, side="right"), np.searchsorted(ps, e, side="left")
        if i1 <= i0:
            continue
        overlap = np.minimum(pe[i0:i1], e) - np.maximum(ps[i0:i1], s)
        j = i0 + int(np.argmax(overlap))
        onset.append(t[ps[j]] - t[s])
        offset.append(t[pe[j] - 1] - t[e - 1])
    return StanceScores(
        precision=precision,
        recall=recall,
        f1=f1,
        onset_error_s=float(np.mean(np.abs(onset))) if onset else float("nan"),
        offset_error_s=float(np.mean(np.abs(offset))) if offset else float("nan"),
        n_label_phases=len(ls),
        n_pred_phases=len(ps),
        n_missed_phases=len(ls) - len(onset),
    )


def f1_curve(
    scores: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    thresholds: np.ndarray,
    *,
    stance_below: bool = True,
) -> np.ndarray:
    """Mean per-sample F1 over walks of the detector ``score < γ`` for every γ in a grid.

    Args:
        scores: per walk, ``(T_b,)`` statistic (NaN = never stance).
        labels: per walk, ``(T_b,)`` bool labelled stance.
        thresholds: ``(G,)`` thresholds γ.
        stance_below: True: stance where score < γ (classical statistics); False: stance where
            score ≥ γ (probabilities).

    Returns:
        ``(G,)`` mean over walks of the per-sample F1 (same conventions as :func:`score_stance`).
    """
    g = np.asarray(thresholds, dtype=float)
    total = np.zeros(len(g))
    for s, lab in zip(scores, labels, strict=True):
        s, lab = np.asarray(s, dtype=float), np.asarray(lab, dtype=bool)
        ok = np.isfinite(s)
        if stance_below:
            n_pred = np.searchsorted(np.sort(s[ok]), g, side="left")
            tp = np.searchsorted(np.sort(s[ok & lab]), g, side="left")
        else:
            n_pred = np.searchsorted(np.sort(-s[ok]), -g, side="right")
            tp = np.searchsorted(np.sort(-s[ok & lab]), -g, side="right")
        den = n_pred + lab.sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            total += np.where(den > 0, 2 * tp / den, 1.0)
    return total / len(scores)


@dataclass(frozen=True)
class ThresholdChoice:
    """The best single threshold of a detector over a set of labelled walks.

    Attributes:
        threshold: γ maximising the mean per-sample F1.
        mean_f1: that mean F1.
        grid: ``(G,)`` thresholds tried.
        f1: ``(G,)`` mean F1 at each.
    """

    threshold: float
    mean_f1: float
    grid: np.ndarray
    f1: np.ndarray


def best_threshold(
    scores: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    *,
    stance_below: bool = True,
    grid: np.ndarray | None = None,
    n_grid: int = 200,
) -> ThresholdChoice:
    """Pick the threshold that maximises the mean per-sample F1 over walks.

    Args:
        scores: per walk, ``(T_b,)`` statistic or probability.
        labels: per walk, ``(T_b,)`` bool labelled stance.
        stance_below: as in :func:`f1_curve`.
        grid: thresholds to try; default ``n_grid`` log-spaced values between the 0.1 and 99.9
            percentiles of the pooled positive finite scores.
        n_grid: size of the default grid.
    """
    if not scores:
        raise ValueError("best_threshold needs at least one labelled walk")
    if grid is None:
        pooled = np.concatenate([np.asarray(s, dtype=float).ravel() for s in scores])
        pooled = pooled[np.isfinite(pooled) & (pooled > 0)]
        if len(pooled) == 0:
            raise ValueError("no positive finite scores to build a threshold grid from")
        lo, hi = np.percentile(pooled, [0.1, 99.9])
        grid = np.geomspace(lo, max(hi, lo * (1 + 1e-9)), n_grid)
    grid = np.asarray(grid, dtype=float)
    f1 = f1_curve(scores, labels, grid, stance_below=stance_below)
    i = int(np.argmax(f1))
    return ThresholdChoice(threshold=float(grid[i]), mean_f1=float(f1[i]), grid=grid, f1=f1)


def calibration(probs: Sequence[np.ndarray], labels: Sequence[np.ndarray], bins: int = 10) -> dict:
    """Reliability curve and expected calibration error (ECE) of stance probabilities.

    Args:
        probs: per walk ``(T,)`` P(stance) in [0, 1].
        labels: per walk ``(T,)`` bool stance labels.
        bins: equal-width probability bins over [0, 1].

    Returns:
        ``{"ece": float, "bins": [{"p_mean", "stance_fraction", "count"}, …]}`` over the pooled
        samples (bins without samples left out).
    """
    p = np.concatenate([np.asarray(x, dtype=np.float64) for x in probs])
    y = np.concatenate([np.asarray(x, dtype=bool) for x in labels])
    if p.shape != y.shape:
        raise ValueError(f"probabilities {p.shape} and labels {y.shape} differ in length")
    idx = np.minimum((np.clip(p, 0.0, 1.0) * bins).astype(int), bins - 1)
    out, ece = [], 0.0
    for b in range(bins):
        sel = idx == b
        n = int(sel.sum())
        if n:
            pm, frac = float(p[sel].mean()), float(y[sel].mean())
            ece += n * abs(pm - frac)
            out.append({"p_mean": pm, "stance_fraction": frac, "count": n})
    return {"ece": ece / max(p.size, 1), "bins": out}
