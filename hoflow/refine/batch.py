"""Everything the refinement's energy needs, set up once per batch of sequences (no gradient).

A batch stacks every hand of every sequence frame by frame into **rows** (one hand in one
frame), so the whole batch runs through one kinematic chain per step. Per row: the generated
pose and translation, the shaped rest joints, the object pose, whether the object is held.
Then the **pairs** (row, vertex) each term looks at, chosen at the generated pose:

* penetration: every hand vertex within ``penetration_band`` of the object (or inside it);
* contact: on held frames, every contact-region vertex (pads + palm) of each hand whose region
  comes within ``contact_reach`` of the object, and on any frame where it reaches ``d <=
  -keep_depth`` (pushed out, the hand stays at the surface);
* smoothness: the rig's ``smooth_ids`` vertices of every row (with the 16 joints);
* hand-hand (two hands): vertices of one hand within 6 mm of the other's capsules, at the
  start and at every re-selection (with each vertex's 2 nearest capsules): hands pushed out
  of the object may meet (:mod:`hoflow.refine.handhand`).

Held frames: the object's surface points (64 of ``object.points``) move at a speed (mean
displacement between frames x fps, averaged over 5 frames) above ``moving_speed``; held =
moving, widened by ``hold_padding`` seconds on both sides (the hand closes before a lift and
opens after the put-down).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from hoflow.config.refine import RefineConfig
from hoflow.refine.handhand import HAND_HAND_BAND, HAND_HAND_CAPSULES, hand_hand_slots
from hoflow.refine.rig import (HandRig, forward_kinematics, joint_params, outer_weights,
                               skin_slots, unpose_lbs)
from hoflow.refine.select import _sdf as sdf_of_slots
from hoflow.refine.select import Slots, make_slots, select
from hoflow.refine.sdf import SDFBank
from hoflow.rotations import axis_angle_to_matrix

__all__ = ["Batch", "held_frames", "knots", "HAND_HAND_BAND", "HAND_HAND_CAPSULES"]

_SPEED_WINDOW = 5        # frames averaged in the object speed


def knots(T: int, spacing: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of ``T`` frames between knots every ``spacing`` frames and at the
    last frame: (left knot (T,), right knot (T,), weight of the right knot (T,)), knot
    indices from 0."""
    pos = np.arange(0, T, spacing)
    # the last frame is a knot; when it would follow the previous knot by a single frame, it
    # replaces that knot: a knot of one frame was pushed and pulled unlike its neighbours
    # (alternating penetration frames), and the refined hand jumped on the last frame
    pos = np.unique(np.r_[pos[:-1] if len(pos) > 1 and T - 1 - pos[-1] == 1 else pos, T - 1])
    t = np.arange(T)
    if len(pos) == 1:
        z = np.zeros(T, np.int64)
        return z, z, np.zeros(T)
    left = np.clip(np.searchsorted(pos, t, side="right") - 1, 0, len(pos) - 2)
    alpha = (t - pos[left]) / (pos[left + 1] - pos[left])
    return left, left + 1, alpha


