"""``hoflow demo``: the whole job on embedded defaults (bundled model, a built-in mug; samples
refined unless ``--no-refine``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hoflow.commands.generate import (add_sampling_args, check_checkpoint, check_hand,
                                     check_outputs, output_options)
from hoflow.errors import InputError, stage
from hoflow.utils.io import check_output_dir

EXAMPLES = """examples:
  hoflow demo                              # writes hoflow_demo/ (motion files + index.html)
  hoflow demo --text "pour from the bottle" --object-family bottle --num-samples 4 --force
  hoflow demo --out /tmp/demo --force
  hoflow demo --no-refine --out /tmp/raw --force   # the model's raw output, unrefined
  hoflow demo --hands left --checkpoint runs/flow/last.pt   # a model trained on both hands

Open the printed index.html in any browser (it works offline, from file://).
"""

FAMILIES = ("mug", "bottle", "box", "cylinder", "sphere", "bowl", "torus", "capsule")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--text", default="pick up the mug", help="prompt (default: pick up the mug)")
    p.add_argument("--object-family", choices=FAMILIES, default="mug",
                   help="built-in procedural object (default: mug)")
    p.add_argument("--out", default="hoflow_demo", help="output folder (default hoflow_demo)")
    add_sampling_args(p)
    p.set_defaults(num_samples=2)


def builtin_object(family: str = "mug", seed: int = 0):
    """A procedural watertight object of ``family`` as an ObjectInfo (bbox-centred, metres)."""
    import numpy as np

    from hoflow.data.sequence import ObjectInfo
    from hoflow.synth.objects import make_object

    o = make_object(family, np.random.default_rng([seed, 7]))
    return ObjectInfo.from_mesh(o.name, o.vertices.astype(np.float32), o.faces, seed=seed)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    with stage("checking inputs"):  # everything before the model loads
        if not args.text.strip():
            raise InputError("--text", None, "a non-empty prompt")
        check_checkpoint(args.checkpoint)
        options = output_options(args)     # (--refine-set is checked here)
        check_output_dir(args.out)
        check_hand(args)
        obj = builtin_object(args.object_family, args.seed)
        names = [f"demo_{obj.name}"]
        check_outputs(Path(args.out), names, args)
    with stage("loading the model"):
        from hoflow.pipeline import Pipeline
        from hoflow.pipeline.outputs import write_outputs
        pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device,
                                        mano_dir=args.mano_dir)
    done = write_outputs(pipe, [(args.text.strip(), obj)], args.out, names=names,
                         **options)
    refined = (f", refinement {done.refine_wall_seconds / max(1, done.sequences):.2f} s"
               if done.refined else "; raw output, not refined")
    print(f"demo: {done.sequences} sample(s) of '{args.text}' in "
          f"{time.perf_counter() - t0:.1f} s (per sequence: sampling "
          f"{done.seconds_per_sequence:.2f} s{refined})")
    for f in done.files:
        print(f"  motion file: {f}")
    if done.viewer is not None:
        print(f"  viewer page: {done.viewer.resolve()}")
    return 0
