"""Run the evaluator on motion: embeddings of sequences, and the text-motion report.

    ev = Evaluator.load("synthetic")                     # or a checkpoint path
    rep = evaluate_text_motion(ev, read_motions(["samples/"]),
                               reference=read_motions(["data/store"], split="test"))
    print(format_text_motion(rep))

Sources (:func:`read_motions`): motion files / folders of them (searched recursively), or a
store folder (its ``split``). Each motion becomes a :class:`MotionItem` (features, prompt,
label, prompt group) without keeping its mesh, so thousands fit in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import torch

from hoflow.errors import InputError
from hoflow.evaluator.checkpoint import EvaluatorCheckpoint
from hoflow.evaluator.features import motion_features, pad_features
from hoflow.evaluator.labels import hand_set, sequence_intent
from hoflow.evaluator import metrics as M

__all__ = ["MotionItem", "Evaluator", "read_motions", "is_store", "evaluate_text_motion",
           "format_text_motion", "R_PRECISION_REPEATS"]

R_PRECISION_REPEATS = 10   # shuffles averaged (seeds fixed): steadier numbers for small N


@dataclass
class MotionItem:
    """One motion as the evaluator sees it."""

    features: np.ndarray     # (T', D) float32 (:func:`motion_features`)
    text: str                # the prompt
    intent: str | None       # label (:mod:`hoflow.evaluator.labels`), None if unknown
    group: str               # prompt group for MultiModality: "<object name> | <text>"
    hands: str               # 'right' | 'left' | 'both'
    source: str              # file path, or "STORE:split[i]"


def is_store(path: str | Path) -> bool:
    """True for a folder holding ``store.json`` (a hoflow data store)."""
    return (Path(path) / "store.json").is_file()


def read_motions(paths: Iterable[str | Path], split: str = "test", frame_step: int = 2,
                 progress: bool = False, desc: str = "features") -> list[MotionItem]:
    """Motion items of motion files / folders, or of ``split`` of store folders."""
    from tqdm.auto import tqdm

    paths = [str(p) for p in paths]
    todo: list = []
    files = [p for p in paths if not is_store(p)]
    if files:
        from hoflow.metrics.evaluate import find_motion_files
        todo += [(str(f), None) for f in find_motion_files(files)]
    for p in paths:
        if is_store(p):
            from hoflow.data.store import Store
            sp = Store(p).split(split)
            todo += [(p, (sp, i)) for i in range(len(sp))]
    out = []
    for src, where in tqdm(todo, desc=desc, unit="seq", disable=not progress):
        if where is None:
            from hoflow.data.sequence import Sequence
            seq, name = Sequence.load(src), src
        else:
            seq, name = where[0].sequence(where[1]), f"{src}:{split}[{where[1]}]"
        out.append(MotionItem(motion_features(seq, frame_step), seq.text, sequence_intent(seq),
                              f"{seq.object.name} | {seq.text}", hand_set(seq), name))
    if not out:
        raise InputError(" ".join(paths), None, "at least one motion (files, or a store split "
                         f"{split!r} with sequences)", got="none")
    return out


class Evaluator:
    """A loaded evaluator: ``embed(items) -> (motion (N,E), text (N,E), predicted intents)``."""

    def __init__(self, ckpt: EvaluatorCheckpoint, device: str = "cpu"):
        self.ckpt, self.device = ckpt, torch.device(device)
        self.model = ckpt.build(self.device)

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu") -> "Evaluator":
        """From a checkpoint path or a bundled name ('synthetic' | 'bundled')."""
        return cls(EvaluatorCheckpoint.from_file(path), device)

    @property
    def frame_step(self) -> int:
        """The frame step its features use."""
        return self.ckpt.config.frame_step

    @torch.no_grad()
    def embed_motion(self, feats: list[np.ndarray], batch: int = 128
                     ) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, E) unit motion embeddings and (N, K) action logits (None without a head)."""
        embs, logits = [], []
        for s in range(0, len(feats), batch):
            x, n = pad_features(feats[s:s + batch])
            e = self.model.encode_motion(torch.as_tensor(x, device=self.device),
                                         torch.as_tensor(n, device=self.device))
            embs.append(e.cpu().numpy())
            if self.model.action is not None:
                logits.append(self.model.classify(e).cpu().numpy())
        return np.concatenate(embs), (np.concatenate(logits) if logits else None)

    @torch.no_grad()
    def embed_text(self, texts: list[str]) -> np.ndarray:
        """(N, E) unit text embeddings of prompts (frozen encoder + projection)."""
        from hoflow.models.flow.conditioning import get_text_encoder

        uniq = sorted(set(texts))
        e = get_text_encoder(self.ckpt.config.text_encoder).encode(uniq).to(self.device)
        t = self.model.encode_text(e).cpu().numpy()
        at = {u: k for k, u in enumerate(uniq)}
        return t[[at[x] for x in texts]]

    def embed(self, items: list[MotionItem]) -> tuple[np.ndarray, np.ndarray, list]:
        """Motion and text embeddings and the predicted intent of each item."""
        m, logits = self.embed_motion([it.features for it in items])
        t = self.embed_text([it.text for it in items])
        pred = ([self.ckpt.intents[int(k)] for k in logits.argmax(1)] if logits is not None
                else [None] * len(items))
        return m, t, pred


