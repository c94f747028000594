"""Human summaries of motion files, folders of them and stores (``hoflow data inspect``).

:func:`describe` takes one ``.npz`` motion file (:func:`describe_motion`), a folder of them,
searched recursively (:func:`inspect_folder`: one line each), or a store folder (with
``store.json``: :func:`hoflow.data.store.describe_store`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoflow.data.store import describe_store
from hoflow.errors import InputError

__all__ = ["describe", "describe_motion", "motion_line", "inspect_folder"]


def describe_motion(path: str | Path) -> str:
    """A multi-line human summary of one motion file (frames, fps, prompt, object, hands)."""
    from hoflow.data.sequence import Sequence

    seq = Sequence.load(path)
    n = seq.num_frames
    t = seq.object_pose[:, :3, 3]
    ext = np.ptp(seq.object.vertices, axis=0)
    lines = [
        f"{path}",
        f"  prompt       : {seq.text!r}",
        f"  frames       : {n} at {seq.fps:g} fps ({n / seq.fps:.2f} s)",
        f"  object       : {seq.object.name} ({len(seq.object.vertices)} vertices, "
        f"{len(seq.object.faces)} faces, {len(seq.object.points)} points, extent "
        f"{ext[0] * 100:.1f} x {ext[1] * 100:.1f} x {ext[2] * 100:.1f} cm)",
        f"  object path  : travels {np.linalg.norm(np.diff(t, axis=0), axis=1).sum():.3f} m, "
        f"start {np.round(t[0].astype(float), 3).tolist()} end {np.round(t[-1].astype(float), 3).tolist()} (m)",
    ]
    for side, h in seq.hands.items():
        c = "" if h.contact is None else f", contact in {int(h.contact.sum())}/{n} frames"
        lines.append(f"  {side:<5} hand   : {h.hand_model}, flat_hand_mean={h.flat_hand_mean}, "
                     f"|betas|={np.linalg.norm(h.betas):.2f}{c}")
    if not seq.hands:
        lines.append("  hands        : none")
    meta = {k: v for k, v in seq.metadata.items() if not isinstance(v, (list, dict))}
    lines.append(f"  metadata     : {json.dumps(meta, sort_keys=True)[:300]}")
    return "\n".join(lines)


def motion_line(path: Path) -> str:
    """One line per motion file for folder listings (``PATH: INVALID: why`` for a bad one)."""
    from hoflow.data.sequence import Sequence

    try:
        s = Sequence.load(path)
    except InputError as e:
        return f"{path}: INVALID: {e}"
    except Exception as e:  # a listing names every bad file instead of stopping at the first
        return f"{path}: INVALID: unreadable ({type(e).__name__}: {str(e)[:200]})"
    return (f"{path}: {s.num_frames} frames @ {s.fps:g} fps, {s.object.name}, "
            f"hands {'+'.join(s.hands) or 'none'}, {s.text!r}")


def inspect_folder(p: Path, limit: int = 50) -> tuple[list[str], list[Path]]:
    """(one line per motion file of folder ``p``, the invalid ones) for the first ``limit``
    files; a last line says how many more there are."""
    files = sorted(f for f in p.rglob("*.npz") if not f.name.startswith("."))
    if not files:
        raise InputError(p, None, "hoflow motion files (*.npz) or a store (store.json)",
                         got="none found")
    lines, bad = [], []
    for f in files[:limit]:
        line = motion_line(f)
        lines.append(line)
        if line.startswith(f"{f}: INVALID:"):
            bad.append(f)
    if len(files) > limit:
        lines.append(f"... and {len(files) - limit} more ({len(files)} motion files; "
                     f"--limit {len(files)} checks them all)")
    return lines, bad


def describe(path: str | Path, limit: int = 50) -> str:
    """Summary of PATH: a store, one motion file, or a folder of motion files."""
    p = Path(path).expanduser()
    if p.is_dir() and (p / "store.json").is_file():
        return describe_store(p)
    if p.is_file():
        return describe_motion(p)
    if p.is_dir():
        return "\n".join(inspect_folder(p, limit)[0])
    raise InputError(p, None, "a motion file, a folder of motion files, or a store folder",
                     got="no such file or folder")

