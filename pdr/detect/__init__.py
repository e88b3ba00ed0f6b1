"""Zero-velocity (stance) detection: classical detectors, post-processing, scores, registry.

Importing this package needs numpy only (no torch); the learned detector is loaded on demand.
"""

from pdr.detect.classical import (
    CLASSICAL_DETECTORS,
    DEFAULTS,
    PYSHOE,
    ClassicalConfig,
    amvd,
    ared,
    body_mean,
    classical_statistic,
    mbgtd,
    shoe,
)
from pdr.detect.postprocess import chain, close_gaps, min_stance, runs
from pdr.detect.registry import (
    DETECTORS,
    STANCE_CUT,
    StanceResult,
    classical_config,
    detect_stance,
    stance_mask,
    tune_threshold,
)
from pdr.detect.scores import (
    PYSHOE_INNER_VALIDATION,
    PYSHOE_TRAIN,
    PYSHOE_VALIDATION,
    PYSHOE_WALKS,
    StanceScores,
    ThresholdChoice,
    best_threshold,
    f1_curve,
    score_stance,
)

__all__ = [
    "CLASSICAL_DETECTORS",
    "DEFAULTS",
    "DETECTORS",
    "PYSHOE",
    "PYSHOE_INNER_VALIDATION",
    "PYSHOE_TRAIN",
    "PYSHOE_VALIDATION",
    "PYSHOE_WALKS",
    "STANCE_CUT",
    "ClassicalConfig",
    "StanceResult",
    "StanceScores",
    "ThresholdChoice",
    "amvd",
    "ared",
    "best_threshold",
    "body_mean",
    "chain",
    "classical_config",
    "classical_statistic",
    "close_gaps",
    "detect_stance",
    "f1_curve",
    "mbgtd",
    "min_stance",
    "runs",
    "score_stance",
    "shoe",
    "stance_mask",
    "tune_threshold",
]
