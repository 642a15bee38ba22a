"""Validation of arrays entering geometry objects and priors: shape, dtype, finiteness."""

from __future__ import annotations

import numpy as np


def frozen(array: np.ndarray) -> np.ndarray:
    """A read-only view of ``array``; the caller's array keeps its own flags."""
    view = array.view()
    view.flags.writeable = False
    return view


def frozen_copy(array, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``array`` as ``dtype``: never aliases the caller's array.

    Examples
    --------
    >>> a = np.zeros(3)
    >>> b = frozen_copy(a)
    >>> bool(b.flags.writeable), bool(a.flags.writeable), b is a
    (False, True, False)
    """
    copy = np.array(array, dtype=dtype, copy=True)
    copy.flags.writeable = False
    return copy


def as_frozen(value, name: str, *, dtype, shape: tuple, finite: bool = False) -> np.ndarray:
    """Convert ``value`` to a read-only array of ``dtype`` and check its shape.

    ``shape`` holds ints for fixed sizes and ``None`` for free ones. Raises ``ValueError``
    naming ``name`` when the shape does not match or (``finite=True``) a value is NaN/inf.
    """
    if isinstance(value, np.ndarray) and not value.flags.writeable and value.dtype == dtype:
        array = value  # already validated and frozen (e.g. shared by dataclasses.replace)
    else:
        array = np.asarray(value)
    if (
        np.issubdtype(np.dtype(dtype), np.integer)
        and array.size
        and not np.issubdtype(array.dtype, np.integer)
    ):
        raise ValueError(f"{name} must hold integers, got {array.dtype}")
    array = np.asarray(array, dtype=dtype)
    if array.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, array.shape, strict=True)
    ):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {array.shape}")
    if finite and not np.isfinite(array).all():
        bad = int(np.flatnonzero(~np.isfinite(array).all(axis=-1))[0]) if array.ndim > 1 else 0
        raise ValueError(f"{name} holds NaN or inf (first at row {bad})")
    return array if not array.flags.writeable else frozen(array)


def check_indices(indices: np.ndarray, count: int, name: str, of: str) -> None:
    """Raise ``ValueError`` unless every entry of ``indices`` lies in ``[0, count)``."""
    if indices.size == 0:
        return
    lo, hi = int(indices.min()), int(indices.max())
    if lo < 0 or hi >= count:
        bad = lo if lo < 0 else hi
        raise ValueError(f"{name} index {bad} out of range ({count} {of})")
