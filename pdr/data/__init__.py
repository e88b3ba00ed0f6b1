"""Walks in and out.

The in-memory :class:`Walk`, the walk format (``docs/walk-format.md``) and its validation,
crop/resample, the CSV and vendor-export importers, the public-dataset loaders, and the
estimator result files.
"""

from pdr.data.array import load_array, read_array, write_array
from pdr.data.csv_import import import_csv
from pdr.data.io import read_walk, walk_columns, write_walk
from pdr.data.pyshoe import read_pyshoe_mat
from pdr.data.resample import crop, resample
from pdr.data.results import read_stance, read_trajectory, write_stance, write_trajectory
from pdr.data.trajectory import Trajectory
from pdr.data.validate import WalkFormatWarning
from pdr.data.vendors import read_export
from pdr.data.walk import ArrayGeometry, Walk, WalkBatch, to_batch

__all__ = [
    "ArrayGeometry",
    "Trajectory",
    "Walk",
    "WalkBatch",
    "WalkFormatWarning",
    "crop",
    "import_csv",
    "load_array",
    "read_array",
    "read_export",
    "read_pyshoe_mat",
    "read_stance",
    "read_trajectory",
    "read_walk",
    "resample",
    "to_batch",
    "walk_columns",
    "write_array",
    "write_stance",
    "write_trajectory",
    "write_walk",
]
