"""``hoflow evaluate``: interaction / diversity metrics of motion files (.npz).

(The VAE's reconstruction metrics are ``hoflow evaluate-vae``; the CLI answers the old
``hoflow evaluate vae ...`` with a line naming it.)
"""

from __future__ import annotations

import argparse
import math
import sys

EXAMPLES = """protocols (--protocol):
  exact      (default) geometrically correct: all frames; IV = exact volume of the sealed hand
             intersected with the object (manifold3d boolean; objects that are not closed
             manifolds, e.g. scanned triangle soups, use a 2 mm watertight proxy of their
             winding-number SDF); CR = share of hand vertices with signed distance <= 4.5 mm
             (--contact-threshold), averaged over all frames; IV/ID averaged over frames with
             a penetrating vertex; Phy = share of frames with CR_r > 1 % or CR_l > 1 % (paper
             appendix), Phy_moving = the same over frames where the object moves (> 6.25 cm/s).
  latenthoi  reproduces the LatentHOI evaluation code so numbers sit next to published ones:
             50 evenly spaced frames; object decimated to 1000 faces; CR = share of vertices
             with unsigned distance < 5 mm, 0 on frames with no penetrating vertex; IV = 5 mm
             surface-shell voxels of the object inside the open hand (the reference's trimesh
             >= 3 behaviour: saturates for deep penetration, 0 for a part fully inside), m^3
             converted to cm^3; IV/ID/CR averaged over penetrating frames; Phy = share of moving
             frames (> 1 cm between evaluated frames) with CR_l + CR_r > 2 %; sequences whose
             object never moves are dropped from every mean.
  Both report SD_rms (reference: RMS per-vertex distance between samples of one prompt, m)
  and SD_squared (the paper's squared form, m^2). Full table: hoflow/metrics/protocols.py.

The table's first line (and the report's "refinement", per file "refined") says which motion
it measures: refined (hoflow generate / demo / sample by default), raw model output
(--no-refine), mixed, or not recorded (dataset files, older files).

examples:
  hoflow evaluate samples/ --out metrics.json
  hoflow evaluate samples/ --evaluator synthetic --reference data/store --out metrics.json
  hoflow evaluate a.npz b.npz --protocol latenthoi --out metrics_latenthoi.json --force
  hoflow evaluate samples/ --hand mano --mano-dir ~/mano/models
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", metavar="PATH",
                        help="motion files (.npz) or folders of them (searched recursively)")
    parser.add_argument("--protocol", choices=("exact", "latenthoi"), default="exact",
                        help="metric protocol (see below; default: exact)")
    parser.add_argument("--hand", choices=("builtin", "mano"), default="builtin",
                        help="hand model that turns the MANO parameters into meshes")
    parser.add_argument("--mano-dir", default=None,
                        help="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (for --hand mano)")
    parser.add_argument("--contact-threshold", type=float, default=None, metavar="M",
                        help="contact distance in metres (default: the protocol's, 0.0045 for "
                             "exact, 0.005 for latenthoi)")
    parser.add_argument("--out", default=None, help="write the JSON report here")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--skip-bad", action="store_true",
                        help="report motion files that cannot be evaluated and go on")
    from hoflow.commands._evaluate_text import HELP, add_evaluator_args
    add_evaluator_args(parser)
    parser.epilog = (parser.epilog or "") + "\n" + HELP


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError, stage
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import find_motion_files, format_table, to_json
    from hoflow.utils.io import atomic_write_text, check_output_file

    if args.contact_threshold is not None and not (
            math.isfinite(args.contact_threshold) and args.contact_threshold > 0):
        raise InputError("--contact-threshold", None, "a positive distance in metres",
                         got=args.contact_threshold)
    if args.out:
        check_output_file(args.out, args.force)  # fail before the work, not after
    from hoflow.commands import _evaluate_text
    with stage("loading the evaluator"):
        text_ev = _evaluate_text.check(args)   # None without --evaluator
    if args.evaluator_only:
        return _text_only(args, text_ev)
    with stage("loading motion files"):
        files, sides = _readable(find_motion_files(args.paths), args.skip_bad)
    if args.hand == "mano":  # every file would fail on it: say so once, up front
        from hoflow.hands import check_mano_files
        check_mano_files(args.mano_dir, sorted(sides))

    def hands(side: str):  # loaded on first use: right-only data never needs MANO_LEFT
        return load_hand(args.hand, side=side, mano_dir=args.mano_dir)
    with stage("computing metrics"):
        report = _evaluate(files, hands, args)
    report["hand_model"] = args.hand
    print(format_table(report))
    if text_ev is not None:
        with stage("computing text-motion metrics"):
            _evaluate_text.add_report(report, text_ev, [r["path"] for r in report["sequences"]],
                                      args)
    if args.out:
        with stage("writing the report"):
            atomic_write_text(args.out, to_json(report), force=args.force)
        print(f"wrote {args.out}")
    return 0


def _text_only(args: argparse.Namespace, text_ev) -> int:
    """``--evaluator-only``: the text-motion metrics of PATHs (motion files or a store)."""
    from hoflow.commands._evaluate_text import add_report
    from hoflow.errors import stage
    from hoflow.metrics.evaluate import to_json
    from hoflow.utils.io import atomic_write_text

    report: dict = {}
    with stage("computing text-motion metrics"):
        add_report(report, text_ev, args.paths, args)
    if args.out:
        with stage("writing the report"):
            atomic_write_text(args.out, to_json(report), force=args.force)
        print(f"wrote {args.out}")
    return 0


def _skip(path, err: BaseException) -> None:
    print(f"skipped: {_named(path, err)}", file=sys.stderr)


def _named(path, err: BaseException) -> str:
    """The error's line, with the file named if the message does not name it already."""
    from hoflow.errors import HoflowError
    msg = str(err) if isinstance(err, HoflowError) else f"{type(err).__name__}: {err}"
    return msg if str(path) in msg else f"{path}: {msg}"


