"""Project exceptions: every error a user can cause names its file and what is wrong."""

from __future__ import annotations

from os import PathLike


class MorphableError(Exception):
    """Base class of the errors that morphable raises for bad input or a failed stage."""


class FormatError(MorphableError, ValueError):
    """A file could not be read: names the file, the line where known, and the problem.

    Parameters
    ----------
    path : path-like
        The offending file.
    message : str
        What is wrong, in a few words ("truncated: expected 300 vertices, found 212").
    line : int, optional
        1-based line number for text formats.

    Examples
    --------
    >>> str(FormatError("face.obj", "vertex index 9 out of range (8 vertices)", line=12))
    'face.obj:12: vertex index 9 out of range (8 vertices)'
    """

    def __init__(self, path: str | PathLike, message: str, *, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.message = message
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")


class DatasetError(MorphableError):
    """A dataset folder could not be interpreted (missing, empty, bad manifest)."""
