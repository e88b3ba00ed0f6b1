"""The stance of streamed samples, causally: labels, the learned detector, a classical detector.

Every provider takes the samples in order (:meth:`push`) and returns the stance weights of the
oldest samples whose stance is known (in order, each sample once; :meth:`flush` gives the rest
at the end of the input). Its ``lookahead_s`` says how far behind the newest sample a decision
comes out: the driver pushes a sample to the estimator once its weight is out, so this is part
of the latency.

* :class:`LabelStance`: the input's ``stance`` column, at once.
* :class:`LearnedStance`: the ONNX detector's streaming inference
  (:meth:`pdr.detect.onnx_detector.OnnxStanceDetector.stream`, any rate; the same
  probabilities as the whole-walk detector), thresholded at the card's threshold (or the given
  one), or with ``soft`` the probabilities themselves.
* :class:`ClassicalStance`: SHOE, ARED, AMVD or MBGTD (:mod:`pdr.detect.classical`, pdr's
  sliding windows of W samples, W//2 before the sample) on a buffer: a sample's statistic is
  out once the ``W - 1 - W//2`` samples after it are in (its half-window look-ahead), and it
  equals the whole-walk statistic (near the walk's end the window is shifted inwards, as there).
"""

from __future__ import annotations

import numpy as np

from pdr.data.walk import ArrayGeometry
from pdr.errors import PdrError
from pdr.stream.sources import Samples


class LabelStance:
    """The input's own stance labels (``--stance labels``); no look-ahead."""

    lookahead_s = 0.0
    described = "labels"

    def __init__(self, name: str):
        self._name = name

    def push(self, s: Samples) -> np.ndarray:
        """The labels of ``s`` as weights 0/1.

        Raises:
            PdrError: the input has no ``stance`` column.
        """
        if s.stance is None:
            raise PdrError(f"{self._name} has no stance column: choose a stance detector "
                           "(--detector) instead of --stance labels")  # fmt: skip
        return np.asarray(s.stance, dtype=np.float64)

    def flush(self) -> np.ndarray:
        """Nothing is pending."""
        return np.zeros(0)


def check_learned_threshold(threshold: float) -> float:
    """A learned detector's threshold on the probability, in (0, 1); else :class:`PdrError`."""
    if not 0.0 < threshold < 1.0:
        raise PdrError(f"a learned detector's threshold must be in (0, 1), got {threshold}")
    return float(threshold)


def check_classical_threshold(threshold: float) -> float:
    """A classical detector's threshold γ, positive and finite; else :class:`PdrError`."""
    if not (np.isfinite(threshold) and threshold > 0):
        raise PdrError(f"threshold must be a positive number, got {threshold}")
    return float(threshold)


