"""Prompt files of ``hoflow generate --prompts``: CSV rows ``text,mesh`` (an optional
``text,mesh`` header) or JSONL lines ``{"text": ..., "mesh": ...}`` (``object`` also accepted
for the mesh). Mesh paths are relative to the prompt file's folder.

Each bad row gives one line naming the file and the row (a CSV row or a JSONL line number,
1-based) and what was wrong: invalid JSON (with the parser's message and column), not a JSON
object, no text, no mesh path, a mesh file that does not exist. ``skip_bad`` reports those
rows on stderr and goes on.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from hoflow.errors import InputError

__all__ = ["read_prompt_rows", "read_prompt_file"]


def _items(p: Path, lines: list[str]) -> list[tuple[int, object, object, tuple | None]]:
    """(row, text, mesh, problem) per non-empty row; ``problem`` = (expected, got) for a row
    that does not parse."""
    if p.suffix.lower() in (".jsonl", ".json"):
        items = []
        for i, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
            except json.JSONDecodeError as e:
                items.append((i, None, None, ("valid JSON, one {\"text\", \"mesh\"} object "
                              "per line", f"invalid JSON ({e.msg} at column {e.colno})")))
                continue
            if not isinstance(d, dict):
                items.append((i, None, None, ("a JSON object {\"text\", \"mesh\"}",
                                              f"a JSON {type(d).__name__}")))
                continue
            items.append((i, d.get("text"), d.get("mesh") or d.get("object"), None))
        return items
    try:
        rows = list(enumerate(csv.reader(lines), 1))
    except csv.Error as e:
        raise InputError(p, None, "a readable CSV file (text,mesh rows)", got=str(e)) from None
    return [(i, *(r + [None, None])[:2], None) for i, r in rows
            if r and not (i == 1 and [c.strip().lower() for c in r[:2]] == ["text", "mesh"])]


def read_prompt_rows(path: str, skip_bad: bool) -> list[tuple[int, str, str]]:
    """(row number, text, existing mesh path) per valid row; a bad row raises InputError (or,
    with ``skip_bad``, is reported on stderr and skipped)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "an existing CSV or JSONL prompt file",
                         got="a directory" if p.is_dir() else "no such file")
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise InputError(p, None, "a UTF-8 text file", got=str(e)) from None
    field = "line" if p.suffix.lower() in (".jsonl", ".json") else "row"
    rows, bad = [], []
    for i, text, mesh, problem in _items(p, lines):
        if problem is not None:
            err = InputError(p, f"{field} {i}", *problem)
        elif not (isinstance(text, str) and text.strip()):
            err = InputError(p, f"{field} {i}", "a non-empty text")
        elif not (isinstance(mesh, str) and mesh.strip()):
            err = InputError(p, f"{field} {i}", "a mesh path")
        else:
            m = Path(mesh.strip()).expanduser()
            m = m if m.is_absolute() else p.parent / m
            if m.is_file():
                rows.append((i, text.strip(), str(m)))
                continue
            err = InputError(p, f"{field} {i}", f"an existing mesh file ({m} not found)")
        if not skip_bad:
            raise err
        bad.append(str(err))
    for b in bad:
        print(f"skipped: {b}", file=sys.stderr)
    if not rows:
        raise InputError(p, None, "at least one valid row", got="none")
    return rows


def read_prompt_file(path: str, skip_bad: bool) -> list[tuple[str, str]]:
    """Rows of (text, mesh path); see :func:`read_prompt_rows`."""
    return [(t, m) for _, t, m in read_prompt_rows(path, skip_bad)]
