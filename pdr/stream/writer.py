"""Outputs of ``pdr stream``: ``head.csv`` and ``trajectory.csv`` written as the estimates come.

Both files are in the trajectory format (``docs/walk-format.md``): the columns of
:func:`pdr.data.results.trajectory_columns` (and its checks) and the number formatting of
:func:`pdr.data.results.write_trajectory` (floats in their shortest round-trip form, NaN as
``NaN``, stance 0/1). While the stream runs, rows are appended to ``NAME.partial`` whole lines
at a time, each append one write, flushed to the operating system, so that a stream killed at
any point leaves a ``.partial`` that holds valid rows up to its last estimate. At the end
(:meth:`StreamOutputs.close`) the files are fsynced and renamed into place, then
``report.json`` and ``manifest.json`` are written as one unit
(:func:`pdr.data.atomic.write_unit`).

The header is fixed by the first rows: the pose columns, the bias columns of K sensors, stance,
then ``std_px..z``, ``std_yaw``, ``std_bg{i}_x..z``, ``std_ba{i}_x..z`` (and any other
``std_*`` column of the first rows). A later row without one of these (e.g. an update without
marginals) gets NaN there; a column the header lacks is left out, with one warning.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from pdr.data.atomic import (
    MANIFEST,
    WriteError,
    csv_body,
    fsync_path,
    write_text_atomic,
    write_unit,
)
from pdr.data.io import json_text
from pdr.data.results import trajectory_columns
from pdr.data.trajectory import Trajectory
from pdr.stream.estimator import OnlineUpdate

HEAD, FINAL, REPORT = "head.csv", "trajectory.csv", "report.json"
#: Every file ``pdr stream`` writes into its output folder.
OUTPUTS = (HEAD, FINAL, REPORT, MANIFEST)
PARTIAL = ".partial"


def partial_path(path: Path) -> Path:
    """Where the rows of ``path`` are appended while the stream runs."""
    return path.with_name(path.name + PARTIAL)


def _standard_std(k: int) -> list[str]:
    cols = [f"std_p{a}" for a in "xyz"] + ["std_yaw"]
    return cols + [f"std_{b}{i}_{a}" for b in ("bg", "ba") for i in range(k) for a in "xyz"]


class RowFile:
    """One trajectory-format file appended row by row (``NAME.partial``), renamed at the end."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self.rows = 0
        self._fd: int | None = None
        self._columns: list[str] | None = None
        self._warned = False

    def _open(self, columns: dict[str, np.ndarray], k: int | None) -> None:
        names = list(columns)
        if any(n.startswith("std_") for n in names) or k is not None:
            first_std = [n for n in names if n.startswith("std_")]
            names = [n for n in names if not n.startswith("std_")]
            std = _standard_std(k) if k is not None else []
            names += std + [n for n in first_std if n not in std]
        self._columns = names
        try:
            self._fd = os.open(self.partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        except OSError as e:
            raise WriteError(self.partial, e) from e
        self._write((",".join(names) + "\n").encode())

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self._fd, view) :]
        except OSError as e:
            raise WriteError(self.partial, e) from e

    def append(self, traj: Trajectory | None, rows: tuple[list[str], bytes] | None = None) -> None:
        """Append the rows of ``traj`` (None or no rows: nothing).

        ``rows``: these rows as :meth:`format` gave them for another file (the same text where
        both files have the same columns).
        """
        if traj is None or len(traj.t) == 0:
            return
        if rows is None or rows[0] != self._columns:
            rows = self.format(traj)
        self._write(rows[1])
        self.rows += len(traj.t)

    def format(self, traj: Trajectory) -> tuple[list[str], bytes]:
        """The file's columns and the text of the rows of ``traj`` (opening the file first)."""
        columns = trajectory_columns(traj)
        if self._fd is None:
            k = None if traj.b_g is None else np.asarray(traj.b_g).shape[1]
            self._open(columns, k)
        extra = [c for c in columns if c not in self._columns]
        if extra and not self._warned:
            self._warned = True
            warnings.warn(f"{self.path}: column(s) {', '.join(extra)} came after the header was "
                          "written and are left out", stacklevel=2)  # fmt: skip
        nan = np.full(len(traj.t), np.nan)
        return self._columns, csv_body([np.asarray(columns.get(c, nan)) for c in self._columns])

    def close(self, path: Path | None = None) -> None:
        """Fsync and rename the ``.partial`` onto its name (``path``: the same, from write_unit)."""
        if self._fd is None:
            return
        try:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None
            os.replace(self.partial, path or self.path)
            fsync_path(self.path.parent, directory=True)
        except OSError as e:
            raise WriteError(self.path, e) from e


class StreamOutputs:
    """``head.csv``, ``trajectory.csv`` (appended as the estimates come) and ``report.json``.

    Args:
        out: the output folder (created where missing).
    """

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.head = RowFile(self.out / HEAD)
        self.final = RowFile(self.out / FINAL)

    def write(self, update: OnlineUpdate) -> None:
        """Append an update's head and final rows (formatted once where they are the same)."""
        head = update.head
        rows = self.head.format(head) if head is not None and len(head.t) else None
        self.head.append(head, rows)
        self.final.append(update.final, rows if update.final is head else None)

    def close(self, report: dict) -> None:
        """Rename the row files into place, then write ``report.json`` and ``manifest.json``.

        A file without any row is not written (``report.json`` says why).
        """
        writers = {f.path.name: f.close for f in (self.final, self.head) if f.rows}
        text = json_text(report, REPORT)
        writers[REPORT] = lambda path: write_text_atomic(path, text)
        write_unit(self.out, writers)
