"""Safe resolution of the paths a browser asks for: never outside the served folder.

Every path the web app receives (a query parameter, a JSON field) is a ``/``-separated
path *relative to the served root*. :func:`resolve_under` refuses, before touching the
file system, anything that could name a file outside it — an absolute path, a drive or
backslash, a ``..`` component, a NUL byte — and then, after resolving symbolic links,
anything that lands outside the root anyway (a link pointing out). Query strings are
percent-decoded exactly once by the server before they get here, so ``%2e%2e%2f``
arrives as ``../`` and is refused; a doubly encoded ``%252e`` arrives as the literal name
``%2e`` and simply does not exist.

A second folder, the landmark folder of ``morphable serve PATH --landmarks DIR`` (which
may lie outside the served one), is guarded the same way: files in it are found with
:func:`resolve_under` ``(DIR, ...)``. A browser never names a file there — landmark files
follow from a scan's id — and answers name them :func:`labelled_name` ``(LANDMARKS_LABEL,
DIR, path)``, e.g. ``<landmarks>/F001/Happy/000.pts``, so the real location of ``DIR`` is
never sent.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

__all__ = ["LANDMARKS_LABEL", "PathRefused", "labelled_name", "relative_name", "resolve_under"]

#: Longest relative path accepted, characters.
MAX_PATH_LENGTH = 4096
#: How answers name the landmark folder (``--landmarks DIR``) in place of its real path.
LANDMARKS_LABEL = "<landmarks>"


class PathRefused(ValueError):
    """A requested path is not a path under the served folder (HTTP 403)."""


def resolve_under(
    root: str | os.PathLike,
    relative: str,
    *,
    must_exist: bool = True,
    folder: str = "the served folder",
) -> Path:
    """The real path of ``relative`` under ``root``, or :class:`PathRefused`.

    Parameters
    ----------
    root : path-like
        The served folder (resolved here; symbolic links in it are fine).
    relative : str
        ``/``-separated path relative to ``root``, already percent-decoded.
    must_exist : bool, keyword-only
        Require the path to exist (``FileNotFoundError`` otherwise). When False the
        deepest existing ancestor is resolved and must lie under ``root``.
    folder : str, keyword-only
        What ``root`` is called in the message of a path resolving outside it.

    Returns
    -------
    Path
        Absolute, symbolic links resolved, inside ``root`` (or ``root`` itself for ``""``).

    Raises
    ------
    PathRefused
        Absolute, ``..``, backslash, NUL, too long, or resolving outside ``root``.
    FileNotFoundError
        ``must_exist`` and nothing is there.

    Examples
    --------
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> (root / "a").mkdir()
    >>> resolve_under(root, "a") == (root / "a").resolve()
    True
    >>> for bad in ("../etc/passwd", "/etc/passwd", "a/../../x", "a\\\\b", "a\\x00"):
    ...     try:
    ...         resolve_under(root, bad)
    ...     except PathRefused as error:
    ...         print("refused:", error)
    refused: '../etc/passwd': '..' is not allowed
    refused: '/etc/passwd': absolute paths are not allowed
    refused: 'a/../../x': '..' is not allowed
    refused: 'a\\\\b': backslashes are not allowed
    refused: 'a\\x00': NUL is not allowed
    """
    if not isinstance(relative, str):
        raise PathRefused(f"{relative!r}: a path must be a string")
    if len(relative) > MAX_PATH_LENGTH:
        raise PathRefused(f"path of {len(relative)} characters is too long")
    if "\x00" in relative:
        raise PathRefused(f"{relative!r}: NUL is not allowed")
    if "\\" in relative:
        raise PathRefused(f"{relative!r}: backslashes are not allowed")
    pure = PurePosixPath(relative)
    if pure.is_absolute() or relative.startswith("~") or (len(relative) > 1 and relative[1] == ":"):
        raise PathRefused(f"{relative!r}: absolute paths are not allowed")
    if ".." in pure.parts:
        raise PathRefused(f"{relative!r}: '..' is not allowed")
    base = Path(root).resolve(strict=True)
    target = base.joinpath(*pure.parts)
    if must_exist:
        real = target.resolve(strict=True)
    else:
        probe = target
        while not probe.exists() and probe != base:
            probe = probe.parent
        real = probe.resolve(strict=True) / target.relative_to(probe)
    if real != base and not real.is_relative_to(base):
        raise PathRefused(f"{relative!r}: resolves outside {folder}")
    return real


def relative_name(root: str | os.PathLike, path: str | os.PathLike) -> str:
    """``path`` as the ``/``-separated name :func:`resolve_under` takes back.

    Examples
    --------
    >>> relative_name("/data", "/data/F001/Happy/000.obj")
    'F001/Happy/000.obj'
    """
    return Path(path).relative_to(Path(root)).as_posix()


def labelled_name(label: str, root: str | os.PathLike, path: str | os.PathLike) -> str:
    """``path`` under ``root`` as ``label/<relative path>`` (``label`` for ``root`` itself).

    The name shown for a file of a folder whose real path is not sent to the browser.

    Examples
    --------
    >>> labelled_name(LANDMARKS_LABEL, "/elsewhere/lm", "/elsewhere/lm/F001/Happy/000.pts")
    '<landmarks>/F001/Happy/000.pts'
    >>> labelled_name(LANDMARKS_LABEL, "/elsewhere/lm", "/elsewhere/lm")
    '<landmarks>'
    """
    relative = Path(path).relative_to(Path(root)).as_posix()
    return label if relative == "." else f"{label}/{relative}"
