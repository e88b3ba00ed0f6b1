"""Safe output files: atomic, fsynced writes; units of files; checks before anything is written.

* :func:`atomic_path`: a temporary file in the target's folder, fsynced, then ``os.replace`` and
  an fsync of the folder. A failure (exception, full disk, killed process) never leaves a
  half-written file under the target name; an existing file is replaced only by a complete new
  one. A write that fails raises :class:`WriteError` (a :class:`~pdr.errors.PdrError`, exit
  status 2 in the CLI) naming the target.
* :func:`write_unit`: files that belong together (a walk's ``trajectory.csv`` and
  ``report.json``), each written atomically, then ``manifest.json`` (names, sizes, sha256)
  last; :func:`check_unit` tells whether the files on disk are the ones the manifest lists.
* :func:`check_output_dir`, :func:`check_output_file`, :func:`refuse_overwriting`: refuse an
  output path that cannot be written or that is one of the command's inputs, before any work.
* :func:`remove_leftovers`: temporary files of a killed writer.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

from pdr.errors import PdrError

MANIFEST = "manifest.json"
# Temporary files are ``.NAME.pdr-XXXXXXXX.tmp`` beside ``NAME``.
_TMP_INFIX = ".pdr-"
_LEFTOVER = re.compile(r"^\..+\.pdr-[a-z0-9_]+\.tmp$")
# mkstemp makes 0600 files; written files get the usual mode (0666 less the umask) instead.
_UMASK = os.umask(0)
os.umask(_UMASK)


class WriteError(PdrError, OSError):
    """An output that could not be written (full disk, no permission, a path under a file)."""

    def __init__(self, path: str | Path, error: OSError | str):
        if isinstance(error, OSError):
            reason = error.strerror or (os.strerror(error.errno) if error.errno else str(error))
            if error.errno == errno.ENOSPC:
                reason += " (free some space and run again: finished outputs are kept)"
        else:
            reason = error
        super().__init__(f"cannot write {path}: {reason}")
        self.path = Path(path)


def fsync_path(path: Path, directory: bool = False) -> None:
    """Fsync the file ``path``, or with ``directory`` the folder (EINVAL there is no error)."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    except OSError as e:
        if not (directory and e.errno == errno.EINVAL):  # file systems that cannot sync a folder
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsynced and renamed onto ``path``.

    Example::

        with atomic_path("out/trajectory.csv") as tmp:
            df.to_csv(tmp, index=False)

    Raises:
        WriteError: an ``OSError`` while writing (the message names ``path``).
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}{_TMP_INFIX}", suffix=".tmp",
                                    dir=path.parent)  # fmt: skip
        os.close(fd)
        tmp = Path(name)
        tmp.chmod(0o666 & ~_UMASK)
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, path)
        fsync_path(path.parent, directory=True)
    except WriteError:
        raise
    except OSError as e:
        raise WriteError(path, e) from e
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _digest(path: Path) -> dict:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return {"bytes": path.stat().st_size, "sha256": h.hexdigest()}


def write_unit(directory: str | Path, writers: Mapping[str, Callable[[Path], None]]) -> None:
    """Write files that belong together, then ``directory/manifest.json`` listing them.

    Each writer gets its file's final path and must write it atomically (e.g. with
    :func:`atomic_path`); files are written in the mapping's order. ``manifest.json``
    (``{"files": {name: {"bytes", "sha256"}}}``) is written last: until it is, the old manifest
    (if any) no longer matches the files, so :func:`check_unit` reports the unit incomplete.
    Files of the folder that are not in ``writers`` are left as they are.
    """
    directory = Path(directory)
    files = {}
    for name, write in writers.items():
        write(directory / name)
        files[name] = _digest(directory / name)
    write_text_atomic(directory / MANIFEST, json.dumps({"files": files}, indent=1) + "\n")


def check_unit(directory: str | Path, names: Iterable[str] = ()) -> str | None:
    """Tell why the files of ``directory`` are not the complete unit its manifest lists.

    Args:
        directory: the folder written by :func:`write_unit`.
        names: files the unit must hold (besides those the manifest lists).

    Returns:
        None where every listed file (and every one of ``names``) has the manifest's size and
        sha256; else the reason, e.g. ``"no manifest.json"`` or ``"trajectory.csv differs from
        manifest.json"``.
    """
    directory = Path(directory)
    try:
        files = json.loads((directory / MANIFEST).read_text())["files"]
    except FileNotFoundError:
        return f"no {MANIFEST}"
    except (OSError, ValueError, KeyError, TypeError):
        return f"{MANIFEST} cannot be read"
    for name in names:
        if name not in files:
            return f"{name} is not in {MANIFEST}"
    for name, want in files.items():
        try:
            if _digest(directory / name) != want:
                return f"{name} differs from {MANIFEST}"
        except OSError:
            return f"{name} is missing"
    return None


def remove_leftovers(directory: str | Path) -> list[Path]:
    """Remove the temporary files a killed :func:`atomic_path` left in ``directory``.

    Returns:
        The files removed (none where the folder does not exist).
    """
    try:
        entries = list(os.scandir(directory))
    except (FileNotFoundError, NotADirectoryError):
        return []
    removed = []
    for entry in entries:
        if _LEFTOVER.match(entry.name) and entry.is_file(follow_symlinks=False):
            Path(entry.path).unlink(missing_ok=True)
            removed.append(Path(entry.path))
    return removed


