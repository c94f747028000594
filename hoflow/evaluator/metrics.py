"""Text-motion metrics on evaluator embeddings (T2M's definitions, Guo et al. 2022; Text2HOI's
action accuracy). Inputs are (N, E) float arrays of motion / text embeddings (the evaluator's
unit vectors; distances are Euclidean, so in [0, 2], "embedding units").

=================  ====================================================================  =========
metric             definition                                                            unit
=================  ====================================================================  =========
R_precision_top_k  motions shuffled (fixed seed) into batches of 32 (the last incomplete  fraction
(k = 1, 2, 3)      batch dropped; all N in one batch when N < 32); each motion's own text
                   ranked among the batch's 32 texts by Euclidean distance; hit if its rank
                   <= k; mean over motions and over ``repeats`` shuffles. Texts of the batch
                   that are the same string as the motion's own count as the own text (T2M
                   data has few duplicate prompts, ours many): rank = 1 + #texts with a
                   different string strictly closer
FID                Fréchet distance of Gaussians fitted to the motion embeddings and the  emb. u.^2
                   reference (ground-truth) motion embeddings:
                   |mu_1 - mu_2|^2 + Tr(S_1 + S_2 - 2 (S_1 S_2)^(1/2)) (sample covariances;
                   biased upward for small N, compare at equal N)
MM_Dist            mean Euclidean distance between each motion and its own text           emb. u.
Diversity          mean distance of 300 random pairs (two draws of 300 distinct indices,  emb. u.
                   paired in order, as T2M); with N < 300 the mean over all N(N-1)/2
                   distinct pairs (exact expectation), ``Diversity_pairs`` says how many
MultiModality      per prompt with >= 2 samples: mean distance of up to 10 pairs of its   emb. u.
                   samples (10 random distinct pairs, or all when fewer), mean over
                   prompts (T2M: 10 pairs of 30 samples per text)
action_accuracy    share of labelled motions whose action-head argmax is their intent;    fraction
                   also per intent
=================  ====================================================================  =========
"""

from __future__ import annotations

import numpy as np

from hoflow.errors import InputError

__all__ = ["UNITS", "R_PRECISION_BATCH", "DIVERSITY_TIMES", "MULTIMODALITY_TIMES",
           "euclidean", "r_precision", "frechet_distance", "fid", "mm_dist", "diversity",
           "multimodality", "action_accuracy"]

R_PRECISION_BATCH = 32
DIVERSITY_TIMES = 300
MULTIMODALITY_TIMES = 10
UNITS = {"R_precision_top1": "fraction (0-1)", "R_precision_top2": "fraction (0-1)",
         "R_precision_top3": "fraction (0-1)", "FID": "embedding units^2",
         "MM_Dist": "embedding units (unit-norm embeddings: 0-2)",
         "Diversity": "embedding units (0-2)", "MultiModality": "embedding units (0-2)",
         "action_accuracy": "fraction (0-1)"}


def _emb(x, name: str) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.ndim != 2 or not np.isfinite(a).all():
        raise InputError("text-motion metrics", name, "a finite (N, E) array", got=a.shape)
    return a


def euclidean(a, b) -> np.ndarray:
    """(N, E), (M, E) -> (N, M) Euclidean distances."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    return np.sqrt(np.maximum(d2, 0.0))


def r_precision(motion, text, texts: list[str] | None = None, top_k: int = 3,
                batch: int = R_PRECISION_BATCH, repeats: int = 1, seed: int = 0
                ) -> dict:
    """R-precision top-1..top_k (see the table). ``texts``: the prompt strings (duplicates
    count as the own text; None: every text distinct). Returns {'top1'.., 'batch': size used,
    'batches': per repeat}."""
    m, t = _emb(motion, "motion"), _emb(text, "text")
    n = len(m)
    if len(t) != n or n < 2:
        raise InputError("R-precision", "embeddings", "as many texts as motions, >= 2",
                         got=(n, len(t)))
    labels = np.asarray(texts if texts is not None else np.arange(n), dtype=object)
    size = min(batch, n)
    hits = np.zeros(top_k)
    count = 0
    rng = np.random.default_rng(seed)
    for _ in range(repeats):
        order = rng.permutation(n)
        for s in range(0, n - size + 1, size):
            idx = order[s:s + size]
            d = euclidean(m[idx], t[idx])
            own = np.diag(d)
            other = labels[idx][None, :] != labels[idx][:, None]
            rank = 1 + ((d < own[:, None]) & other).sum(1)
            hits += [(rank <= k).sum() for k in range(1, top_k + 1)]
            count += len(idx)
    out = {f"top{k}": float(hits[k - 1] / count) for k in range(1, top_k + 1)}
    out.update(batch=size, batches=n // size)
    return out


def frechet_distance(mu1, s1, mu2, s2) -> float:
    """|mu1 - mu2|^2 + Tr(S1 + S2 - 2 sqrt(S1 S2)) of two Gaussians (means (E,), covariances
    (E, E)). The matrix square root is taken through the symmetric form
    sqrt(S1) S2 sqrt(S1) (same trace, real for PSD inputs)."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    s1, s2 = np.asarray(s1, np.float64), np.asarray(s2, np.float64)
    w, v = np.linalg.eigh((s1 + s1.T) / 2)
    r1 = (v * np.sqrt(np.maximum(w, 0))) @ v.T
    mid = r1 @ s2 @ r1
    ev = np.linalg.eigvalsh((mid + mid.T) / 2)
    tr_sqrt = np.sqrt(np.maximum(ev, 0)).sum()
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * tr_sqrt)


