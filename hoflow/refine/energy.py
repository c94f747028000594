"""The refinement energy, term by term, per sequence (lengths in mm, angles in radians, every
term a sum per frame averaged over the sequence's frames).

With ``d`` the signed distance of a hand vertex to the object (from its SDF lattice, negative
inside) and ``c`` the correction of a tracked point (joint or smoothness vertex) from the
generated motion:

* ``penetration``  ``w_penetration * sum_v relu(m - d_v)^2`` over the hand vertices near the
  object, ``m`` = ``penetration_margin`` (``contact_penetration_margin`` on the contact term's
  rows, when set);
* ``contact``      on held frames, for each hand within reach (and on any frame where the
  generated hand's regions reach ``d <= -keep_depth``): the ``k`` region vertices (pads,
  palm) with the smallest ``d``, ``w * sum relu(d - contact_margin)^2`` (``w`` per row:
  ``w_contact``, or ``w_contact_shallow`` on rows at most ``shallow_depth`` inside the
  object at the last re-selection, :meth:`~hoflow.refine.batch.Batch.refresh`); only the
  closest few, so the grasp closes where it already nearly touches and is not flattened
  onto the surface (``k`` = ``contact_vertices``, or per row as many as the generated hand
  has within ``contact_margin``, up to ``contact_vertices_max``: a generated wrap grasp
  keeps its wrap, a hand resting on a few pads is not dragged); and
  (``keep_contact_vertices``, off by default) ``w_keep * sum relu(d - contact_margin -
  penetration_margin)^2`` over the region vertices the generated hand had within
  ``contact_margin`` on those rows (a fixed set);
* ``hand_hand``    two hands: ``w_hand_hand * sum relu(hand_hand_margin - (|v - segment| -
  radius))^2``, one hand's vertices against the other's bone capsules, both ways (the pairs
  chosen again at every re-selection);
* ``velocity``     ``w_velocity * sum |c_{t+1} - c_t|^2`` and ``acceleration``
  ``w_acceleration * sum |c_{t+1} - 2 c_t + c_{t-1}|^2``: the correction changes smoothly,
  so the generated motion's own dynamics stay and the fix does not flicker;
* ``prior``        ``w_transl |dt|^2 + w_orient |d global_orient|^2 + w_pose |d hand_pose|^2``;
* ``joint_limits`` ``w_joint_limits * sum`` of the squared excursion of each hand-pose
  component outside the model's ``joint_limits`` box;
* ``object``       (object corrections on) ``w_object * (|dt_obj|^2 + 100 |dr_obj|^2)``.

Penetration, contact and hand-hand use surrogates with the exact value and a chosen gradient
(no autograd through the lattice lookup or the capsule distance): the SDF gradient, except
for vertices deep inside, which are pushed out toward their bone (:func:`_push_direction`).

Parameters are corrections at knots (linear in between), in mm-equivalent units (a
translation in mm; a wrist rotation in units of 1 mm at 0.1 m, a finger rotation of 1 mm at
0.05 m), so one step size fits all.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hoflow.config.refine import RefineConfig
from hoflow.hands.base import MANO_PARENTS
from hoflow.refine.batch import Batch
from hoflow.refine.rig import (CAPSULE_SEGMENTS, forward_kinematics, joint_params,
                               relative_transforms, skin_relative)
from hoflow.rotations import axis_angle_to_matrix

__all__ = ["Variables", "evaluate", "reselect", "TERMS", "ORIENT_SCALE", "POSE_SCALE",
           "OBJECT_SCALE"]

ORIENT_SCALE = 1e-3 / 0.1    # rad per parameter unit (1 mm at the fingertips, 0.1 m away)
POSE_SCALE = 1e-3 / 0.05     # rad per parameter unit (1 mm at 5 cm)
OBJECT_SCALE = 1e-3 / 0.1    # rad per parameter unit of the object rotation
TERMS = ("penetration", "contact", "hand_hand", "velocity", "acceleration", "prior",
         "joint_limits", "object")


class Variables:
    """The optimised corrections (zeros at the start), mm-equivalent units, at the knots
    (:func:`hoflow.refine.batch.knots`): ``go`` (K,3), ``hp`` (K,45), ``tr`` (K,3) hand
    knots; ``obj_r``, ``obj_t`` (Ko,3) object knots, applied on held frames only (object
    corrections on). Rows / frames interpolate linearly between their two knots."""

    def __init__(self, batch: Batch, object_corrections: bool):
        z = lambda *s: torch.zeros(*s, device=batch.device, requires_grad=True)  # noqa: E731
        k = batch.num_knots
        self.go, self.hp, self.tr = z(k, 3), z(k, 45), z(k, 3)
        ko = batch.num_object_knots
        self.obj_r = z(ko, 3) if object_corrections else None
        self.obj_t = z(ko, 3) if object_corrections else None

    def tensors(self) -> list[Tensor]:
        """The leaf tensors the optimiser updates."""
        return [x for x in (self.go, self.hp, self.tr, self.obj_r, self.obj_t) if x is not None]

    @staticmethod
    def _at(values: Tensor, knots: tuple[Tensor, Tensor, Tensor]) -> Tensor:
        left, right, a = knots
        return (values.index_select(0, left) * (1 - a)[:, None]
                + values.index_select(0, right) * a[:, None])

    def rows(self, b: Batch) -> tuple[Tensor, Tensor, Tensor]:
        """Per-row corrections (R,3), (R,45), (R,3) in parameter units."""
        return (self._at(self.go, b.row_knots), self._at(self.hp, b.row_knots),
                self._at(self.tr, b.row_knots))

    def pose(self, b: Batch) -> tuple[Tensor, Tensor, Tensor]:
        """global_orient (R,3), hand_pose (R,45) radians, transl (R,3) metres (effective)."""
        go, hp, tr = self.rows(b)
        return b.go0 + go * ORIENT_SCALE, b.hp0 + hp * POSE_SCALE, b.tr0 + tr * 1e-3

    def object_pose(self, b: Batch) -> tuple[Tensor, Tensor]:
        """World-from-object rotation (F,3,3) and translation (F,3) per (sequence, frame)."""
        if self.obj_r is None:
            return b.obj_R0, b.obj_t0
        held = b.frame_held[:, None].float()
        r = self._at(self.obj_r, b.frame_knots) * held
        t = self._at(self.obj_t, b.frame_knots) * held
        return axis_angle_to_matrix(r * OBJECT_SCALE) @ b.obj_R0, b.obj_t0 + t * 1e-3


def reselect(b: Batch, x: Variables) -> None:
    """At the current corrections (no gradient): choose the watched vertices again and
    re-skin them exactly (:meth:`Batch.refresh`)."""
    with torch.no_grad():
        go, hp, tr = x.pose(b)
        rot = axis_angle_to_matrix(torch.cat([go[:, None], hp.view(-1, 15, 3)], 1))
        R_w, pos = forward_kinematics(rot, b.rest_j, tr)
        oR, ot = x.object_pose(b)
        b.refresh(joint_params(b.kind, R_w, pos, b.rest_j), R_w, pos, oR, ot)


def _per_seq(values: Tensor, seq: Tensor, n: int) -> Tensor:
    return torch.zeros(n, dtype=values.dtype, device=values.device).index_add_(0, seq, values)


def _distances(b: Batch, sl, p: Tensor) -> tuple[Tensor, Tensor]:
    """Signed distances (Rt,N) metres and their gradient (Rt,N,3) (constants) of
    object-frame slot positions ``p`` (Rt,N,3). Looked up component-major (``p`` from
    :func:`~hoflow.refine.rig.skin_relative` is a (Rt,3,N) array seen transposed, so the
    layout costs one copy of whole rows), and the gradient is laid out as ``p``."""
    Rt, N = p.shape[:2]
    obj = b.row_obj.index_select(0, sl.rows)[:, None].expand(Rt, N).reshape(-1)
    d, g = b.bank.value_grad_cm(p.detach().permute(2, 0, 1).reshape(3, -1), obj)
    return d.view(Rt, N), g.view(3, Rt, N).permute(1, 0, 2).contiguous().transpose(1, 2)


def _hinge_energy(hinge: Tensor, p: Tensor, direction: Tensor) -> Tensor:
    """sum over the last axis of ``hinge^2`` (a constant (Rt,N), mm) whose gradient w.r.t.
    ``p`` (Rt,N,3, m) is ``2 hinge * 1e3 * direction``: the value of the hinge energy with
    the gradient taken along ``direction`` (the SDF gradient, or a corrected one)."""
    lin = ((p - p.detach()) * direction).sum(-1) * 1e3
    return (hinge ** 2 + 2.0 * hinge * lin).sum(-1)


# parent of each of the 21 keypoints (16 joints, then the tips of thumb, index, middle,
# ring, pinky)
_KP_PARENT = tuple(MANO_PARENTS) + (15, 3, 6, 12, 9)


def _chains(parents: tuple[int, ...]) -> torch.Tensor:
    """(K, L) each keypoint, its parent, ... up to the root, padded with the root (0); the
    last column is the root for every keypoint."""
    rows = []
    for k in range(len(parents)):
        c = [k]
        while parents[c[-1]] >= 0:
            c.append(parents[c[-1]])
        rows.append(c)
    L = max(map(len, rows)) + 1
    return torch.tensor([c[:-1] + [0] * (L - len(c) + 1) for c in rows])


_KP_CHAIN = _chains(_KP_PARENT)


def _push_direction(b: Batch, sl, kp: Tensor, d_kp: Tensor, p: Tensor, d: Tensor, g: Tensor
                    ) -> Tensor:
    """(mask (Rt,N), directions (Rt,N,3)): where and along which direction (object frame)
    a watched vertex is pushed out instead of its SDF gradient; ``kp``
    (R,21,3) keypoints in each row's object frame and their distances ``d_kp`` (R,21); ``p``
    (Rt,N,3) object-frame positions with distances ``d`` and SDF gradients ``g``.

    Near the surface the SDF gradient ``g`` is right. Deeper it may point the wrong way: past
    the middle of a thin wall the nearest surface is the far one, and the vertices of one
    finger would be pushed to both sides. So, for a vertex inside the object:

    * its bone point (the closest point of its bone segment at rest, carried along) is
      outside: toward the bone point, whenever ``g`` points away from it;
    * the bone point is inside too (a finger or the palm is buried): the SDF gradient at the
      bone point, one direction for the whole bone; but when that gradient leads away from
      the first keypoint up the kinematic chain that is outside (the bone is past the middle
      of a thin wall, e.g. a finger in a mug's wall), toward that keypoint instead (the
      finger backs out the way it came in, bending back toward its base).
    """
    mask = torch.zeros_like(d, dtype=torch.bool)
    line, col = torch.nonzero((d < 0) & (sl.mask > 0), as_tuple=True)     # inside vertices
    if not len(line):
        return mask, g
    i0, i1, frac = (t[line, col] for t in sl.bone)
    rows = sl.rows[line]
    unit = lambda v: v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)    # noqa: E731
    x = p[line, col].detach()
    bone = kp[rows, i0] + frac[:, None] * (kp[rows, i1] - kp[rows, i0])    # (n,3)
    to_bone = unit(bone - x)
    gi = g[line, col]
    bone_d, bone_g = b.bank.value_grad(bone, b.row_obj[rows])
    # first keypoint outside up the chain (itself when outside; else the wrist)
    chain = _KP_CHAIN.to(b.device)[i0]                                      # (n,L)
    out_ = d_kp[rows[:, None], chain] > 0
    out_[:, -1] = True                                                      # the wrist
    anc = chain.gather(1, out_.int().argmax(1, keepdim=True))[:, 0]         # (n,)
    anc_out = d_kp[rows, anc] > 0
    to_anchor = unit(kp[rows, anc] - x)
    out = torch.where(((bone_d > 0) & ((gi * to_bone).sum(-1) < 0))[:, None], to_bone, gi)
    buried = bone_d <= 0
    # buried: the SDF gradient at the bone point (one direction for the whole bone), unless
    # it leads away from the outside keypoint (the far side of a thin wall)
    away = anc_out & ((bone_g * (kp[rows, anc] - bone)).sum(-1) < 0)
    out = torch.where((buried & away)[:, None], to_anchor, out)
    out = torch.where((buried & ~away)[:, None], bone_g, out)
    g = g.clone()
    g[line, col] = out
    mask[line, col] = (out - gi).abs().sum(-1) > 0
    return mask, g


def _hand_hand(b: Batch, X: Tensor, kp: Tensor, cfg: RefineConfig, S: int
               ) -> tuple[Tensor, Tensor]:
    """Per-sequence hand-hand energy of the watched vertices ``X`` (Rh,N,3) of one hand
    against the bone capsules (joints + tips ``kp`` (R,21,3)) of the other, and each slot
    line's largest violation of ``hand_hand_margin`` (Rh,) mm."""
    sl = b.hh
    seg = torch.as_tensor(CAPSULE_SEGMENTS, device=b.device)
    ra = sl.other
    cap = sl.bone[0]                                                         # (Rh,N,K)
    Rh, N, K = cap.shape
    flat = kp.reshape(-1, 3)
    base = (ra * kp.shape[1])[:, None, None]
    # endpoints by flat index_select (4x faster than kp[rows, ids] here, and its backward
    # an index_add): all K capsules without a gradient, the nearest one with it
    ends = lambda ids, src: src.index_select(0, (base + ids).reshape(-1)).view(  # noqa: E731
        *ids.shape, 3)
    line = torch.arange(Rh, device=b.device)[:, None, None]
    radius = torch.stack([b.rigs[side].capsule_radius for _, side in b.tracks]
                         )[b.row_track[ra]]                                  # (Rh,C)
    with torch.no_grad():
        a, c = ends(seg[cap, 0], flat.detach()), ends(seg[cap, 1], flat.detach())  # (Rh,N,K,3)
        ab = c - a
        t = (((X[:, :, None] - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0, 1)
        diff = X[:, :, None] - a - t[..., None] * ab
        dist = diff.norm(dim=-1) - radius[line, cap]                          # (Rh,N,K)
        k = dist.argmin(-1, keepdim=True)
        d = dist.gather(-1, k)[..., 0]
        u = diff.gather(2, k[..., None].expand(-1, -1, -1, 3))[:, :, 0]
        u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        tk = t.gather(-1, k)[..., 0]
        hinge = torch.relu(cfg.hand_hand_margin * 1e3 - d * 1e3) * sl.mask
        capk = cap.gather(-1, k)                                             # (Rh,N,1)
    ak, ck = ends(seg[capk, 0], flat)[:, :, 0], ends(seg[capk, 1], flat)[:, :, 0]
    # d(distance) = u . (dX - (1 - t) da - t dc): the vertex and the capsule are pushed apart
    lin = ((X - X.detach()) - (1 - tk)[..., None] * (ak - ak.detach())
           - tk[..., None] * (ck - ck.detach()))
    e = (hinge ** 2 - 2.0 * hinge * (lin * u).sum(-1) * 1e3).sum(1)
    return _per_seq(e, b.row_seq.index_select(0, sl.rows), S), hinge.max(1).values


def evaluate(b: Batch, x: Variables, cfg: RefineConfig, stats: bool = False,
             parity: int | None = None, need: bool = False) -> dict[str, Tensor]:
    """Weighted energy terms per sequence, each (S,), per frame (averaged over the sequence's
    frames), their 'total', and 'objective': the same sum over frames instead of averaged
    (what the optimiser minimises: a knot's gradient then does not depend on the sequence's
    length, which the Adam ``eps`` floor relies on), 'max_penetration_mm' (deepest vertex
    among those watched, of the frames evaluated), 'depth_sum_mm' (the watched vertices'
    depths inside the object summed per frame, mean over frames: a proxy of the
    intersection volume), 'max_contact_gap_mm' (largest k-th
    smallest region distance of a held hand-frame). ``need``: also 'row_need_mm' (R,), per
    row the largest distance a watched vertex still has to travel (past the penetration,
    contact or hand-hand margin; of the rows evaluated). ``stats``: also 'contact_gap_mm' (mean over
    held hand-frames within reach of the k-th smallest region distance, 0 when touching).
    ``parity`` 0 / 1: the penetration term on the even / odd frames only, doubled (a step of
    the optimiser then costs about half; neighbouring frames share knots, so alternating
    steps see nearly the same gradient); None: every frame.

    Penetration and contact use the lattice's value and gradient directly (a surrogate with
    the same value and gradient: no autograd through the lookup). A vertex inside the object
    whose SDF gradient points away from its bone point (it is past the middle of a thin
    wall, where the nearest surface is the far one) is pushed toward its bone point instead:
    back out the side the hand came in from, not through the wall."""
    S = b.num_seqs
    frames = torch.bincount(b.frame_seq, minlength=S).float()
    go, hp, tr = x.pose(b)
    rot = axis_angle_to_matrix(torch.cat([go[:, None], hp.view(-1, 15, 3)], 1))
    R_w, pos = forward_kinematics(rot, b.rest_j, tr)
    rel = relative_transforms(R_w, pos, *b.ref)                               # (R,64,3)
    oR, ot = x.object_pose(b)
    Rr, tr_o = oR.index_select(0, b.row_objframe), ot.index_select(0, b.row_objframe)  # per row
    # the same motion composed with the row's world -> object change of frame
    e3 = torch.zeros(64, 1, device=b.device)
    e3[3::4] = 1.0
    rel_obj = torch.bmm(rel - e3 * tr_o[:, None], Rr)
    skin = lambda sl: skin_relative(rel, sl.rows, sl.z)                       # noqa: E731
    skin_obj = lambda sl: skin_relative(rel_obj, sl.rows, sl.z)               # noqa: E731
    out: dict[str, Tensor] = {}
    zero = torch.zeros(S, device=b.device)
    row_need = torch.zeros(b.num_rows, device=b.device)

    def note_need(rows: Tensor, worst: Tensor) -> None:     # (Rt,) rows, (Rt,) mm
        if need:
            row_need.scatter_reduce_(0, rows, worst.detach(), "amax")
    Xs = skin(b.smooth)                                                       # (R,S,3)
    kp = torch.cat([pos, Xs[:, :5]], 1)                      # joints + tips (R,21,3)
    # -- penetration (rows in buckets of similar length)
    pen, depth_max, depth_sum = zero, None, zero
    kp_o = d_kp = None
    for i, sl in enumerate(b.pen):
        if not len(sl) or (parity is not None and i != parity):
            continue
        p = skin_obj(sl)
        d, g = _distances(b, sl, p)
        seq = b.row_seq.index_select(0, sl.rows)
        with torch.no_grad():
            if sl.push is None:     # corrected directions: once per refresh
                if kp_o is None:
                    kp_o = torch.bmm(kp - tr_o[:, None], Rr)
                    d_kp = b.bank.value_grad_cm(
                        b.to_object_cm(kp, b.row_objframe, oR, ot),
                        b.row_obj.repeat_interleave(kp.shape[1]), gradient=False)[0].view(
                            len(kp), -1)
                sl.push = _push_direction(b, sl, kp_o, d_kp, p, d, g)
            mask, direction = sl.push
            g = torch.where(mask[..., None], direction, g)
            margin = b.row_margin.index_select(0, sl.rows)[:, None]
            hinge = torch.relu(margin * 1e3 - d * 1e3) * sl.mask
            note_need(sl.rows, hinge.max(1).values)
            inside = torch.relu(-d * 1e3) * sl.mask
            depth = inside.max(1).values
            depth_sum = depth_sum + _per_seq(inside.sum(1), seq, S)
            m = torch.zeros(S, device=b.device).scatter_reduce(0, seq, depth,
                                                               "amax")
            depth_max = m if depth_max is None else torch.maximum(depth_max, m)
        pen = pen + _per_seq(_hinge_energy(hinge, p, -g), seq, S)
    out["penetration"] = cfg.w_penetration * pen * (1.0 if parity is None else 2.0)
    # -- contact: the k closest watched region vertices of each held hand-frame
    near = None
    if len(b.contact):
        sl = b.contact
        p = skin_obj(sl)
        d, g = _distances(b, sl, p)
        k = min(max(cfg.contact_vertices, cfg.contact_vertices_max), d.shape[1])
        with torch.no_grad():
            idx = d.topk(k, dim=1, largest=False).indices                    # (Rc,k)
            near = d.gather(1, idx) * 1e3
            # each row's own k (contact_vertices_max): the columns past it are not pulled
            kr = b.row_contact_k.index_select(0, sl.rows).clamp_max(k)
            on = torch.arange(k, device=b.device)[None] < kr[:, None]
            hinge = torch.relu(near - cfg.contact_margin * 1e3) * on
            note_need(sl.rows, hinge.max(1).values)
            near = near.gather(1, (kr - 1)[:, None])                          # the k-th
            gi = g.gather(1, idx[..., None].expand(-1, -1, 3))
        pi = p.gather(1, idx[..., None].expand(-1, -1, 3))
        e = _hinge_energy(hinge, pi, gi)
        if cfg.w_contact_shallow is None:       # one weight (summed first, as it always was)
            out["contact"] = cfg.w_contact * _per_seq(e, b.row_seq.index_select(0, sl.rows), S)
        else:
            out["contact"] = _per_seq(e * b.row_contact_w.index_select(0, sl.rows),
                                      b.row_seq.index_select(0, sl.rows), S)
    else:
        out["contact"] = zero
    if len(b.keep):     # the generated hand's own contact, kept within the margin
        sl = b.keep
        p = skin_obj(sl)
        d, g = _distances(b, sl, p)
        # (+ penetration_margin: the push out to that margin does not pull them back)
        reach = (cfg.contact_margin + cfg.penetration_margin) * 1e3
        hinge = torch.relu(d * 1e3 - reach) * sl.mask
        out["contact"] = out["contact"] + cfg.w_keep * _per_seq(
            _hinge_energy(hinge, p, g), b.row_seq.index_select(0, sl.rows), S)
    # -- smoothness of the correction: joints and the smooth vertices (every row, in order)
    corr = torch.cat([pos, Xs], 1) * 1e3 - b.track0
    vel = corr[1:] - corr[:-1]
    ok1 = b.next_ok[:-1]
    ev = (vel ** 2).sum((1, 2)) * ok1
    out["velocity"] = cfg.w_velocity * _per_seq(ev, b.row_seq[:-1], S)
    acc = vel[1:] - vel[:-1]
    ea = (acc ** 2).sum((1, 2)) * (ok1[1:] & ok1[:-1])
    out["acceleration"] = cfg.w_acceleration * _per_seq(ea, b.row_seq[1:-1], S)
    # -- hand-hand: one hand's vertices against the other's nearest capsules (a surrogate:
    # value and gradient of the capsule distance, w.r.t. the vertex and both end points)
    if len(b.hh):
        e_hh, worst = _hand_hand(b, skin(b.hh), kp, cfg, S)
        out["hand_hand"] = cfg.w_hand_hand * e_hh
        note_need(b.hh.rows, worst)
        note_need(b.hh.other, worst)
    else:
        out["hand_hand"] = zero
    # -- prior and joint limits
    cgo, chp, ctr = x.rows(b)
    prior = (cfg.w_transl * (ctr ** 2).sum(1)
             + cfg.w_orient * ((cgo * ORIENT_SCALE) ** 2).sum(1)
             + cfg.w_pose * ((chp * POSE_SCALE) ** 2).sum(1))
    out["prior"] = _per_seq(prior, b.row_seq, S)
    q = hp.view(-1, 15, 3)
    ex = torch.relu(q - b.limits[..., 1]) + torch.relu(b.limits[..., 0] - q)
    out["joint_limits"] = cfg.w_joint_limits * _per_seq((ex ** 2).sum((1, 2)), b.row_seq, S)
    if x.obj_r is not None:
        held = b.frame_held.float()
        r = Variables._at(x.obj_r, b.frame_knots)
        t = Variables._at(x.obj_t, b.frame_knots)
        eo = (t ** 2).sum(1) + 100 * ((r * OBJECT_SCALE) ** 2).sum(1)
        out["object"] = cfg.w_object * _per_seq(eo * held, b.frame_seq, S)
    else:
        out["object"] = zero
    out["objective"] = sum(out[k] for k in TERMS)     # summed over frames: what is minimised
    out = {k: v if k == "objective" else v / frames for k, v in out.items()}
    out["total"] = sum(out[k] for k in TERMS)
    out["max_penetration_mm"] = zero if depth_max is None else depth_max
    out["depth_sum_mm"] = depth_sum / frames * (1.0 if parity is None else 2.0)
    out["max_contact_gap_mm"] = zero if near is None else zero.scatter_reduce(
        0, b.row_seq[b.contact.rows], torch.relu(near[:, -1]), "amax")
    if need:
        out["row_need_mm"] = row_need
    if stats:
        with torch.no_grad():
            gap = zero
            if near is not None:
                cnt = torch.bincount(b.row_seq[b.contact.rows], minlength=S).clamp_min(1)
                gap = _per_seq(torch.relu(near[:, -1]), b.row_seq[b.contact.rows], S) / cnt
            out["contact_gap_mm"] = gap
    return out
