"""The stream: a source's samples through a stance provider into an online estimator.

:class:`StreamDriver` reads the source a chunk at a time and

1. holds the first :data:`UNIT_CHECK_S` s of a line input (at least
   :data:`UNIT_CHECK_SAMPLES` samples) back, checks their units
   (:func:`pdr.data.validate.check_time_unit`, :func:`~pdr.data.validate.check_units`: time in
   ms/µs/ns, gyroscopes in deg/s, accelerometers in g or mg are refused) and takes the input's
   nominal rate from them (a walk directory was checked whole when it was read, and has its
   rate: nothing is held back);
2. pushes each sample to the stance provider (:mod:`pdr.stream.stance`) and, once the sample's
   stance weight is out (after the provider's look-ahead), to the estimator
   (:class:`pdr.stream.estimator.OnlineEstimator`);
3. appends every update's ``head`` and ``final`` rows to the outputs
   (:class:`pdr.stream.writer.StreamOutputs`) and records each sample's latency.

It ends at the end of the input, when the ``stop`` event is set (a signal), or at bad input
(a ``t`` not after the previous one, wrong units, a stance column that is missing); in every
case the samples that were valid are flushed through the stance provider and the estimator
(:meth:`~pdr.stream.estimator.OnlineEstimator.finish`) and written, and :meth:`run` returns the
report (:meth:`StreamDriver.report`).

Latency of a sample: from its arrival (when the source read it, or when it was due in a
real-time playback) to the moment its estimate was written, in wall-clock s; and in data time,
the time stamp of the newest sample in at that moment less the sample's own (the part of the
wait that look-ahead and update cadence cause, the same at any playback speed).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from pdr.data.atomic import WriteError
from pdr.data.trajectory import Trajectory
from pdr.data.validate import check_time_unit, check_units
from pdr.errors import PdrError
from pdr.stream.estimator import OnlineEstimator, OnlineUpdate
from pdr.stream.sources import Samples, Source
from pdr.stream.writer import StreamOutputs

#: s of data (and at least UNIT_CHECK_SAMPLES samples) a line input is held for its unit check.
UNIT_CHECK_S = 1.0
UNIT_CHECK_SAMPLES = 20
_READ_TIMEOUT_S = 0.1  # s, the longest a read waits (how soon a stop request is seen)
# Estimator statuses that make the stream's exit status 3 (docs/cli.md).
UNCONVERGED = ("max_iterations", "failed")


class StanceProvider(Protocol):
    """What :mod:`pdr.stream.stance` offers: weights of the oldest samples that are known."""

    described: str
    lookahead_s: float

    def push(self, s: Samples) -> np.ndarray: ...  # noqa: D102

    def flush(self) -> np.ndarray: ...  # noqa: D102


class _Column:
    """A float array that grows at its end."""

    def __init__(self, fill: float = math.nan):
        self.data, self.n, self.fill = np.full(1024, fill), 0, fill

    def extend(self, values: np.ndarray) -> None:
        if self.n + len(values) > len(self.data):
            grown = np.full(max(2 * len(self.data), self.n + len(values)), self.fill)
            grown[: self.n] = self.data[: self.n]
            self.data = grown
        self.data[self.n : self.n + len(values)] = values
        self.n += len(values)

    @property
    def values(self) -> np.ndarray:
        return self.data[: self.n]


class StreamDriver:
    """One stream from its source to its outputs (module docstring).

    Args:
        source: the input.
        make_stance: builds the stance provider from the input's nominal rate (Hz), once known.
        estimator: the online estimator.
        outputs: where the rows go.
        chunk: most samples read (and pushed) at a time.
        stop: set it to end the stream (a signal handler does); ``stop_reason`` says why.
        on_head: called with every update's head rows (``--print``).
        info: put first into the report (the input, the method, ...).
        config: put last into the report (the estimator's settings).
        clock: s, monotonic (the sources' arrival times use ``time.monotonic``).
    """

    def __init__(
        self,
        source: Source,
        make_stance: Callable[[float], StanceProvider],
        estimator: OnlineEstimator,
        outputs: StreamOutputs,
        *,
        chunk: int = 1,
        stop: threading.Event | None = None,
        on_head: Callable[[Trajectory], None] | None = None,
        info: dict | None = None,
        config: dict | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.source, self.estimator, self.outputs = source, estimator, outputs
        self._make_stance, self.chunk = make_stance, chunk
        self._on_head, self._clock = on_head, clock
        self._info, self._config = dict(info or {}), config
        self.stop = stop or threading.Event()
        self.stop_reason: str | None = None
        self.stance: StanceProvider | None = None
        self.rate_hz: float | None = source.rate_hz
        self.ended, self.error = "", None
        self._gate: list[Samples] | None = [] if not (source.checked and source.rate_hz) else None
        self._held_s = 0.0  # s of data held for the unit check
        self._queue: list[Samples] = []  # samples waiting for their stance
        self._broken = False  # the estimator raised: no more pushes
        self._pushed = 0
        self._t, self._arrival = _Column(), _Column()
        self._latency = {"head": (_Column(), _Column()), "final": (_Column(), _Column())}
        self._newest_t = -math.inf
        self._wall = (math.nan, math.nan)

    # ---- the run ------------------------------------------------------------------------------

    def run(self) -> dict:
        """Stream until the end of the input, a stop request or bad input; returns the report.

        Raises:
            WriteError: an output could not be written (the ``.partial`` files keep the rows
                written so far).
        """
        start = self._clock()
        try:
            while not self.stop.is_set():
                s = self.source.read(self.chunk, _READ_TIMEOUT_S)
                if s is None:
                    self.ended = self.source.ended
                    break
                if s.n:
                    self._accept(s)
            else:
                self.ended = self.stop_reason or "stopped"
        except WriteError:
            raise
        except PdrError as e:
            self.ended, self.error = "bad input", str(e)
        self._drain()
        self._wall = (start, self._clock())
        report = self.report()
        self.outputs.close(report)
        return report

    def _accept(self, s: Samples) -> None:
        self._t.extend(s.t)
        self._arrival.extend(s.arrival)
        for columns in self._latency.values():
            for column in columns:
                column.extend(np.full(s.n, math.nan))
        self._newest_t = float(s.t[-1])
        if self._gate is None:
            self._feed(s)
            return
        self._gate.append(s)
        held = Samples.concat(self._gate)
        if held.n >= UNIT_CHECK_SAMPLES and held.t[-1] - held.t[0] >= UNIT_CHECK_S:
            self._open(held)

    def _open(self, held: Samples) -> None:
        """Check the held samples' units, start the stance provider, let them through."""
        self._gate = None
        if held.n < 2:  # too few samples for a rate: nothing can be estimated
            return
        self._held_s = float(held.t[-1] - held.t[0])
        if not self.source.checked:
            check_time_unit(held.t, self.source.name)
            check_units(held.t, held.gyr, held.acc, self.source.name)
        if self.rate_hz is None:
            self.rate_hz = float(1.0 / np.median(np.diff(held.t)))
        self.stance = self._make_stance(self.rate_hz)
        self._feed(held)

    def _feed(self, s: Samples) -> None:
        if self.stance is None:
            self.stance = self._make_stance(self.rate_hz)
        self._queue.append(s)
        self._push(self.stance.push(s))

    def _push(self, weights: np.ndarray) -> None:
        """Push the oldest ``len(weights)`` waiting samples to the estimator."""
        m = len(weights)
        if m == 0 or self._broken:
            return
        queued = Samples.concat(self._queue)
        ready, rest = queued[:m], queued[m:]
        self._queue = [rest] if rest.n else []
        try:
            update = self.estimator.push(ready.t, ready.gyr, ready.acc, weights)
        except PdrError:
            self._broken = True
            raise
        self._pushed += m
        self._emit(update)

    def _emit(self, update: OnlineUpdate) -> None:
        self.outputs.write(update)
        now = self._clock()
        for kind in ("head", "final"):
            rows = getattr(update, kind)
            if rows is None or len(rows.t) == 0:
                continue
            t_all = self._t.values
            idx = np.clip(np.searchsorted(t_all, rows.t), 0, len(t_all) - 1)
            idx = idx[t_all[idx] == rows.t]
            wall, data = self._latency[kind]
            wall.data[idx] = now - self._arrival.values[idx]
            data.data[idx] = self._newest_t - t_all[idx]
        if update.head is not None and len(update.head.t) and self._on_head is not None:
            self._on_head(update.head)

    def _drain(self) -> None:
        """After the last sample: the held, waiting and pending samples through to the end."""
        try:
            if self._gate:  # (a failed unit check left none): check and estimate them now
                self._open(Samples.concat(self._gate))
            self._gate = None
            if self.stance is not None and not self._broken:
                self._push(self.stance.flush())
            if self._pushed and not self._broken:
                self._emit(self.estimator.finish())
        except WriteError:
            raise
        except PdrError as e:
            if self.error is None:
                self.ended, self.error = "bad input", str(e)

    # ---- the report ---------------------------------------------------------------------------

    @property
    def exit_status(self) -> int:
        """0 done, 2 bad input (the valid part was written), 3 the estimator did not converge."""
        if self.error is not None:
            return 2
        return 3 if self.estimator.summary().status in UNCONVERGED else 0

    def report(self) -> dict:
        """What ``report.json`` says about the run (the command adds its settings)."""
        summary = self.estimator.summary()
        t = self._t.values
        duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        wall = self._wall[1] - self._wall[0]
        latency = {kind: _latency(*cols) for kind, cols in self._latency.items()}
        return {
            **self._info,
            "status": "bad_input" if self.error is not None else summary.status,
            "ended": self.ended, "error": self.error,
            "samples": {"received": int(len(t)), "estimated": self.outputs.head.rows,
                        "final": self.outputs.final.rows, "bad_lines": self.source.bad_lines,
                        "glitches_set_to_nan": self.source.glitches},
            "bad_lines": self.source.bad_examples,
            "rate_hz": self.rate_hz, "duration_s": duration,
            "wall_s": wall if math.isfinite(wall) else None,
            "real_time_factor": duration / wall if wall > 0 else None,
            "stance": None if self.stance is None else self.stance.described,
            "lookahead_s": {"stance": None if self.stance is None else self.stance.lookahead_s,
                            "unit_check": self._held_s if not self.source.checked else 0.0},
            "latency": latency,
            "estimator": {"status": summary.status, "updates": summary.updates,
                          "details": summary.details},
            "config": self._config,
        }  # fmt: skip


def _latency(wall: _Column, data: _Column) -> dict:
    """Median and maximum latency (wall clock and data time, s) of the samples estimated."""
    w, d = wall.values, data.values
    ok = np.isfinite(w)
    if not ok.any():
        return {"samples": 0, "median_s": None, "max_s": None, "data_median_s": None,
                "data_max_s": None}  # fmt: skip
    w, d = w[ok], d[ok]
    return {"samples": int(ok.sum()), "median_s": float(np.median(w)), "max_s": float(w.max()),
            "data_median_s": float(np.median(d)), "data_max_s": float(d.max())}  # fmt: skip
