"""A stage's parameters as a section of the run configuration, and back.

A stage's parameters are one frozen dataclass whose defaults are the only
defaults (:data:`pipeline.loop.GRAPH` names it).  In the run configuration
(JSON, recorded in every log) the dataclass is a table: a field holding a
dataclass is a sub-table, an array or tuple a list.  :func:`merge_section`
completes a section with the defaults and checks it; :func:`from_section`
builds the dataclass from a complete section.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from microservo.errors import InputError

__all__ = ["as_section", "from_section", "merge_section"]


def as_section(params) -> dict[str, Any]:
    """A parameter dataclass as a table: nested dataclasses as tables, arrays and tuples as lists."""
    return {f.name: _plain(getattr(params, f.name)) for f in dataclasses.fields(params)}


def _plain(value):
    if dataclasses.is_dataclass(value):
        return as_section(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def merge_section(cls, section: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``cls``'s defaults (as :func:`as_section`) overridden by ``section``.

    Raises
    ------
    InputError
        If ``section`` (or a sub-table) holds a key ``cls`` does not know, or a
        value of another type than the default's (an integer is accepted for a
        float); ``where`` names the section (``config['track']``).
    """
    if not isinstance(section, Mapping):
        raise InputError(f"{where}: expected a table of parameters, got {section!r}")
    defaults = cls()
    names = [f.name for f in dataclasses.fields(cls)]
    for key in section:
        if key not in names:
            raise InputError(f"{where}: unknown parameter {key!r} (known: {', '.join(names)})")
    out = {}
    for name in names:
        default = getattr(defaults, name)
        if dataclasses.is_dataclass(default):
            out[name] = merge_section(type(default), section.get(name, {}), f"{where}[{name!r}]")
            continue
        plain = _plain(default)
        if name not in section:
            out[name] = plain
            continue
        value = section[name]
        if not (type(value) is type(plain) or (type(plain) is float and type(value) is int)):
            raise InputError(f"{where}[{name!r}]: expected a {type(plain).__name__}, got {value!r}")
        out[name] = type(plain)(value)
    return out


def from_section(cls, section: Mapping[str, Any]):
    """The dataclass ``cls`` of a section (a key left out keeps its default): sub-tables become their dataclasses."""
    defaults = cls()
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in section:
            continue
        value = section[f.name]
        default = getattr(defaults, f.name)
        kwargs[f.name] = from_section(type(default), value) if dataclasses.is_dataclass(default) else value
    return cls(**kwargs)
