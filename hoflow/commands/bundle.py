"""``hoflow bundle``: pack a trained flow checkpoint into a small inference-only checkpoint
(:func:`hoflow.training.bundle.bundle`)."""

from __future__ import annotations

import argparse
from pathlib import Path

EXAMPLES = """Keeps the EMA weights of the flow model and its frozen VAE, drops the optimizer and
RNG states, and stores floating-point weights in float16 (cast back to float32 on load; use
--fp32 to keep them). The result loads with `hoflow generate --checkpoint OUT` or
Pipeline.from_pretrained(OUT).

examples:
  hoflow bundle runs/flow/last.pt hoflow/assets/checkpoints/hoflow-small.pt --force
  hoflow bundle runs/flow/last.pt my-model.pt --fp32
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("flow_checkpoint", metavar="FLOW_CKPT", help="a flow training checkpoint")
    p.add_argument("out", metavar="OUT", help="the inference checkpoint to write (.pt)")
    p.add_argument("--fp32", action="store_true", help="keep float32 weights")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.training.bundle import bundle
    from hoflow.utils.io import check_output_file

    src = Path(args.flow_checkpoint).expanduser()
    if not src.is_file():
        raise InputError("FLOW_CKPT", None, "an existing flow checkpoint file",
                         got=f"{src}: " + ("a directory" if src.is_dir() else "no such file"))
    check_output_file(args.out, args.force, option="OUT")   # before the checkpoint is read
    path = bundle(args.flow_checkpoint, args.out, half=not args.fp32)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0
