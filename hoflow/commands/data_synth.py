"""``hoflow data synth``: generate synthetic GraspXL-like manipulation sequences
(:func:`hoflow.synth.generate.synthesize`)."""

from __future__ import annotations

import argparse

EXAMPLES = """examples:
  hoflow data synth --out data/synth --num-objects 24 --per-object 8 --workers 2
  hoflow data synth --out data/oakink_synth --objects ../shared/data/oakink_novel --num-objects 100 --per-object 4
  hoflow data synth --out data/synth --num-objects 24 --per-object 8 --force   # start over
  hoflow data synth --out data/synth_right --num-objects 24 --per-object 8 --hands right
  hoflow data synth --out data/synth_two --num-objects 12 --per-object 4 --hands both

Writes DIR/motions/*.npz (hoflow motion files, 160 frames at 20 fps, z-up world, table at
z = 0.5 m), DIR/manifest.json (file, object, prompt, intent, hands, seed and quality stats per
sequence, plus rejection rates per intent and hand set) and DIR/synth_config.json. An
interrupted run resumes when started again with the same settings (finished files are skipped).

--hands: mix (default): every 4th procedural object is a large one (15-40 cm: boxes, buckets,
bowls, basins, trays) moved with both hands ("lift the box with both hands"); the others get
right-hand (60 %), left-hand (20 %, "... with your left hand") or hand-over sequences (20 %,
"pass the mug from your right hand to your left"): about half use the left hand or both.
right: right-hand sequences only, the files earlier versions wrote for the same seed.
left: the same intents with the left hand. both: bimanual and hand-over sequences only.
"""


def configure(p: argparse.ArgumentParser) -> None:
    """Add the ``hoflow data synth`` options to ``p``."""
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--num-objects", type=int, default=12, metavar="N",
                   help="objects to use: procedural ones cycling through the 12 families, or "
                        "the first N meshes of --objects (cycled if fewer) (default 12)")
    p.add_argument("--per-object", type=int, default=4, metavar="K",
                   help="sequences per object (default 4)")
    p.add_argument("--objects", metavar="DIR", default=None,
                   help="folder of mesh files in metres (.obj/.ply/.stl/.off/.glb), searched "
                        "recursively; default: procedural objects")
    p.add_argument("--workers", type=int, default=1, metavar="W",
                   help="worker processes (default 1)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--frames", type=int, default=160, help="frames per sequence (default 160)")
    p.add_argument("--hand", default="builtin", choices=("builtin", "mano"),
                   help="hand model (default builtin; mano needs --mano-dir or HOFLOW_MANO_DIR)")
    p.add_argument("--hands", default="mix", choices=("mix", "right", "left", "both"),
                   help="which hands the sequences use (default mix: >= 30 %% left or both; "
                        "see below)")
    p.add_argument("--mano-dir", default=None, metavar="DIR",
                   help="folder with MANO_RIGHT.pkl (and MANO_LEFT.pkl unless --hands right)")
    p.add_argument("--force", action="store_true",
                   help="regenerate everything, overwriting an existing run in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Generate the dataset and print a one-line summary; returns the exit code."""
    from hoflow.errors import InputError
    from hoflow.synth.generate import synthesize

    if args.frames < 40:
        raise InputError("--frames", None, "at least 40 frames", got=args.frames)
    if args.workers < 1:
        raise InputError("--workers", None, "a positive integer", got=args.workers)
    for opt, value in (("--num-objects", args.num_objects), ("--per-object", args.per_object)):
        if value < 1:
            raise InputError(opt, None, "a positive integer", got=value)
    if args.seed < 0:   # numpy's SeedSequence takes non-negative integers only
        raise InputError("--seed", None, "a non-negative integer", got=args.seed)
    if args.hand == "mano":
        import os
        if not (args.mano_dir or os.environ.get("HOFLOW_MANO_DIR")):
            raise InputError("--hand mano", "--mano-dir", "a folder with MANO_RIGHT.pkl "
                             "(or set HOFLOW_MANO_DIR)")
        from hoflow.hands.mano_files import check_mano_files
        check_mano_files(args.mano_dir, ("right",) if args.hands == "right" else ("right", "left"))
    report = synthesize(args.out, args.num_objects, args.per_object, objects_dir=args.objects,
                        workers=args.workers, seed=args.seed, force=args.force,
                        progress=not args.quiet, num_frames=args.frames, hand=args.hand,
                        mano_dir=args.mano_dir, hands=args.hands)
    c = report["counts"]
    print(f"wrote {report['new_sequences']} sequences ({c.get('resumed', 0)} already there, "
          f"{c.get('failed_slots', 0)} slots without a valid grasp) to {args.out} in "
          f"{report['elapsed_s']:.1f} s ({report['sequences_per_s']} seq/s); grasp rejection "
          f"{100 * report['grasp_rejection_rate']:.1f} %, sequence gate rejection "
          f"{100 * report['sequence_rejection_rate']:.1f} %; hands "
          + ", ".join(f"{k} {v}" for k, v in sorted(report["hand_sets"].items())))
    for why in c.get("skipped", []):
        print(f"skipped object: {why}")
    return 0
