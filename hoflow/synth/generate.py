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
The report counts grasp-attempt and sequence rejections.
"""

from __future__ import annotations

import importlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from hoflow.errors import InputError, OutputExistsError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.synth.gates import MAX_PENETRATION, MIN_CONTACT_RATIO, gate_protocol, quality_gates
from hoflow.synth.prompts import INTENTS
from hoflow.utils.io import atomic_write_text, nearest_existing, remove_empty_dirs

# Provenance tag in every motion file's metadata and the manifest. It names the package as it
# was when the format was fixed (hoflow.data.synth, now hoflow.synth); kept so files stay
# bit-identical to those written before the move.
GENERATOR = "hoflow.data.synth"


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


def _objects_list(cfg: SynthConfig) -> list:
    """Object specs: ('procedural', family) or ('file', path), for indices 0..num_objects-1."""
    from hoflow.synth.objects import FAMILIES, MESH_SUFFIXES
    if cfg.objects_dir is None:
        fams = list(FAMILIES)
        return [("procedural", fams[i % len(fams)]) for i in range(cfg.num_objects)]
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
    return load_object_file(what, max_extent=0.3)


def _category(spec) -> str:
    return spec[1] if spec[0] == "procedural" else Path(spec[1]).stem


def file_name(index: int, category: str, k: int) -> str:
    """Motion file name of sample ``k`` of object ``index``: '<index>_<category>_<k>.npz'."""
    safe = "".join(c if c.isalnum() else "-" for c in category)[:32]
    return f"{index:05d}_{safe}_{k:03d}.npz"


# ----------------------------------------------------------------------------- one sequence

def hand_params_from_rigid(H: np.ndarray, j0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,4,4) world-from-rest-hand -> MANO (global_orient (N,3), transl (N,3)).

    The hand model applies x -> R (x - J0) + J0 + transl, so transl = t - J0 + R J0.
    """
    from scipy.spatial.transform import Rotation
    R, t = H[:, :3, :3], H[:, :3, 3]
    go = Rotation.from_matrix(R).as_rotvec()
    return go, t - j0 + R @ j0


