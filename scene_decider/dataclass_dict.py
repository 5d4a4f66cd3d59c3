"""One strict converter between config dataclasses and JSON-ready dicts.

``to_dict`` is ``dataclasses.asdict``; ``from_dict(cls, d)`` is its inverse: unknown keys raise
ValueError naming the class and the keys, JSON lists become the tuples the field types declare
(nested tuples too), nested dataclass fields are converted recursively, missing keys take the
defaults. Used by TrainConfig, ModelConfig (with its GraphConfig) and the dataset's FeatureConfig.

``check_field_types(obj)`` checks a constructed dataclass's values against its field types (bool,
int, float, str, homogeneous and fixed-length tuples of them; an int is a float, a bool is not an
int), so a config built directly in Python or from JSON is refused with the field's name instead
of failing later inside a network or a comparison.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def to_dict(obj) -> dict:
    """The dataclass as a dict of plain values (tuples stay tuples; JSON writes them as lists)."""
    return dataclasses.asdict(obj)


def from_dict(cls: type[T], d: dict) -> T:
    """``cls(**d)`` with strict keys and list -> tuple / dict -> dataclass conversion by field type."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a JSON object, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(fields)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {sorted(unknown)}")
    hints = typing.get_type_hints(cls)
    return cls(**{k: _convert(hints[k], v, f"{cls.__name__}.{k}") for k, v in d.items()})


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return from_dict(tp, value)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or len(args) != 1:
            return value
        return _convert(args[0], value, where)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, where) for v in value)
        if args and len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, where) for a, v in zip(args, value)) if args else tuple(value)
    if tp is int and isinstance(value, bool):
        raise ValueError(f"{where}: expected an integer, got {value!r}")
    if tp is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def check_field_types(obj) -> None:
    """ValueError naming ``Class.field`` for the first value that does not match its declared type."""
    cls = type(obj)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        problem = _type_problem(hints[f.name], getattr(obj, f.name))
        if problem:
            raise ValueError(f"{cls.__name__}.{f.name}: {problem}")


def _type_problem(tp: Any, value: Any) -> str | None:
    if dataclasses.is_dataclass(tp):
        return None if isinstance(value, tp) else f"expected a {tp.__name__}, got {value!r}"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if any(_type_problem(a, value) is None for a in args):
            return None
        return f"expected {tp}, got {value!r}"
    if tp is type(None):
        return None if value is None else f"expected None, got {value!r}"
    if origin is tuple:
        if not isinstance(value, tuple):
            return f"expected a tuple, got {value!r}"
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif args and len(args) != len(value):
            return f"expected {len(args)} values, got {value!r}"
        for a, v in zip(args, value):
            problem = _type_problem(a, v)
            if problem:
                return f"{problem} (in {value!r})"
        return None
    if tp is bool:
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if tp is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else f"expected an integer, got {value!r}"
    if tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return None if ok else f"expected a number, got {value!r}"
    if tp is str:
        return None if isinstance(value, str) else f"expected a string, got {value!r}"
    return None
