"""Synthetic GraspXL-like dataset generation: objects -> grasps -> trajectories -> motion files.

>>> report = synthesize("data/synth", num_objects=12, per_object=4, seed=0, workers=2)

Output folder layout::

    DIR/synth_config.json      the settings (a resumed run must match them)
    DIR/motions/<i>_<category>_<k>.npz   one hoflow motion file (Sequence.save) per sequence
    DIR/manifest.json          written last: one record per sequence (file, object, prompt,
                               intent, seed, quality stats) and the rejection statistics

Sequence (object i, sample k) is drawn from ``numpy.random.default_rng([seed, i, k])`` and
object i from ``default_rng([seed, i])``: the output does not depend on ``workers`` and an
interrupted run resumes by skipping motion files that already exist (each is written
atomically, so an existing file is complete).

Quality gates (:mod:`hoflow.synth.gates`, measured with
:class:`hoflow.metrics.contact.ObjectEvaluator`, 'exact' protocol distances, no volume): every
frame's deepest hand vertex is at most ``MAX_PENETRATION`` (5 mm) inside the object; every
holding frame has a contact ratio (share of hand vertices with signed distance <= 4.5 mm) above
``MIN_CONTACT_RATIO`` (1 %); the object never sinks more than 1 mm and the hand more than 3 mm
below the support plane. A sequence failing a gate is rejected and redrawn (up to
``max_tries`` times); a slot whose grasp budget (``max_grasp_attempts`` placements) runs out
stays empty, and an object that never yields a grasp is given up after its first empty slot.
The report counts grasp-attempt and sequence rejections, also per intent and hand set
(``drawn:<intent>/<hands>``, ``ok:...``, ``rejected:...:<reason>`` counts).

Hands (``hands``): 'right' (one-hand intents with the right hand: exactly the files of earlier
versions), 'left' (the same intents with the left hand, mirrored grasps), 'both' (two-hand
sequences only: bimanual intents on large objects, hand-overs on the others) or 'mix' (the
default): procedural objects are the 12 one-hand families with every 4th object a large one
(:mod:`hoflow.synth.objects_large`; every 2nd for 'both'); a large object (a large family, or
a mesh of ``objects_dir`` too wide for one hand, :func:`~hoflow.synth.objects_large.needs_two_hands`)
gets bimanual sequences, the others a right-hand (60 %, a quarter of them prompting "with the
right hand"), left-hand (20 %) or hand-over (20 %) sequence per slot, so about half the
sequences use the left hand or both. Every motion file's metadata holds the ``intent`` and,
except with 'right', the ``hands`` in use (build: :mod:`hoflow.synth.build`,
:mod:`hoflow.synth.build_two`).
"""

from __future__ import annotations

import importlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from hoflow.errors import InputError, OutputExistsError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.synth.build import GENERATOR
from hoflow.synth.slots import HAND_SET, HAND_CHOICES, LARGE_EVERY, build_slot, slot_mode
from hoflow.synth.gates import MAX_PENETRATION, MIN_CONTACT_RATIO, gate_protocol
from hoflow.synth.prompts import INTENTS
from hoflow.utils.io import atomic_write_text, nearest_existing, remove_empty_dirs



@dataclass
class SynthConfig:
    """Generation settings (saved to ``synth_config.json``)."""

    num_objects: int = 12
    per_object: int = 4
    seed: int = 0
    objects_dir: str | None = None
    num_frames: int = 160
    fps: float = 20.0
    table_z: float = 0.5
    hand: str = "builtin"            # 'builtin' | 'mano' | 'module:callable' returning a HandModel
    mano_dir: str | None = None
    max_grasp_attempts: int = 40     # grasp placements tried per sequence slot
    max_tries: int = 4               # sequences drawn per slot when quality gates reject them
    intents: tuple = INTENTS
    hands: str = "mix"               # 'mix' | 'right' | 'left' | 'both' (module docstring)


# ----------------------------------------------------------------------------- per process

_CACHE: dict = {}


def _hand(cfg: SynthConfig):
    """The hand model and its GraspHand, built once per process."""
    key = (cfg.hand, cfg.mano_dir)
    if key not in _CACHE:
        from hoflow.synth.grasp_hand import GraspHand
        if ":" in cfg.hand:
            mod, attr = cfg.hand.split(":", 1)
            model = getattr(importlib.import_module(mod), attr)()
        else:
            from hoflow.hands import load_hand
            model = load_hand(cfg.hand, side="right", mano_dir=cfg.mano_dir)
        _CACHE[key] = GraspHand(model)
    return _CACHE[key]


