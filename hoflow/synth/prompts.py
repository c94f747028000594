"""GRAB-style text prompts for synthetic sequences: "<intent> the <object>", with synonyms.

The one-hand intent vocabulary is the set of trajectory types in
:mod:`hoflow.synth.trajectory` (:data:`INTENTS`); :data:`TWO_HAND_INTENTS` need both hands
(:mod:`hoflow.synth.twohand`: bimanual lift / carry / place of large objects, and the hand-over
from the right hand to the left). Each intent has a few phrasings; "pour" is phrased as tilting
for objects that are not containers. A one-hand intent done with the left hand says so
("pick up the mug with your left hand"); with the right hand it names no hand ("pick up the
mug", GRAB's default) unless ``mention_hand`` asks for "... with the right hand". Prompts are
chosen with a numpy ``Generator`` (seeded, reproducible).

>>> make_prompt("lift", "mug", np.random.default_rng(0))
'pick up the mug'          # or another "lift" phrasing
>>> make_prompt("bimanual_lift", "box", np.random.default_rng(0))
'lift the box with both hands'   # or another phrasing
"""

from __future__ import annotations

import numpy as np

INTENTS: tuple[str, ...] = ("lift", "pass", "move", "place", "inspect", "pour", "shake")
# Intents that need both hands: bimanual manipulation of large objects, and the hand-over.
BIMANUAL_INTENTS: tuple[str, ...] = ("bimanual_lift", "bimanual_carry", "bimanual_place")
TWO_HAND_INTENTS: tuple[str, ...] = BIMANUAL_INTENTS + ("handover",)
ALL_INTENTS: tuple[str, ...] = INTENTS + TWO_HAND_INTENTS
# Hand sets: which hands a sequence uses (its motion file's metadata["hands"]).
HAND_SETS = {"right": ("right",), "left": ("left",), "both": ("right", "left")}

# Categories (object families / dataset categories) that can hold a liquid: "pour" reads
# naturally for them; other objects get the "tilt" phrasings.
CONTAINERS = frozenset({"mug", "bottle", "bowl", "frustum", "cup", "cylinder", "can", "teapot",
                        "pitcher", "wineglass", "glass", "jar", "kettle"})

TEMPLATES: dict[str, tuple[str, ...]] = {
    "lift": ("lift the {o}", "pick up the {o}", "lift the {o} up", "raise the {o}",
             "pick the {o} up", "grab the {o} and lift it"),
    "pass": ("pass the {o}", "hand over the {o}", "pass the {o} to someone",
             "hand the {o} over", "offer the {o}"),
    "move": ("move the {o}", "move the {o} to another spot", "carry the {o} over",
             "shift the {o} across the table"),
    "place": ("put the {o} down somewhere else", "pick up the {o} and put it down",
              "place the {o} elsewhere", "relocate the {o}", "set the {o} down"),
    "inspect": ("inspect the {o}", "look at the {o}", "examine the {o}",
                "turn the {o} around to look at it", "rotate the {o}"),
    "pour": ("pour from the {o}", "pour with the {o}", "pour out the {o}", "tip the {o} to pour"),
    "tilt": ("tilt the {o}", "tip the {o}", "tilt the {o} sideways"),
    "shake": ("shake the {o}", "give the {o} a shake", "shake the {o} up and down"),
    "bimanual_lift": ("lift the {o} with both hands", "pick up the {o} with both hands",
                      "lift the {o} using both hands", "raise the {o} with two hands",
                      "pick the {o} up with both hands"),
    "bimanual_carry": ("carry the {o} with both hands", "move the {o} with both hands",
                       "carry the {o} over with two hands", "use both hands to carry the {o}"),
    "bimanual_place": ("put the {o} down somewhere else with both hands",
                       "place the {o} elsewhere using both hands",
                       "pick up the {o} with both hands and set it down",
                       "use both hands to move the {o} and put it down"),
    "handover": ("pass the {o} from your right hand to your left",
                 "hand the {o} to the left hand", "pass the {o} to your left hand",
                 "transfer the {o} from the right hand to the left hand",
                 "move the {o} from the right hand into the left hand",
                 "switch the {o} to your left hand"),
}
# How a one-hand phrasing names the hand: "{p}" is the phrasing, "{h}" 'left' or 'right'.
HAND_PHRASES: tuple[str, ...] = ("{p} with the {h} hand", "{p} with your {h} hand",
                                 "{p} using the {h} hand", "use your {h} hand to {p}")


def is_container(category: str, name: str = "") -> bool:
    """True when "pour" is a natural verb for this object."""
    return category.lower() in CONTAINERS or name.lower() in CONTAINERS


def make_prompt(intent: str, object_name: str, rng: np.random.Generator,
                category: str = "", hand: str = "right", mention_hand: bool = False) -> str:
    """One prompt for ``intent`` (one of :data:`ALL_INTENTS`) and ``object_name``.

    "pour" becomes a "tilt" phrasing unless the object is a container (see :func:`is_container`).
    ``hand`` ('right' | 'left', one-hand intents only): a left-hand prompt names the hand, and
    so does a right-hand one with ``mention_hand``; that draws a second number from ``rng``
    (the right-hand default draws one, as before). The result always contains ``object_name``
    verbatim.
    """
    if intent not in ALL_INTENTS:
        raise ValueError(f"unknown intent {intent!r}; expected one of {ALL_INTENTS}")
    if hand not in ("right", "left"):
        raise ValueError(f"unknown hand {hand!r}; expected 'right' or 'left'")
    key = intent
    if intent == "pour" and not is_container(category or object_name, object_name):
        key = "tilt"
    options = TEMPLATES[key]
    text = options[int(rng.integers(len(options)))].format(o=object_name)
    if intent in INTENTS and (hand == "left" or mention_hand):
        text = HAND_PHRASES[int(rng.integers(len(HAND_PHRASES)))].format(p=text, h=hand)
    return text


def sample_intent(rng: np.random.Generator, weights: dict[str, float] | None = None) -> str:
    """Draw an intent (uniform over :data:`INTENTS` unless ``weights`` are given)."""
    w = np.array([(weights or {}).get(i, 1.0) for i in INTENTS], dtype=np.float64)
    return INTENTS[int(rng.choice(len(INTENTS), p=w / w.sum()))]
