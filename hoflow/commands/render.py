"""``hoflow render``: an offscreen mp4 / gif of a motion file (CPU only, no display)."""

from __future__ import annotations

import argparse
import time

from hoflow.errors import stage
from hoflow.utils.checks import arg_type, float_in, int_in

MIN_FPS, MAX_FPS = 0.1, 240.0  # playback rates a video can carry sensibly (GIF frame <= 10 s)

EXAMPLES = """Rendered by a small numpy z-buffer rasteriser (exact hand-object occlusion), then
encoded with imageio-ffmpeg (.mp4, H.264) or Pillow (.gif). The camera is fixed and aimed at
the interaction (object + touching hand); contact vertices (< 4.5 mm) are red.
--camera: a preset (front, side, top, back, three-quarter) or AZIMUTH,ELEVATION[,DISTANCE]
in degrees / metres, azimuth about the up axis from +x toward +y for z-up data. A negative
azimuth needs the = form: --camera=-60,25.

examples:
  hoflow render motion.npz --out motion.mp4
  hoflow render motion.npz --out motion.gif --size 320x240 --fps 15
  hoflow render motion.npz --out side.mp4 --camera 0,15,0.6 --force
  hoflow render motion.npz --out front.mp4 --camera=-90,10
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("motion", metavar="MOTION.npz", help="a hoflow motion file")
    parser.add_argument("--out", required=True, metavar="VIDEO", help="output .mp4 or .gif")
    parser.add_argument("--force", action="store_true", help="overwrite an existing video")
    parser.add_argument("--camera", default="three-quarter",
                        help="preset or AZIMUTH,ELEVATION[,DISTANCE] (default three-quarter)")
    parser.add_argument("--fps", type=arg_type(float_in, "--fps", MIN_FPS, MAX_FPS),
                        default=None, help=f"playback frame rate, {MIN_FPS:g}..{MAX_FPS:g} "
                        "(default: the motion's, divided by --every)")
    parser.add_argument("--size", default="640x480", metavar="WxH",
                        help="output size in pixels (default 640x480)")
    parser.add_argument("--every", type=arg_type(int_in, "--every", 1), default=1, metavar="K",
                        help="render every K-th frame (playback fps divided by K)")
    parser.add_argument("--supersample", type=int, default=2, choices=(1, 2, 3, 4),
                        help="anti-aliasing factor (default 2)")
    parser.add_argument("--hand", choices=("builtin", "mano", "auto"), default="builtin",
                        help="hand model that turns the MANO parameters into meshes")
    parser.add_argument("--mano-dir", default=None,
                        help="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (for --hand mano)")
    parser.add_argument("--up", choices=("x", "y", "z"), default=None,
                        help="up axis (default: the motion file's metadata, else z)")


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.utils.io import check_output_file
    from hoflow.viz.scene import build_scene, load_sequences
    from hoflow.viz.video import _parse_size, parse_camera, render_video

    out = check_output_file(args.out, args.force)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise InputError("--out", None, "a .mp4 or .gif file name", got=str(out))
    parse_camera(args.camera)
    _parse_size(args.size)
    with stage("loading the motion file"):
        seq = load_sequences(args.motion)[0]
    n = seq.num_frames
    if args.every > n:
        raise InputError("--every", None, f"at most the motion's {n} frames", got=args.every)
    fps = args.fps or seq.fps / args.every
    if not MIN_FPS <= fps <= MAX_FPS:
        raise InputError("--every", None, f"a playback rate of {MIN_FPS:g}..{MAX_FPS:g} fps "
                         f"(the motion's {seq.fps:g} fps / --every), or pass --fps",
                         got=f"{fps:.3g} fps")
    with stage("posing the hands"):
        scene = build_scene(seq, hand=args.hand, mano_dir=args.mano_dir, up_axis=args.up)
    frames = range(0, scene.num_frames, args.every)
    t0 = time.perf_counter()
    with stage("rendering"):
        path = render_video(scene, out, force=args.force, camera=args.camera, fps=fps,
                            size=args.size, frames=frames, supersample=args.supersample)
    dt = time.perf_counter() - t0
    print(f"wrote {path} ({len(frames)} frames, {dt:.1f} s, {1000 * dt / len(frames):.0f} "
          f"ms/frame)")
    return 0
