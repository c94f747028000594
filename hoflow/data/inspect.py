"""``hoflow data inspect PATH``: summarise motion files (and, via a dispatch point, stores).

PATH may be one ``.npz`` motion file, a folder of them (searched recursively), or a store
folder (``store.json``), which is handed to :func:`describe_store` — the store's own summary
when :mod:`hoflow.data.store` provides ``describe_store(path) -> str``, else its store.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hoflow.errors import InputError

EXAMPLES = """examples:
  hoflow data inspect out/lift_the_mug.npz        one motion file in detail
  hoflow data inspect data/synth                  every motion file in a folder (one line each)
  hoflow data inspect data/store                  a prepared store
"""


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


def describe_store(path: str | Path) -> str:
    """Dispatch point for stores: the store module's summary if it has one."""
    from hoflow.data import store

    if hasattr(store, "describe_store"):
        return store.describe_store(path)
    info = store.read_info(path)
    return f"{path}: hoflow store\n" + json.dumps(info, indent=2, sort_keys=True)[:4000]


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


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="motion file (.npz), folder of motion files, or store folder")
    parser.add_argument("--limit", type=int, default=50,
                        help="list at most this many files of a folder (default 50)")


def run(args: argparse.Namespace) -> int:
    """Print the summary; a folder with an invalid motion file is an error naming them all."""
    if args.limit < 1:
        raise InputError("--limit", None, "at least 1", got=args.limit)
    p = Path(args.path).expanduser()
    if not (p.is_dir() and not (p / "store.json").is_file()):
        print(describe(p, limit=args.limit))
        return 0
    lines, bad = inspect_folder(p, args.limit)
    print("\n".join(lines), flush=True)
    if bad:
        checked = sum(not ln.startswith("... and ") for ln in lines)
        names = ", ".join(str(f.relative_to(p)) for f in bad[:5]) + (
            f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        raise InputError(p, None, "valid hoflow motion files",
                         got=f"{len(bad)} of {checked} checked are invalid: {names}")
    return 0
