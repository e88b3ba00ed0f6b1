"""``pdr convert SOURCE FILE OUT_DIR``: convert a recording into a walk directory.

SOURCE is ``csv`` (a CSV/TSV export; a vendor layout is detected from the header), ``xsens``,
``xio``, ``microstrain`` (that vendor's export) or ``pyshoe`` (a pyshoe processed trial .mat).
The import policy is ``docs/walk-format.md``, "Importing a CSV export". The readers (pandas,
scipy for pyshoe) are imported where used, so that ``pdr --help`` starts fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from pdr.data.atomic import check_output_dir, refuse_overwriting
from pdr.errors import ConfigError, PdrError

HELP = (
    "convert a recording into a walk directory: a CSV/TSV export (csv, xsens, xio, "
    "microstrain) or a pyshoe .mat"
)
# The options of the CSV readers, with their defaults (pyshoe takes none of them).
_CSV_OPTIONS = {"array": None, "map": None, "gyro_unit": None, "acc_unit": None,
                "time_unit": None, "rate": None, "sort": False, "left_handed": None}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add SOURCE, FILE, OUT_DIR and the import options."""
    from pdr.data.csv_import import ACC_UNITS, GYR_UNITS
    from pdr.data.vendors import VENDORS

    parser.add_argument(
        "source",
        choices=("csv", *VENDORS, "pyshoe"),
        help="csv = a CSV/TSV export of one IMU (columns found from the header; a vendor "
        "layout where the header is one), xsens = Xsens MT Manager text/CSV, xio = x-io NGIMU "
        "/ x-IMU CSV, microstrain = MicroStrain SensorConnect CSV, pyshoe = a University of "
        "Toronto / pyshoe processed trial .mat",
    )
    parser.add_argument("file", metavar="FILE", help="the recording, e.g. export.csv")
    parser.add_argument(
        "out", metavar="OUT_DIR", help="walk directory to write (files of an existing walk "
        "are replaced; never the input)"
    )  # fmt: skip
    parser.add_argument(
        "--array", metavar="NAME|FILE",
        help="the array geometry: a preset (single, mimu22bt, mimu4444) or an array.json "
        "(default: single, for one IMU); each sensor's R_SB states its axes",
    )  # fmt: skip
    parser.add_argument(
        "--map", action="append", metavar="KEY=COLUMN|MAPPING.yaml",
        help="which column holds what: KEY is t, counter, gyr_x..z, acc_x..z (one IMU) or "
        "gyr{i}_x..z, acc{i}_x..z (sensor i); -COLUMN negates it; or a YAML file of "
        "KEY: COLUMN lines; repeatable",
    )  # fmt: skip
    parser.add_argument("--gyro-unit", choices=sorted(GYR_UNITS), help="where the header "
                        "does not say")  # fmt: skip
    parser.add_argument("--acc-unit", choices=sorted(ACC_UNITS), help="where the header "
                        "does not say")  # fmt: skip
    parser.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), help="of the time "
                        "column, where the header does not say")  # fmt: skip
    parser.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="sample rate, for a file "
        "without a time column (with a sample counter, or one row per sample)",
    )
    parser.add_argument("--sort", action="store_true", help="sort rows out of time order "
                        "(default: refuse them)")  # fmt: skip
    parser.add_argument(
        "--left-handed", choices=("x", "y", "z"), metavar="AXIS",
        help="the sensor frame is left-handed: negate this axis (x, y or z) of every gyroscope "
        "and accelerometer",
    )  # fmt: skip
    parser.add_argument(
        "--format", choices=("csv", "parquet"), default="csv",
        help="table format: imu.csv (default) or imu.parquet",
    )  # fmt: skip


def _mapping(items: list[str] | None) -> tuple[dict[str, str], list[Path]]:
    """``--map`` items as one key -> column dict, and the mapping files read."""
    out, files = {}, []
    for item in items or []:
        if "=" in item:
            key, col = item.split("=", 1)
            out[key.strip()] = col.strip()
            continue
        path = Path(item)
        if path.suffix not in (".yaml", ".yml"):
            raise ConfigError(f"--map {item}: expected KEY=COLUMN or a .yaml mapping file")
        try:
            data = yaml.safe_load(path.read_text())
        except OSError as e:
            raise ConfigError(f"{path}: cannot be read: {e.strerror or e}") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML: {e}") from None
        if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
            raise ConfigError(f"{path}: expected KEY: COLUMN lines (column names as strings)")
        out.update({str(k): v for k, v in data.items()})
        files.append(path)
    return out, files


def run(args: argparse.Namespace) -> int:
    """Read the recording and write it as a walk."""
    from pdr.data.io import walk_files, write_walk
    from pdr.data.vendors import read_export

    inputs = [Path(args.file)]
    if args.source == "pyshoe":
        given = [f"--{k.replace('_', '-')}" for k, v in _CSV_OPTIONS.items() if
                 getattr(args, k) != v]  # fmt: skip
        if given:
            raise PdrError(f"{', '.join(given)}: options of the CSV readers, not of pyshoe")
    mapping, files = _mapping(args.map)
    inputs += files
    if args.array and Path(args.array).suffix == ".json":
        inputs.append(Path(args.array))
    check_output_dir(args.out)
    refuse_overwriting(walk_files(args.out), inputs)
    if args.source == "pyshoe":
        from pdr.data.pyshoe import read_pyshoe_mat  # scipy

        walk = read_pyshoe_mat(args.file)
    else:
        walk = read_export(
            args.file, args.source, mapping, array=args.array or "single",
            gyro_unit=args.gyro_unit, acc_unit=args.acc_unit, time_unit=args.time_unit,
            rate=args.rate, sort=args.sort, left_handed=args.left_handed,
        )  # fmt: skip
    write_walk(walk, args.out, fmt=args.format)
    print(
        f"wrote {args.out}: {walk.n_samples} samples, {walk.duration:.2f} s, "
        f"{walk.n_sensors} sensor(s)"
    )
    return 0
