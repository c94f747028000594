"""GRAB-style text prompts for synthetic sequences: "<intent> the <object>", with synonyms.

The intent vocabulary is the set of trajectory types in :mod:`hoflow.synth.trajectory`
(:data:`INTENTS`). Each intent has a few phrasings; "pour" is phrased as tilting for objects
that are not containers. Prompts are chosen with a numpy ``Generator`` (seeded, reproducible).

>>> make_prompt("lift", "mug", np.random.default_rng(0))
'pick up the mug'          # or another "lift" phrasing
"""

from __future__ import annotations

import numpy as np

INTENTS: tuple[str, ...] = ("lift", "pass", "move", "place", "inspect", "pour", "shake")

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
}


def is_container(category: str, name: str = "") -> bool:
    """True when "pour" is a natural verb for this object."""
    return category.lower() in CONTAINERS or name.lower() in CONTAINERS


def make_prompt(intent: str, object_name: str, rng: np.random.Generator,
                category: str = "") -> str:
    """One prompt for ``intent`` (one of :data:`INTENTS`) and ``object_name``.

    "pour" becomes a "tilt" phrasing unless the object is a container (see :func:`is_container`).
    The result always contains ``object_name`` verbatim.
    """
    if intent not in INTENTS:
        raise ValueError(f"unknown intent {intent!r}; expected one of {INTENTS}")
    key = intent
    if intent == "pour" and not is_container(category or object_name, object_name):
        key = "tilt"
    options = TEMPLATES[key]
    return options[int(rng.integers(len(options)))].format(o=object_name)


def sample_intent(rng: np.random.Generator, weights: dict[str, float] | None = None) -> str:
    """Draw an intent (uniform over :data:`INTENTS` unless ``weights`` are given)."""
    w = np.array([(weights or {}).get(i, 1.0) for i in INTENTS], dtype=np.float64)
    return INTENTS[int(rng.choice(len(INTENTS), p=w / w.sum()))]
