"""Pack a trained flow checkpoint into a small, inference-only ``pipeline`` checkpoint.

    hoflow bundle runs/flow/last.pt hoflow/assets/checkpoints/hoflow-small.pt

Keeps the EMA weights of the flow model and the frozen VAE, drops optimizer state and RNG
states, and stores floating-point tensors in float16 (they are cast back to float32 on load;
the largest relative change of a weight is 2^-11). The result loads with
``Pipeline.from_pretrained(path)``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hoflow.checkpoints import GeneratorCheckpoint


def bundle(flow_checkpoint: str | Path, out: str | Path, half: bool = True,
           card: dict | None = None) -> Path:
    """Write the inference-only pipeline checkpoint ``out``; returns its path."""
    gen = GeneratorCheckpoint.from_file(flow_checkpoint, kinds=("flow",))  # EMA weights
    gen = dataclasses.replace(gen, source=str(flow_checkpoint), card=card or {})
    return gen.save(out, half=half)

