"""Validation scores of the stance network, per walk and averaged over walks.

Per walk: :func:`pdr.detect.scores.score_stance`; over walks: the mean (the convention of pdr's
detector comparisons).
"""

from __future__ import annotations

import warnings

import numpy as np

from pdr.detect.scores import score_stance

SCORE_NAMES = ("f1", "precision", "recall", "onset_error_s", "offset_error_s")


def walk_scores(t: np.ndarray, stance: np.ndarray, label: np.ndarray) -> dict[str, float]:
    """Score one walk: the :data:`SCORE_NAMES` (timing errors in s)."""
    s = score_stance(t, stance, label)
    return {name: float(getattr(s, name)) for name in SCORE_NAMES}


def mean_scores(per_walk: list[dict[str, float]]) -> dict[str, float]:
    """Mean of each score over walks (timing errors: over walks with a matched phase)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN timing
        return {k: float(np.nanmean([s[k] for s in per_walk])) for k in SCORE_NAMES}
