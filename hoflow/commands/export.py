"""``hoflow export``: a motion file to animated glTF (.glb) or a per-frame OBJ sequence."""

from __future__ import annotations

import argparse

EXAMPLES = """glb: one file for Blender & co. The object is a node with animated translation and
rotation, each hand a mesh with one morph target per frame (weights animated); a root node
turns the motion's up axis onto glTF's +Y. obj: a folder of frame_00000.obj, ... with the
object and hand(s) in world coordinates (metres); --force replaces only hoflow's frame files
in an existing folder, never other files. MANO parameters are not exported: they
stay in the motion file for users who retarget.

examples:
  hoflow export motion.npz --format glb --out motion.glb
  hoflow export motion.npz --format obj --out motion_obj/
  hoflow export motion.npz --out motion.glb --hand mano --mano-dir ~/mano/models --force
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("motion", metavar="MOTION.npz", help="a hoflow motion file")
    parser.add_argument("--format", choices=("glb", "obj"), default=None,
                        help="output format (default: from --out: .glb file, else obj folder)")
    parser.add_argument("--out", required=True, metavar="PATH",
                        help="the .glb file, or the folder for the OBJ sequence")
    parser.add_argument("--force", action="store_true", help="overwrite existing output")
    parser.add_argument("--hand", choices=("builtin", "mano", "auto"), default="builtin",
                        help="hand model that turns the MANO parameters into meshes")
    parser.add_argument("--mano-dir", default=None,
                        help="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (for --hand mano)")
    parser.add_argument("--up", choices=("x", "y", "z"), default=None,
                        help="up axis (default: the motion file's metadata, else z)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hoflow.errors import InputError, OutputExistsError, stage
    from hoflow.utils.io import check_output_dir, check_output_file
    from hoflow.viz.export import export_glb, export_obj_sequence
    from hoflow.viz.scene import build_scene, load_sequences

    out = Path(args.out)
    fmt = args.format or ("glb" if out.suffix.lower() == ".glb" else "obj")
    if fmt == "glb":
        if out.suffix.lower() != ".glb":
            raise InputError("--out", None, "a .glb file name for --format glb", got=str(out))
        check_output_file(out, args.force)
    else:
        if out.suffix.lower() == ".glb" or (out.exists() and not out.is_dir()):
            raise InputError("--out", None, "a folder for --format obj", got=str(out))
        check_output_dir(out)
        if out.is_dir() and any(out.iterdir()) and not args.force:
            raise OutputExistsError(out)
    with stage("loading the motion file"):
        seq = load_sequences(args.motion)[0]
    with stage("posing the hands"):
        scene = build_scene(seq, hand=args.hand, mano_dir=args.mano_dir, up_axis=args.up)
    with stage(f"writing the {fmt} export"):
        if fmt == "glb":
            path = export_glb(scene, out, force=args.force)
            print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
        else:
            path = export_obj_sequence(scene, out, force=args.force, progress=True)
            print(f"wrote {scene.num_frames} OBJ files to {path}")
    return 0
