"""What each sequence slot of :func:`hoflow.synth.generate.synthesize` makes, by hand set.

:func:`slot_mode` decides a slot's kind from the run's ``hands`` setting and whether the object
is a large one: 'right' / 'left' (one-hand intents with that hand,
:func:`hoflow.synth.build.build_sequence`), 'bimanual' (large objects) or 'handover'
(:mod:`hoflow.synth.build_two`). Only the mix draws a random number for it (``MIX_WEIGHTS``
over one-hand objects), so ``--hands right`` slots draw exactly what they always did.
:func:`build_slot` builds one draw of that kind.
"""

from __future__ import annotations

import numpy as np

from hoflow.synth.build import build_sequence

__all__ = ["slot_mode", "build_slot", "HAND_SET", "HAND_CHOICES", "MIX_WEIGHTS", "MENTION_RIGHT",
           "LARGE_EVERY"]

HAND_CHOICES = ("mix", "right", "left", "both")
# One-hand objects in the mix: the share of slots per kind (bimanual: every large object).
MIX_WEIGHTS = (("right", 0.6), ("left", 0.2), ("handover", 0.2))
MENTION_RIGHT = 0.25     # share of the mix's right-hand prompts that say "with the right hand"
LARGE_EVERY = {"mix": 4, "both": 2}   # procedural objects: every k-th one is a large one


def slot_mode(cfg, large: bool, rng: np.random.Generator) -> tuple[str, bool]:
    """(what slot k makes: 'right' | 'left' | 'handover' | 'bimanual', whether a right-hand
    prompt names the hand). Draws from ``rng`` only in the mix (so 'right' draws nothing)."""
    if cfg.hands in ("right", "left"):
        return cfg.hands, False
    if large:
        return "bimanual", False
    if cfg.hands == "both":
        return "handover", False
    u, acc = rng.random(), 0.0
    for mode, w in MIX_WEIGHTS:
        acc += w
        if u < acc:
            break
    return mode, mode == "right" and rng.random() < MENTION_RIGHT


# slot kind -> the hand set it uses (the labels of the per-intent counts)
HAND_SET = {"right": "right", "left": "left", "handover": "both", "bimanual": "both"}


def build_slot(mode: str, mention: bool, obj, samplers: dict, ghs: dict, evaluator, rng, cfg,
               c: dict):
    """One draw of slot kind ``mode`` (:func:`slot_mode`) -> (Sequence or None, stats or
    reason, intent or None); ``c`` accumulates grasp and gate rejection reasons."""
    if mode in ("right", "left"):
        return build_sequence(obj, samplers[mode], ghs[mode], evaluator, rng, cfg, c,
                              side=mode, mention_hand=mention, tag_hands=cfg.hands != "right")
    from hoflow.synth.build_two import build_bimanual, build_handover
    fn = build_bimanual if mode == "bimanual" else build_handover
    return fn(obj, samplers, ghs, evaluator, rng, cfg, c)