def _readable(files: list, skip_bad: bool) -> tuple[list, set]:
    """The files that load as motion files, and the hand sides they use; a bad file raises
    (naming it) or, with ``skip_bad``, is reported and left out."""
    from hoflow.data.sequence import Sequence
    from hoflow.errors import HoflowError, InputError

    good, sides = [], set()
    for f in files:
        try:
            sides.update(Sequence.load(f).hands)
        except HoflowError as e:
            if not skip_bad:
                raise
            _skip(f, e)
            continue
        good.append(f)
    if not good:
        raise InputError(" ".join(map(str, files)), None, "at least one readable motion file",
                         got="none")
    return good, sides


class _Tracked(list):
    """A list of paths that remembers which one is being iterated over (so an error inside
    the evaluator, whose own message may not name the file, can be put on that file)."""

    current = None

    def __iter__(self):
        for p in super().__iter__():
            self.current = p
            yield p
        self.current = None  # past the last file: a later error is not a file's


def _evaluate(files: list, hands, args) -> dict:
    """``evaluate_files`` with every failure naming its file; with --skip-bad a file that
    fails is reported, dropped and the evaluation rerun on the rest."""
    from hoflow.errors import HoflowError, InputError, stage_of
    from hoflow.metrics.evaluate import evaluate_files

    files = list(files)
    while True:
        tracked = _Tracked(files)
        try:
            return evaluate_files(tracked, hands, args.protocol, args.contact_threshold,
                                  show_progress=not args.no_progress)
        except Exception as e:  # noqa: BLE001 - named per file, or skipped with --skip-bad
            bad = tracked.current
            if bad is None:
                raise
            if not args.skip_bad:
                if isinstance(e, HoflowError):
                    raise HoflowError(_named(bad, e)) from e
                if stage_of(e) is None:  # the CLI's crash line then names the file
                    e._hoflow_stage = f"computing metrics of {bad}"
                raise
            _skip(bad, e)
            files.remove(bad)
            if not files:
                raise InputError(" ".join(args.paths), None, "at least one motion file that "
                                 "can be evaluated", got="none") from None

