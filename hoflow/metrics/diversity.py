"""Sample diversity (SD) and overall diversity (OD) of generated hand motions.

Two definitions, deliberately with different names (metrics.md §2.7):

* :func:`sd_rms` -- the LatentHOI evaluation code's SD: mean over sample pairs of the Euclidean
  distance between the flattened vertex sequences, divided by sqrt(T*V): the RMS per-vertex
  distance, **metres**. Published SD numbers (LatentHOI 0.13, HO-Flow ~0.3 on GRAB) have this
  magnitude. The reference first takes frames ``[::10]`` of both hands (``reference_frames``)
  and cuts all samples of a prompt to the shortest one.
* :func:`sd_squared` -- the HO-Flow paper's written formula,
  2/(K(K-1)) sum_{i<j} ||v^i - v^j||^2 over the flattened sequences, **m^2**, not normalised
  (it scales with T*V). ``per_vertex=True`` divides by T*V (mean squared per-vertex distance).

Inputs: ``samples`` (K,T,V,3) metres (K generations of one prompt; V may stack both hands).
"""

from __future__ import annotations

import numpy as np

from hoflow.errors import InputError

__all__ = ["sd_rms", "sd_squared", "reference_frames", "diversity_by_prompt"]


def _check(samples) -> np.ndarray:
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise InputError("diversity", "samples", "a (K, T, V, 3) array", got=x.shape)
    if not np.isfinite(x).all():
        raise InputError("diversity", "samples", "finite values", got="NaN/inf")
    return x


def _pair_sq(x: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances of all i<j pairs of flattened samples -> (K(K-1)/2,)."""
    flat = x.reshape(len(x), -1)
    i, j = np.triu_indices(len(x), k=1)
    return ((flat[i] - flat[j]) ** 2).sum(axis=1)


def sd_rms(samples) -> float:
    """LatentHOI SD (metres): mean_{i<j} ||x_i - x_j||_2 / sqrt(T*V). NaN if K < 2."""
    x = _check(samples)
    if len(x) < 2:
        return float("nan")
    return float(np.sqrt(_pair_sq(x)).mean() / np.sqrt(x.shape[1] * x.shape[2]))


def sd_squared(samples, per_vertex: bool = False) -> float:
    """HO-Flow paper SD (m^2): mean_{i<j} ||x_i - x_j||_2^2; ``per_vertex`` divides by T*V."""
    x = _check(samples)
    if len(x) < 2:
        return float("nan")
    v = float(_pair_sq(x).mean())
    return v / (x.shape[1] * x.shape[2]) if per_vertex else v


def reference_frames(sequences: list[np.ndarray], step: int = 10) -> np.ndarray:
    """Reference preprocessing: take frames [::step] of each (T_k,V,3) sequence and cut all to
    the shortest -> (K,T',V,3)."""
    if not sequences:
        raise InputError("diversity", "samples", "at least one sequence", got=0)
    sub = [np.asarray(s)[::step] for s in sequences]
    t = min(len(s) for s in sub)
    return np.stack([s[:t] for s in sub])


def diversity_by_prompt(groups: dict[str, list[np.ndarray]], step: int = 10) -> dict:
    """SD per prompt and averaged over prompts (prompts with < 2 samples skipped), plus OD
    (the same over all sequences of all prompts sharing the most common vertex count). Each group: list of (T,V,3) vertex sequences
    (both hands stacked along V). Returns {'SD_rms', 'SD_squared', 'SD_squared_per_vertex',
    'OD_rms', 'per_prompt': {prompt: {...}}, 'num_prompts'}."""
    per = {}
    for prompt, seqs in groups.items():
        if len(seqs) < 2:
            continue
        x = reference_frames(seqs, step)
        per[prompt] = {"SD_rms": sd_rms(x), "SD_squared": sd_squared(x),
                       "SD_squared_per_vertex": sd_squared(x, per_vertex=True), "K": len(x)}
    out = {k: (float(np.mean([p[k] for p in per.values()])) if per else float("nan"))
           for k in ("SD_rms", "SD_squared", "SD_squared_per_vertex")}
    every = [s for seqs in groups.values() for s in seqs]
    if every:  # OD needs one vertex layout: keep the most common one (e.g. two-hand clips)
        counts: dict[int, int] = {}
        for s in every:
            counts[np.shape(s)[1]] = counts.get(np.shape(s)[1], 0) + 1
        v_main = max(counts, key=counts.get)
        every = [s for s in every if np.shape(s)[1] == v_main]
    out["OD_rms"] = sd_rms(reference_frames(every, step)) if len(every) >= 2 else float("nan")
    out["per_prompt"] = per
    out["num_prompts"] = len(per)
    return out
