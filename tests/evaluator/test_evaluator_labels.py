"""Intent labels (hoflow.evaluator.labels): metadata first, else the inverted prompt."""

import numpy as np

from hoflow.evaluator.labels import invert_prompt, pair_intents, sequence_intent
from hoflow.synth.prompts import ALL_INTENTS, INTENTS, make_prompt

from _tiny_store import tiny_sequence, write_tiny_store


def test_every_generated_prompt_inverts_to_its_intent():
    rng = np.random.default_rng(0)
    for obj, cat in (("mug", "mug"), ("carton", "box"), ("salad bowl", "large_bowl")):
        for intent in ALL_INTENTS:
            for _ in range(12):
                hand = "left" if intent in INTENTS and rng.random() < 0.5 else "right"
                p = make_prompt(intent, obj, rng, category=cat, hand=hand,
                                mention_hand=bool(rng.random() < 0.3))
                assert invert_prompt(p, obj) == intent, p
                assert invert_prompt(p.upper() + "  ", obj) == intent
    assert invert_prompt("lift the mug", "bottle") is None      # another object's prompt
    assert invert_prompt("lift the mug", "mug#3") == "lift"     # a store's renamed duplicate
    assert invert_prompt("juggle the mug", "mug") is None


def test_metadata_wins_and_pair_order(tmp_path):
    from hoflow.data.pairs import split_pairs

    seq = tiny_sequence(1, _obj())          # "lift the box"
    assert sequence_intent(seq) == "lift"
    seq.metadata["intent"] = "shake"
    assert sequence_intent(seq) == "shake"
    store = write_tiny_store(tmp_path / "store")
    pairs = split_pairs(store, "train")     # "pass the box", "lift the ball"
    assert [t for t, _ in pairs] == ["pass the box", "lift the ball"]
    assert pair_intents(store, "train") == ["pass", "lift"]


def _obj():
    import trimesh
    from hoflow.data.sequence import ObjectInfo
    b = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    return ObjectInfo.from_mesh("box", b.vertices, b.faces)


def test_sample_records_the_source_intent(tmp_path):
    # hoflow sample: each pair's samples get its source sequence's intent
    from hoflow.commands.sample import _record_intents
    from hoflow.data.sequence import Sequence

    store = write_tiny_store(tmp_path / "store")
    files = []
    for k in range(4):                   # 2 pairs x 2 samples; stored prompts say nothing
        s = tiny_sequence(k, _obj())
        s.text = "do something"
        files.append(s.save(tmp_path / f"s{k}.npz"))
    _record_intents(files, str(store), "train", 2, 2)
    assert [Sequence.load(f).metadata.get("intent") for f in files] == ["pass", "pass",
                                                                         "lift", "lift"]