def posed_hand(gh, traj, grasp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finger poses (N,45) and hand vertices (N,V,3) in the world and object frames.

    One forward pass per distinct closure value (the hand is rigid otherwise), then each
    frame's world-from-rest-hand transform; equal to running the model on the MANO params.
    """
    delta = grasp.hand_pose - grasp.open_pose
    poses = grasp.open_pose[None] + traj.closure[:, None] * delta[None]
    uniq, inv = np.unique(traj.closure, return_inverse=True)
    rest = gh.forward(grasp.open_pose[None] + uniq[:, None] * delta[None])[inv.ravel()]
    H = traj.hand_pose_rigid
    world = np.einsum("nij,nvj->nvi", H[:, :3, :3], rest) + H[:, None, :3, 3]
    O = traj.object_pose
    local = np.einsum("nji,nvj->nvi", O[:, :3, :3], world - O[:, None, :3, 3])
    return poses, world, local


def build_sequence(obj, sampler, gh, evaluator, rng: np.random.Generator, cfg: SynthConfig,
                   counts: dict):
    """Draw one sequence of ``obj``; returns (Sequence, stats) or (None, reason). ``counts``
    accumulates grasp-attempt and gate rejection reasons."""
    from scipy.spatial.transform import Rotation

    from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
    from hoflow.synth.prompts import make_prompt
    from hoflow.synth.trajectory import plan_trajectory, rigid

    grasp, reasons = sampler.sample(rng, cfg.max_grasp_attempts)
    for k, v in reasons.items():
        counts["grasp_" + k] = counts.get("grasp_" + k, 0) + v
    if grasp is None:
        return None, "no_grasp"
    intent = cfg.intents[int(rng.integers(len(cfg.intents)))]
    yaw = Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix()
    xy = rng.uniform(-0.05, 0.05, 2)
    z = cfg.table_z - obj.vertices[:, 2].min()         # yaw keeps heights: lowest vertex on plane
    O0 = rigid(yaw, np.array([xy[0], xy[1], z]))
    reach = float(np.linalg.norm(np.concatenate([obj.vertices, grasp.vertices]), axis=1).max())
    traj = plan_trajectory(intent, O0, grasp.hand_in_object, grasp.approach_dir, rng, reach,
                           table_z=cfg.table_z, num_frames=cfg.num_frames, fps=cfg.fps)
    poses, hv_world, hv_local = posed_hand(gh, traj, grasp)
    go, transl = hand_params_from_rigid(traj.hand_pose_rigid, gh.j0)
    ok, why, stats, contact = quality_gates(hv_local, hv_world, traj.object_pose, traj.holding,
                                            evaluator, gh.hand.faces.cpu().numpy(),
                                            obj.vertices, cfg.table_z)
    if not ok:
        counts["gate_" + why] = counts.get("gate_" + why, 0) + 1
        return None, why
    prompt = make_prompt(intent, obj.name, rng, obj.category)
    hp = HandParams(global_orient=go, hand_pose=poses, transl=transl, betas=np.zeros(10),
                    flat_hand_mean=True, pca_expanded=True,
                    hand_model="mano" if cfg.hand == "mano" else "builtin",
                    rest_wrist=gh.j0, contact=contact)
    stats.update(grasp_attempts=int(grasp.attempts), fingers_in_contact=int(grasp.finger_contact.sum()),
                 grasp_penetration_mm=round(grasp.max_penetration * 1000, 3),
                 lift_mm=round(float(traj.object_pose[:, 2, 3].max() - O0[2, 3]) * 1000, 1))
    meta = {"dataset": "synthetic", "up_axis": "z", "table_z": cfg.table_z, "intent": intent,
            "object_category": obj.category, "object_source": obj.source,
            "object_params": obj.params, "phases": {k: list(v) for k, v in traj.phases.items()},
            "quality": stats, "generator": GENERATOR}
    seq = Sequence(fps=cfg.fps, text=prompt,
                   object=ObjectInfo.from_mesh(obj.name, obj.vertices, obj.faces, seed=0),
                   object_pose=traj.object_pose, hands={"right": hp}, metadata=meta)
    return seq, stats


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
    obj = sampler = evaluator = None
    made_any = False
    for k in range(cfg.per_object):
        path = motions / file_name(index, _category(spec), k)
        if path.exists() and not force:
            records.append(_record_from_file(path, out_dir))
            counts["resumed"] += 1
            made_any = True
            continue
        if obj is None:
            gh = _hand(cfg)
            try:
                obj = _make_object(spec, cfg, index)
            except InputError as e:     # a user mesh failing the scale check: skip it, say why
                counts["skipped_objects"] = counts.get("skipped_objects", 0) + 1
                counts.setdefault("skipped", []).append(str(e))
                counts["failed_slots"] += cfg.per_object - k
                break
            sampler = GraspSampler(gh, obj.vertices, obj.faces)
            evaluator = ObjectEvaluator(obj.vertices, obj.faces, protocol=gate_protocol())
        rng = np.random.default_rng([cfg.seed, index, k])
        for _ in range(cfg.max_tries):
            c: dict = {}
            seq, info = build_sequence(obj, sampler, gh, evaluator, rng, cfg, c)
            for key, v in c.items():
                counts[key] = counts.get(key, 0) + v
                if key.startswith("grasp_"):
                    counts["grasp_attempts"] += v
                    if key != "grasp_ok":
                        counts["grasp_rejected"] += v
            if seq is not None:
                made_any = True
                break
            if info == "no_grasp":      # the grasp budget is spent: redrawing rarely helps
                break
            counts["gate_rejected"] += 1
        if seq is None:
            counts["failed_slots"] += 1
            if not made_any:            # no grasp at all on this object: give up on it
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
            "seed": m.get("seed"), "frames": seq.num_frames, "quality": m.get("quality")}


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
    import time

    from tqdm import tqdm
    if num_objects < 1 or per_object < 1:
        raise InputError("synth", "--num-objects/--per-object", "positive integers",
                         got=f"{num_objects}/{per_object}")
    cfg = SynthConfig(num_objects=num_objects, per_object=per_object, seed=seed,
                      objects_dir=str(objects_dir) if objects_dir else None, **overrides)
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
    report = {
        "generator": GENERATOR, "config": asdict(cfg),
        "num_sequences": made + counts.get("resumed", 0), "new_sequences": made,
        "elapsed_s": round(elapsed, 2),
        "sequences_per_s": round(made / elapsed, 3) if elapsed > 0 else None,
        "grasp_rejection_rate": round(counts.get("grasp_rejected", 0) /
                                      max(1, counts.get("grasp_attempts", 0)), 4),
        "sequence_rejection_rate": round(counts.get("gate_rejected", 0) / max(1, drawn), 4),
        "counts": counts, "gates": {"max_penetration_m": MAX_PENETRATION,
                                    "min_holding_contact_ratio": MIN_CONTACT_RATIO,
                                    "contact_threshold_m": CONTACT_THRESHOLD},
        "sequences": [rec for r in results for rec in r["records"]],
    }
    atomic_write_text(manifest, json.dumps(report, indent=1))
    return report
