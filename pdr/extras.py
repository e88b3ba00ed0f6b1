"""The optional extras of ``pip install pdr``, and the error that names the one to install.

The core install (numpy, pandas, scipy, pyyaml, onnxruntime) reads, converts and checks walks,
detects stance (classical and learned) and evaluates; the rest comes with an extra
(``pyproject.toml``). :func:`require` imports a module of an extra or raises
:class:`MissingExtraError`; the CLI turns that error (and any ``ModuleNotFoundError`` of such a
module) into one line, exit status 2.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

# top-level module -> the extra that installs it
EXTRAS = {
    "torch": "smooth",
    "threadpoolctl": "smooth",
    "pyarrow": "parquet",
    "matplotlib": "plot",
    "lightning": "train",
    "onnx": "train",
    "jsonargparse": "train",
}


def install_hint(module: str) -> str:
    """``"torch, in the 'smooth' extra: pip install 'pdr[smooth]'"`` for a module of EXTRAS."""
    extra = EXTRAS[module]
    return f"{module}, in the '{extra}' extra: pip install 'pdr[{extra}]'"


class MissingExtraError(ModuleNotFoundError):
    """A module of an extra is not installed; the message names the extra to install."""

    def __init__(self, module: str, what: str):
        self.extra = EXTRAS[module]
        super().__init__(f"{what} needs {install_hint(module)}", name=module)


def missing_extra(error: ImportError) -> str | None:
    """The top-level module of an extra that ``error`` is about, where it is not installed.

    None for a module of no extra, and for one that is installed (a broken install, or a
    missing submodule, is not fixed by installing the extra).
    """
    top = (getattr(error, "name", None) or "").split(".")[0]
    if top not in EXTRAS:
        return None
    try:
        installed = importlib.util.find_spec(top) is not None
    except (ImportError, ValueError):  # ValueError: in sys.modules without a spec
        installed = False
    return None if installed else top


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` (a module of an extra, or one of its submodules) for ``what``.

    Raises:
        MissingExtraError: the module's top-level package is not installed; the message is
            e.g. "pdr.smooth needs torch, in the 'smooth' extra: pip install 'pdr[smooth]'".
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = missing_extra(e)
        if top is None:
            raise
        raise MissingExtraError(top, what) from None
