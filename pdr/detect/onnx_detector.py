"""The learned stance detector at inference: numpy + onnxruntime only (torch is never imported).

A shipped model is two files: ``<name>.onnx`` (a causal 1-D CNN that maps normalized features
``(B, T, C)`` to stance probabilities ``(B, T)``) and its model card ``<name>.json`` (sample rate,
features, normalization constants, decision threshold, receptive field, look-ahead, sha256 of
the .onnx, training data and validation metrics; see ``models/README.md``).

The network is causal: its output at sample ``t`` is the probability of stance at sample
``t - lookahead`` and depends on the features of samples ``t - receptive_field + 1 .. t``. So a
stance decision is ready ``lookahead`` samples after its sample arrived (the latency in the card),
and :class:`StanceStream` reproduces the whole-sequence output chunk by chunk by carrying a tail
of raw samples (for the features) and of features (for the network's receptive field).

This module takes arrays, never a :class:`pdr.data.walk.Walk` (that module imports torch).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from pdr.detect.features import compute_features, feature_context, normalize
from pdr.errors import PdrError

RATE_TOLERANCE = 0.05
"""Relative difference of a walk's median sample rate from the model's that is accepted as is."""


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (the model card records that of its .onnx)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class OnnxStanceDetector:
    """A stance detector exported to ONNX, with its JSON model card beside it.

    Attributes:
        threshold: decision threshold on the probability (from the card; tuned on training walks).
        rate_hz: sample rate the model was trained at, Hz.
        lookahead: samples by which a decision lags its sample (latency = lookahead / rate_hz).
        receptive_field: samples of features the network sees per output.
        card: the whole model card.

    """

    def __init__(self, path: str | Path, *, num_threads: int = 1):
        """Load ``path`` (.onnx) and its card ``path.with_suffix('.json')``.

        Args:
            path: the .onnx file.
            num_threads: onnxruntime intra-op threads (1: deterministic and polite on a shared
                CPU; the network is small).

        Raises:
            PdrError: a missing file, or an .onnx whose sha256 differs from its card's.

        """
        path = Path(path)
        card_path = path.with_suffix(".json")
        for p in (path, card_path):
            if not p.is_file():
                raise PdrError(f"stance model file not found: {p}")
        self.card: dict = json.loads(card_path.read_text())
        digest = sha256_file(path)
        if digest != self.card["sha256"]:
            raise PdrError(
                f"{path}: sha256 {digest[:12]}… differs from its model card {card_path} "
                f"({self.card['sha256'][:12]}…): the two files do not belong together"
            )
        self.threshold = float(self.card["threshold"])
        self.rate_hz = float(self.card["rate_hz"])
        self.lookahead = int(self.card["lookahead"])
        self.receptive_field = int(self.card["receptive_field"])
        self.gravity = float(self.card["gravity"])
        self.window = int(self.card["feature_window"])
        self._mean = np.asarray(self.card["normalization"]["mean"], dtype=np.float64)
        self._std = np.asarray(self.card["normalization"]["std"], dtype=np.float64)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = num_threads
        opts.inter_op_num_threads = 1
        self._session = ort.InferenceSession(
            str(path), sess_options=opts, providers=["CPUExecutionProvider"]
        )
        self._input = self._session.get_inputs()[0].name

    def features(
        self, gyr: np.ndarray, acc: np.ndarray, r_sb: np.ndarray, gravity: float | None = None
    ) -> np.ndarray:
        """Return the normalized features ``(T, C)`` float32 of readings at the model's rate."""
        g = self.gravity if gravity is None else float(gravity)
        raw = compute_features(gyr, acc, r_sb, window=self.window, gravity=g)
        return normalize(raw, self._mean, self._std)

    def run(self, features: np.ndarray) -> np.ndarray:
        """Run the network on normalized ``features (T, C)``; returns ``(T,)`` probabilities.

        Output t belongs to sample ``t - lookahead``; zero padding precedes the first row.
        """
        if features.shape[0] == 0:
            return np.zeros(0, dtype=np.float32)
        return self._session.run(None, {self._input: features[None]})[0][0]

    def predict_proba(
        self,
        t: np.ndarray,
        gyr: np.ndarray,
        acc: np.ndarray,
        r_sb: np.ndarray,
        *,
        gravity: float | None = None,
        resample: bool = False,
    ) -> np.ndarray:
        """Stance probability of every sample of a walk.

        Args:
            t: ``(T,)`` s, sample times.
            gyr: ``(T, K, 3)`` rad/s, gyroscope i in S_i (NaN = not measured).
            acc: ``(T, K, 3)`` m/s², specific force in S_i (NaN = not measured).
            r_sb: ``(K, 3, 3)`` R^{S_i B} of the array.
            gravity: local gravity magnitude, m/s² (default: the card's, 9.81).
            resample: for a walk whose median rate differs from the model's by more than 5 %,
                interpolate it linearly onto the model's rate and the probabilities back onto
                ``t``; False refuses such a walk. (Linear interpolation does not low-pass: for
                large down-sampling ratios resample with ``pdr.data.resample`` first.)

        Returns:
            ``(T,)`` float32 probabilities in [0, 1]; ``>= threshold`` means stance.

        Raises:
            PdrError: the walk's rate is off by more than 5 % and ``resample`` is False.

        """
        t = np.asarray(t, dtype=np.float64)
        gyr = np.asarray(gyr, dtype=np.float64)
        acc = np.asarray(acc, dtype=np.float64)
        if t.ndim != 1 or gyr.shape[:1] != t.shape:
            raise ValueError(f"t must be (T,) and gyr (T, K, 3): got {t.shape}, {gyr.shape}")
        if t.shape[0] >= 2:
            rate = float(1.0 / np.median(np.diff(t)))
            if abs(rate / self.rate_hz - 1.0) > RATE_TOLERANCE:
                if not resample:
                    raise PdrError(
                        f"the walk is sampled at {rate:.4g} Hz but the stance model at "
                        f"{self.rate_hz:.4g} Hz (more than {RATE_TOLERANCE:.0%} apart): resample "
                        "the walk first (pdr.data.resample) or ask for resample=True"
                    )
                return self._predict_resampled(t, gyr, acc, r_sb, gravity)
        x = self.features(gyr, acc, r_sb, gravity)
        pad = np.zeros((self.lookahead, x.shape[1]), dtype=np.float32)
        return self.run(np.concatenate([x, pad]))[self.lookahead :]

    def _predict_resampled(self, t, gyr, acc, r_sb, gravity) -> np.ndarray:
        n = int(np.floor((t[-1] - t[0]) * self.rate_hz)) + 1
        t_u = t[0] + np.arange(n) / self.rate_hz

        def interp(a: np.ndarray) -> np.ndarray:
            flat = a.reshape(a.shape[0], -1)
            out = np.stack([np.interp(t_u, t, flat[:, j]) for j in range(flat.shape[1])], axis=1)
            return out.reshape((n,) + a.shape[1:])

        p_u = self.predict_proba(t_u, interp(gyr), interp(acc), r_sb, gravity=gravity)
        return np.interp(t, t_u, p_u).astype(np.float32)

    def stream(self, r_sb: np.ndarray, gravity: float | None = None) -> StanceStream:
        """Start a streaming detector for readings at the model's rate (:class:`StanceStream`)."""
        return StanceStream(self, r_sb, gravity)


