"""``hoflow view``: write one self-contained HTML viewer page for motion files (.npz)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hoflow.errors import stage
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.utils.checks import arg_type, float_in

EXAMPLES = """The page is a single file (three.js inlined): open it from disk in any browser, no
server or network needed. Several motion files become switchable samples (a selector, or
"side by side"). Hand vertices within --contact-threshold of the object are drawn red.
URL hooks: page.html?t=2.5 opens paused at 2.5 s; ?sample=2 picks the third sample; ?all=1
shows the samples side by side.

examples:
  hoflow view motion.npz --out motion.html
  hoflow view samples/*.npz --out samples.html --force
  hoflow view motion.npz --out motion.html --hand mano --mano-dir ~/mano/models
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("motions", nargs="+", metavar="MOTION.npz", help="hoflow motion files")
    parser.add_argument("--out", required=True, metavar="PAGE.html", help="the page to write")
    parser.add_argument("--force", action="store_true", help="overwrite an existing page")
    parser.add_argument("--hand", choices=("builtin", "mano", "auto"), default="builtin",
                        help="hand model that turns the MANO parameters into meshes")
    parser.add_argument("--mano-dir", default=None,
                        help="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (for --hand mano)")
    parser.add_argument("--contact-threshold", type=arg_type(float_in, "--contact-threshold", 0.0),
                        default=CONTACT_THRESHOLD, metavar="M",
                        help="contact distance in metres for the red highlighting "
                        f"({CONTACT_THRESHOLD})")
    parser.add_argument("--up", choices=("x", "y", "z"), default=None,
                        help="up axis (default: the motion file's metadata, else z)")
    parser.add_argument("--title", action="append", default=None, metavar="TEXT",
                        help="title per motion file, repeat once per file (default: prompts)")


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.utils.io import check_output_file
    from hoflow.viz.scene import load_sequences

    out = Path(args.out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InputError("--out", None, "a .html file name", got=str(out))
    check_output_file(out, args.force)  # fail before the (slower) posing and contact work
    if args.title is not None and len(args.title) != len(args.motions):
        raise InputError("--title", None, f"one per motion file ({len(args.motions)})",
                         got=len(args.title))
    t0 = time.perf_counter()
    with stage("loading motion files"):
        seqs = load_sequences(args.motions)
    with stage("building the viewer page"):
        from hoflow.viz.html import write_viewer
        path = write_viewer(seqs, out, force=args.force, hand=args.hand,
                            titles=args.title, mano_dir=args.mano_dir,
                            contact_threshold=args.contact_threshold, up_axis=args.up)
    size = path.stat().st_size / 1e6
    print(f"wrote {path} ({len(args.motions)} sample{'s' * (len(args.motions) > 1)}, "
          f"{size:.2f} MB, {time.perf_counter() - t0:.1f} s); open {path.resolve().as_uri()}")
    return 0
