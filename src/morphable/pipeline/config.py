"""Stage configs from files: TOML tables onto nested frozen dataclasses, by their fields.

A config file (``--config FILE.toml``) holds one table per stage, its sub-tables the
stage config's nested configs, each key a field::

    [correspond]
    warp = "tps"
    refine = "nicp"

    [correspond.landmark_prior]      # CorrespondConfig.landmark_prior: LandmarkPriorConfig
    shared_weight = 0.3

    [build]
    group_by = "subject"
    n_components = 40

:func:`config_from_mapping` does the mapping for any frozen dataclass, so a new field or
nested config needs no code here. A key that is no field is an error naming the key, the
table and the file; so is a value of the wrong type (checked against the field's
annotation) and a value the dataclass's own validation refuses. A field left out keeps
its default. TOML has no null: an optional nested config (``X | None``) is switched off
with ``false`` (and on, with its defaults, with ``true``); other optional fields are left
out to keep their default (None).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from morphable.errors import MorphableError

__all__ = ["ConfigError", "config_from_mapping", "read_config_file"]


class ConfigError(MorphableError, ValueError):
    """A config file or mapping does not fit the config dataclass: names the file, the
    table and the key."""


def read_config_file(path: str | os.PathLike, *, tables: tuple[str, ...]) -> dict[str, dict]:
    """Read a TOML config file and return its top-level tables.

    Parameters
    ----------
    path : path-like
        The ``.toml`` file.
    tables : tuple of str, keyword-only
        The tables a file may hold (e.g. ``("correspond", "build")``); any other top-level
        key is an error.

    Returns
    -------
    dict of str to dict
        Each table present, as parsed (absent tables are left out).

    Raises
    ------
    ConfigError
        The file cannot be read, is not TOML, or holds another key or a non-table.
    """
    path = Path(path)
    try:
        with path.open("rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read ({error})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    for key, value in data.items():
        if key not in tables:
            raise ConfigError(
                f"{path}: unknown table [{key}] (known: {', '.join(f'[{t}]' for t in tables)})"
            )
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: {key} must be a table ([{key}]), got {value!r}")
    return data


def config_from_mapping(cls: type, mapping: Mapping[str, Any], *, source: str, table: str = ""):
    """An instance of the dataclass ``cls`` from ``mapping`` (a parsed TOML table).

    Parameters
    ----------
    cls : dataclass type
        The config to make; its nested dataclass fields take sub-mappings.
    mapping : mapping of str to value
        Field name -> value; fields left out keep their defaults.
    source : str, keyword-only
        Where the mapping came from (a file name), for the error messages.
    table : str, keyword-only
        The mapping's table name (``"correspond"``), for the error messages; nested
        tables are named ``correspond.nicp``.

    Returns
    -------
    cls
        Made by ``cls(**fields)``, so its own validation runs.

    Raises
    ------
    ConfigError
        A key that is no field of ``cls``, a value of the wrong type, or a value ``cls``
        refuses (its ``ValueError``); the message names ``source``, the table and the key.

    Examples
    --------
    >>> from morphable.correspond.landmark_prior import LandmarkPriorConfig
    >>> config_from_mapping(LandmarkPriorConfig, {"shared_weight": 0.3}, source="run.toml")
    LandmarkPriorConfig(shared_weight=0.3, within_weight=0.75, ridge_mm2=100.0, min_training=30)
    >>> config_from_mapping(  # doctest: +ELLIPSIS
    ...     LandmarkPriorConfig, {"shared": 0.3}, source="run.toml", table="landmark_prior"
    ... )
    Traceback (most recent call last):
    ...
    morphable.pipeline.config.ConfigError: run.toml: [landmark_prior] unknown key 'shared' (...)
    """
    where = f"{source}: [{table}]" if table else f"{source}:"
    if not dataclasses.is_dataclass(cls) or not isinstance(cls, type):
        raise TypeError(f"{cls!r} is not a dataclass type")
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where} must be a table, got {mapping!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    values = {}
    for key, value in mapping.items():
        if key not in fields:
            raise ConfigError(f"{where} unknown key {key!r} (known: {', '.join(fields)})")
        inner = f"{table}.{key}" if table else key
        values[key] = _convert(hints[key], value, source=source, table=inner, where=where, key=key)
    try:
        return cls(**values)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{where} {error}") from None


def _type_name(annotation) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def _convert(annotation, value, *, source: str, table: str, where: str, key: str):
    """``value`` (parsed TOML) as the field's ``annotation`` asks, or a ConfigError."""

    def wrong() -> ConfigError:
        return ConfigError(f"{where} {key} must be {_type_name(annotation)}, got {value!r}")

    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if len(options) == 1 and dataclasses.is_dataclass(options[0]):
            if value is False:  # an optional nested config switched off
                return None
            if value is True:
                return options[0]()
        for option in options:  # the first type the value fits
            try:
                return _convert(option, value, source=source, table=table, where=where, key=key)
            except ConfigError:
                continue
        raise wrong()
    if origin is Literal:
        if value not in args or isinstance(value, bool) != any(isinstance(a, bool) for a in args):
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{where} {key} must be one of {choices}, got {value!r}")
        return value
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, Mapping):
            raise wrong()
        return config_from_mapping(annotation, value, source=source, table=table)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise wrong()
        if len(args) == 2 and args[1] is Ellipsis:
            kinds = [args[0]] * len(value)
        elif len(args) == len(value):
            kinds = list(args)
        else:
            raise wrong()
        return tuple(
            _convert(kind, item, source=source, table=f"{table}[{i}]", where=where, key=key)
            for i, (kind, item) in enumerate(zip(kinds, value, strict=True))
        )
    if annotation is bool:
        if not isinstance(value, bool):
            raise wrong()
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong()
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong()
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise wrong()
        return value
    if annotation is Path:
        if not isinstance(value, str):
            raise wrong()
        return Path(value)
    return value  # any other annotation: as parsed, for the dataclass to check
