"""``hoflow data inspect PATH``: summarise a motion file, a folder of them, or a store
(:func:`hoflow.data.inspect.describe`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hoflow.utils.checks import arg_type, int_in

EXAMPLES = """examples:
  hoflow data inspect out/lift_the_mug.npz        one motion file in detail
  hoflow data inspect data/synth                  every motion file in a folder (one line each)
  hoflow data inspect data/store                  a prepared store
"""


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the ``hoflow data inspect`` options to ``parser``."""
    parser.add_argument("path", help="motion file (.npz), folder of motion files, or store folder")
    parser.add_argument("--limit", type=arg_type(int_in, "--limit", 1), default=50,
                        help="list at most this many files of a folder (default 50)")


def run(args: argparse.Namespace) -> int:
    """Print the summary; a folder with an invalid motion file is an error naming them all."""
    from hoflow.data.inspect import describe, inspect_folder
    from hoflow.errors import InputError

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
