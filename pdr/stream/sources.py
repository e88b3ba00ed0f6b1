"""Inputs of ``pdr stream``: a walk played back, a CSV file (maybe still being written), stdin.

Every source gives :class:`Samples` in time order, each with its arrival time (``time.monotonic``
s: when the source read it, or for a walk played back in real time when it was due).

* :class:`WalkSource`: a walk directory, read and checked whole by :func:`pdr.data.read_walk`
  (every check of ``docs/walk-format.md``), played back as fast as possible or at the speed of
  its time stamps.
* :class:`CsvFileSource`: a CSV file with the columns of the walk format's ``imu.csv``
  (the header line first), read to its end, or followed while it grows.
* :class:`StdinSource`: the same lines from standard input.

Lines are parsed one by one (:class:`LineParser`). A line that cannot be a sample (another
number of fields than the header's, a text that is not a number, ±inf, a NaN or empty ``t``,
a stance not 0/1) is skipped and counted (:attr:`Source.bad_lines`, the first ones named in
:attr:`Source.bad_examples` and warned about); an empty sensor cell or NaN is "not measured";
a reading beyond the glitch limits of :mod:`pdr.data.screen` is set to NaN and counted. A ``t``
that is not after the previous sample's stops the source: it returns the samples before it,
then raises :class:`~pdr.errors.WalkFormatError` naming the file, column and row. Rows are
1-based data rows (the header is row 0; blank lines are not counted). The unit checks need
samples and are the driver's (:mod:`pdr.stream.driver`).
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from pdr.data.validate import WalkFormatWarning, check_columns, sensor_columns
from pdr.data.walk import ArrayGeometry
from pdr.errors import WalkFormatError

#: Bad lines named one by one (in warnings and ``report.json``); the rest are counted.
SHOWN_BAD_LINES = 5
_READ_BYTES = 1 << 16
_POLL_S = 0.05  # s, how often a followed file is looked at while nothing comes


@dataclass
class Samples:
    """Consecutive samples of one walk.

    Attributes:
        t: ``(n,)`` s, strictly increasing.
        gyr: ``(n, K, 3)`` rad/s in S_i (NaN = not measured).
        acc: ``(n, K, 3)`` m/s² in S_i (NaN = not measured).
        stance: ``(n,)`` 0/1 labels of the input, or None where it has none.
        arrival: ``(n,)`` s, ``time.monotonic()`` when each sample came in.
    """

    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    stance: np.ndarray | None
    arrival: np.ndarray

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.t)

    @classmethod
    def empty(cls, k: int, stance: bool = False) -> Samples:
        """No samples (K sensors; with an empty stance column where ``stance``)."""
        return cls(np.zeros(0), np.zeros((0, k, 3)), np.zeros((0, k, 3)),
                   np.zeros(0) if stance else None, np.zeros(0))  # fmt: skip

    def __getitem__(self, index: slice) -> Samples:
        """The samples ``index`` (a slice)."""
        return Samples(self.t[index], self.gyr[index], self.acc[index],
                       None if self.stance is None else self.stance[index],
                       self.arrival[index])  # fmt: skip

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        """The samples of ``parts`` (at least one) one after the other."""
        if len(parts) == 1:
            return parts[0]
        stance = None if parts[0].stance is None else np.concatenate([p.stance for p in parts])
        return Samples(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in ("t", "gyr", "acc")), stance,
                       np.concatenate([p.arrival for p in parts]))  # fmt: skip


class Source:
    """What the driver reads: :meth:`read` until it returns None.

    Attributes:
        array: the array geometry (K sensors).
        name: the input, for messages (a path, or ``stdin``).
        gravity: m/s², the walk's meta.json ``gravity``, or None (the config's, or the EKF's, then).
        rate_hz: the nominal sample rate where known before the samples (a walk), else None.
        checked: whether the whole input's units and values were checked already (a walk).
        ended: why :meth:`read` returned None (``"end of input"``, ``"idle timeout …"``).
        bad_lines: lines skipped; bad_examples: the first :data:`SHOWN_BAD_LINES` of them.
        glitches: readings beyond the glitch limits, set to NaN.
    """

    array: ArrayGeometry
    name: str
    gravity: float | None = None
    rate_hz: float | None = None
    checked: bool = False
    ended: str = ""

    def __init__(self) -> None:
        self.bad_lines = 0
        self.bad_examples: list[str] = []
        self.glitches = 0

    def read(self, max_samples: int, timeout: float) -> Samples | None:
        """Up to ``max_samples`` next samples, waiting up to ``timeout`` s for the first.

        Returns None at the end of the input, and samples that may be none while nothing came.
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release the input (files, threads)."""


class WalkSource(Source):
    """A walk directory played back: as fast as possible, or with ``realtime`` at its own speed.

    Args:
        path: the walk directory (read and checked at once, :func:`pdr.data.read_walk`).
        realtime: hand out each sample when its time (from the first) has passed on the clock.
        wait: sleeps up to its argument in s (``threading.Event.wait`` of the stop event, so
            that an interrupt ends a real-time wait).
        clock: s, monotonic.
    """

    checked = True

    def __init__(
        self,
        path: str | Path,
        realtime: bool = False,
        wait: Callable[[float], object] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ):
        from pdr.data.io import read_walk

        super().__init__()
        self.walk = read_walk(path)
        self.array = self.walk.array
        self.name = str(path)
        self.gravity = float(self.walk.meta["gravity"]) if "gravity" in self.walk.meta else None
        self.rate_hz = self.walk.rate
        self._realtime, self._wait, self._clock = realtime, wait, clock
        self._i, self._wall0 = 0, None

    def read(self, max_samples: int, timeout: float) -> Samples | None:
        """See :meth:`Source.read`."""
        w, i = self.walk, self._i
        if i >= w.n_samples:
            self.ended = "end of input"
            return None
        now = self._clock()
        if not self._realtime:
            j = min(w.n_samples, i + max_samples)
            arrival = np.full(j - i, now)
        else:
            if self._wall0 is None:
                self._wall0 = now
            due = int(np.searchsorted(w.t - w.t[0], now - self._wall0, side="right"))
            if due <= i:
                self._wait(min(timeout, w.t[i] - w.t[0] - (now - self._wall0)))
                return Samples.empty(w.n_sensors, w.stance is not None)
            j = min(due, i + max_samples)
            arrival = self._wall0 + (w.t[i:j] - w.t[0])
        self._i = j
        stance = None if w.stance is None else w.stance[i:j].astype(np.float64)
        return Samples(w.t[i:j], w.gyr[i:j], w.acc[i:j], stance, arrival)


class LineParser:
    """Parse lines of the walk format's ``imu.csv`` columns (see the module docstring).

    Args:
        header: the header line (comma separated column names).
        array: the geometry: columns ``gyr{i}_x..z``, ``acc{i}_x..z`` for its K sensors.
        source: the input's name, for messages.

    Raises:
        WalkFormatError: a header not separated by commas, or whose columns are not the
            format's for K sensors (:func:`pdr.data.validate.check_columns`).
    """

    def __init__(self, header: str, array: ArrayGeometry, source: str):
        from pdr.data.io import header_delimiter
        from pdr.data.screen import LIMITS

        sep = header_delimiter(header)
        if sep is not None:
            raise WalkFormatError(source, f"the header is separated by {sep}, not commas as in "
                                  "imu.csv", row=0)  # fmt: skip
        names = [c.strip() for c in header.split(",")]
        check_columns(names, array.n_sensors, source)
        k = array.n_sensors
        self.names = names
        self.source = source
        self._t = names.index("t")
        self._sensor_names = sensor_columns("gyr", k) + sensor_columns("acc", k)
        self._sensors = [names.index(c) for c in self._sensor_names]
        self._stance = names.index("stance") if "stance" in names else None
        self.has_stance = self._stance is not None
        self._limit = np.repeat([LIMITS["gyr"], LIMITS["acc"]], 3 * k)
        self.last_t, self.last_row = -math.inf, 0
        self.glitches = 0

    def parse(self, text: str, row: int) -> tuple[float, np.ndarray, float] | str:
        """``(t, readings (6K,) gyr then acc, stance)`` of a line, or why it is not a sample.

        Readings beyond the glitch limits become NaN (:attr:`glitches` counts them).

        Raises:
            WalkFormatError: ``t`` not after the previous sample's (the stream must stop).
        """
        fields = text.split(",")
        if len(fields) != len(self.names):
            return f"{len(fields)} field(s), the header has {len(self.names)}"
        try:
            t = float(fields[self._t])
        except ValueError:
            return _bad("t", f"not a number: {fields[self._t].strip()!r}")
        if not math.isfinite(t):
            return _bad("t", f"t must be a finite number of seconds, found {t}")
        cells = [fields[i].strip() for i in self._sensors]
        try:
            values = np.array([c if c else "nan" for c in cells], dtype=np.float64)
        except ValueError:
            j = next(j for j, c in enumerate(cells) if not _is_number(c))
            return _bad(self._sensor_names[j], f"not a number: {cells[j]!r}")
        if np.isinf(values).any():
            j = int(np.flatnonzero(np.isinf(values))[0])
            return _bad(self._sensor_names[j], f"{values[j]} is not valid (±inf never is)")
        stance = math.nan
        if self._stance is not None:
            cell = fields[self._stance].strip()
            try:
                stance = float(cell)
            except ValueError:
                stance = math.nan
            if stance not in (0.0, 1.0):
                return _bad("stance", f"stance must be 0 or 1, found {cell!r}")
        if not t > self.last_t:
            raise WalkFormatError(
                self.source,
                f"t must be strictly increasing: t = {t!r} s is not after t = {self.last_t!r} s "
                f"of row {self.last_row} (the stream stops here)",
                column="t",
                row=row,
            )
        self.last_t, self.last_row = t, row
        glitch = np.abs(values) > self._limit
        if glitch.any():
            values[glitch] = np.nan
            self.glitches += int(glitch.sum())
        return t, values, stance


def _bad(column: str, reason: str) -> str:
    return f"column {column!r}: {reason}"


def _is_number(cell: str) -> bool:
    try:
        float(cell or "nan")
    except ValueError:
        return False
    return True


class _LineSource(Source):
    """Lines of text: the header, then one sample per line (see the module docstring)."""

    def __init__(self, array: ArrayGeometry, name: str):
        super().__init__()
        self.array = array
        self.name = name
        self.parser: LineParser | None = None
        self._row = 0
        self._error: WalkFormatError | None = None

    @property
    def has_stance(self) -> bool | None:
        """Whether the lines have a stance column (None until the header is in)."""
        return None if self.parser is None else self.parser.has_stance

    def _lines(self, max_lines: int, timeout: float) -> list[tuple[bytes, float]] | None:
        """Up to ``max_lines`` next lines with their arrival times; None at the end."""
        raise NotImplementedError

    def read(self, max_samples: int, timeout: float) -> Samples | None:
        """See :meth:`Source.read`; a bad ``t`` raises once the samples before it are out."""
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        lines = self._lines(max_samples, timeout)
        if lines is None:
            if self.parser is None:
                raise WalkFormatError(self.name, f"no header line ({self.ended})")
            return None
        rows = []
        for raw, arrival in lines:
            text = raw.decode("utf-8", errors="replace").strip()
            if not text:
                continue
            if self.parser is None:
                self.parser = LineParser(text.lstrip("\ufeff"), self.array, self.name)
                continue
            self._row += 1
            try:
                parsed = self.parser.parse(text, self._row)
            except WalkFormatError as e:
                self._error = e
                break
            if isinstance(parsed, str):
                self._skip(parsed)
            else:
                rows.append((*parsed, arrival))
        if self.parser is not None:
            self.glitches = self.parser.glitches
        k = self.array.n_sensors
        if not rows:
            if self._error is not None:
                error, self._error = self._error, None
                raise error
            return Samples.empty(k, bool(self.has_stance))
        t, values, stance, arrival = (np.array(c) for c in zip(*rows, strict=True))
        readings = values.reshape(len(t), 2, k, 3)
        return Samples(t, readings[:, 0], readings[:, 1],
                       stance if self.parser.has_stance else None, arrival)  # fmt: skip

    def _skip(self, reason: str) -> None:
        self.bad_lines += 1
        message = f"{self.name}, row {self._row}: {reason}; line skipped"
        if self.bad_lines <= SHOWN_BAD_LINES:
            self.bad_examples.append(message)
            if self.bad_lines == SHOWN_BAD_LINES:
                message += " (further bad lines are only counted)"
            warnings.warn(message, WalkFormatWarning, stacklevel=2)


class CsvFileSource(_LineSource):
    """A CSV file of ``imu.csv`` columns: read to its end, or with ``follow`` while it grows.

    Followed, the source waits for new lines and ends once none came for ``idle_timeout`` s (a
    last line without its newline is then taken as it is); a file that shrinks (truncated or
    replaced) stops it with an error.

    Args:
        path: the file.
        array: its sensors' geometry.
        follow: keep reading as the file grows.
        idle_timeout: s without a new line after which a followed file has ended.
        wait: sleeps up to its argument in s (the stop event's ``wait``).
        clock: s, monotonic.
    """

    def __init__(
        self,
        path: str | Path,
        array: ArrayGeometry,
        follow: bool = False,
        idle_timeout: float = 5.0,
        wait: Callable[[float], object] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ):
        super().__init__(array, str(path))
        self.path = Path(path)
        self._file = open(self.path, "rb")  # closed by close()
        self._follow, self._idle = follow, idle_timeout
        self._wait, self._clock = wait, clock
        self._rest = b""
        self._queue: deque[tuple[bytes, float]] = deque()
        self._last_data = clock()
        self._done = False

    def _fill(self) -> bool:
        data = self._file.read(_READ_BYTES)
        if not data:
            if os.fstat(self._file.fileno()).st_size < self._file.tell():
                raise WalkFormatError(self.path, "the file shrank while it was read (truncated "
                                      "or replaced?): the stream stops here")  # fmt: skip
            return False
        now = self._clock()
        *lines, self._rest = (self._rest + data).split(b"\n")
        self._queue.extend((line, now) for line in lines)
        self._last_data = now
        return True

    def _lines(self, max_lines: int, timeout: float) -> list[tuple[bytes, float]] | None:
        if not self._queue and not self._done and not self._fill():
            idle = self._clock() - self._last_data
            if self._follow and idle < self._idle:
                self._wait(min(timeout, _POLL_S, self._idle - idle))
                return []
            self._done = True
            self.ended = f"idle timeout ({self._idle:g} s without data)" if self._follow else (
                "end of input")  # fmt: skip
            if self._rest:
                self._queue.append((self._rest, self._clock()))
                self._rest = b""
        if not self._queue:
            return None if self._done else []
        return [self._queue.popleft() for _ in range(min(max_lines, len(self._queue)))]

    def close(self) -> None:
        """Close the file."""
        self._file.close()


def _stdin_reader() -> BinaryIO:
    """A reader of its own on a duplicate of fd 0, or ``sys.stdin.buffer`` if it has no fd."""
    try:
        return os.fdopen(os.dup(sys.stdin.fileno()), "rb")
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both
        return sys.stdin.buffer


class StdinSource(_LineSource):
    """Lines from standard input (or another binary stream), read by a background thread.

    The thread only reads (so that the driver can stop on a signal while no line comes); the
    lines wait in a queue with their arrival times.
    """

    def __init__(self, array: ArrayGeometry, stream: BinaryIO | None = None):
        super().__init__(array, "stdin")
        # Its own reader of a duplicate of fd 0, not sys.stdin: a stream ended by a signal while
        # stdin stays open leaves the thread blocked in a read, holding its reader's lock, and
        # the interpreter's shutdown would then abort on sys.stdin's (exit status -6).
        self._stream = stream if stream is not None else _stdin_reader()
        self._queue: queue.Queue[tuple[bytes, float] | None] = queue.Queue()
        self._eof = False
        self._thread = threading.Thread(target=self._reader, name="pdr-stdin", daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        try:
            for line in iter(self._stream.readline, b""):
                self._queue.put((line, time.monotonic()))
        finally:
            self._queue.put(None)

    def _lines(self, max_lines: int, timeout: float) -> list[tuple[bytes, float]] | None:
        if self._eof:
            self.ended = "end of input"
            return None
        try:
            first = self._queue.get(timeout=timeout)
        except queue.Empty:
            return []
        lines = []
        item = first
        while True:
            if item is None:
                self._eof = True
                break
            lines.append(item)
            if len(lines) >= max_lines:
                break
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        if self._eof and not lines:
            self.ended = "end of input"
            return None
        return lines
