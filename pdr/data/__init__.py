"""Walks in and out.

The in-memory :class:`Walk`, the walk format (``docs/walk-format.md``) and its validation,
crop/resample, the CSV and vendor-export importers, the public-dataset loaders, and the
estimator result files.

The names below are loaded on first use, so that importing a light submodule (e.g.
:mod:`pdr.data.atomic`) does not import pandas and scipy; ``crop`` and ``resample`` (numpy
only) are imported at once, so that ``pdr.data.resample`` stays the function, not its module.
"""

from __future__ import annotations

import importlib

from pdr.data.resample import crop, resample

# name -> the submodule that defines it
_WHERE = {
    "ArrayGeometry": "walk",
    "Trajectory": "trajectory",
    "Walk": "walk",
    "WalkBatch": "walk",
    "WalkFormatWarning": "validate",
    "import_csv": "csv_import",
    "load_array": "array",
    "read_array": "array",
    "read_export": "vendors",
    "read_pyshoe_mat": "pyshoe",
    "read_stance": "results",
    "read_trajectory": "results",
    "read_walk": "io",
    "to_batch": "walk",
    "walk_columns": "io",
    "write_array": "array",
    "write_stance": "results",
    "write_trajectory": "results",
    "write_walk": "io",
}
__all__ = ["crop", "resample", *_WHERE]


def __getattr__(name: str):
    """Import the submodule that defines ``name`` on first use (PEP 562)."""
    if name not in _WHERE:
        raise AttributeError(f"module 'pdr.data' has no attribute {name!r}")
    return getattr(importlib.import_module(f"pdr.data.{_WHERE[name]}"), name)
