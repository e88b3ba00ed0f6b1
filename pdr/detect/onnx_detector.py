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
:class:`ResampledStanceStream` streams readings at any other rate or with irregular time stamps
(causal anti-aliasing and interpolation onto the model's grid and back). Both have one
interface, ``push(gyr, acc, t=None)``, ``flush()`` and ``latency_s``;
:meth:`OnnxStanceDetector.stream` picks the class from the nominal rate, and a
:class:`StanceStream` given irregular time stamps routes itself through the resampled path.

Any stance model file works here, e.g. the shipped int8 quantization
``models/stance_detector_int8.onnx`` (``python -m training quantize``; same card contract).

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

    def stream(
        self, r_sb: np.ndarray, gravity: float | None = None, rate_hz: float | None = None
    ) -> StanceStream | ResampledStanceStream:
        """Start a streaming detector for readings at ``rate_hz`` (Hz; None: the model's rate).

        Both kinds of stream have the same interface: ``push(gyr, acc, t=None)`` (readings
        ``(n, K, 3)``, optional time stamps ``(n,)`` s; returns the probabilities of the next
        input samples, one per sample, in order), ``flush()`` (the rest) and ``latency_s``.

        Within :data:`RATE_TOLERANCE` of the model's rate (or None): a :class:`StanceStream`,
        which takes the readings as uniform at the model's rate while their time stamps are
        regular and routes the stream through the resampled path once they are not (a dropped
        sample, a pause, strong jitter: :data:`REGULAR_TOLERANCE`, :data:`IRREGULAR_RUN`);
        otherwise a :class:`ResampledStanceStream`. Which path a sample takes depends on the
        time stamps only, never on the chunking.
        """
        if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of Hz, got {rate_hz}")
        if rate_hz is None or abs(rate_hz / self.rate_hz - 1.0) <= RATE_TOLERANCE:
            return StanceStream(self, r_sb, gravity, rate_hz)
        return ResampledStanceStream(self, r_sb, gravity, float(rate_hz))


REGULAR_TOLERANCE = 0.25
"""A :class:`StanceStream` time stamp is on the grid where it lies within this fraction of the
nominal period ``1 / rate_hz`` of where the grid expects it: a whole number of periods after the
grid's last point (at 200 Hz: within 1.25 ms). Time stamps rounded to 1 ms are on it."""
GRID_GAIN = 0.5
"""How far the grid moves towards each time stamp on it (the grid's next point is expected
one period after ``expected + GRID_GAIN * (t - expected)``): it follows a clock that runs off the
nominal rate (5 % off: the time stamps stay 0.1 period from the grid) and is moved only half-way
by a late or early sample."""
IRREGULAR_RUN = 3
"""Time stamps off the grid in a row that switch a :class:`StanceStream` to the resampled path.
Fewer are jitter (a late or early sample, the next ones back on the grid: the uniform path
takes them as they come); this many is a dropped sample, a pause or a change of rate."""


def _check_times(t, n: int, t_last: float, n_before: int) -> np.ndarray:
    """``t`` as ``(n,)`` float64 after ``t_last``; ValueError unless finite and increasing."""
    t = np.asarray(t, dtype=np.float64)
    if t.shape != (n,):
        raise ValueError(f"t must be ({n},) like the readings, got {t.shape}")
    prev = np.concatenate([[t_last], t[:-1]])
    bad = np.flatnonzero(~(t > prev) | ~np.isfinite(t))
    if len(bad):
        j = int(bad[0])
        raise ValueError(
            f"sample {n_before + j}: t = {t[j]:.9g} s is not after the previous sample's "
            f"{prev[j]:.9g} s: time stamps must be finite and increase"
        )
    return t


def _readings(gyr, acc, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``gyr, acc`` as float64 ``(n, K, 3)``; ValueError on another shape."""
    gyr = np.asarray(gyr, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    n = gyr.shape[0] if gyr.ndim else 0
    if gyr.shape != (n, k, 3) or acc.shape != gyr.shape:
        raise ValueError(f"gyr and acc must be (n, {k}, 3), got {gyr.shape} and {acc.shape}")
    return gyr, acc


class StanceStream:
    """Chunked inference that gives exactly the whole-sequence output of ``predict_proba``.

    :meth:`push` takes the next readings (with or without time stamps) and returns the
    probabilities that are ready (every sample but the last ``lookahead`` seen so far);
    :meth:`flush` ends the walk and returns the rest. Concatenated, the outputs equal
    :meth:`OnnxStanceDetector.predict_proba` on the whole walk (to float rounding), whatever the
    chunking, as long as the time stamps are regular: the readings are taken as uniform at the
    model's rate, and time stamps are only checked (finite, increasing, on the grid of the
    nominal period ``1 / rate_hz``: :data:`REGULAR_TOLERANCE`; a lone late or early sample is
    jitter and taken as it comes).

    At the :data:`IRREGULAR_RUN`-th time stamp off the grid in a row (a dropped sample, a
    pause, a change of rate, strong jitter) the stream switches for good to the resampled path:
    a :class:`ResampledStanceStream` at ``rate_hz`` is started on the last :attr:`history`
    readings before it with their time stamps (so its features and network start warm) and
    gives the probabilities of every sample whose probability was not out yet and of all
    later ones; the output stays one probability per input sample, in order, and independent
    of the chunking (the switch depends on the time stamps only). Readings pushed without time
    stamps are taken at ``1 / rate_hz`` after the previous one (the first at 0 s).

    Attributes:
        rate_hz: the nominal input rate, Hz (within :data:`RATE_TOLERANCE` of the model's).
        latency_s: s, a sample's probability is out once the readings up to ``latency_s``
            after it have been pushed: ``lookahead / model rate`` (0.040 s for the shipped
            model), that of the :class:`ResampledStanceStream` once switched (0.050 s at
            200 Hz with regular time stamps; see its docstring).
        resampled_from: index of the first sample of the resampled path (None: uniform so
            far).
    """

    def __init__(
        self,
        detector: OnnxStanceDetector,
        r_sb: np.ndarray,
        gravity: float | None,
        rate_hz: float | None = None,
    ):
        self._det = detector
        self._r_sb = np.asarray(r_sb, dtype=np.float64)
        self._gravity = gravity
        self.rate_hz = detector.rate_hz if rate_hz is None else float(rate_hz)
        k = self._r_sb.shape[0]
        self._k = k
        self._keep = feature_context(detector.window)
        #: readings kept for a switch to the resampled path: the features' context, the
        #: network's receptive field and the look-ahead
        self.history = self._keep + detector.receptive_field + detector.lookahead
        self._gyr = np.zeros((0, k, 3))
        self._acc = np.zeros((0, k, 3))
        self._t = np.zeros(0)  # time stamps of the readings kept
        self._feat = np.zeros((0, len(detector.card["features"])), dtype=np.float32)
        self._skip = detector.lookahead  # outputs that belong to samples before the first
        self._n, self._t_last = 0, -np.inf  # samples so far, time of the last one
        self._anchor = (0, 0.0)  # (index, time) of the last given time stamp
        self._closed = False
        self._resampled: ResampledStanceStream | None = None
        self.resampled_from: int | None = None
        self._discard = 0  # outputs of the resampled path that were out already
        self._ref: tuple[int, float] | None = None  # (index, time) of the grid's last point
        self._off = 0  # time stamps off the grid in a row, up to the last one
        self._latency_s = detector.lookahead / detector.rate_hz

    @property
    def latency_s(self) -> float:
        """s, see the class docstring (it grows once the stream is resampled)."""
        return self._latency_s if self._resampled is None else self._resampled.latency_s

    @property
    def resampled(self) -> bool:
        """Whether an irregular time stamp has switched the stream to the resampled path."""
        return self._resampled is not None

    def _emit(self, new_features: np.ndarray) -> np.ndarray:
        n = new_features.shape[0]
        x = np.concatenate([self._feat, new_features])
        p = self._det.run(x)[x.shape[0] - n :]
        self._feat = x[max(x.shape[0] - (self._det.receptive_field - 1), 0) :]
        drop = min(self._skip, n)
        self._skip -= drop
        return p[drop:]

    def _drop(self, p: np.ndarray) -> np.ndarray:
        drop = min(self._discard, len(p))
        self._discard -= drop
        return p[drop:]

    def push(self, gyr: np.ndarray, acc: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """Add readings ``gyr, acc: (n, K, 3)`` (S_i frames) at times ``t (n,)`` s.

        ``t`` None: ``1 / rate_hz`` after the previous sample (the first at 0 s).
        Returns the ``(m,)`` float32 probabilities of the next ``m`` input samples.

        Raises:
            ValueError: readings not ``(n, K, 3)``, or a time stamp not after the previous one.
        """
        if self._closed:
            raise RuntimeError("this stream was flushed; start a new one")
        if self._resampled is not None:
            return self._drop(self._resampled.push(gyr, acc, t))
        gyr, acc = _readings(gyr, acc, self._k)
        n = gyr.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        if t is None:  # on a grid of their own: it starts again at the last one
            i0, t0 = self._anchor
            t, irregular = t0 + (self._n + np.arange(n) - i0) / self.rate_hz, n
            self._ref, self._off = (self._n + n - 1, float(t[-1])), 0
        else:
            t = _check_times(t, n, self._t_last, self._n)
            self._anchor = (self._n + n - 1, float(t[-1]))
            irregular = self._first_irregular(t)
        p = self._push_uniform(gyr[:irregular], acc[:irregular], t[:irregular])
        if irregular == n:
            return p
        return np.concatenate([p, self._switch(gyr[irregular:], acc[irregular:], t[irregular:])])

    def _first_irregular(self, t: np.ndarray) -> int:
        """Index in ``t`` of the sample that switches to the resampled path (``len(t)``: none).

        Follows the grid sample by sample (:data:`REGULAR_TOLERANCE`, :data:`GRID_GAIN`,
        :data:`IRREGULAR_RUN`): the same decisions whatever the chunking.
        """
        period = 1.0 / self.rate_hz
        i0 = self._n
        i_ref, t_ref = self._ref or (i0 - 1, float(t[0]) - period)  # one period before the first
        off = self._off
        for k, t_k in enumerate(t.tolist()):
            expected = t_ref + (i0 + k - i_ref) * period
            if abs(t_k - expected) <= REGULAR_TOLERANCE * period:
                i_ref, t_ref, off = i0 + k, expected + GRID_GAIN * (t_k - expected), 0
            else:
                off += 1
                if off >= IRREGULAR_RUN:
                    return k
        self._ref, self._off = (i_ref, t_ref), off
        return len(t)

    def _push_uniform(self, gyr: np.ndarray, acc: np.ndarray, t: np.ndarray) -> np.ndarray:
        n = gyr.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        g = np.concatenate([self._gyr, gyr])
        a = np.concatenate([self._acc, acc])
        ctx = slice(max(g.shape[0] - n - self._keep, 0), None)  # the features' context
        feats = self._det.features(g[ctx], a[ctx], self._r_sb, self._gravity)[-n:]
        self._gyr, self._acc = g[-self.history :], a[-self.history :]
        self._t = np.concatenate([self._t, t])[-self.history :]
        self._n, self._t_last = self._n + n, float(t[-1])
        return self._emit(feats)

    def _switch(self, gyr: np.ndarray, acc: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Go on on the resampled path, started on the readings kept (see the class)."""
        rs = ResampledStanceStream(self._det, self._r_sb, self._gravity, self.rate_hz)
        self.resampled_from = self._n
        pending = min(self._n, self._det.lookahead)  # samples whose probability is not out
        self._discard = len(self._t) - pending
        p = rs.push(self._gyr, self._acc, self._t) if len(self._t) else np.zeros(0, np.float32)
        self._resampled = rs
        self._gyr = self._acc = self._t = self._feat = None  # no longer needed
        return self._drop(np.concatenate([p, rs.push(gyr, acc, t)]))

    def flush(self) -> np.ndarray:
        """End of the walk: the probabilities of the samples whose probability is not out."""
        if self._closed:  # flushed already: nothing is left
            return np.zeros(0, dtype=np.float32)
        self._closed = True
        if self._resampled is not None:
            return self._drop(self._resampled.flush())
        pad = np.zeros((self._det.lookahead, self._feat.shape[1]), dtype=np.float32)
        return self._emit(pad)


AA_ORDER = 4
"""Order of the causal Butterworth anti-aliasing low-pass of :class:`ResampledStanceStream`."""
AA_CUTOFF = 0.8
"""Its -3 dB cutoff as a fraction of the model's Nyquist frequency (80 Hz for a 200-Hz model)."""


def _lerp(t: np.ndarray, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, int]:
    """Rows of ``x (n, C)`` at times ``t (n,)`` interpolated linearly at increasing ``q``.

    Beyond ``t[-1]`` the last row is held. A value with a nonzero weight on a missing (NaN)
    row is NaN. Also returns the left neighbour of ``q[-1]`` (earlier rows are no longer
    needed for later queries).
    """
    if len(t) == 1:
        return np.repeat(x, len(q), axis=0), 0
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
    w = np.clip((q - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)[:, None]
    x0, x1 = x[i], x[i + 1]
    out = np.where(w == 0, x0, np.where(w == 1, x1, x0 + w * (x1 - x0)))
    return out, int(i[-1]) if len(q) else 0


class _Samples:
    """A queue of samples ``(t_k, x_k)`` answering interpolation queries at increasing times.

    A query at ``q`` is answered once a sample at ``t >= q`` is in (``flush``: at once), so an
    answer never depends on samples pushed later: it is final.
    """

    def __init__(self, channels: int):
        self.t = np.zeros(0)
        self.x = np.zeros((0, channels))

    @property
    def last(self) -> float:
        """Time of the latest sample (-inf before the first)."""
        return float(self.t[-1]) if len(self.t) else -np.inf

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        self.t = np.concatenate([self.t, t])
        self.x = np.concatenate([self.x, x])

    def at(self, q: np.ndarray) -> np.ndarray:
        """Interpolate at ``q`` (every one ``<= last`` unless the stream ended)."""
        if len(q) == 0:
            return np.zeros((0, self.x.shape[1]))
        out, keep = _lerp(self.t, self.x, q)
        self.t, self.x = self.t[keep:], self.x[keep:]
        return out


class _Grid:
    """The uniform times ``t0 + n / rate`` (s), handed out in order."""

    def __init__(self, t0: float, rate: float):
        self.t0, self.rate, self.n = t0, rate, 0

    def until(self, last: float) -> np.ndarray:
        """The next times ``<= last``."""
        if not np.isfinite(last):
            return np.zeros(0)
        m = np.arange(self.n, max(int(np.ceil((last - self.t0) * self.rate)) + 2, self.n))
        tau = self.t0 + m / self.rate
        tau = tau[tau <= last]
        self.n += len(tau)
        return tau


class _CausalLowPass:
    """Causal Butterworth low-pass of uniform samples, its low-frequency delay taken out.

    The output for input ``m`` is the filter's output after input ``m + delay`` (``delay`` =
    the filter's group delay at 0 Hz in samples, rounded), so gait-band signals stay aligned
    with their time stamps at a look-ahead of ``delay`` samples. Missing (NaN) inputs: a
    channel's filter restarts at rest (its steady state) at its first measured value after
    missing ones (and at its first), so a gap never poisons the state; an output is NaN where
    its input, or one of the ``delay`` after it, is missing.
    """

    def __init__(self, rate: float, cutoff_hz: float, channels: int):
        from scipy.signal import butter, sosfilt_zi  # here: scipy.signal takes seconds to import

        self._sos = butter(AA_ORDER, cutoff_hz, fs=rate, output="sos")
        self._zi_unit = sosfilt_zi(self._sos)[:, :, None]  # steady state for a unit input
        b, a = self._sos[:, :3], self._sos[:, 3:]
        n = np.arange(3)
        dc_delay = np.sum((b @ n) / b.sum(1) - (a @ n) / a.sum(1))  # samples, first moment of h
        self.delay = int(round(float(dc_delay)))
        self._zi = np.zeros((len(self._sos), 2, channels))
        self._last = np.full(channels, np.nan)  # the latest input
        self._was_missing = np.ones(channels, dtype=bool)
        self._t = np.zeros(0)  # times of the inputs whose output is not out yet
        self._missing = np.zeros((0, channels), dtype=bool)
        self._skip = self.delay  # outputs that belong to inputs before the first

    def push(self, t: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add inputs ``u (n, C)`` at ``t (n,)``; returns the times and outputs now out."""
        from scipy.signal import sosfilt

        missing = np.isnan(u)
        restart = ~missing & np.concatenate([self._was_missing[None], missing[:-1]])
        y, start = [], 0
        for r in [*np.flatnonzero(restart.any(axis=1)), len(u)]:
            if r > start:
                seg, self._zi = sosfilt(self._sos, u[start:r], axis=0, zi=self._zi)
                y.append(seg)
            if r < len(u):
                cols = restart[r]
                self._zi[:, :, cols] = self._zi_unit * u[r, cols]
            start = r
        if len(u):
            self._last, self._was_missing = u[-1], missing[-1]
        y = np.concatenate(y) if y else np.zeros((0, u.shape[1]))
        self._t = np.concatenate([self._t, t])
        self._missing = np.concatenate([self._missing, missing])
        drop = min(self._skip, len(y))
        self._skip -= drop
        y = y[drop:]
        n = len(y)
        out = np.where(self._missing[:n], np.nan, y)
        t_out, self._t, self._missing = self._t[:n], self._t[n:], self._missing[n:]
        return t_out, out

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """End of the stream: the outputs of the last inputs, the last input held after them."""
        return self.push(np.full(self.delay, np.nan), np.repeat(self._last[None], self.delay, 0))


class ResampledStanceStream:
    """Streaming stance detection of readings at any rate, with irregular time stamps.

    :meth:`push` takes readings with their times and returns the probabilities of the input
    samples that are ready (in order, one per input sample); :meth:`flush` ends the walk and
    returns the rest. Inside, causally and chunk by chunk (the output does not depend on how
    the input is chunked):

    1. Above the model's rate, an anti-aliasing low-pass: the readings are interpolated
       linearly onto the uniform grid ``t0 + n / rate_hz`` and filtered there by a causal
       Butterworth (order :data:`AA_ORDER`, -3 dB at :data:`AA_CUTOFF` × the model's Nyquist
       frequency) whose state is carried across chunks; its group delay at 0 Hz (for a
       200-Hz model 2.4 ms at 210 Hz, 4.5 ms at 400 Hz, 5.1 ms at 1 kHz; ``delay`` grid
       samples, rounded) is taken out by shifting its output back, so the gait band stays
       aligned. (A causal filter, unlike the zero-phase one of
       :func:`pdr.data.resample.resample`; its phase lag grows above the gait band.) Missing
       (NaN) readings: a channel's filter restarts at rest at its first measured value after
       missing ones, so a gap never poisons it; a filtered value is NaN where its reading, or
       one of the ``delay`` after it, is missing.
    2. Linear interpolation onto the model's grid ``t0 + n / model rate``
       (``t0`` = the first time stamp); a value with a nonzero weight on a missing (NaN)
       reading is NaN, as in :func:`pdr.data.resample.resample` (the features handle NaN).
    3. :class:`StanceStream` on that grid.
    4. Linear interpolation of the grid probabilities back onto the input sample times (held
       after the last grid point).

    Attributes:
        rate_hz: the nominal input rate, Hz (the filter's grid, and the times of ``t=None``).
        latency_s: s, the probability of an input sample at ``t_i`` is out once inputs up to
            ``t_i + latency_s`` have been pushed: ``(lookahead + 1) / model rate``, plus
            ``(delay + 1) / rate_hz`` with the filter, plus one input period (``1 / rate_hz``
            here; with irregular time stamps, the longest period instead).
    """

    def __init__(
        self,
        detector: OnnxStanceDetector,
        r_sb: np.ndarray,
        gravity: float | None,
        rate_hz: float,
    ):
        self._inner = StanceStream(detector, r_sb, gravity)
        self._k = self._inner._r_sb.shape[0]
        self.rate_hz = rate_hz
        self._model_rate = detector.rate_hz
        self._filtered = rate_hz > detector.rate_hz
        self._cutoff_hz = AA_CUTOFF * detector.rate_hz / 2
        delay = 0
        if self._filtered:  # the filter's delay is known before the first sample
            delay = _CausalLowPass(rate_hz, self._cutoff_hz, 1).delay
        fine = (delay + 1) / rate_hz if self._filtered else 0.0  # filter grid and delay
        self.latency_s = (detector.lookahead + 1) / detector.rate_hz + fine + 1 / rate_hz
        self._readings = _Samples(6 * self._k)
        self._smooth: _Samples | None = None
        self._proba = _Samples(1)
        self._pending = np.zeros(0)  # times of the input samples whose output is not out yet
        self._grid_t = np.zeros(0)  # times of the grid samples whose probability is not out yet
        self._n, self._t_last = 0, -np.inf  # samples so far, time of the last one
        self._anchor = (0, 0.0)  # (index, time) of the last given time stamp
        self._closed = False

    def _times(self, n: int, t: np.ndarray | None) -> np.ndarray:
        if t is None:
            i0, t0 = self._anchor
            return t0 + (self._n + np.arange(n) - i0) / self.rate_hz
        t = _check_times(t, n, self._t_last, self._n)
        self._anchor = (self._n + n - 1, float(t[-1]))
        return t

    def push(self, gyr: np.ndarray, acc: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """Add readings ``gyr, acc: (n, K, 3)`` (S_i frames) at times ``t (n,)`` s.

        ``t`` None: ``1 / rate_hz`` after the previous sample (the first at 0 s).
        Returns the ``(m,)`` float32 probabilities of the next ``m`` input samples.

        Raises:
            ValueError: readings not ``(n, K, 3)``, or a time stamp not after the previous one.
        """
        if self._closed:
            raise RuntimeError("this stream was flushed; start a new one")
        gyr, acc = _readings(gyr, acc, self._k)
        n = gyr.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        t = self._times(n, t)
        if self._n == 0:
            t0 = float(t[0])
            self._grid = _Grid(t0, self._model_rate)
            if self._filtered:
                self._fine = _Grid(t0, self.rate_hz)
                self._lowpass = _CausalLowPass(self.rate_hz, self._cutoff_hz, 6 * self._k)
                self._smooth = _Samples(6 * self._k)
        self._n, self._t_last = self._n + n, float(t[-1])
        self._readings.add(t, np.concatenate([gyr, acc], axis=2).reshape(n, -1))
        self._pending = np.concatenate([self._pending, t])
        return self._advance(final=False)

    def flush(self) -> np.ndarray:
        """End of the walk: the probabilities of the remaining input samples."""
        self._closed = True
        return self._advance(final=True)

    def _advance(self, final: bool) -> np.ndarray:
        if self._n == 0:
            return np.zeros(0, dtype=np.float32)
        source = self._readings
        if self._smooth is not None:
            tau = self._fine.until(self._readings.last)
            self._smooth.add(*self._lowpass.push(tau, self._readings.at(tau)))
            if final:
                self._smooth.add(*self._lowpass.flush())
            source = self._smooth
        g_t = self._grid.until(source.last)
        x = source.at(g_t).reshape(len(g_t), 2, self._k, 3)
        p = self._inner.push(x[:, 0], x[:, 1])
        if final:
            p = np.concatenate([p, self._inner.flush()])
        self._grid_t = np.concatenate([self._grid_t, g_t])
        self._proba.add(self._grid_t[: len(p)], p[:, None].astype(np.float64))
        self._grid_t = self._grid_t[len(p) :]
        last = np.inf if final else self._proba.last
        ready = int(np.searchsorted(self._pending, last, side="right"))
        q, self._pending = self._pending[:ready], self._pending[ready:]
        return self._proba.at(q)[:, 0].astype(np.float32)
