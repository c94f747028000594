"""Parsing of repeatable ``KEY=VALUE`` command-line options (``--set``, ``--opt``)."""

from __future__ import annotations

import json

from hoflow.errors import InputError


def parse_key_values(items: list[str], option: str, nested: bool = False) -> dict:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}``; values are JSON when they parse as JSON.

    ``nested``: a dotted key addresses a nested field, ``["loss.w_mesh=10", "loss.beta_kl=0"]``
    -> ``{"loss": {"w_mesh": 10, "beta_kl": 0}}``."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise InputError(option, None, "KEY=VALUE", got=repr(it))
        k, v = it.split("=", 1)
        try:
            value = json.loads(v)
        except json.JSONDecodeError:
            value = v
        *parents, leaf = k.split(".") if nested else [k]
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(option, k, "a dotted key below a group, not below a value",
                                 got=repr(it))
        node[leaf] = value
    return out