class StanceStream:
    """Chunked inference that gives exactly the whole-sequence output of ``predict_proba``.

    :meth:`push` takes the next readings and returns the probabilities that are ready (every
    sample but the last ``lookahead`` seen so far); :meth:`flush` ends the walk and returns the
    rest. Concatenated, the outputs equal :meth:`OnnxStanceDetector.predict_proba` on the whole
    walk. Readings are assumed to be at the model's rate (no time stamps are checked here).
    """

    def __init__(self, detector: OnnxStanceDetector, r_sb: np.ndarray, gravity: float | None):
        self._det = detector
        self._r_sb = np.asarray(r_sb, dtype=np.float64)
        self._gravity = gravity
        k = self._r_sb.shape[0]
        self._gyr = np.zeros((0, k, 3))
        self._acc = np.zeros((0, k, 3))
        self._feat = np.zeros((0, len(detector.card["features"])), dtype=np.float32)
        self._skip = detector.lookahead  # outputs that belong to samples before the first
        self._closed = False

    def _emit(self, new_features: np.ndarray) -> np.ndarray:
        n = new_features.shape[0]
        x = np.concatenate([self._feat, new_features])
        p = self._det.run(x)[x.shape[0] - n :]
        self._feat = x[max(x.shape[0] - (self._det.receptive_field - 1), 0) :]
        drop = min(self._skip, n)
        self._skip -= drop
        return p[drop:]

    def push(self, gyr: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """Add readings ``gyr, acc: (n, K, 3)`` (S_i frames); returns the ready probabilities."""
        if self._closed:
            raise RuntimeError("this stream was flushed; start a new one")
        n = int(np.shape(gyr)[0])
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        g = np.concatenate([self._gyr, np.asarray(gyr, dtype=np.float64)])
        a = np.concatenate([self._acc, np.asarray(acc, dtype=np.float64)])
        feats = self._det.features(g, a, self._r_sb, self._gravity)[g.shape[0] - n :]
        keep = feature_context(self._det.window)
        self._gyr, self._acc = g[-keep:], a[-keep:]
        return self._emit(feats)

    def flush(self) -> np.ndarray:
        """End of the walk: the probabilities of the last ``lookahead`` samples."""
        self._closed = True
        pad = np.zeros((self._det.lookahead, self._feat.shape[1]), dtype=np.float32)
        return self._emit(pad)
