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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from morphable.io.atomic import atomic_write

__all__ = [
    "CACHE_VERSION",
    "CacheCount",
    "Cached",
    "NpzStore",
    "count_entries",
    "digest",
    "entry_times",
    "file_digest",
]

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
        """The entry's arrays, or None when absent or unreadable (it is then recomputed).

        A hit touches the entry (its modification time becomes now), so a run's hits
        can be counted afterwards (:func:`count_entries`).
        """
        path = self.path(key)
        try:
            with path.open("rb") as handle, np.load(handle, allow_pickle=False) as data:
                entry = {name: data[name] for name in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):  # absent or torn
            return None
        try:
            os.utime(path)
        except OSError:  # a read-only cache still answers
            pass
        return entry

    def save(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        """Write the entry atomically."""
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        with atomic_write(self.path(key), "wb") as handle:
            handle.write(buffer.getvalue())


@dataclass(frozen=True)
class Cached:
    """A per-item task whose results are kept in an :class:`NpzStore` under the content
    key of their inputs: the one cache wrapper of the stages' tasks.

    Calling it as ``cached(item, **shared)`` returns ``task(item, **shared)``, taken from
    ``folder`` when an entry of key ``digest(stage_key, key(item))`` is there (and stored
    there when not). Picklable when its functions are module-level (Dask sends it).

    Attributes
    ----------
    task : callable
        ``task(item, **shared) -> value``.
    key : callable
        ``key(item) -> parts`` for :func:`digest`: everything of the item the value
        depends on (``shared`` is covered by ``stage_key``).
    encode : callable
        ``encode(value) -> mapping of str to array``: the entry stored.
    decode : callable
        ``decode(entry, item) -> value``: the value of a stored entry.
    folder : str
        The store's folder.
    stage_key : str
        Digest of what every item of the run shares (the stage's options, shared arrays).
    """

    task: Callable[..., Any]
    key: Callable[[Any], Any]
    encode: Callable[[Any], Mapping[str, np.ndarray]]
    decode: Callable[[Mapping[str, np.ndarray], Any], Any]
    folder: str
    stage_key: str

    def __call__(self, item, **shared):
        key = digest(self.stage_key, self.key(item))
        store = NpzStore(self.folder)
        entry = store.load(key)
        if entry is not None:
            return self.decode(entry, item)
        value = self.task(item, **shared)
        store.save(key, self.encode(value))
        return value


@dataclass(frozen=True)
class CacheCount:
    """What a run did with a cache folder: entries it reused (hits) and wrote (misses)."""

    hits: int
    written: int


def count_entries(folder: str | os.PathLike, before: Mapping[str, int]) -> CacheCount:
    """Hits and new entries of ``folder`` since a run began.

    Parameters
    ----------
    folder : path-like
        An :class:`NpzStore` folder.
    before : mapping of str to int
        :func:`entry_times` of the folder when the run began: an entry whose time moved
        on since was a hit (:meth:`NpzStore.load` touches it), one not listed is new.
    """
    now = entry_times(folder)
    written = sum(1 for name in now if name not in before)
    hits = sum(1 for name, t in now.items() if name in before and t > before[name])
    return CacheCount(hits=hits, written=written)


def entry_times(folder: str | os.PathLike) -> dict[str, int]:
    """Entry file name -> modification time (ns) of every entry of an :class:`NpzStore`."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    return {p.name: p.stat().st_mtime_ns for p in folder.glob("*/*.npz")}
