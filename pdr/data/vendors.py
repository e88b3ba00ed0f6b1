"""Named readers of vendor exports, built on :mod:`pdr.data.csv_import`.

The policy is that of ``docs/walk-format.md``, section "Importing a CSV export".

Each reader is a column/unit map plus the export's header handling, taken from the vendor's
published description (cited per reader):

* ``xsens``: Xsens MT Manager text/CSV export. ``//`` comment lines, then a tab- (or comma-)
  separated header ``PacketCounter SampleTimeFine … Acc_X Acc_Y Acc_Z Gyr_X Gyr_Y Gyr_Z …``.
  Acc_* in m/s², Gyr_* in rad/s, the packet counter wraps at 65535 (MTw User Manual, data
  table: https://www.manualshelf.com/manual/xsens-technologies/awnddng/user-manual-english/
  page-45.html); SampleTimeFine is a 0.1 ms time stamp of 4 bytes, i.e. it wraps at 2³²
  (MTi User Manual MT0605P.E, section 4.12.3: https://manualshive.com/ru/manual/xsens/
  mti-10-imu/889678?page=51). Without SampleTimeFine, t = PacketCounter / rate, the rate from
  a ``// Update Rate: 100.0Hz`` comment line or ``--rate``.
* ``xio``: x-io Technologies NGIMU ``sensors.csv`` (``Time (s),Gyroscope X (deg/s),…,
  Accelerometer X (g),…``: https://github.com/xioTechnologies/NGIMU-MATLAB-Import-Logged-Data-
  Example, ``My Session/*/sensors.csv``) and x-IMU ``CalInertialAndMag.csv`` (``Packet number,
  Gyroscope X (deg/s),…``, no time: ``--rate``; https://github.com/xioTechnologies/Gait-
  Tracking-With-x-IMU, ``Datasets/*_CalInertialAndMag.csv``). Units are in the header.
* ``microstrain``: MicroStrain SensorConnect CSV: ``Time`` and ``NODE:channel`` columns
  (``inertial-6253.76535:scaledAccelX``; koroglu's walks, meta.json in
  ``shared/data/koroglu_gx5_raw``), optionally after a ``DATA_START`` line; ``:valid`` flag
  columns mark values that are not valid. scaledAccel in g, scaledGyro in rad/s (MIP data
  dictionary, fields 0x80,0x04 and 0x80,0x05: https://github.com/LORD-MicroStrain/mip_sdk,
  ``src/mip/definitions/data_sensor.h``).

OpenShoe / MIMU22BT: no public description of a log file format was found (their output is a
binary serial packet stream); export it to CSV with named columns and use ``csv``.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from pathlib import Path

from pdr.data.csv_import import Layout, Table, import_table, parse_mapping, read_table
from pdr.data.walk import Walk
from pdr.errors import WalkFormatError

XSENS_SOURCE = (
    "Xsens MTw User Manual (data table) and MTi User Manual MT0605P.E section 4.12.3: Acc_* m/s², "
    "Gyr_* rad/s, SampleTimeFine 0.1 ms, PacketCounter wraps at 65535"
)
XIO_SOURCE = "x-io Technologies NGIMU / x-IMU CSV files: units in the header"
MICROSTRAIN_SOURCE = (
    "MicroStrain SensorConnect CSV; MIP data dictionary 0x80,0x04 scaledAccel g, 0x80,0x05 "
    "scaledGyro rad/s"
)


def _xyz(prefix: str, names: list[str], key: str) -> dict[str, str] | None:
    cols = {f"{key}0_{a}": f"{prefix}{a.upper()}" for a in "xyz"}
    return cols if all(c in names for c in cols.values()) else None


def xsens_layout(table: Table) -> Layout | None:
    """The Xsens MT Manager layout, or None where the header is not one."""
    names = list(table.df.columns)
    acc, gyr = _xyz("Acc_", names, "acc"), _xyz("Gyr_", names, "gyr")
    if not (acc and gyr and {"PacketCounter", "SampleTimeFine"} & set(names)):
        return None
    rate = None
    for line in table.preamble:
        if m := re.search(r"Update Rate:\s*([0-9.]+)\s*Hz", line):
            rate = float(m.group(1))
    columns = {**acc, **gyr}
    wrap = None
    if "SampleTimeFine" in names and table.df["SampleTimeFine"].notna().all():
        columns["t"], wrap = "SampleTimeFine", 2.0**32
        rate = None
    elif "PacketCounter" in names:
        columns["counter"] = "PacketCounter"
    units = {"acc": "m/s2", "gyr": "rad/s", "t": "100us"}
    return Layout("xsens", columns, units, time_wrap=wrap, rate=rate, source=XSENS_SOURCE)


def xio_layout(table: Table) -> Layout | None:
    """The x-io NGIMU / x-IMU layout, or None where the header is not one."""
    names = list(table.df.columns)
    gyr = {f"gyr0_{a}": f"Gyroscope {a.upper()} (deg/s)" for a in "xyz"}
    acc = {f"acc0_{a}": f"Accelerometer {a.upper()} (g)" for a in "xyz"}
    if not all(c in names for c in (*gyr.values(), *acc.values())):
        return None
    columns = {**gyr, **acc}
    if "Time (s)" in names:
        columns["t"] = "Time (s)"
    elif "Packet number" in names:
        columns["counter"] = "Packet number"
    return Layout("xio", columns, source=XIO_SOURCE)


def microstrain_layout(table: Table) -> Layout | None:
    """The MicroStrain SensorConnect layout, or None where the header is not one."""
    names = list(table.df.columns)
    columns, valid = {}, {}
    for key, channel in (("acc", "scaledAccel"), ("gyr", "scaledGyro")):
        for a in "xyz":
            hits = [c for c in names if c.split(":")[-1] == f"{channel}{a.upper()}"]
            if len(hits) != 1:
                return None
            columns[f"{key}0_{a}"] = hits[0]
            if f"{hits[0]}:valid" in names:
                valid[f"{key}0_{a}"] = f"{hits[0]}:valid"
    if "Time" in names:
        columns["t"] = "Time"
    units = {"acc": "g", "gyr": "rad/s"}
    return Layout("microstrain", columns, units, valid=valid, source=MICROSTRAIN_SOURCE)


VENDORS: dict[str, Callable[[Table], Layout | None]] = {
    "xsens": xsens_layout,
    "xio": xio_layout,
    "microstrain": microstrain_layout,
}
EXPECTED = {
    "xsens": "PacketCounter or SampleTimeFine, Acc_X..Z and Gyr_X..Z (MT Manager export)",
    "xio": "'Gyroscope X (deg/s)' … and 'Accelerometer X (g)' … (NGIMU / x-IMU CSV)",
    "microstrain": "'NODE:scaledAccelX' … and 'NODE:scaledGyroX' … (SensorConnect CSV)",
}


def read_export(
    path: str | Path, source: str = "csv", mapping: dict[str, str] | None = None, **options
) -> Walk:
    """Read a recording exported as CSV/TSV into a walk.

    Args:
        path: the export.
        source: ``csv`` (a vendor layout where the header is one, else columns found from the
            header names), or ``xsens``, ``xio``, ``microstrain`` (that layout, refused where
            the header is not one).
        mapping: key -> column overriding the layout's (:func:`pdr.data.csv_import.
            parse_mapping`: ``gyr_x``, ``acc0_z``, ``t``, ``counter``; ``-NAME`` negates).
        options: those of :func:`pdr.data.csv_import.import_table` (array, units, rate,
            sort, left_handed).
    """
    table = read_table(path)
    if source == "csv":
        layout = next((lay for f in VENDORS.values() if (lay := f(table))), None) or Layout()
    elif source in VENDORS:
        layout = VENDORS[source](table)
        if layout is None:
            raise WalkFormatError(
                path,
                f"not a {source} export: the header should have {EXPECTED[source]}; it has "
                f"{', '.join(repr(c) for c in list(table.df.columns)[:12])}",
                row=0,
            )
    else:
        raise ValueError(f"unknown source {source!r}; known: csv, {', '.join(VENDORS)}")
    if mapping:
        given = parse_mapping(mapping)
        clock = {"t", "counter"} & set(given)  # a time given replaces the layout's
        columns = {k: v for k, v in layout.columns.items() if not (clock and k in ("t", "counter"))}
        layout = dataclasses.replace(layout, columns={**columns, **given})
    return import_table(table, layout, **options)
