"""Strict, type-checked conversion between config dataclasses and plain dicts.

Shared by every config of :mod:`hoflow.config`:

* :func:`to_dict` / :func:`from_dict`: dataclass <-> JSON-able dict (a checkpoint stores the
  dict; rebuilding it needs no code execution). Missing keys take the class defaults, unknown
  keys and wrongly typed values are a one-line :class:`~hoflow.errors.InputError` naming the key.
* :func:`apply_overrides` / :func:`replace_nested`: ``--set`` style overrides, type-checked.
* :func:`check_positive`: the range check the configs' ``validate`` methods share.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from hoflow.errors import InputError

T = TypeVar("T")



def to_dict(cfg: Any) -> dict:
    """A config dataclass (nested allowed) -> plain JSON-able dict (tuples become lists)."""
    if not dataclasses.is_dataclass(cfg):
        raise TypeError(f"to_dict expects a config dataclass, got {type(cfg).__name__}")
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return to_dict(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def from_dict(cls: type[T], data: dict, source: str = "config") -> T:
    """Rebuild config dataclass ``cls`` from :func:`to_dict` output.

    Missing keys take the class defaults (so old checkpoints load after a field is added);
    unknown keys are an :class:`InputError` (a typo must not be silently ignored).
    """
    if not isinstance(data, dict):
        raise InputError(source, None, f"a dict for {cls.__name__}", got=type(data).__name__)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise InputError(source, None, f"a {cls.__name__} field, one of "
                         f"{', '.join(sorted(names))}", got=repr(unknown[0]))
    kwargs = {k: _typed(hints[k], v, f"{source}.{k}") for k, v in data.items()}
    return cls(**kwargs)


def _typed(hint: Any, value: Any, source: str) -> Any:
    """Check a plain value against its annotation and convert it back (nested dataclasses,
    tuples; an int where a float is annotated becomes that float).

    A wrong type is an :class:`InputError` naming ``source`` (``--set: hidden_dim: expected an
    integer, got 'abc'``): a value that only fails deep inside a model's constructor would
    surface as a raw traceback far from the option that caused it."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return value if value is None else _typed(args[0], value, source)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, source)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(source, None, "a list", got=repr(value))
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(args[0], v, source) for v in value)
        if len(args) != len(value):
            raise InputError(source, None, f"a list of {len(args)} values", got=repr(value))
        return tuple(_typed(a, v, source) for a, v in zip(args, value))
    return _scalar(hint, value, source)


_SCALARS = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}


def _scalar(hint: Any, value: Any, source: str) -> Any:
    """``value`` as the scalar type ``hint`` (bool / int / float / str); other hints pass."""
    if hint not in _SCALARS:
        return value
    ok = isinstance(value, hint) and not (hint is int and isinstance(value, bool))
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        value, ok = float(value), True
    if ok and hint is float and not math.isfinite(value):
        ok = False
    if not ok:
        raise InputError(source, None, _SCALARS[hint], got=repr(value))
    return value


def replace_nested(cfg: T, overrides: dict, source: str, prefix: str = "") -> T:
    """``dataclasses.replace`` where a dict value partially overrides a nested config; every
    value is type-checked against the field's annotation (:func:`_typed`). ``prefix``: the
    dotted path of ``cfg`` inside the top-level config, for messages."""
    names = {f.name for f in dataclasses.fields(cfg)}  # type: ignore[arg-type]
    hints = typing.get_type_hints(type(cfg))
    changes = {}
    for key, value in overrides.items():
        if key not in names:
            raise InputError(source, None, f"a {type(cfg).__name__} field, one of "
                             f"{', '.join(sorted(names))}", got=repr(prefix + key))
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            value = replace_nested(current, value, source, f"{prefix}{key}.")
        else:
            value = _typed(hints[key], value, f"{source}: {prefix}{key}")
        changes[key] = value
    return dataclasses.replace(cfg, **changes)  # type: ignore[type-var]


def apply_overrides(cfg: T, overrides: dict | None, source: str = "--set") -> T:
    """``cfg`` with ``--set`` style overrides (nested dicts allowed), type-checked and then
    validated (``cfg.validate(source)`` when the config defines it)."""
    if overrides:
        cfg = replace_nested(cfg, overrides, source)
    return cfg.validate(source) if hasattr(cfg, "validate") else cfg


def check_positive(cfg: Any, source: str, names: typing.Iterable[str], minimum: float = 1,
                   what: str | None = None) -> None:
    """Each field in ``names`` (a number or a tuple of numbers) is ``>= minimum``."""
    for name in names:
        value = getattr(cfg, name)
        items = value if isinstance(value, tuple) else (value,)
        flat = [x for v in items for x in (v if isinstance(v, tuple) else (v,))]
        if not flat or any(x < minimum for x in flat):
            default = (f"values of at least {minimum:g}" if isinstance(value, tuple)
                       else f"at least {minimum:g}")
            raise InputError(source, name, what or default, got=value)
