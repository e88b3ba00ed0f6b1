"""User-facing errors: the CLI prints them as one line and exits non-zero."""

from __future__ import annotations


class PdrError(Exception):
    """An error caused by the user's input, reported without a traceback (exit status 2)."""


class WalkFormatError(PdrError):
    """A walk that breaks ``docs/walk-format.md``; names the file, and column/row where known.

    Rows are 1-based data rows of the file (the header is row 0), as a spreadsheet shows them
    less one.
    """

    def __init__(self, path, message: str, column: str | None = None, row: int | None = None):
        self.path, self.column, self.row = str(path), column, row
        where = self.path
        if column is not None:
            where += f", column {column!r}"
        if row is not None:
            where += f", row {row}"
        super().__init__(f"{where}: {message}")


class ConfigError(PdrError):
    """A config file with an unknown key, a wrong type or an invalid value."""
