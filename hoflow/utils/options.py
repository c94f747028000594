"""Parsing of repeatable ``KEY=VALUE`` command-line options (``--set``, ``--opt``)."""

from __future__ import annotations

import json

from hoflow.errors import InputError


def parse_key_values(items: list[str], option: str) -> dict:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}``; values are JSON when they parse as JSON."""
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError(option, None, "KEY=VALUE", got=repr(it))
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out
