"""Strict pydantic models derived from settings dataclasses: one validator for every settings table.

The dataclasses stay the objects the code reads (frozen, defaults in one place); a model built here from
their fields refuses unknown keys and wrong types (no string-to-number, bool-to-int or float-to-int
coercion; an int is a float; a TOML/JSON list is a tuple) and says what went wrong in one line.
"""

from __future__ import annotations

import dataclasses
import typing
from functools import lru_cache
from typing import Annotated, Any

from pydantic import ConfigDict, Field, Strict, ValidationError, create_model


def _strict_type(hint):
    if typing.get_origin(hint) is tuple:  # tuple[X, ...]: a list is accepted, its items strictly
        (item, *_) = typing.get_args(hint)
        return Annotated[tuple[Annotated[item, Strict()], ...], Field(strict=False)]
    return hint


def _type_name(hint) -> str:
    if typing.get_origin(hint) is tuple:
        return f"a list of {_type_name(typing.get_args(hint)[0])}"
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if args:  # X | None
        return f"{_type_name(args[0])} or absent"
    return getattr(hint, "__name__", str(hint))


@lru_cache(maxsize=None)
def model_of(cls, skip: frozenset = frozenset()):
    """A strict pydantic model with the fields (names, types, defaults) of dataclass ``cls``."""
    return model_from_fields(cls.__name__, tuple((f.name, hint, _default(f)) for f, hint in _fields(cls)
                                                  if f.name not in skip))


def _fields(cls):
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls)]


def _default(f):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def field_types(cls) -> dict[str, Any]:
    """Field name -> resolved type hint of dataclass ``cls``."""
    return {f.name: hint for f, hint in _fields(cls)}


@lru_cache(maxsize=None)
def model_from_fields(name: str, fields: tuple):
    """A strict pydantic model from (name, type hint, default) triples."""
    config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
    model = create_model(name, __config__=config,
                         **{n: (_strict_type(h), d) for n, h, d in fields})
    model.__types__ = {n: h for n, h, _ in fields}
    return model


def validated(model, values, where: str) -> dict:
    """The given keys of ``values``, checked and normalised by ``model`` (defaults are not added).

    Raises ``ValueError`` with one line: ``<where>.<key>: <what is wrong>``.
    """
    if not isinstance(values, dict):
        raise ValueError(f"{where}: must be a table (got {values!r})")
    try:
        m = model(**values)
    except ValidationError as exc:
        raise ValueError(_one_line(exc, model, where)) from None
    return {k: getattr(m, k) for k in values}


def _one_line(exc: ValidationError, model, where: str) -> str:
    err = exc.errors()[0]
    key = str(err["loc"][0]) if err["loc"] else ""
    path = f"{where}.{key}" if where else key
    if err["type"] == "extra_forbidden":
        return f"{path}: unknown key (known: {', '.join(model.model_fields)})"
    hint = model.__types__.get(key)
    got = err.get("input")
    if err["type"] == "finite_number":  # inf / nan: legal TOML, never a usable setting
        return f"{path}: must be a finite number (got {got!r}{' in it' if len(err['loc']) > 1 else ''})"
    if hint is not None and len(err["loc"]) > 1:  # an item of a list
        return f"{path}: must be {_type_name(hint)} (got {got!r} in it)"
    return f"{path}: must be {_type_name(hint) if hint is not None else 'valid'} (got {got!r})"


def check_ranges(values: dict, ranges: dict, where: str, lengths: dict | None = None) -> None:
    """Refuse a number (or an item of a list) outside ``ranges[key] = (low, high)`` (None: unbounded), or a
    list longer than ``lengths[key]``: the resource limits of ``limits``, checked before anything is built.

    Raises ``ValueError`` with one line: ``<where>.<key>: <what is wrong>``.
    """
    prefix = f"{where}." if where else ""
    for key, most in (lengths or {}).items():
        v = values.get(key)
        if isinstance(v, (tuple, list)) and len(v) > most:
            raise ValueError(f"{prefix}{key}: must have at most {most:,} items (a resource limit; got {len(v):,})")
    for key, (low, high) in ranges.items():
        v = values.get(key)
        for x in v if isinstance(v, (tuple, list)) else (v,):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                continue
            if (low is not None and x < low) or (high is not None and x > high):
                span = (f"between {low:,} and {high:,}" if low is not None and high is not None
                        else f">= {low:,}" if low is not None else f"<= {high:,}")
                raise ValueError(f"{prefix}{key}: must be {span} (a resource limit; got {x!r})")


def dense_params(widths) -> int:
    """Weights and biases of a fully connected stack with these layer widths (input first, output last)."""
    widths = list(widths)
    return sum((a + 1) * b for a, b in zip(widths, widths[1:]))
