"""Pack a trained flow checkpoint into a small, inference-only ``pipeline`` checkpoint.

    python -m hoflow.training.bundle runs/flow/last.pt hoflow/assets/checkpoints/hoflow-small.pt

Keeps the EMA weights of the flow model and the frozen VAE, drops optimizer state and RNG
states, and stores floating-point tensors in float16 (they are cast back to float32 on load;
the largest relative change of a weight is 2^-11). The result loads with
``Pipeline.from_pretrained(path)``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from hoflow.training.checkpoint import load_checkpoint, save_checkpoint


def _half(state: dict) -> dict:
    return {k: (v.half() if torch.is_tensor(v) and v.is_floating_point() else v)
            for k, v in state.items()}


def bundle(flow_checkpoint: str | Path, out: str | Path, half: bool = True,
           card: dict | None = None) -> Path:
    """Write the inference-only pipeline checkpoint ``out``; returns its path."""
    ck = load_checkpoint(flow_checkpoint, kind="flow")
    weights = ck["ema"] if ck.get("ema") else ck["model"]
    vae = ck["extra"].get("vae_state")
    conv = _half if half else (lambda s: s)
    payload = {"kind": "pipeline", "config": ck["config"], "model": conv(weights),
               "step": ck.get("step"),
               "extra": {"vae_state": conv(vae) if vae is not None else None,
                         "source": str(flow_checkpoint), "card": card or {}}}
    if vae is None:
        payload["extra"].pop("vae_state")
    return save_checkpoint(out, payload)


def main(argv: list[str] | None = None) -> int:
    """``python -m hoflow.training.bundle FLOW_CKPT OUT``."""
    p = argparse.ArgumentParser(prog="python -m hoflow.training.bundle",
                                description=__doc__.splitlines()[0])
    p.add_argument("flow_checkpoint")
    p.add_argument("out")
    p.add_argument("--fp32", action="store_true", help="keep float32 weights")
    a = p.parse_args(argv)
    path = bundle(a.flow_checkpoint, a.out, half=not a.fp32)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