def held_frames(seq, cfg: RefineConfig) -> np.ndarray:
    """(T,) bool: frames where the object is held (moving, widened; module docstring)."""
    T = seq.num_frames
    if T < 2:
        return np.zeros(T, bool)
    pts = seq.object.points[:: max(1, len(seq.object.points) // 64)].astype(np.float64)
    P = seq.object_pose.astype(np.float64)
    w = np.einsum("tij,pj->tpi", P[:, :3, :3], pts) + P[:, None, :3, 3]
    speed = np.linalg.norm(np.diff(w, axis=0), axis=-1).mean(1) * seq.fps      # (T-1,)
    k = min(_SPEED_WINDOW, len(speed))
    speed = np.convolve(speed, np.ones(k) / k, mode="same")
    moving = np.zeros(T, bool)
    moving[1:] |= speed > cfg.moving_speed
    moving[:-1] |= speed > cfg.moving_speed
    pad = int(round(cfg.hold_padding * seq.fps))
    held = moving.copy()
    for s in range(1, pad + 1):
        held[s:] |= moving[:-s]
        held[:-s] |= moving[s:]
    return held


class Batch:
    """Rows, pairs and constants of one batch (see the module docstring).

    Args:
        seqs: the sequences. rigs: side -> :class:`HandRig` (one kind for the whole batch).
        hands: side -> HandModel (the real models, run once at the generated pose).
        bank: the objects' :class:`SDFBank`; ``object_ids[i]``: sequence i's lattice.
    """

    def __init__(self, seqs, rigs: dict[str, HandRig], hands, bank: SDFBank,
                 object_ids: list[int], cfg: RefineConfig, device="cpu"):
        self.seqs, self.cfg, self.bank, self.device = seqs, cfg, bank, device
        self.kind = next(iter(rigs.values())).kind
        self.rigs = rigs
        f32 = dict(dtype=torch.float32, device=device)
        cols: dict[str, list] = {k: [] for k in ("seq", "frame", "track", "go", "hp", "tr",
                                                 "rest_j", "held", "objframe", "v0", "base_v",
                                                 "kl", "kr", "ka")}
        obj_knots: dict[str, list] = {"kl": [], "kr": [], "ka": []}
        nk = nko = 0
        knot_seq, obj_knot_seq = [], []
        self.tracks: list[tuple[int, str]] = []        # (sequence, side) per track
        self.frame_offset = []                          # first (seq, frame) index per sequence
        poses, held_all, nf = [], [], 0
        for i, s in enumerate(seqs):
            held = held_frames(s, cfg)
            held_all.append(held)
            poses.append(s.object_pose)
            self.frame_offset.append(nf)
            T = s.num_frames
            kl, kr, ka = knots(T, cfg.knot_frames)
            for k, a in zip(("kl", "kr", "ka"), (kl + nko, kr + nko, ka)):
                obj_knots[k].append(torch.as_tensor(a))
            nko += int(kr.max()) + 1
            obj_knot_seq += [i] * (int(kr.max()) + 1)
            for side, hp in s.hands.items():
                rig = rigs[side]
                rest_v, rest_j = rig.rest(hp.betas, device)
                tr = torch.as_tensor(hp.transl, **f32)
                if hp.rest_wrist is not None:   # as Sequence.hand_output: keep the wrist
                    tr = tr + torch.as_tensor(hp.rest_wrist, **f32) - rest_j[0]
                if rig.kind == "lbs":   # the real model once: its vertices are unposed
                    with torch.no_grad():
                        v0 = s.hand_vertices(hands[side], side).float().to(device)
                else:
                    v0 = torch.zeros(T, 0, 3, device=device)
                t_id = len(self.tracks)
                self.tracks.append((i, side))
                cols["seq"].append(torch.full((T,), i))
                cols["frame"].append(torch.arange(T))
                cols["track"].append(torch.full((T,), t_id))
                cols["go"].append(torch.as_tensor(hp.global_orient, **f32))
                cols["hp"].append(torch.as_tensor(hp.hand_pose, **f32))
                cols["tr"].append(tr)
                cols["rest_j"].append(rest_j.expand(T, 16, 3))
                cols["held"].append(torch.as_tensor(held))
                cols["objframe"].append(torch.arange(T) + nf)
                cols["v0"].append(v0)
                cols["base_v"].append(rest_v.expand(T, -1, 3))
                for k, a in zip(("kl", "kr", "ka"), (kl + nk, kr + nk, ka)):
                    cols[k].append(torch.as_tensor(a))
                nk += int(kr.max()) + 1
                knot_seq += [i] * (int(kr.max()) + 1)
            nf += T
        c = {k: torch.cat(v).to(device) for k, v in cols.items()}
        self.row_seq, self.row_frame, self.row_track = c["seq"], c["frame"], c["track"]
        self.go0, self.hp0, self.tr0, self.rest_j = c["go"], c["hp"], c["tr"], c["rest_j"]
        self.row_held, self.row_objframe = c["held"], c["objframe"]
        self.row_knots = (c["kl"], c["kr"], c["ka"].float())           # hand knots per row
        self.num_knots = nk
        ok = {k: torch.cat(v).to(device) for k, v in obj_knots.items()}
        self.frame_knots = (ok["kl"], ok["kr"], ok["ka"].float())       # object knots
        self.num_object_knots = nko
        self.knot_seq = torch.as_tensor(knot_seq, dtype=torch.long, device=device)
        self.object_knot_seq = torch.as_tensor(obj_knot_seq, dtype=torch.long, device=device)
        self.num_rows, self.num_seqs, self.num_frames = len(self.row_seq), len(seqs), nf
        self.frame_held = torch.as_tensor(np.concatenate(held_all), device=device)
        P = torch.as_tensor(np.concatenate(poses), **f32)
        self.obj_R0, self.obj_t0 = P[:, :3, :3], P[:, :3, 3]            # per (seq, frame)
        self.frame_seq = torch.cat([torch.full((s.num_frames,), i) for i, s in
                                    enumerate(seqs)]).to(device)
        self.frame_obj = torch.as_tensor(object_ids, device=device)[self.frame_seq]
        self.row_obj = self.frame_obj[self.row_objframe]
        self.row_side_right = torch.as_tensor([self.tracks[t][1] == "right" for t in
                                               self.row_track.tolist()], device=device)
        # next row is the next frame of the same track (for temporal differences)
        same = self.row_track[1:] == self.row_track[:-1]
        self.next_ok = torch.cat([same, torch.zeros(1, dtype=torch.bool, device=device)])
        self.rows_per_seq = torch.bincount(self.row_seq, minlength=self.num_seqs).float()
        self.limits = torch.stack([rigs[self.tracks[t][1]].limits for t in
                                   range(len(self.tracks))])[self.row_track]   # (R,15,3,2)
        self._setup(c["v0"], c["base_v"])

    # ------------------------------------------------------------------ helpers
    def initial_fk(self) -> tuple[Tensor, Tensor]:
        """World joint rotations and positions (R,16,3,3), (R,16,3) at the generated pose."""
        pose = torch.cat([self.go0[:, None], self.hp0.view(-1, 15, 3)], 1)
        return forward_kinematics(axis_angle_to_matrix(pose), self.rest_j, self.tr0)

    def to_object(self, points: Tensor, frames: Tensor, R: Tensor | None = None,
                  t: Tensor | None = None) -> Tensor:
        """World points (P,3) -> the object frame of (sequence, frame) indices ``frames``
        (P,); or slot lines (Rt,N,3) with ``frames`` (Rt,). ``R`` (F,3,3) / ``t`` (F,3):
        world-from-object poses (default: the generated ones)."""
        R = self.obj_R0 if R is None else R
        t = self.obj_t0 if t is None else t
        R, t = R.index_select(0, frames), t.index_select(0, frames)
        if points.dim() == 3:
            return torch.bmm(points - t[:, None], R)
        return ((points - t)[:, None] @ R)[:, 0]

    def to_object_cm(self, points: Tensor, frames: Tensor, R: Tensor | None = None,
                     t: Tensor | None = None) -> Tensor:
        """:meth:`to_object` of slot lines (Rt,N,3), component-major: (3, Rt*N), the layout
        of :meth:`SDFBank.value_grad_cm` (one batched matmul writes it row by row)."""
        R = self.obj_R0 if R is None else R
        t = self.obj_t0 if t is None else t
        R, t = R.index_select(0, frames), t.index_select(0, frames)
        p = torch.bmm(R.transpose(1, 2), (points - t[:, None]).transpose(1, 2))
        return p.transpose(0, 1).reshape(3, -1)                                  # (3,Rt*N)

    # ------------------------------------------------------------------ vertices watched
    def fill(self, sl: Slots) -> Slots:
        """Attach skinning weights and bases (and start positions for 'lbs') to slots."""
        V = self.num_vertices     # flat index_select: ~4x faster than x[rows, verts] here
        tv = (self.row_track.index_select(0, sl.rows)[:, None] * V + sl.verts).reshape(-1)
        sl.weights = self.all_weights.view(-1, 16).index_select(0, tv).view(*sl.verts.shape, 16)
        rv = (sl.rows[:, None] * V + sl.verts).reshape(-1)
        if self.kind == "dqs":
            sl.base = self.base_v.reshape(-1, 3).index_select(0, rv).view(*sl.verts.shape, 3)
        else:
            sl.v0 = self.v0.reshape(-1, 3).index_select(0, rv).view(*sl.verts.shape, 3)
            sl.base = unpose_lbs(self._params0, sl.rows, sl.weights, sl.v0)
        return sl

    def keypoints(self, params: Tensor, pos: Tensor) -> Tensor:
        """(R,21,3) world keypoints: the 16 joint positions ``pos`` and the 5 fingertips."""
        tips = skin_slots(self.kind, params, self.tips.rows, self.tips.weights, self.tips.base)
        return torch.cat([pos, tips], 1)

    def _setup(self, v0: Tensor, base_v: Tensor) -> None:
        dev = self.device
        R = self.num_rows
        self.v0, self.base_v = v0, base_v
        track_rig = [self.rigs[side] for _, side in self.tracks]
        self.all_weights = torch.stack([r.weights for r in track_rig])        # (tr,V,16)
        self.num_vertices = int(self.all_weights.shape[1])
        R_w, pos = self.initial_fk()
        self._params0 = (joint_params("lbs", R_w, pos, self.rest_j) if self.kind == "lbs"
                         else None)
        params0 = joint_params(self.kind, R_w, pos, self.rest_j)
        # smoothness: the rig's smooth vertices on every row (the 5 tips first)
        S = min(len(x.smooth_ids) for x in track_rig)
        sm = torch.stack([x.smooth_ids[:S] for x in track_rig])[self.row_track]   # (R,S)
        ones = lambda n: torch.ones(R, n, device=dev)                             # noqa: E731
        self.smooth = self.fill(Slots(torch.arange(R, device=dev), sm, ones(S)))
        self.tips = self.fill(Slots(torch.arange(R, device=dev), sm[:, :5], ones(5)))
        with torch.no_grad():
            xs = skin_slots(self.kind, params0, self.smooth.rows, self.smooth.weights,
                            self.smooth.base)
            self.track0 = torch.cat([pos, xs], 1) * 1e3                    # (R,16+S,3) mm
            kp = torch.cat([pos, xs[:, :5]], 1)
        # contact rows: held rows whose regions come within reach at the start, and (keep_depth)
        # every row whose regions reach d <= -keep_depth (it keeps the contact it has)
        touch = self.cfg.keep_depth is not None
        self.contact_rows = torch.cat([torch.nonzero((self.row_track == t) & (
            self.row_held | touch)).flatten() for t in range(len(self.tracks))])
        self.pen, contact, dmin, depth = select(self, params0, kp, self.obj_R0, self.obj_t0)
        keep = self.contact_rows[((dmin < self.cfg.contact_reach) & self.row_held[
            self.contact_rows]) | (touch & (dmin <= -(self.cfg.keep_depth or 0.0)))]
        self.contact_rows = keep
        # the penetration hinge's margin per row (contact_penetration_margin on contact rows)
        self.row_margin = torch.full((self.num_rows,), self.cfg.penetration_margin, device=dev)
        if self.cfg.contact_penetration_margin is not None:
            self.row_margin[keep] = self.cfg.contact_penetration_margin
        self.contact = contact.take(torch.isin(contact.rows, keep))
        self.contact_knots = torch.zeros(self.num_knots, dtype=torch.bool, device=dev)
        self.contact_knots[self.row_knots[0][keep]] = True   # the two knots of each contact row
        self.contact_knots[self.row_knots[1][keep]] = True
        d0 = None                 # the contact slots' distances at the generated pose
        if len(self.contact):
            with torch.no_grad():
                d0 = sdf_of_slots(self, self.contact, self.contact.x_ref, self.obj_R0,
                                  self.obj_t0)
                d0 = torch.where(self.contact.mask > 0, d0, torch.inf)
        self.row_contact_k = self._contact_counts(self.contact, d0)
        self._contact_weights(depth)
        self.keep = self._kept_contact(self.contact, d0)
        self.hh = hand_hand_slots(self, params0, kp)
        self._reference(params0, R_w, pos)

    def _contact_counts(self, contact: Slots, d: Tensor | None) -> Tensor:
        """(R,) long: each row's k, the region vertices its contact term pulls: the generated
        hand's watched region vertices within ``contact_margin`` (or inside; ``d`` (Rc,N) their
        distances, inf for padding), clamped to [``contact_vertices``,
        ``contact_vertices_max``]; ``contact_vertices`` everywhere when the maximum is 0."""
        cfg = self.cfg
        k = torch.full((self.num_rows,), cfg.contact_vertices, dtype=torch.long,
                       device=self.device)
        if cfg.contact_vertices_max <= cfg.contact_vertices or not len(contact):
            return k
        n = (d < cfg.contact_margin).sum(1)
        k[contact.rows] = n.clamp(cfg.contact_vertices, cfg.contact_vertices_max)
        return k

    def _contact_weights(self, depth: Tensor) -> None:
        """``row_contact_w`` (R,): the contact term's weight per row, ``w_contact``, or
        ``w_contact_shallow`` on rows whose deepest vertex is at most ``shallow_depth`` inside
        (``depth`` (R,) m, at the last selection: the weight is constant between two, as the
        watched vertices are)."""
        cfg = self.cfg
        w = torch.full((self.num_rows,), cfg.w_contact, device=self.device)
        if cfg.w_contact_shallow is not None:
            w = torch.where(depth <= cfg.shallow_depth, cfg.w_contact_shallow, w)
        self.row_contact_w = w

    def _kept_contact(self, contact: Slots, d: Tensor | None) -> Slots:
        """Of each contact row's watched region vertices at the generated pose (distances
        ``d`` (Rc,N), inf for padding), the ``keep_contact_vertices`` closest that are within
        ``contact_margin`` of the object (or inside it): the contact the generated hand has,
        held at the surface when the hand is pushed out (a fixed set: re-skinned exactly at
        every refresh)."""
        n, dev = self.cfg.keep_contact_vertices, self.device
        z = torch.zeros(0, dtype=torch.long, device=dev)
        if not n or not len(contact):
            return self.fill(make_slots(z, z, x=torch.zeros(0, 3, device=dev))[0])
        with torch.no_grad():
            near, idx = d.topk(min(n, d.shape[1]), dim=1, largest=False)
            ok = near < self.cfg.contact_margin
            rows = contact.rows[:, None].expand_as(idx)[ok]
            x = contact.x_ref.gather(1, idx[..., None].expand(-1, -1, 3))[ok]
            return self.fill(make_slots(rows, contact.verts.gather(1, idx)[ok], x=x)[0])

    def slot_sets(self) -> list[Slots]:
        """Every slot set the energy skins (penetration buckets, contact, smooth, tips,
        hand-hand)."""
        return [*self.pen, self.contact, self.keep, self.smooth, self.tips, self.hh]

    def _reference(self, params: Tensor, R_w: Tensor, pos: Tensor) -> None:
        with torch.no_grad():
            for sl in (self.smooth, self.tips, self.hh, self.keep):
                sl.x_ref = skin_slots(self.kind, params, sl.rows, sl.weights, sl.base)
            for sl in self.slot_sets():     # penetration / contact: exact from select()
                sl.z = outer_weights(sl.weights, sl.x_ref)
            self.ref = (R_w.detach(), pos.detach())

    def refresh(self, params: Tensor, R_w: Tensor, pos: Tensor, oR: Tensor, ot: Tensor) -> None:
        """At the current pose (``params`` from :func:`joint_params`, joints ``R_w`` / ``pos``,
        object poses ``oR`` / ``ot``): choose the watched vertices again (:func:`select`) and
        the contact rows' weights (:meth:`_contact_weights`), and make the current pose the
        reference of :func:`skin_relative` (exact positions)."""
        with torch.no_grad():
            kp = self.keypoints(params, pos)
            self.pen, self.contact, _, depth = select(self, params, kp, oR, ot)
            self._contact_weights(depth)
            if len(self.tracks) > len(self.seqs):   # two hands somewhere: they may have met
                self.hh = hand_hand_slots(self, params, kp)
            self._reference(params, R_w, pos)