def _left_hand(cfg: SynthConfig):
    """The left hand model's GraspHand: the mirror image of the right one's (built once)."""
    key = (cfg.hand, cfg.mano_dir, "left")
    if key not in _CACHE:
        from hoflow.hands import load_hand
        from hoflow.synth.grasp_hand import GraspHand
        _CACHE[key] = GraspHand.mirrored(_hand(cfg), load_hand(cfg.hand, side="left",
                                                                mano_dir=cfg.mano_dir))
    return _CACHE[key]


def _objects_list(cfg: SynthConfig) -> list:
    """Object specs: ('procedural', family), ('large', family) or ('file', path), for
    indices 0..num_objects-1."""
    from hoflow.synth.objects import FAMILIES, MESH_SUFFIXES
    from hoflow.synth.objects_large import LARGE_FAMILIES
    if cfg.objects_dir is None:
        fams = list(FAMILIES)
        every = LARGE_EVERY.get(cfg.hands)
        if every is None:
            return [("procedural", fams[i % len(fams)]) for i in range(cfg.num_objects)]
        large = list(LARGE_FAMILIES)
        return [("large", large[(i // every) % len(large)]) if i % every == every - 1 else
                ("procedural", fams[(i - i // every) % len(fams)]) for i in range(cfg.num_objects)]
    folder = Path(cfg.objects_dir)
    if not folder.is_dir():
        raise InputError(folder, None, "a folder of mesh files (--objects)", got="no such folder")
    files = sorted(str(p) for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise InputError(folder, None, f"mesh files ({', '.join(MESH_SUFFIXES)})", got="none")
    return [("file", files[i % len(files)]) for i in range(cfg.num_objects)]


def _make_object(spec, cfg: SynthConfig, index: int):
    from hoflow.synth.objects import load_object_file, make_object
    kind, what = spec
    if kind == "procedural":
        return make_object(what, np.random.default_rng([cfg.seed, index]))
    if kind == "large":
        from hoflow.synth.objects_large import make_large_object
        return make_large_object(what, np.random.default_rng([cfg.seed, index]))
    # two-hand runs take larger meshes too (bimanual); one-hand runs up to 30 cm
    return load_object_file(what, max_extent=0.3 if cfg.hands in ("right", "left") else 0.45)


def _category(spec) -> str:
    return Path(spec[1]).stem if spec[0] == "file" else spec[1]


def file_name(index: int, category: str, k: int) -> str:
    """Motion file name of sample ``k`` of object ``index``: '<index>_<category>_<k>.npz'."""
    safe = "".join(c if c.isalnum() else "-" for c in category)[:32]
    return f"{index:05d}_{safe}_{k:03d}.npz"


# ----------------------------------------------------------------------------- one object

def _object_job(job) -> dict:
    """Worker: every sequence of object ``index``; returns its records and counts."""
    # One intra-op thread: the work is many small tensor ops, where extra threads only fight
    # (and the workers already use the cores). Restored for in-process callers.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _object_sequences(job)
    finally:
        torch.set_num_threads(threads)


def _object_sequences(job) -> dict:
    cfg, index, spec, out_dir, force = job
    from hoflow.synth.grasp import GraspSampler
    from hoflow.metrics.contact import ObjectEvaluator
    motions = Path(out_dir) / "motions"
    counts: dict = {"sequences": 0, "resumed": 0, "failed_slots": 0, "gate_rejected": 0,
                    "grasp_attempts": 0, "grasp_rejected": 0}
    records = []
    obj = evaluator = None
    samplers: dict = {}
    ghs: dict = {}
    large = False
    made_any = False
    for k in range(cfg.per_object):
        path = motions / file_name(index, _category(spec), k)
        if path.exists() and not force:
            records.append(_record_from_file(path, out_dir))
            counts["resumed"] += 1
            made_any = True
            continue
        if obj is None:
            ghs["right"] = _hand(cfg)
            try:
                obj = _make_object(spec, cfg, index)
            except InputError as e:     # a user mesh failing the scale check: skip it, say why
                counts["skipped_objects"] = counts.get("skipped_objects", 0) + 1
                counts.setdefault("skipped", []).append(str(e))
                counts["failed_slots"] += cfg.per_object - k
                break
            if spec[0] == "large" or (spec[0] == "file" and cfg.hands in ("mix", "both")):
                from hoflow.synth.objects_large import needs_two_hands
                large = spec[0] == "large" or needs_two_hands(obj)
            samplers["right"] = GraspSampler(ghs["right"], obj.vertices, obj.faces,
                                             max_res=64 if large else 40)
            if cfg.hands != "right":
                ghs["left"] = _left_hand(cfg)
                samplers["left"] = samplers["right"].for_hand(ghs["left"])
            evaluator = ObjectEvaluator(obj.vertices, obj.faces, protocol=gate_protocol())
        rng = np.random.default_rng([cfg.seed, index, k])
        mode, mention = slot_mode(cfg, large, rng)
        for _ in range(cfg.max_tries):
            c: dict = {}
            t0 = time.perf_counter()
            seq, info, intent = build_slot(mode, mention, obj, samplers, ghs, evaluator, rng,
                                           cfg, c)
            hs = HAND_SET[mode]
            for key, v in c.items():
                counts[key] = counts.get(key, 0) + v
                if key.startswith("grasp_"):
                    counts["grasp_attempts"] += v
                    which = "ok" if key == "grasp_ok" else "rejected"
                    counts[f"grasp_{which}:{hs}"] = counts.get(f"grasp_{which}:{hs}", 0) + v
                    if key != "grasp_ok":
                        counts["grasp_rejected"] += v
            label = f"{intent or '-'}/{hs}"
            counts["time_s:" + label] = counts.get("time_s:" + label, 0.0) + \
                time.perf_counter() - t0
            counts["drawn:" + label] = counts.get("drawn:" + label, 0) + 1
            key = "ok:" + label if seq is not None else f"rejected:{label}:{info}"
            counts[key] = counts.get(key, 0) + 1
            if seq is not None:
                made_any = True
                break
            if info == "no_grasp":      # the grasp budget is spent: redrawing rarely helps
                break
            if info == "no_second_grasp":   # hand-over: no clear receiving grasp; redraw
                counts["second_grasp_failed"] = counts.get("second_grasp_failed", 0) + 1
                continue
            counts["gate_rejected"] += 1
        if seq is None:
            counts["failed_slots"] += 1
            counts[f"failed_slots:{mode}"] = counts.get(f"failed_slots:{mode}", 0) + 1
            if not made_any and mode != "handover":   # no grasp at all here: give up on it
                counts["ungraspable_objects"] = counts.get("ungraspable_objects", 0) + 1
                counts["failed_slots"] += sum(
                    1 for j in range(k + 1, cfg.per_object)
                    if not (motions / file_name(index, _category(spec), j)).exists())
                break
            continue
        seq.metadata.update(source=str(path.relative_to(out_dir)), seed=[cfg.seed, index, k])
        seq.save(path, force=True)
        counts["sequences"] += 1
        records.append(_record(seq, path, out_dir))
    return {"records": records, "counts": counts, "index": index}


def _record(seq, path: Path, out_dir) -> dict:
    m = seq.metadata
    return {"file": str(Path(path).relative_to(out_dir)), "object": seq.object.name,
            "category": m.get("object_category"), "prompt": seq.text, "intent": m.get("intent"),
            "hands": list(seq.hands), "seed": m.get("seed"), "frames": seq.num_frames,
            "quality": m.get("quality")}


def _record_from_file(path: Path, out_dir) -> dict:
    from hoflow.data.sequence import Sequence
    return _record(Sequence.load(path), path, out_dir)


# ----------------------------------------------------------------------------- driver

def synthesize(out_dir: str | os.PathLike, num_objects: int, per_object: int,
               objects_dir: str | None = None, workers: int = 1, seed: int = 0,
               force: bool = False, progress: bool = True, **overrides) -> dict:
    """Generate ``num_objects * per_object`` sequences into ``out_dir`` (see module doc).

    Raises OutputExistsError when ``out_dir`` already holds a finished run (a manifest) and
    ``force`` is False, InputError when a partial run there used different settings.
    Returns the report dict that is also written to ``manifest.json``.
    """
    from tqdm import tqdm
    if num_objects < 1 or per_object < 1:
        raise InputError("synth", "--num-objects/--per-object", "positive integers",
                         got=f"{num_objects}/{per_object}")
    cfg = SynthConfig(num_objects=num_objects, per_object=per_object, seed=seed,
                      objects_dir=str(objects_dir) if objects_dir else None, **overrides)
    if cfg.hands not in HAND_CHOICES:
        raise InputError("synth", "--hands", f"one of {', '.join(HAND_CHOICES)}", got=cfg.hands)
    if ":" in cfg.hand and cfg.hands != "right":
        raise InputError("synth", "--hands", "'right' with a custom hand model "
                         "('module:callable' builds the right hand only)", got=cfg.hands)
    out = Path(out_dir)
    manifest, cfg_path = out / "manifest.json", out / "synth_config.json"
    cfg_json = json.dumps(asdict(cfg), sort_keys=True, indent=1)
    if manifest.exists() and not force:
        raise OutputExistsError(manifest)
    if cfg_path.exists() and not force and cfg_path.read_text() != cfg_json:
        raise InputError(cfg_path, None, "the same settings to resume this partial run "
                         "(or pass --force to start over)", got="different settings")
    specs = _objects_list(cfg)
    existed = nearest_existing(out / "motions")      # what to keep if nothing is made
    had_cfg = cfg_path.exists()
    (out / "motions").mkdir(parents=True, exist_ok=True)
    atomic_write_text(cfg_path, cfg_json)
    jobs = [(cfg, i, specs[i], str(out), force) for i in range(num_objects)]
    results, t0 = [], time.time()
    bar = tqdm(total=num_objects * per_object, desc="synth", unit="seq", disable=not progress)
    try:
        if workers <= 1:
            for j in jobs:
                results.append(_object_job(j))
                bar.update(per_object)
        else:
            from hoflow.utils.pool import spawn_pool   # workers leave Ctrl-C to this process

            with spawn_pool(workers) as pool:
                for r in pool.imap_unordered(_object_job, jobs):
                    results.append(r)
                    bar.update(per_object)
    finally:
        bar.close()
    elapsed = time.time() - t0
    results.sort(key=lambda r: r["index"])
    counts: dict = {}
    for r in results:
        for k, v in r["counts"].items():
            counts[k] = counts.get(k, [] if isinstance(v, list) else 0) + v
    made = counts.get("sequences", 0)
    if made + counts.get("resumed", 0) == 0:
        # nothing to show for the run: leave no manifest (a rerun must not be refused as
        # "already exists") and remove what this run created
        if not had_cfg:
            cfg_path.unlink(missing_ok=True)
        remove_empty_dirs(out / "motions", existed)
        why = (counts.get("skipped") or [""])[0]
        raise InputError(objects_dir or "synth", None, "objects that give at least one "
                         "sequence passing the quality gates",
                         got=f"0 sequences from {num_objects} objects ("
                         f"{counts.get('failed_slots', 0)} slots without a valid grasp"
                         + (f"; first skipped object: {why}" if why else "") + ")")
    drawn = made + counts.get("gate_rejected", 0)
    seqs = [rec for r in results for rec in r["records"]]
    sets = {}
    for rec in seqs:
        hs = "both" if len(rec["hands"]) == 2 else rec["hands"][0]
        sets[hs] = sets.get(hs, 0) + 1
    report = {
        "generator": GENERATOR, "config": asdict(cfg),
        "num_sequences": made + counts.get("resumed", 0), "new_sequences": made,
        "elapsed_s": round(elapsed, 2),
        "sequences_per_s": round(made / elapsed, 3) if elapsed > 0 else None,
        "grasp_rejection_rate": round(counts.get("grasp_rejected", 0) /
                                      max(1, counts.get("grasp_attempts", 0)), 4),
        "sequence_rejection_rate": round(counts.get("gate_rejected", 0) / max(1, drawn), 4),
        "hand_sets": sets,
        "left_or_both_share": round((len(seqs) - sets.get("right", 0)) / max(1, len(seqs)), 4),
        "counts": counts, "gates": {"max_penetration_m": MAX_PENETRATION,
                                    "min_holding_contact_ratio": MIN_CONTACT_RATIO,
                                    "contact_threshold_m": CONTACT_THRESHOLD},
        "sequences": seqs,
    }
    atomic_write_text(manifest, json.dumps(report, indent=1))
    return report