def _num(x) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def evaluate_text_motion(ev: Evaluator, items: list[MotionItem],
                         reference: list[MotionItem] | None = None,
                         reference_info: dict | None = None, seed: int = 0) -> dict:
    """The text-motion report of ``items`` (definitions: :mod:`hoflow.evaluator.metrics`):
    R-precision top-1/2/3, FID against ``reference`` (None without), MM-Dist, Diversity,
    MultiModality, action accuracy (overall, per intent), units, and one row per item."""
    m, t, pred = ev.embed(items)
    texts = [it.text for it in items]
    rep: dict = {"num_sequences": len(items)}
    if len(items) >= 2:
        rp = M.r_precision(m, t, texts, repeats=R_PRECISION_REPEATS, seed=seed)
        rep.update({f"R_precision_top{k}": rp[f"top{k}"] for k in (1, 2, 3)},
                   R_precision_batch=rp["batch"], R_precision_repeats=R_PRECISION_REPEATS)
    else:
        rep.update(R_precision_top1=None, R_precision_top2=None, R_precision_top3=None)
    rep["FID"] = None
    if reference is not None:
        ref_m, _ = ev.embed_motion([it.features for it in reference])
        rep["FID"] = M.fid(m, ref_m) if len(m) >= 2 and len(ref_m) >= 2 else None
        rep["reference"] = {**(reference_info or {}), "num_sequences": len(reference)}
    rep["MM_Dist"] = M.mm_dist(m, t)
    rep["Diversity"], rep["Diversity_pairs"] = M.diversity(m, seed=seed)
    rep["MultiModality"], rep["MultiModality_prompts"] = M.multimodality(
        m, [it.group for it in items], seed=seed)
    acc = M.action_accuracy(pred, [it.intent for it in items])
    rep["action_accuracy"] = acc["accuracy"]
    rep["action_accuracy_per_intent"] = acc["per_intent"]
    rep["num_labelled"] = acc["num_labelled"]
    rep["confusion"] = _confusion(pred, [it.intent for it in items])
    rep = {k: (_num(v) if isinstance(v, float) else v) for k, v in rep.items()}
    rep["units"] = dict(M.UNITS)
    rep["evaluator"] = {"checkpoint": str(ev.ckpt.path) if ev.ckpt.path else None,
                        "text_encoder": ev.ckpt.config.text_encoder, "step": ev.ckpt.step,
                        "intents": list(ev.ckpt.intents), "trained_on": ev.ckpt.data}
    d = np.linalg.norm(m - t, axis=1)
    rep["rows"] = [{"source": it.source, "text": it.text, "intent": it.intent,
                    "predicted_intent": p, "hands": it.hands,
                    "motion_text_distance": float(x)} for it, p, x in zip(items, pred, d)]
    return rep


def _confusion(pred: list, labels: list) -> dict:
    """{true intent: {predicted: count}} over labelled motions."""
    out: dict = {}
    for p, t in zip(pred, labels):
        if t is not None:
            out.setdefault(t, {}).setdefault(str(p), 0)
            out[t][str(p)] += 1
    return {k: dict(sorted(v.items())) for k, v in sorted(out.items())}


def _fmt(v, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.4g}"


def format_text_motion(rep: dict) -> str:
    """A markdown table of the headline text-motion metrics (R-precision and accuracy in %)."""
    head = ["n", "R@1 (%)", "R@2 (%)", "R@3 (%)", "FID", "MM-Dist", "Diversity",
            "MModality", "Acc (%)"]
    cells = [str(rep["num_sequences"]), _fmt(rep.get("R_precision_top1"), True),
             _fmt(rep.get("R_precision_top2"), True), _fmt(rep.get("R_precision_top3"), True),
             _fmt(rep.get("FID")), _fmt(rep.get("MM_Dist")), _fmt(rep.get("Diversity")),
             _fmt(rep.get("MultiModality")), _fmt(rep.get("action_accuracy"), True)]
    lines = ["text-motion (evaluator " + str(rep["evaluator"].get("checkpoint")) + ")",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head),
             "| " + " | ".join(cells) + " |"]
    per = rep.get("action_accuracy_per_intent") or {}
    if per:
        lines.append("accuracy per intent: " + ", ".join(
            f"{k} {100 * v['accuracy']:.0f}% (n={v['n']})" for k, v in per.items()))
    notes = []
    if rep.get("R_precision_batch") and rep["R_precision_batch"] < M.R_PRECISION_BATCH:
        notes.append(f"R-precision over {rep['R_precision_batch']} texts (fewer than 32 motions)")
    if rep.get("FID") is None:
        notes.append("FID needs --reference")
    if rep.get("Diversity_pairs") and rep["Diversity_pairs"] != M.DIVERSITY_TIMES:
        notes.append(f"Diversity over all {rep['Diversity_pairs']} pairs (n < 300)")
    if rep.get("num_labelled", 0) < rep["num_sequences"]:
        notes.append(f"{rep['num_sequences'] - rep.get('num_labelled', 0)} motions without an "
                     "intent label")
    return "\n".join(lines + ([f"({'; '.join(notes)})"] if notes else []))

