"""Content-addressed per-scan results: a re-run skips work whose inputs have not changed.

A key is the SHA-256 of everything a result depends on (input file bytes, arrays,
parameters, :data:`CACHE_VERSION`), so a stale entry is never found: changing a scan,
its landmarks or a parameter changes the key. Entries are ``.npz`` files (no pickles)
written atomically (temp file + rename), so a run killed at any point leaves only whole
entries behind and a re-run completes with the same outputs.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from morphable.io.atomic import atomic_write

__all__ = ["CACHE_VERSION", "NpzStore", "digest", "file_digest"]

#: Bump when a cached stage's computation changes: old entries stop matching.
CACHE_VERSION = "morphable-cache/1"
_CHUNK = 1 << 20


def file_digest(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes ("missing" when there is no such file)."""
    path = Path(path)
    if not path.is_file():
        return "missing"
    sha = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_CHUNK):
            sha.update(chunk)
    return sha.hexdigest()


def digest(*parts) -> str:
    """Hex SHA-256 of ``parts``: str, bytes, int/float/bool/None, numpy arrays, JSON-able
    dicts and lists, and nested tuples of these. Arrays hash dtype, shape and bytes.

    Examples
    --------
    >>> digest("a", np.arange(3)) == digest("a", np.arange(3))
    True
    >>> digest("a", np.arange(3)) == digest("a", np.arange(3.0))
    False
    """
    sha = hashlib.sha256(CACHE_VERSION.encode())
    _update(sha, parts)
    return sha.hexdigest()


def _update(sha, value) -> None:
    if isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        sha.update(f"array:{array.dtype.str}:{array.shape}:".encode())
        sha.update(array.tobytes())
    elif isinstance(value, bytes):
        sha.update(b"bytes:%d:" % len(value))
        sha.update(value)
    elif isinstance(value, tuple):
        sha.update(b"tuple:%d:" % len(value))
        for part in value:
            _update(sha, part)
    elif isinstance(value, os.PathLike):
        _update(sha, ("path", os.fspath(value)))
    else:  # str, numbers, None, JSON-able containers
        text = json.dumps(value, sort_keys=True, allow_nan=True)
        sha.update(b"json:%d:" % len(text))
        sha.update(text.encode())


class NpzStore:
    """A folder of ``<key>.npz`` entries, each a mapping of names to arrays.

    Parameters
    ----------
    folder : path-like
        Created on the first :meth:`save`.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.npz"

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        """The entry's arrays, or None when absent or unreadable (it is then recomputed)."""
        path = self.path(key)
        try:
            with path.open("rb") as handle, np.load(handle, allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):  # absent or torn
            return None

    def save(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        """Write the entry atomically."""
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        with atomic_write(self.path(key), "wb") as handle:
            handle.write(buffer.getvalue())
