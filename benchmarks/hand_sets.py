"""Hand-set match: how often a generator picks the hands a prompt asks for (issue 15).

    python -m benchmarks.hand_sets --checkpoint CKPT --data STORE [--split test]
        [--max-pairs N] [--samples K] [--out benchmarks/results/hand_sets.md]

For every distinct (prompt, object) pair of the store split the truth is the hand set of its
sequences (the store's ``right_present`` / ``left_present`` flags; the most common set when a
pair has several), and the prediction is the set :meth:`hoflow.pipeline.Pipeline.predict_hands`
gives (the same decision ``generate_many`` decodes: for a model trained on mixed hand sets,
the sides whose presence head says sigmoid > 0.5; for a fixed-hands model, its hands).
Besides the store's prompts, a fixed list of free-text prompts (:data:`FREE_TEXT`, each with
its object family and the hand set it asks for) is scored the same way. ``--samples K`` also
generates K raw samples per pair (short clips, few unmasking steps) and checks the sides of
the generated sequences; by construction they equal the decision, so the default (0) skips it.

Prints a markdown table (overall, per intent from the sequences' metadata, per true hand set,
and one row per free-text prompt with its probabilities) and saves it to ``--out`` with the
machine line.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS_DIR, Table, command_line, machine_info, render_report, \
    save_report

# (prompt, object family, the hands it asks for). Families: hoflow.synth's procedural ones;
# "large_*" are the two-hand sizes (hoflow.synth.objects_large).
FREE_TEXT = [
    ("lift the box with both hands", "large_box", "both"),
    ("carry the bowl with both hands", "large_bowl", "both"),
    ("pick up the tray with two hands", "tray", "both"),
    ("pass the mug to your left hand", "mug", "both"),
    ("pass the mug from your right hand to your left", "mug", "both"),
    ("hand the bottle to the left hand", "bottle", "both"),
    ("pick up the mug with your left hand", "mug", "left"),
    ("lift the bottle with the left hand", "bottle", "left"),
    ("rotate the cylinder with your left hand", "cylinder", "left"),
    ("lift the mug", "mug", "right"),
    ("pour water from the bottle", "bottle", "right"),
    ("pick up the box", "box", "right"),
]
SETS = {("right",): "right", ("left",): "left", ("right", "left"): "both"}


def hand_set_name(sides) -> str:
    """('right',) -> 'right', ('left',) -> 'left', ('right', 'left') -> 'both'."""
    return SETS.get(tuple(s for s in ("right", "left") if s in sides), "none")


def free_text_object(family: str, seed: int = 0):
    """A procedural object of ``family`` (one-hand or large two-hand) as an ObjectInfo."""
    from hoflow.data.sequence import ObjectInfo
    from hoflow.synth.objects import make_object
    from hoflow.synth.objects_large import LARGE_FAMILIES, make_large_object

    rng = np.random.default_rng([seed, 7])
    o = make_large_object(family, rng) if family in LARGE_FAMILIES else make_object(family, rng)
    return ObjectInfo.from_mesh(o.name, o.vertices.astype(np.float32), o.faces, seed=seed)


def store_truth(data: str, split: str) -> list[dict]:
    """One row per distinct (prompt, object) pair of ``split``: text, ObjectInfo, the true hand
    set name (the most common among its sequences) and the intent (metadata, or '-')."""
    from hoflow.data.pairs import split_pairs
    from hoflow.data.store import Store
    from hoflow.training.flow import store_presence

    store = Store(data)
    sp = store.split(split)
    pres = store_presence(store, split)
    ids = sp.batch(np.arange(len(sp)), ["prompt_id", "object_id"])
    sets, intents = defaultdict(Counter), defaultdict(Counter)
    for i, (pid, oid) in enumerate(zip(ids["prompt_id"].tolist(), ids["object_id"].tolist())):
        key = (store.prompts[pid], store.objects.names[oid])
        sets[key][hand_set_name([s for s, p in zip(("right", "left"), pres[i]) if p])] += 1
        intents[key][str(sp.metadata(i).get("intent", "-"))] += 1
    return [{"text": t, "object": o, "truth": sets[(t, o.name)].most_common(1)[0][0],
             "intent": intents[(t, o.name)].most_common(1)[0][0]}
            for t, o in split_pairs(data, split)]


def score(pipe, rows: list[dict], samples: int, seed: int = 0) -> None:
    """Fill each row's ``pred`` (hand-set name), ``p_right`` / ``p_left`` and, with
    ``samples``, ``generated`` (how many of its generated samples had the predicted set)."""
    reqs = [(r["text"], r["object"]) for r in rows]
    for r, d in zip(rows, pipe.predict_hands(reqs)):
        r.update(pred=hand_set_name(d["hands"]), p_right=d["right"], p_left=d["left"],
                 source=d["source"])
    if samples:
        frames = min(32, 4 * pipe.cfg.num_tokens)
        out = pipe.generate_many(reqs, num_samples=samples, seed=seed, iterations=2,
                                 frames=frames, refine=False)
        for r, seqs in zip(rows, out):
            r["generated"] = sum(hand_set_name(s.hands) == r["pred"] for s in seqs)


def _share(rows) -> str:
    ok = sum(r["pred"] == r["truth"] for r in rows)
    return f"{ok}/{len(rows)} ({100.0 * ok / max(1, len(rows)):.1f} %)"


def _group_table(rows: list[dict], key: str) -> Table:
    t = Table([key, "pairs", "match", "predicted right / left / both"])
    groups = defaultdict(list)
    for r in rows:
        groups[r[key]].append(r)
    for k in sorted(groups):
        c = Counter(r["pred"] for r in groups[k])
        t.add([k, len(groups[k]), _share(groups[k]),
               f"{c['right']} / {c['left']} / {c['both']}"])
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example: python -m benchmarks.hand_sets --checkpoint "
                                        "small --data data/store --split test")
    ap.add_argument("--checkpoint", default="small", help="'small' or a flow checkpoint")
    ap.add_argument("--data", required=True, help="a store with the split's presence flags")
    ap.add_argument("--split", default="test")
    ap.add_argument("--max-pairs", type=int, default=None, help="only the first N pairs")
    ap.add_argument("--samples", type=int, default=0,
                    help="also generate K raw samples per pair and check their hands")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=str(RESULTS_DIR / "hand_sets.md"))
    args = ap.parse_args(argv)

    from hoflow.pipeline import Pipeline

    t0 = time.perf_counter()
    pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device)
    rows = store_truth(args.data, args.split)[: args.max_pairs]
    free = [{"text": t, "object": free_text_object(f), "truth": want, "intent": "free text",
             "family": f} for t, f, want in FREE_TEXT]
    score(pipe, rows, args.samples)
    score(pipe, free, args.samples)
    seconds = time.perf_counter() - t0

    overall = Table(["prompts", "pairs", "hand set matches"])
    overall.add([f"store {args.split}", len(rows), _share(rows)])
    overall.add(["free text", len(free), _share(free)])
    overall.add(["all", len(rows) + len(free), _share(rows + free)])
    ft = Table(["prompt", "object", "asks for", "predicted", "p(right)", "p(left)"])
    for r in free:
        ft.add([r["text"], r["family"], r["truth"], r["pred"], f"{r['p_right']:.3f}",
                f"{r['p_left']:.3f}"])
    sections = [("Overall", overall), (f"Store {args.split} split, per intent",
                                       _group_table(rows, "intent")),
                (f"Store {args.split} split, per true hand set", _group_table(rows, "truth")),
                ("Free-text prompts", ft)]
    notes = [f"checkpoint: {args.checkpoint} (hand rule: {pipe.hand_presence}; sides "
             f"{', '.join(pipe.hands)}); store: {args.data}",
             "prediction = Pipeline.predict_hands, the set generate_many decodes (sigmoid > 0.5 "
             "per side on the real text, at least one side; fixed-hands models: their hands)",
             f"wall time {seconds:.1f} s (model load, prompt encoding, presence head"
             + (f", {args.samples} raw samples per pair" if args.samples else "") + ")"]
    if args.samples:
        gen = sum(r["generated"] for r in rows + free)
        notes.append(f"generated samples with the predicted hand set: {gen} / "
                     f"{args.samples * (len(rows) + len(free))}")
    text = render_report("Hand-set match", sections, command=command_line(
        [sys.argv[0]] + (argv if argv is not None else sys.argv[1:])),
        machine=machine_info(args.device), notes=notes)
    print(text)
    out = Path(args.out)
    save_report(out.stem, text, out.parent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
