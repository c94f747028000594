"""Action labels (intents) of sequences, for the evaluator's action head and its accuracy.

Where a label comes from, in this order:

1. ``metadata["intent"]``: synthetic motion files (:mod:`hoflow.synth`), GRAB (its file
   name, :mod:`hoflow.data.grab`) and samples of ``hoflow sample`` (the intent of the store
   sequence whose prompt they were generated for);
2. otherwise the prompt itself, inverted through the synthetic prompt templates
   (:mod:`hoflow.synth.prompts`, with the object's name; exact match after lower-casing;
   a text that two intents could have produced, or none, has no label).

The hand set of a sequence (``hand_set``: 'right', 'left' or 'both') is read from its motion.
"""

from __future__ import annotations

import functools
import re

import numpy as np

__all__ = ["sequence_intent", "invert_prompt", "hand_set", "pair_intents", "prompt_table"]


@functools.lru_cache(maxsize=256)
def prompt_table(object_name: str) -> dict[str, str | None]:
    """Every prompt the synthetic generator can write for ``object_name`` (lower-cased) ->
    its intent (None where two intents share a text)."""
    from hoflow.synth.prompts import ALL_INTENTS, HAND_PHRASES, INTENTS, TEMPLATES

    table: dict[str, str | None] = {}

    def add(text: str, intent: str) -> None:
        t = text.lower()
        table[t] = intent if table.get(t, intent) == intent else None

    for intent in ALL_INTENTS:
        keys = ("pour", "tilt") if intent == "pour" else (intent,)
        for key in keys:
            for tpl in TEMPLATES[key]:
                p = tpl.format(o=object_name)
                add(p, intent)
                if intent in INTENTS:
                    for h in ("left", "right"):
                        for hp in HAND_PHRASES:
                            add(hp.format(p=p, h=h), intent)
    return table


def invert_prompt(text: str, object_name: str) -> str | None:
    """The synthetic intent whose templates produce ``text`` for ``object_name``, or None.
    A store's ``#k`` suffix (a second object of the same name, :mod:`hoflow.data.store.writer`)
    is not part of the prompt: 'mug#2' is tried as 'mug' too."""
    t = str(text).strip().lower()
    names = [str(object_name)]
    base = re.sub(r"#\d+$", "", names[0])
    if base != names[0]:
        names.append(base)
    for n in names:
        if t in prompt_table(n):
            return prompt_table(n)[t]
    return None


def sequence_intent(seq) -> str | None:
    """The label of a :class:`hoflow.data.Sequence` (see the module docstring) or None."""
    m = seq.metadata if isinstance(seq.metadata, dict) else {}
    intent = m.get("intent")
    if isinstance(intent, str) and intent:
        return intent
    return invert_prompt(seq.text, seq.object.name)


def hand_set(seq) -> str:
    """'right', 'left', 'both' (or 'none') from the hands a sequence has."""
    h = set(seq.hands)
    return "both" if len(h) == 2 else (next(iter(h)) if h else "none")


def pair_intents(store, split: str) -> list[str | None]:
    """The intent of each distinct (prompt, object) pair of ``split``, in the order of
    :func:`hoflow.data.pairs.split_pairs` (first appearance): the first such sequence's
    ``metadata["intent"]``, else the inverted prompt, else None. ``store``: a path or Store."""
    from hoflow.data.store import Store

    st = store if isinstance(store, Store) else Store(store)
    sp = st.split(split)
    ids = sp.batch(np.arange(len(sp)), ["prompt_id", "object_id"])
    seen, out = set(), []
    for i, (pid, oid) in enumerate(zip(ids["prompt_id"].tolist(), ids["object_id"].tolist())):
        if (pid, oid) in seen:
            continue
        seen.add((pid, oid))
        m = sp.metadata(i)
        intent = m.get("intent") if isinstance(m, dict) else None
        out.append(intent if isinstance(intent, str) and intent else
                   invert_prompt(st.prompts[pid], st.objects.names[oid]))
    return out