def fid(motion, reference) -> float:
    """FID between motion embeddings (N, E) and reference embeddings (M, E), N, M >= 2."""
    a, b = _emb(motion, "motion"), _emb(reference, "reference")
    if len(a) < 2 or len(b) < 2:
        raise InputError("FID", "embeddings", "at least 2 motions on each side",
                         got=(len(a), len(b)))
    return frechet_distance(a.mean(0), np.cov(a, rowvar=False), b.mean(0),
                            np.cov(b, rowvar=False))


def mm_dist(motion, text) -> float:
    """Mean distance between matched motion / text embeddings (N, E) each."""
    m, t = _emb(motion, "motion"), _emb(text, "text")
    return float(np.linalg.norm(m - t, axis=1).mean())


def diversity(motion, times: int = DIVERSITY_TIMES, seed: int = 0) -> tuple[float, int]:
    """(Diversity, pairs used) of motion embeddings (N, E); NaN with N < 2 (see the table)."""
    m = _emb(motion, "motion")
    n = len(m)
    if n < 2:
        return float("nan"), 0
    if n >= times:
        rng = np.random.default_rng(seed)
        a, b = rng.choice(n, times, replace=False), rng.choice(n, times, replace=False)
        return float(np.linalg.norm(m[a] - m[b], axis=1).mean()), times
    i, j = np.triu_indices(n, k=1)
    return float(np.linalg.norm(m[i] - m[j], axis=1).mean()), len(i)


def multimodality(motion, groups: list, times: int = MULTIMODALITY_TIMES,
                  seed: int = 0) -> tuple[float, int]:
    """(MultiModality, prompts used): ``groups`` (N,) a prompt key per motion (see the table);
    NaN when no prompt has two samples."""
    m = _emb(motion, "motion")
    keys = list(groups)
    rng = np.random.default_rng(seed)
    by: dict = {}
    for k, g in enumerate(keys):
        by.setdefault(g, []).append(k)
    per = []
    for g in sorted(by, key=str):
        idx = np.asarray(by[g])
        if len(idx) < 2:
            continue
        i, j = np.triu_indices(len(idx), k=1)
        if len(i) > times:
            pick = rng.choice(len(i), times, replace=False)
            i, j = i[pick], j[pick]
        per.append(np.linalg.norm(m[idx[i]] - m[idx[j]], axis=1).mean())
    return (float(np.mean(per)) if per else float("nan")), len(per)


def action_accuracy(predicted: list, labels: list) -> dict:
    """{'accuracy': overall, 'per_intent': {intent: {'accuracy', 'n'}}, 'num_labelled'} over
    the motions with a label (None labels are left out); accuracy NaN when none."""
    pairs = [(p, t) for p, t in zip(predicted, labels) if t is not None]
    per: dict = {}
    for p, t in pairs:
        d = per.setdefault(t, [0, 0])
        d[0] += int(p == t)
        d[1] += 1
    acc = float(np.mean([p == t for p, t in pairs])) if pairs else float("nan")
    return {"accuracy": acc, "num_labelled": len(pairs),
            "per_intent": {k: {"accuracy": v[0] / v[1], "n": v[1]} for k, v in sorted(per.items())}}
