"""Where the shipped configs (array presets, smoother/detector YAML) and models live.

In a source tree (an editable install, ``pip install -e .``, see README) the shipped files are
``configs/`` and ``models/`` beside the ``pdr/`` package, found from ``pdr.__file__``; an install
that is not editable (``pip install .``, a wheel) has copies under ``<base>/share/pdr``
(``[tool.setuptools.data-files]`` of ``pyproject.toml``), where ``<base>`` is the scheme's base:
the environment's prefix, the user base with ``pip install --user`` (e.g. ``~/.local``), or
``--prefix DIR``, found from where the package itself was installed
(``<base>/lib/pythonX.Y/site-packages/pdr``). Every command works from any working
directory. ``PDR_HOME`` overrides the root. The public
datasets (:func:`shared_data_root`) are read from ``$PDR_SHARED_DATA``, else ``shared/data``
beside the repository.
"""

from __future__ import annotations

import os
import site
import sys
from pathlib import Path


def project_root() -> Path:
    """Return the folder that holds ``configs/`` and ``models/`` (module docstring)."""
    env = os.environ.get("PDR_HOME")
    if env:
        candidates = [Path(env)]
    else:
        package = Path(__file__).resolve().parent
        candidates = [package.parent]  # a source tree
        if len(package.parents) > 3:  # <base>/lib/pythonX.Y/site-packages/pdr
            candidates.append(package.parents[3] / "share" / "pdr")
        bases = (Path(sys.prefix), Path(site.getuserbase()))
        candidates = list(dict.fromkeys(candidates + [b / "share" / "pdr" for b in bases]))
    for root in candidates:
        if (root / "configs").is_dir():
            return root
    raise FileNotFoundError(
        f"pdr's shipped configs were not found under {' or '.join(map(str, candidates))}: "
        "install pdr with pip (README), or set PDR_HOME to the folder holding configs/ and "
        "models/"
    )


def config_path(*parts: str) -> Path:
    """Path of a shipped config, e.g. ``config_path("arrays", "mimu22bt.json")``."""
    return project_root().joinpath("configs", *parts)


def model_path(*parts: str) -> Path:
    """Path of a shipped model file, e.g. ``model_path("stance_tcn.onnx")``."""
    return project_root().joinpath("models", *parts)


def shared_data_root() -> Path:
    """The public datasets' folder: ``$PDR_SHARED_DATA``, else ``../shared/data`` of the repo.

    Used by the evaluation harness (:mod:`pdr.bench.datasets`), training and the tests; the
    folder need not exist (callers say so where they need it).
    """
    env = os.environ.get("PDR_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