def _file_in_the_way(path: Path) -> Path | None:
    """The first of ``path`` and its parents that exists and is not a folder, or None."""
    for p in (path, *path.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


def check_output_dir(path: str | Path) -> None:
    """Refuse (:class:`WriteError`) an output folder that cannot be written, before any work.

    The folder, or where it is missing, its nearest existing parent, must be a folder in which a
    file can be created (tried with a temporary file, removed at once). Nothing is created.
    """
    path = Path(path)
    blocker = _file_in_the_way(path)
    if blocker is not None:
        what = "the output folder" if blocker == path else f"{path} would be under it"
        raise WriteError(path, f"{blocker} is a file, not a folder ({what})")
    existing = next(p for p in (path, *path.parents) if p.exists())
    try:
        fd, probe = tempfile.mkstemp(prefix=".pdr-probe-", dir=existing)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise WriteError(path, e) from None


def check_output_file(path: str | Path) -> None:
    """Refuse (:class:`WriteError`) an output file that cannot be written, before any work."""
    path = Path(path)
    if path.is_dir():
        raise WriteError(path, "it is a folder, not a file")
    check_output_dir(path.parent)


def refuse_overwriting(outputs: Iterable[str | Path], inputs: Iterable[str | Path]) -> None:
    """Refuse (:class:`~pdr.errors.PdrError`) outputs that are among a command's inputs.

    Paths are compared resolved (relative paths, ``..`` and symbolic links followed).

    Args:
        outputs: every file the command would write (or replace or remove).
        inputs: every file it reads.
    """
    read = {Path(p).resolve(): Path(p) for p in inputs}
    for out in outputs:
        source = read.get(Path(out).resolve())
        if source is not None:
            same = "" if str(source) == str(out) else f" ({source})"
            raise PdrError(f"{out} is an input of this command{same}: it would be overwritten; "
                           "write the output elsewhere")  # fmt: skip


def write_csv_atomic(path: str | Path, columns: Mapping[str, object]) -> None:
    """Numeric ``columns`` (equal lengths) as a CSV file, atomically: a header, then the rows.

    Floats are written in the shortest form that reads back to the same value (Arrow's
    formatting: ``1``, ``0.000001``, ``1e-7``, ``1e+10``), NaN as ``NaN`` as the walk format
    says, booleans as ``true``/``false``. With pyarrow (the ``parquet`` extra) Arrow's writer
    does it, ten times faster than pandas (20,654 rows × 64 columns: 0.2 s against 2.6 s);
    without it :func:`csv_body` writes the same text.

    Raises:
        ValueError: a column that is not numeric (or boolean), or not 1-D, or lengths that
            differ.
    """
    import numpy as np

    arrays = {name: np.asarray(v) for name, v in columns.items()}
    text = [name for name, a in arrays.items() if a.dtype.kind not in "biuf"]
    if text:
        raise ValueError(f"write_csv_atomic writes numbers only; column(s) {text} are not")
    shapes = {name: a.shape for name, a in arrays.items()}
    if len(set(shapes.values())) > 1 or any(len(shape) != 1 for shape in shapes.values()):
        raise ValueError(f"write_csv_atomic needs 1-D columns of one length, got {shapes}")
    try:
        import pyarrow as pa
        import pyarrow.csv as pa_csv
    except ImportError:
        pa = None
    with atomic_path(path) as tmp:  # any OSError, also Arrow's, names ``path``
        if pa is None:
            body = csv_body(arrays.values())
        else:
            table = pa.table({name: pa.array(a) for name, a in arrays.items()})
            buffer = io.BytesIO()
            pa_csv.write_csv(table, buffer, pa_csv.WriteOptions(include_header=False))
            body = buffer.getvalue().replace(b"nan", b"NaN")  # numbers only: no other "nan"
        with open(tmp, "wb") as f:
            f.write((",".join(arrays) + "\n").encode())
            f.write(body)


def csv_body(columns: Iterable) -> bytes:
    """The rows of 1-D numeric arrays as Arrow's CSV writer formats them, NaN as ``NaN``."""
    texts = []
    for a in columns:
        if a.dtype.kind == "b":
            texts.append(["true" if v else "false" for v in a.tolist()])
        elif a.dtype.kind in "iu":
            texts.append([str(v) for v in a.tolist()])
        else:  # Python floats for float64, numpy scalars (their own shortest form) otherwise
            values = a.tolist() if a.dtype.itemsize == 8 else list(a)
            texts.append([_float_text(str(v)) for v in values])
    return "".join(",".join(row) + "\n" for row in zip(*texts, strict=True)).encode()


def _float_text(s: str) -> str:
    """Python's shortest float text ``s`` (``repr``) in Arrow's form, NaN as ``NaN``.

    Both give the same shortest digits; Arrow writes them positionally for decimal exponents
    -6 to 9 and in exponent form (``1.5e+10``, ``1e-7``) otherwise, without a trailing ``.0``.
    """
    if s == "nan":
        return "NaN"
    if "e" not in s and s[-2:] != ".0" and s.find(".") <= 10:
        return s  # the common case, positional in both forms; also inf and -inf
    sign, s = ("-", s[1:]) if s[0] == "-" else ("", s)
    mantissa, _, exp = s.partition("e")
    whole, _, frac = mantissa.partition(".")
    all_digits = whole + frac
    digits = all_digits.lstrip("0").rstrip("0")
    if not digits:
        return sign + "0"
    # value = 0.DIGITS × 10**point
    point = len(whole) + int(exp or 0) - (len(all_digits) - len(all_digits.lstrip("0")))
    exponent = point - 1
    if exponent < -6 or exponent >= 10:
        rest = f".{digits[1:]}" if len(digits) > 1 else ""
        return f"{sign}{digits[0]}{rest}e{'+' if exponent >= 0 else '-'}{abs(exponent)}"
    if point <= 0:
        return f"{sign}0.{'0' * -point}{digits}"
    if point >= len(digits):
        return sign + digits + "0" * (point - len(digits))
    return f"{sign}{digits[:point]}.{digits[point:]}"
