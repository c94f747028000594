"""``refine_sequences``: the optimisation loop around :mod:`hoflow.refine.energy`, batching,
the object lattices, and the refined sequences written back."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from hoflow.config.refine import RefineConfig
from hoflow.data.sequence import Sequence
from hoflow.errors import InputError
from hoflow.refine.batch import Batch
from hoflow.refine.energy import ORIENT_SCALE, POSE_SCALE, Variables, evaluate, reselect
from hoflow.refine.optim import BatchLBFGS, MaskedAdam, run_lbfgs
from hoflow.refine.rig import HandRig
from hoflow.refine.schedule import plan_batches, plan_workers
from hoflow.refine.sdf import Lattice, SDFBank, build_lattice, mesh_key

__all__ = ["RefineResult", "refine_sequences", "object_lattice"]

_LATTICES: "OrderedDict[tuple, Lattice]" = OrderedDict()
_LATTICE_CACHE = 8
_RIGS: dict[tuple, HandRig] = {}
FREE_STEP_FLOOR = 0.1   # a free knot's Adam step is at least this fraction of lr


@dataclass
class RefineResult:
    """One refined sequence.

    ``sequence``: a new :class:`~hoflow.data.sequence.Sequence` with the refined hand
    parameters (and object pose when object corrections are on), ``metadata['refine']`` =
    ``cfg.to_dict()`` plus ``'summary'``; ``energies_before`` / ``energies_after``: term ->
    value per frame (the weighted terms of :mod:`hoflow.refine.energy`: 'penetration',
    'contact', 'hand_hand', 'velocity', 'acceleration', 'prior', 'joint_limits', 'object',
    their 'total'; and the diagnostics, in mm, from the refinement's own lattice:
    'max_penetration_mm' (deepest watched hand vertex), 'depth_sum_mm' (watched vertices'
    depths summed per frame), 'contact_gap_mm' / 'max_contact_gap_mm'
    (mean / largest over held hand-frames of the k-th smallest region distance));
    ``seconds``: this sequence's share of its batch's wall time (lattice build excluded;
    with several ``cpu_workers`` batches overlap, and their seconds add up to more than the
    call's);
    ``iterations``: energy evaluations with a gradient spent on it (its batch's first round,
    plus the second round's when it had one, ``summary['second_round']``).
    """

    sequence: Sequence
    energies_before: dict[str, float] = field(default_factory=dict)
    energies_after: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    iterations: int = 0


def object_lattice(obj, cfg: RefineConfig) -> Lattice:
    """The SDF lattice of an :class:`~hoflow.data.sequence.ObjectInfo` (cached: the last
    few distinct meshes, keyed by their arrays and the lattice settings)."""
    key = (mesh_key(obj.vertices, obj.faces), cfg.sdf_pitch, cfg.sdf_max_points,
           cfg.penetration_band)
    if key in _LATTICES:
        _LATTICES.move_to_end(key)
        return _LATTICES[key]
    lat = build_lattice(obj.vertices, obj.faces, pitch=cfg.sdf_pitch,
                        padding=max(cfg.contact_reach, cfg.penetration_band) + 0.005,
                        exact_within=cfg.penetration_band, max_points=cfg.sdf_max_points,
                        name=str(obj.name or "object"))
    _LATTICES[key] = lat
    while len(_LATTICES) > _LATTICE_CACHE:
        _LATTICES.popitem(last=False)
    return lat


def _rig(hand, cfg: RefineConfig, device) -> HandRig:
    key = (id(hand), cfg.smooth_vertices, str(device))
    if key not in _RIGS or _RIGS[key].hand is not hand:
        _RIGS[key] = HandRig(hand, cfg.smooth_vertices, device)
        while len(_RIGS) > _LATTICE_CACHE:
            _RIGS.pop(next(iter(_RIGS)))
    return _RIGS[key]


def _check(seqs, hands) -> None:
    if not isinstance(seqs, (list, tuple)):
        raise InputError("refine_sequences", "seqs", "a list of Sequence", got=type(seqs).__name__)
    for i, s in enumerate(seqs):
        if not isinstance(s, Sequence):
            raise InputError("refine_sequences", f"seqs[{i}]", "a Sequence",
                             got=type(s).__name__)
        if not s.hands:
            raise InputError(s.metadata.get("source", f"seqs[{i}]"), "hands",
                             "at least one hand", got="none")
        missing = [side for side in s.hands if side not in hands]
        if missing:
            raise InputError("refine_sequences", "hands", f"a hand model for the "
                             f"'{missing[0]}' hand", got=sorted(hands))


def refine_sequences(seqs: list[Sequence], hands: dict, cfg: RefineConfig = RefineConfig(),
                     device="cpu", generator_seed: int | None = None,
                     progress: Callable[[int, int], None] | None = None) -> list[RefineResult]:
    """Refine each sequence's hands against penetration, missing contact, hand-hand overlap,
    jitter of the correction and drift from the generated pose (:mod:`hoflow.refine`).
    Sequences still deep inside the object after ``cfg.iterations`` (their watched vertices'
    depths summed per frame above ``cfg.extra_depth_sum``) get ``cfg.extra_iterations`` more,
    as a batch of their own (:func:`_second_round`). On a CPU every sequence is a batch of its
    own (the result does not depend on the other sequences) and ``cfg.cpu_workers`` threads
    refine batches side by side (the result does not depend on their number either).

    Args:
        seqs: sequences (any number of frames, one or two hands).
        hands: side -> :class:`~hoflow.hands.base.HandModel` for every side present.
        cfg: :class:`~hoflow.config.RefineConfig` (validated here).
        device: where the optimisation runs.
        generator_seed: recorded in the summary; the refinement itself draws no random
            numbers (the same input gives the same output).
        progress: ``progress(done, total)`` after each optimiser step of each batch.

    Returns: one :class:`RefineResult` per sequence, in order.
    """
    cfg = cfg.validate("refine config")
    _check(seqs, hands)
    device = torch.device(device)
    results: list[RefineResult | None] = [None] * len(seqs)
    batches = plan_batches(seqs, hands, cfg, device)
    total = len(batches) * cfg.iterations
    workers = plan_workers(cfg, device, len(batches))
    # what the batches share is made here, once (the module's caches take no lock): the
    # lattices, the lookup tables of each batch's meshes (one per set of meshes), the rigs
    lattices = [object_lattice(s.object, cfg) for s in seqs]
    banks: dict[tuple, SDFBank] = {}
    plans = [_bank_for([lattices[i] for i in idx], banks, device) for idx in batches]
    rigs = {side: _rig(hands[side], cfg, device) for side in {x for s in seqs for x in s.hands}}
    lock, done = threading.Lock(), [0] * len(batches)

    def run(bi: int) -> None:
        def tick(k):
            if progress is not None:
                with lock:
                    done[bi] = k
                    progress(sum(done), total)
        idx = batches[bi]
        for i, r in zip(idx, _refine_batch([seqs[i] for i in idx], *plans[bi], rigs, hands,
                                           cfg, device, generator_seed, tick)):
            results[i] = r
    threads = torch.get_num_threads()
    if device.type == "cpu" and cfg.cpu_threads:
        torch.set_num_threads(cfg.cpu_threads)
    try:
        if workers > 1:
            with ThreadPoolExecutor(workers, thread_name_prefix="hoflow-refine") as pool:
                list(pool.map(run, range(len(batches))))
        else:
            for bi in range(len(batches)):
                run(bi)
    finally:
        torch.set_num_threads(threads)
    return results  # type: ignore[return-value]


def _bank_for(seq_lattices: list, banks: dict, device) -> tuple[SDFBank, list[int]]:
    """The SDFBank of a batch's distinct lattices (shared with every batch of the same
    meshes, through ``banks``) and each sequence's object id in it."""
    distinct = list({id(lat): lat for lat in seq_lattices}.values())
    key = tuple(id(lat) for lat in distinct)
    if key not in banks:
        banks[key] = SDFBank(distinct, device=device)
    return banks[key], [key.index(id(lat)) for lat in seq_lattices]


def _refine_batch(seqs, bank: SDFBank, object_ids: list[int], all_rigs, hands,
                  cfg: RefineConfig, device, seed, tick) -> list[RefineResult]:
    t0 = time.perf_counter()
    sides = {side for s in seqs for side in s.hands}
    rigs = {side: all_rigs[side] for side in sides}
    if len({r.kind for r in rigs.values()}) > 1 or len({r.num_vertices for r in rigs.values()}) > 1:
        raise InputError("refine_sequences", "hands", "hand models of one kind per sequence "
                         "(both built-in or both MANO)", got=sorted(
                             f"{s}: {type(hands[s]).__name__}" for s in sides))
    b = Batch(seqs, rigs, hands, bank, object_ids, cfg, device)
    x = Variables(b, cfg.object_corrections)
    with torch.no_grad():
        before = evaluate(b, x, cfg, stats=True)
        before.pop("objective")
    steps = _optimise(b, x, cfg, tick) if cfg.iterations else 0
    per_seq, again = [steps] * len(seqs), []
    with torch.no_grad():
        after = evaluate(b, x, cfg, stats=True)
    if cfg.iterations and cfg.extra_iterations:
        extra, again = _second_round(b, x, seqs, hands, object_ids, cfg, device,
                                     after["depth_sum_mm"])
        for i in again:
            per_seq[i] += extra
    with torch.no_grad():
        if again:
            after = evaluate(b, x, cfg, stats=True)
        after.pop("objective")
        new = _write_back(b, x, seqs, cfg, before, after, per_seq, set(again), seed)
    seconds = time.perf_counter() - t0
    frames = np.array([s.num_frames * len(s.hands) for s in seqs], float)
    out = []
    for i, s in enumerate(new):
        share = seconds * frames[i] / frames.sum()
        s.metadata["refine"]["summary"]["seconds"] = round(float(share), 4)
        out.append(RefineResult(s, {k: float(v[i]) for k, v in before.items()},
                                {k: float(v[i]) for k, v in after.items()}, float(share),
                                per_seq[i]))
    return out


def _optimise(b: Batch, x: Variables, cfg: RefineConfig, tick) -> int:
    """Run the optimiser (:mod:`hoflow.refine.optim`); returns the energy evaluations with a
    gradient spent. Every sequence is optimised on its own (elementwise Adam, per-sequence
    L-BFGS), so a result does not depend on the rest of the batch.

    'adam': ``iterations`` steps (watched vertices chosen anew every ``reselect_every``, and
    when the last ``final_full_steps`` begin: a vertex that moved into the object unwatched
    since the last choice is then seen by the steps that evaluate every frame; on knots no
    contact row uses, steps no longer than what is left to fix: :func:`_free_steps`; in a
    nearly right sequence, no vertex moving farther than its knot still needs:
    :func:`_step_bound`).
    'lbfgs': ``iterations`` evaluations, a fresh memory after each re-selection (after Adam:
    one re-selection at its start, none within its few steps).
    'adam+lbfgs': Adam (robust where the push direction is corrected inside thin walls, fast
    on deep penetration) for ``iterations - lbfgs_steps`` steps, a sequence freezing once it
    is nearly right: no watched vertex deeper than ``adam_until`` and no held hand-frame's
    contact more than ``adam_until`` short of ``contact_margin`` (on every frame: in one
    evaluation of all frames, or two of alternating ones in a row); then
    L-BFGS for ``lbfgs_steps`` evaluations (curvature-aware: it lands on the margin instead
    of overshooting when a hinge switches off, and barely moves a hand nearly right)."""
    params = x.tensors()
    kseq = [b.knot_seq] * 3 + ([b.object_knot_seq] * 2 if x.obj_r is not None else [])
    n_lbfgs = {"adam": 0, "lbfgs": cfg.iterations}.get(cfg.optimizer,
                                                      min(cfg.lbfgs_steps, cfg.iterations))
    n_adam = cfg.iterations - n_lbfgs
    done = 0
    if n_adam:
        opt = MaskedAdam(params, kseq, cfg.lr * 1e3, (cfg.adam_beta1, cfg.adam_beta2),
                         cfg.adam_eps)
        active = torch.ones(b.num_seqs, dtype=torch.bool, device=b.device)
        below = torch.zeros_like(active)
        start: dict = {}      # the step bound's state: which knots it leaves free
        for k in range(n_adam):
            opt.lr = cfg.lr * 1e3 * (1.0 - (1.0 - cfg.lr_final_fraction) * k / max(1, n_adam - 1))
            last_phase = k == n_adam - cfg.final_full_steps   # the full steps see every vertex
            if k and cfg.reselect_every and (k % cfg.reselect_every == 0 or last_phase):
                reselect(b, x)
            # alternate even / odd frames in the penetration term, every frame at the end
            full = not cfg.alternate_frames or k == 0 or k >= n_adam - cfg.final_full_steps
            e = evaluate(b, x, cfg, parity=None if full else k % 2, need=True)
            if cfg.optimizer == "adam+lbfgs":   # freeze: below on every frame seen lately
                now = (e["max_penetration_mm"] < cfg.adam_until * 1e3) & (
                    e["max_contact_gap_mm"] < (cfg.contact_margin + cfg.adam_until) * 1e3)
                active &= ~(now & (below | full))
                below = now
                if not active.any():
                    break       # frozen sequences do not change: the rest would change nothing
            for p in params:
                p.grad = None
            e["objective"].sum().backward()
            need = _knot_need(b, e)
            opt.step(active, _free_steps(b, need, cfg), _step_bound(b, need, cfg, start))
            done += 1
            tick(done)
        reselect(b, x)
    if n_lbfgs:
        lb = BatchLBFGS(params, kseq, b.num_seqs)

        def objective() -> torch.Tensor:
            nonlocal done
            for p in params:
                p.grad = None
            e = evaluate(b, x, cfg)["objective"]
            e.sum().backward()
            done += 1
            tick(min(done, cfg.iterations))
            return e.detach()
        # after Adam the watched vertices were just chosen: a re-selection within the few
        # L-BFGS steps would only throw its memory away
        run_lbfgs(lb, objective, n_lbfgs, lambda: reselect(b, x),
                  0 if n_adam else cfg.reselect_every)
        reselect(b, x)      # (also: the reported energies see every vertex near the object)
    return done


def _free_steps(b: Batch, need: Tensor, cfg: RefineConfig) -> list | None:
    """Adam's step limits for the knots that no contact row touches (nothing holds the hand
    there: no contact term pulls it back), per optimised tensor: (scale (K,1), drop (K,1)) or
    None. ``scale``: each knot's step as a fraction of ``lr``, the largest distance a watched
    vertex of its frames still has to travel past its margin (``need``, :func:`_knot_need`),
    in units of lr, within [:data:`FREE_STEP_FLOOR`, 1] (1 on contact knots);
    ``drop``: free knots with nothing left to fix, whose momentum is dropped. Why: Adam's
    first steps are about lr each whatever the gradient's size, and its momentum carries on
    for a few more, so a hand 3 mm inside a still object was thrown 1-2 cm off (258 held-out
    samples: not-held frames 0-3 mm inside at the start ended a median 9.7 mm away)."""
    if not cfg.limit_free_steps:
        return None
    free = ~b.contact_knots
    scale = torch.where(free, (need / (cfg.lr * 1e3)).clamp(FREE_STEP_FLOOR, 1.0),
                        torch.ones_like(need))
    return [(scale[:, None], (free & (need <= 0))[:, None])] * 3 + [None, None]


# how far (mm) a vertex moves per parameter unit, at most: a wrist rotation unit is 1 mm at
# 0.1 m (the fingertips are up to 0.2 m away); a finger rotation unit 1 mm at 5 cm, the
# vertices past the knuckle, middle and end joints up to 9, 5 and 2.5 cm away
_WRIST_LEVER = 2.0
_FINGER_LEVER = (1.8, 1.0, 0.5)


def _step_bound(b: Batch, need: Tensor, cfg: RefineConfig, start: dict):
    """None, or (``cfg.step_bound``) the function that scales each knot's proposed Adam
    update (go, hp, tr, ...) so that no hand vertex moves farther than the knot still needs:
    the largest travel its rows' watched vertices have left (``need``, :func:`_knot_need`;
    at least ``step_bound_floor``), the vertex's move bounded from the update's size with
    the levers above. Only in the sequences that are nearly right: no knot needing more than
    ``step_bound_until`` at the first step (``start`` keeps which knots are left free).

    Why: Adam's first step is about ``lr`` in every parameter whatever the gradient's size
    (its update is m / sqrt(v), the gradient's sign at the first step), so a hand a couple
    of mm inside a held object moved 10 mm in each of its 51 parameters at once: thrown,
    then pulled back by the contact term, it ended 1-10 cm from where it was (the ground
    truth's own hands, refined: a median 25 mm on held frames 1-2 mm inside)."""
    if not cfg.step_bound:
        return None
    k = need.clamp_min(cfg.step_bound_floor * 1e3)
    if "free" not in start:     # sequences that need more than step_bound_until somewhere
        deep = torch.zeros(b.num_seqs, device=b.device).scatter_reduce_(
            0, b.knot_seq, k, "amax")
        start["free"] = (deep > cfg.step_bound_until * 1e3)[b.knot_seq]
    if bool(start["free"].all()):
        return None             # (exactly as unbounded, and without the extra ops)
    free = start["free"][:, None]
    lever = torch.tensor(_FINGER_LEVER, device=b.device)

    def bound(updates):
        go, hp, tr = updates[:3]
        fingers = (hp.view(-1, 5, 3, 3).norm(dim=-1) * lever).sum(-1).amax(-1)
        reach = tr.norm(dim=-1) + _WRIST_LEVER * go.norm(dim=-1) + fingers
        f = (k / reach.clamp_min(1e-9)).clamp(max=1.0)[:, None].masked_fill(free, 1.0)
        return [f, f, f] + [None] * (len(updates) - 3)
    return bound


def _knot_need(b: Batch, e: dict) -> Tensor:
    """(K,) mm: per knot, the largest 'row_need_mm' of the rows that weigh on it."""
    left, right, a = b.row_knots
    need = e["row_need_mm"]
    k = torch.zeros(b.num_knots, device=b.device).scatter_reduce_(0, left, need, "amax")
    return k.scatter_reduce_(0, right, need * (a > 0), "amax")


def _second_round(b: Batch, x: Variables, seqs, hands, object_ids, cfg: RefineConfig,
                  device, depth: torch.Tensor) -> tuple[int, list[int]]:
    """``extra_iterations`` more for the sequences whose watched vertices are still, summed,
    deeper than ``extra_depth_sum`` per frame (``depth`` (S,) mm, :func:`evaluate`'s
    'depth_sum_mm': a proxy of the intersection volume): a batch of their own (the same
    generated motion, so the same prior, held frames and contact rows) whose corrections
    start where ``x`` left them and are copied back into ``x`` (Adam from
    ``extra_lr_fraction * lr``: the hand is nearer its solution than at the start). Returns
    the evaluations spent on each of them and their indices (0, [] when none is that deep)."""
    again = torch.nonzero(depth > cfg.extra_depth_sum * 1e3).flatten()
    if not len(again):
        return 0, []
    sub = again.tolist()
    b2 = Batch([seqs[i] for i in sub], b.rigs, hands, b.bank, [object_ids[i] for i in sub],
               cfg, device)
    x2 = Variables(b2, cfg.object_corrections)
    # knots are laid out sequence by sequence, so a mask keeps their order
    masks = [torch.isin(b.knot_seq, again)] * 3 + [torch.isin(b.object_knot_seq, again)] * 2
    with torch.no_grad():
        for src, dst, m in zip(x.tensors(), x2.tensors(), masks):
            dst.copy_(src[m])
    reselect(b2, x2)
    steps = _optimise(b2, x2, replace(cfg, iterations=cfg.extra_iterations,
                                      lr=cfg.lr * cfg.extra_lr_fraction,
                                      step_bound=False), lambda k: None)
    with torch.no_grad():
        for src, dst, m in zip(x.tensors(), x2.tensors(), masks):
            src[m] = dst.detach()
    reselect(b, x)      # the watched vertices of the whole batch at its new corrections
    return steps, sub


def _write_back(b: Batch, x: Variables, seqs, cfg: RefineConfig, before, after,
                steps: list[int], second: set[int], seed) -> list[Sequence]:
    cgo, chp, ctr = x.rows(b)
    go = (b.go0 + cgo * ORIENT_SCALE).cpu().numpy()
    hp = (b.hp0 + chp * POSE_SCALE).cpu().numpy()
    dt = (ctr * 1e-3).cpu().numpy()
    oR, ot = x.object_pose(b)
    oR, ot = oR.cpu().numpy(), ot.cpu().numpy()
    track = b.row_track.cpu().numpy()
    out = []
    for i, s in enumerate(seqs):
        new_hands = {}
        for t_id, (j, side) in enumerate(b.tracks):
            if j != i:
                continue
            rows = np.flatnonzero(track == t_id)
            h = s.hands[side]
            new_hands[side] = replace(h, global_orient=go[rows].astype(np.float32),
                                      hand_pose=hp[rows].astype(np.float32),
                                      transl=(h.transl + dt[rows]).astype(np.float32))
        pose = s.object_pose.copy()
        if x.obj_r is not None:
            f0 = b.frame_offset[i]
            sl = slice(f0, f0 + s.num_frames)
            pose[:, :3, :3], pose[:, :3, 3] = oR[sl], ot[sl]
        held = b.frame_held[b.frame_seq == i]
        obj = int(b.frame_obj[b.frame_offset[i]])
        summary = {
            "iterations": int(steps[i]), "second_round": i in second,
            "generator_seed": seed,
            "held_frames": int(held.sum()), "frames": int(s.num_frames),
            "lattice_pitch_mm": round(b.bank.pitches[obj] * 1e3, 3),
            "sign_approximate": bool(b.bank.approximate[obj]),
            "energy_before": round(float(before["total"][i]), 5),
            "energy_after": round(float(after["total"][i]), 5),
            "max_penetration_mm_before": round(float(before["max_penetration_mm"][i]), 3),
            "max_penetration_mm_after": round(float(after["max_penetration_mm"][i]), 3),
        }
        meta = dict(s.metadata)
        meta["refine"] = {**cfg.to_dict(), "summary": summary}
        out.append(replace(s, hands=new_hands, object_pose=pose.astype(np.float32),
                           metadata=meta))
    return out