class LearnedStance:
    """The learned detector, streamed.

    Args:
        detector: ``"learned"`` (the shipped model) or the path of an ``.onnx`` model.
        array: the geometry.
        rate_hz: the input's nominal rate, Hz.
        gravity: m/s² for the features (None: the model card's).
        threshold: on the probability (None: the card's).
        soft: give the probabilities as the weights instead of the 0/1 decision.
    """

    def __init__(
        self,
        detector: str,
        array: ArrayGeometry,
        rate_hz: float,
        gravity: float | None = None,
        threshold: float | None = None,
        soft: bool = False,
    ):
        from pdr.detect.onnx_detector import OnnxStanceDetector
        from pdr.detect.registry import onnx_path

        self.model = OnnxStanceDetector(onnx_path(detector))
        self.threshold = check_learned_threshold(self.model.threshold if threshold is None
                                                 else threshold)  # fmt: skip
        self.soft = soft
        self._stream = self.model.stream(array.r_sb, gravity=gravity, rate_hz=rate_hz)
        how = "probabilities (soft)" if soft else f"threshold {self.threshold:.4g}"
        self.described = f"detector {detector} ({how})"

    @property
    def lookahead_s(self) -> float:
        """s, the stream's latency (it grows if irregular time stamps switch it to resampling)."""
        return float(self._stream.latency_s)

    def _weights(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return p if self.soft else (p >= self.threshold).astype(np.float64)

    def push(self, s: Samples) -> np.ndarray:
        """The weights of the next samples whose probability is out."""
        return self._weights(self._stream.push(s.gyr, s.acc, s.t))

    def flush(self) -> np.ndarray:
        """The weights of the rest (the end of the walk)."""
        return self._weights(self._stream.flush())


class ClassicalStance:
    """A classical detector on a buffer, with its half-window look-ahead (module docstring).

    Args:
        detector: ``"shoe"``, ``"ared"``, ``"amvd"`` or ``"mbgtd"`` (pdr's sliding defaults,
            :data:`pdr.detect.classical.DEFAULTS`).
        array: the geometry.
        rate_hz: the input's nominal rate, Hz (sets the window W in samples).
        gravity: m/s² (SHOE; None: the config's).
        threshold: γ (None: the default's).
    """

    def __init__(
        self,
        detector: str,
        array: ArrayGeometry,
        rate_hz: float,
        gravity: float | None = None,
        threshold: float | None = None,
    ):
        from dataclasses import replace

        from pdr.detect.registry import classical_config

        cfg = classical_config(detector)
        if threshold is not None:
            cfg = replace(cfg, threshold=check_classical_threshold(threshold))
        self.cfg, self.detector = cfg, detector
        self.window = cfg.window_samples(rate_hz)
        self._half = self.window // 2
        self._r_sb = np.asarray(array.r_sb, dtype=np.float64)
        self._gravity = cfg.gravity if gravity is None else float(gravity)
        self.lookahead_s = (self.window - 1 - self._half) / rate_hz
        k = array.n_sensors
        self._gyr, self._acc = np.zeros((0, k, 3)), np.zeros((0, k, 3))
        self._base = 0  # index of the buffer's first sample
        self._n = 0  # samples pushed
        self._done = 0  # samples whose statistic is out
        self.described = (f"detector {detector} (threshold {cfg.threshold:.4g}, window "
                          f"{self.window} samples)")  # fmt: skip

    def _statistic(self, end: int, n_total: int | None) -> np.ndarray:
        """The statistic of samples ``[done, end)``; ``n_total`` the walk's length at its end."""
        from pdr.detect.classical import classical_statistic

        w, h = self.window, self._half

        def start(n: int) -> int:  # the first sample of sample n's window
            s = max(n - h, 0)
            return min(s, n_total - w) if n_total is not None else s

        a, b = start(self._done), start(end - 1) + w
        lo, hi = a - self._base, b - self._base
        stat = classical_statistic(self.detector, self._gyr[lo:hi], self._acc[lo:hi], self._r_sb,
                                   self.cfg, window=w, gravity=self._gravity)  # fmt: skip
        out = stat[self._done - a : end - a]
        self._done = end
        # Keep what a later window can need: from the next sample's window, or the last W
        # samples (at the walk's end the windows shift inwards).
        keep = hi if n_total is not None else max(min(start(end), self._n - w) - self._base, 0)
        self._gyr, self._acc = self._gyr[keep:], self._acc[keep:]
        self._base += keep
        with np.errstate(invalid="ignore"):
            return (out < self.cfg.threshold).astype(np.float64)

    def push(self, s: Samples) -> np.ndarray:
        """The weights (0/1) of the next samples whose window is complete."""
        self._gyr = np.concatenate([self._gyr, s.gyr])
        self._acc = np.concatenate([self._acc, s.acc])
        self._n += s.n
        end = self._n - self.window + self._half + 1 if self._n >= self.window else 0
        if end <= self._done:
            return np.zeros(0)
        return self._statistic(end, None)

    def flush(self) -> np.ndarray:
        """The rest, with the windows at the end shifted inwards (no stance where too short)."""
        if self._done >= self._n:
            return np.zeros(0)
        if self._n < self.window:  # the whole walk is shorter than one window: no stance
            out = np.zeros(self._n - self._done)
            self._done = self._n
            return out
        return self._statistic(self._n, self._n)
