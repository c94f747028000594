"""Tables and notes of :mod:`benchmarks.quality`, built from the JSON reports its steps write.

    paper_table({"R4 (full model)": {"exact": Path("eval_r4_exact.json"), ...}, ...})
    text_table({"R4 (full model)": Path("eval_r4_text.json"), ...},
               hands={"R4 (full model)": (62, 64)})
    intent_table({...same text JSONs...})
    hand_match(store, samples_folder)                   # -> (matched, total)

Inputs: ``hoflow evaluate`` reports (``datasets`` -> the interaction metrics; ``text_motion`` ->
the text-motion evaluator's metrics, :mod:`hoflow.evaluator.evaluate`) and ``hoflow
evaluate-vae`` reports. A method whose report is missing gets a string instead of a path: the
reason, shown in the row. The hand-set match reads motion files and a store's presence flags.
No training or model here: the builders are tested on hand-written JSON and a tiny store.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from benchmarks.common import Table, fmt

PROTOCOLS = ("exact", "latenthoi")


def _dataset_metrics(path: Path) -> dict:
    rep = json.loads(path.read_text())
    ds = rep["datasets"]
    return next(iter(ds.values())) if ds else {}


def _side_pair(d: dict, key: str, scale: float = 1.0) -> str:
    r, l = d.get(f"{key}_r"), d.get(f"{key}_l")
    rs = fmt(None if r is None else r * scale)
    return rs if l is None else f"{rs} / {fmt(l * scale)}"


def _pct(v) -> str:
    return "-" if v is None else f"{100.0 * float(v):.1f}"


def paper_table(evals: dict[str, dict[str, Path | str]]) -> Table:
    """evals[method][protocol] = evaluation JSON path, or a reason string (not available).
    Units: IV cm³ (right / left), ID cm, CR %, IVU cm, Phy %, SD_rms m, SD_squared m²."""
    t = Table(["method", "protocol", "n", "IV r/l (cm³)", "ID r/l (cm)", "CR r/l (%)",
               "IVU (cm)", "Phy (%)", "SD_rms (m)", "SD_squared (m²)"])
    for method, per in evals.items():
        for prot in PROTOCOLS:
            v = per.get(prot)
            if not isinstance(v, Path):
                t.add([method, prot] + ["-"] * 7 + [str(v or "not available")])
                continue
            d = _dataset_metrics(v)
            phy = d.get("Phy")
            t.add([method, prot, str(d.get("num_sequences", "-")), _side_pair(d, "IV"),
                   _side_pair(d, "ID"), _side_pair(d, "CR", 100.0), fmt(d.get("IVU")),
                   fmt(None if phy is None else 100 * phy), fmt(d.get("SD_rms")),
                   fmt(d.get("SD_squared"))])
    return t


def vae_table(path: Path | None) -> Table:
    """The Inter-VAE's reconstruction errors (``hoflow evaluate-vae`` JSON): E_j / E_v / E_o in
    mm, CD_o in cm²."""
    t = Table(["E_j (mm)", "E_v (mm)", "E_o (mm)", "CD_o (cm²)", "test items"])
    if path is None or not path.exists():
        t.add(["-"] * 5)
        return t
    d = json.loads(path.read_text())
    t.add([fmt(d.get("E_j_mm")), fmt(d.get("E_v_mm")), fmt(d.get("E_o_mm")),
           fmt(d.get("CD_o_cm2")), str(d.get("items", "-"))])
    return t


def text_motion(path: Path) -> dict:
    """The ``text_motion`` section of a ``hoflow evaluate --evaluator`` JSON."""
    return json.loads(Path(path).read_text())["text_motion"]


def _reference_name(rep: dict) -> str:
    """What FID was measured against: 'GT test', 'GT train (floor)', a folder, or '-'."""
    ref = rep.get("reference")
    if not ref or rep.get("FID") is None:
        return "-"
    split = ref.get("split")
    if split is None:
        return Path(str(ref.get("source", "?"))).name
    return f"GT {split}" + (" (floor)" if split == "train" else "")


def hand_cell(v) -> str:
    """(matched, total) -> '96.9 (62/64)'; a string (why not measured) as it is; None -> '-'."""
    if v is None or isinstance(v, str):
        return v or "-"
    ok, n = v
    return f"{100.0 * ok / max(1, n):.1f} ({ok}/{n})"


def text_table(texts: dict[str, Path | str], hands: dict[str, object] | None = None) -> Table:
    """Text faithfulness: texts[method] = a ``hoflow evaluate --evaluator`` JSON (or a reason
    string); hands[method] = (matched, total) samples with the pair's hand set, or a string.

    R-precision top-1/2/3 and action accuracy in %, FID / MM-Dist / Diversity / MultiModality
    in the evaluator's embedding units (unit vectors: distances 0..2, FID in squared units);
    "FID vs" names the reference motion (generated rows: the test ground truth; the
    ground-truth row: the train split, the floor)."""
    hands = hands or {}
    t = Table(["method", "n", "R@1 (%)", "R@2 (%)", "R@3 (%)", "FID", "FID vs", "MM-Dist",
               "Diversity", "MModality", "Acc (%)", "hand set match (%)"])
    for method, v in texts.items():
        hc = hand_cell(hands.get(method))
        if not isinstance(v, Path):
            t.add([method] + ["-"] * 10 + [str(v or "not available") if hc == "-" else hc])
            continue
        r = text_motion(v)
        t.add([method, str(r.get("num_sequences", "-")), _pct(r.get("R_precision_top1")),
               _pct(r.get("R_precision_top2")), _pct(r.get("R_precision_top3")),
               fmt(r.get("FID")), _reference_name(r), fmt(r.get("MM_Dist")),
               fmt(r.get("Diversity")), fmt(r.get("MultiModality")),
               _pct(r.get("action_accuracy")), hc])
    return t


def intent_table(texts: dict[str, Path | str]) -> Table:
    """Action accuracy per intent, '% (n)', one row per method with a text-motion report (the
    columns: every intent any of them has)."""
    per = {m: text_motion(v).get("action_accuracy_per_intent") or {}
           for m, v in texts.items() if isinstance(v, Path)}
    intents = sorted({k for d in per.values() for k in d})
    t = Table(["method"] + (intents or ["(no labelled motion)"]))
    for m, d in per.items():
        t.add([m] + ([f"{_pct(d[k]['accuracy'])} ({d[k]['n']})" if k in d else "-"
                      for k in intents] or ["-"]))
    return t


def refinement_note(evals: dict[str, dict[str, Path | str]]) -> str:
    """Which motion each row measures, as ``hoflow evaluate`` read it from the files'
    metadata (its report's ``refinement``: refined / raw / not recorded / mixed)."""
    parts = []
    for method, per in evals.items():
        v = per.get("exact")
        label = (json.loads(v.read_text()).get("refinement", "not recorded")
                 if isinstance(v, Path) else "-")
        parts.append(f"{method}: {label}")
    return ("motion measured per row (hoflow evaluate's 'refinement', from each file's "
            "metadata): " + "; ".join(parts))


def data_hands_note(manifest: Path, store_sets: dict[str, Counter] | None = None) -> str:
    """The synthetic data's hand setting (``hoflow data synth --hands``, from its
    manifest) and the hand sets per split (``store_sets[split]``: Counter of set names)."""
    hands, sets = "unknown (no manifest)", {}
    if manifest.exists():
        rep = json.loads(manifest.read_text())
        hands = rep.get("config", {}).get("hands", "right (written before --hands existed)")
        sets = rep.get("hand_sets", {})
    text = f"synthetic data: hoflow data synth --hands {hands}"
    if sets:
        text += " (sequences: " + ", ".join(f"{k} {v}" for k, v in sorted(sets.items())) + ")"
    for split, c in (store_sets or {}).items():
        text += f"; store {split}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
    return text


def store_hand_sets(store: Path) -> dict[str, Counter]:
    """{split: Counter of hand-set names ('right' | 'left' | 'both')} of the store's
    sequences, from its presence flags."""
    from benchmarks.hand_sets import hand_set_name
    from hoflow.data.store import Store
    from hoflow.training.flow import store_presence

    st = Store(store)
    out = {}
    for split in ("train", "test"):
        pres = store_presence(st, split)
        out[split] = Counter(hand_set_name([s for s, p in zip(("right", "left"), row) if p])
                             for row in pres)
    return out


def hand_match(store: Path, folder: Path, split: str = "test") -> tuple[int, int]:
    """(matched, total): motion files in ``folder`` whose hand set equals their (prompt,
    object) pair's in ``split`` (:func:`benchmarks.hand_sets.store_truth`: the most common set
    among the pair's sequences). Files of no pair of the split are not counted."""
    from benchmarks.hand_sets import hand_set_name, store_truth
    from hoflow.data.sequence import Sequence
    from hoflow.metrics.evaluate import find_motion_files

    truth = {(r["text"], r["object"].name): r["truth"] for r in store_truth(str(store), split)}
    ok = n = 0
    for f in find_motion_files([str(folder)]):
        s = Sequence.load(f)
        want = truth.get((s.text, s.object.name))
        if want is not None:
            n += 1
            ok += hand_set_name(s.hands) == want
    return ok, n
