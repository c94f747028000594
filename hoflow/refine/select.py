"""Which vertices each energy term watches: padded row-by-row :class:`Slots`, chosen at the
current pose without skinning every vertex of every frame.

* **cull** (:func:`near_segments`): the SDF at 9 points along each of the hand's 23 bone
  segments, minus the segment's outer radius (its farthest vertex, + 5 mm) and half the
  sample spacing, is a lower bound of the signed distance of every vertex of that segment
  (an SDF changes at most 1:1 with position). Only vertices of segments whose bound is
  below ``penetration_band`` are skinned;
* **penetration**: of those, the vertices within ``penetration_band`` of the object;
* **contact**: on contact rows (held frames where the hand's regions come within
  ``contact_reach``), the ``max(2k, k_max + k / 2, 24)`` region vertices closest to the
  object (k = ``contact_vertices``, k_max = ``contact_vertices_max``).

Selection runs at the start and every ``reselect_every`` steps (no gradient).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from hoflow.refine.rig import CAPSULE_SEGMENTS, skin_slots

__all__ = ["Slots", "make_slots", "vertex_bounds", "segment_samples", "sample_bounds",
           "bound_constants", "select", "SEGMENT_SAMPLES"]

SEGMENT_SAMPLES = 9
_SKIN_SLACK = 0.004    # m: how far skinning may move a vertex from its rest bone distance


@dataclass
class Slots:
    """The vertices one term watches, laid out row by row (padded to the longest line; a
    long row may take several lines, see :func:`make_slots`): ``rows`` (Rt,) batch rows, ``verts`` (Rt,N) vertex ids, ``mask`` (Rt,N) float (0 =
    padding), ``weights`` (Rt,N,16), ``base`` (Rt,N,3) skinning input, ``v0`` (Rt,N,3) start
    positions (world, m, 'lbs' only); ``other`` (Rt,) the other hand's row (hand-hand slots);
    ``bone`` (penetration slots): each vertex's bone segment as keypoint ids (Rt,N) x 2 and
    the fraction along it (Rt,N) of its bone point; ``x_ref`` (Rt,N,3) exact world positions
    at the last refresh and ``z`` (Rt,64,N) their :func:`hoflow.refine.rig.outer_weights`
    (the input of :func:`hoflow.refine.rig.skin_relative`); ``push``: the corrected push-out
    directions of the penetration slots, (mask (Rt,N), directions (Rt,N,3)), worked out at
    the first evaluation after a refresh and kept until the next."""

    rows: Tensor
    verts: Tensor
    mask: Tensor
    weights: Tensor | None = None
    base: Tensor | None = None
    v0: Tensor | None = None
    other: Tensor | None = None
    bone: tuple | None = None
    x_ref: Tensor | None = None
    z: Tensor | None = None
    push: tuple | None = None

    def __len__(self) -> int:
        return int(self.rows.numel())

    def take(self, lines: Tensor) -> "Slots":
        """The slot lines ``lines`` (bool (Rt,) or indices)."""
        pick = lambda t: None if t is None else t[lines]    # noqa: E731
        return Slots(self.rows[lines], self.verts[lines], self.mask[lines], pick(self.weights),
                     pick(self.base), pick(self.v0), pick(self.other),
                     None if self.bone is None else tuple(t[lines] for t in self.bone),
                     pick(self.x_ref), pick(self.z))


_LINE_COST = 64    # a slot line's fixed cost (its row's 64x3 transform), in slots


def line_width(counts: Tensor) -> int:
    """The line width that lays out rows of ``counts`` pairs most cheaply: each row split into
    lines of at most that many slots, a line costing its padded width + :data:`_LINE_COST`
    (one long row no longer pads every line of its set to its length)."""
    c = counts.double()
    best, width = None, int(counts.max())
    for w in (16, 24, 32, 48, 64, 96, 128, 192, 256):
        if w >= width:
            break
        cost = float(torch.ceil(c / w).sum()) * (w + _LINE_COST)
        if best is None or cost < best[0]:
            best = (cost, w)
    full = len(c) * (width + _LINE_COST)
    return width if best is None or full <= best[0] else best[1]


def make_slots(r: Tensor, v: Tensor, buckets: int = 1, x: Tensor | None = None,
               groups: Tensor | None = None, split_rows: bool = False) -> list[Slots]:
    """(P,) row and vertex ids of pairs (any order) -> padded :class:`Slots`, rows split in
    ``buckets`` groups of similar length (less padding), or by ``groups`` (a group id per
    batch row: one Slots per id 0, 1, ...); ``x`` (P,3): the pairs' exact positions, laid
    out as ``x_ref``. ``split_rows``: a row may take several lines (of :func:`line_width`
    slots), for terms that sum over vertices (not the contact term, which ranks a row's)."""
    dev = r.device
    if r.numel() == 0:
        z = torch.zeros(0, dtype=torch.long, device=dev)
        n = 1 if groups is None else int(groups.max()) + 1
        return [Slots(z, z[:, None], torch.zeros(0, 1, device=dev),
                      x_ref=torch.zeros(0, 1, 3, device=dev)) for _ in range(n)]
    key = r * (int(v.max()) + 1) + v
    if len(key) > 1 and not bool((key[1:] >= key[:-1]).all()):   # (nonzero's are in order)
        order = torch.argsort(key)
        r, v = r.index_select(0, order), v.index_select(0, order)
        x = None if x is None else x.index_select(0, order)
    rows, counts = torch.unique_consecutive(r, return_counts=True)
    start = torch.cumsum(counts, 0) - counts
    if split_rows:      # lines of at most w slots: (row, start, count) per line
        w = line_width(counts)
        n_lines = (counts + w - 1) // w
        k = torch.arange(int(n_lines.sum()), device=dev) - torch.repeat_interleave(
            torch.cumsum(n_lines, 0) - n_lines, n_lines)
        rows = torch.repeat_interleave(rows, n_lines)
        start = torch.repeat_interleave(start, n_lines) + k * w
        counts = torch.minimum(torch.repeat_interleave(counts, n_lines) - k * w,
                               torch.full_like(k, w))
    if groups is not None:
        gid = groups[rows]
        parts = [torch.nonzero(gid == k).flatten() for k in range(int(groups.max()) + 1)]
    else:
        parts = list(torch.tensor_split(torch.argsort(counts), min(buckets, len(rows))))
    out = []
    for part in parts:
        if not len(part):
            z = torch.zeros(0, dtype=torch.long, device=dev)
            out.append(Slots(z, z[:, None], torch.zeros(0, 1, device=dev),
                             x_ref=None if x is None else torch.zeros(0, 1, 3, device=dev)))
            continue
        part = part.sort().values
        c = counts[part]
        n = int(c.max())
        line = torch.repeat_interleave(torch.arange(len(part), device=dev), c)
        col = torch.arange(int(c.sum()), device=dev) - torch.repeat_interleave(
            torch.cumsum(c, 0) - c, c)
        src = torch.repeat_interleave(start[part], c) + col
        at = line * n + col                   # flat slot index (faster than [line, col])
        verts = torch.zeros(len(part) * n, dtype=torch.long, device=dev)
        mask = torch.zeros(len(part) * n, device=dev)
        verts[at] = v.index_select(0, src)
        mask[at] = 1.0
        sl = Slots(rows[part], verts.view(len(part), n), mask.view(len(part), n))
        if x is not None:
            xr = torch.zeros(len(part) * n, 3, device=dev)
            xr[at] = x.index_select(0, src)
            sl.x_ref = xr.view(len(part), n, 3)
        out.append(sl)
    return out


def segment_samples(kp: Tensor) -> tuple[Tensor, Tensor]:
    """:data:`SEGMENT_SAMPLES` points along each bone segment (R,C,F,3) of keypoints ``kp``
    (R,21,3), and half their spacing (R,C) (metres)."""
    seg = torch.as_tensor(CAPSULE_SEGMENTS, device=kp.device)
    a, c = kp[:, seg[:, 0]], kp[:, seg[:, 1]]                                  # (R,C,3)
    f = torch.linspace(0, 1, SEGMENT_SAMPLES, device=kp.device)
    pts = a[:, :, None] + f[:, None] * (c - a)[:, :, None]                     # (R,C,F,3)
    return pts, 0.5 * (c - a).norm(dim=-1) / (SEGMENT_SAMPLES - 1)


def bound_constants(rig) -> tuple[Tensor, Tensor, Tensor]:
    """Per vertex of a :class:`~hoflow.refine.rig.HandRig` (V,) each: its segment, the index
    (segment x :data:`SEGMENT_SAMPLES` + sample) of the sample nearest its bone point, and
    its squared rest radius; made once per rig (they are what :func:`sample_bounds` reads
    at every selection)."""
    c = getattr(rig, "_bound_constants", None)
    if c is None:
        k = (rig.vertex_fraction * (SEGMENT_SAMPLES - 1)).round().long()
        c = (rig.vertex_segment, rig.vertex_segment * SEGMENT_SAMPLES + k,
             rig.vertex_radius ** 2)
        rig._bound_constants = c
    return c


def sample_bounds(d: Tensor, half: Tensor, consts: tuple[Tensor, Tensor, Tensor]) -> Tensor:
    """(R,V) lower bounds of a 1-Lipschitz distance (an SDF, a distance to capsules) at every
    vertex, from its values ``d`` (R,C*F) at the samples of :func:`segment_samples` (spacing
    ``half`` (R,C)): a vertex lies within ``sqrt(radius^2 + half^2)`` (+ the skinning
    slack) of the sample nearest its bone point. ``consts``: :func:`bound_constants`, (V,)
    or per row (R,V)."""
    R = len(d)
    sid, sample, rad2 = consts
    ds = d.gather(1, sample.expand(R, -1))
    hh = half.gather(1, sid.expand(R, -1))
    return ds - torch.sqrt(rad2 + hh ** 2) - _SKIN_SLACK


def vertex_bounds(b, kp: Tensor, oR: Tensor, ot: Tensor) -> Tensor:
    """(R,V) lower bounds (metres) of every vertex's signed distance to the object, from
    the SDF at 9 points along each bone segment (see the module docstring). ``kp`` (R,21,3):
    joints + tips, world."""
    pts, half = segment_samples(kp)
    R, C = half.shape
    fr = b.row_objframe
    q = b.to_object_cm(pts.reshape(R, -1, 3), fr, oR, ot)
    obj = b.frame_obj[fr][:, None].expand(R, C * SEGMENT_SAMPLES).reshape(-1)
    d = b.bank.value_grad_cm(q, obj, gradient=False)[0]
    per_track = [bound_constants(b.rigs[s]) for _, s in b.tracks]
    if len({id(c) for c in per_track}) == 1:
        consts = per_track[0]
    else:
        consts = tuple(torch.stack(c).index_select(0, b.row_track) for c in zip(*per_track))
    return sample_bounds(d.view(R, C * SEGMENT_SAMPLES), half, consts)


def _bones(b, sl: Slots) -> Slots:
    seg = torch.as_tensor(CAPSULE_SEGMENTS, device=sl.rows.device)
    vs = torch.stack([b.rigs[s].vertex_segment for _, s in b.tracks])
    vf = torch.stack([b.rigs[s].vertex_fraction for _, s in b.tracks])
    tr = b.row_track[sl.rows][:, None]
    sid = vs[tr, sl.verts]
    sl.bone = (seg[sid, 0], seg[sid, 1], vf[tr, sl.verts])
    return sl


def _sdf(b, sl: Slots, X: Tensor, oR: Tensor, ot: Tensor) -> Tensor:
    fr = b.row_objframe.index_select(0, sl.rows)
    obj = b.frame_obj.index_select(0, fr)[:, None].expand(X.shape[:2]).reshape(-1)
    q = b.to_object_cm(X, fr, oR, ot)
    return b.bank.value_grad_cm(q, obj, gradient=False)[0].view(X.shape[:2])


def select(b, params: Tensor, kp: Tensor, oR: Tensor, ot: Tensor
           ) -> tuple[list[Slots], Slots, Tensor, Tensor]:
    """Penetration slots (two: rows of even and of odd frames) and contact slots, both with
    exact ``x_ref``, the minimum region distance (Rc,) of each contact row, and each row's
    depth (R,) (metres: its deepest vertex inside the object, 0 when none is), at the pose of
    ``params`` / ``kp`` (R,21,3) and object poses ``oR`` (F,3,3), ``ot`` (F,3); no gradient.

    On a contact row the penetration band is widened by the row's region distance: the
    contact term pulls that hand in by as much, and what it would push into the object must
    be watched from the start."""
    cfg, dev = b.cfg, b.device
    z = torch.zeros(0, dtype=torch.long, device=dev)
    cat = lambda xs, e: torch.cat(xs) if xs else e                           # noqa: E731
    with torch.no_grad():
        lb = vertex_bounds(b, kp, oR, ot)                                       # (R,V)
        # contact: the region vertices of the contact rows with the smallest bounds, skinned;
        # then the closest few
        m = max(2 * cfg.contact_vertices, cfg.contact_vertices_max + cfg.contact_vertices // 2,
                24)
        rows_c, verts_c, x_c, dmin = [], [], [], []
        for t_id, (_, side) in enumerate(b.tracks):
            rows = b.contact_rows[b.row_track[b.contact_rows] == t_id]
            if not len(rows):
                continue
            reg = b.rigs[side].regions
            # (unsorted: make_slots orders the pairs anyway; sorting took 2-3x as long)
            cand = reg[lb[rows][:, reg].topk(min(3 * m, len(reg)), dim=1, largest=False,
                                             sorted=False).indices]
            sl = b.fill(Slots(rows, cand, torch.ones(cand.shape, device=dev)))
            x = skin_slots(b.kind, params, sl.rows, sl.weights, sl.base)
            d = _sdf(b, sl, x, oR, ot)
            idx = d.topk(min(m, cand.shape[1]), dim=1, largest=False, sorted=False).indices
            rows_c.append(rows.repeat_interleave(idx.shape[1]))
            verts_c.append(cand.gather(1, idx).flatten())
            x_c.append(x.gather(1, idx[..., None].expand(-1, -1, 3)).reshape(-1, 3))
            dmin.append(d.min(1).values)
        contact = b.fill(make_slots(cat(rows_c, z), cat(verts_c, z), 1,
                                    cat(x_c, torch.zeros(0, 3, device=dev)))[0])
        dmin = cat(dmin, torch.zeros(0, device=dev))
        # penetration: vertices within the (row's) band
        band = torch.full((b.num_rows,), cfg.penetration_band, device=dev)
        rc = torch.cat([b.contact_rows[b.row_track[b.contact_rows] == t]
                        for t in range(len(b.tracks))]) if len(b.contact_rows) else z
        band[rc] += dmin.clamp(0.0, cfg.contact_reach)
        r, v = torch.nonzero(lb < band[:, None], as_tuple=True)
        keep_r, keep_v, keep_x = [], [], []
        depth = torch.zeros(b.num_rows, device=dev)
        for sl in make_slots(r, v, buckets=4, split_rows=True):
            if not len(sl):
                continue
            b.fill(sl)
            x = skin_slots(b.kind, params, sl.rows, sl.weights, sl.base)
            d = _sdf(b, sl, x, oR, ot)
            depth.scatter_reduce_(0, sl.rows, (torch.relu(-d) * sl.mask).amax(1), "amax")
            line, col = torch.nonzero((d < band[sl.rows][:, None]) & (sl.mask > 0),
                                      as_tuple=True)
            keep_r.append(sl.rows[line])
            keep_v.append(sl.verts[line, col])
            keep_x.append(x[line, col])
        pen = [_bones(b, b.fill(s_)) for s_ in make_slots(
            cat(keep_r, z), cat(keep_v, z), x=cat(keep_x, torch.zeros(0, 3, device=dev)),
            groups=b.row_frame % 2, split_rows=True)]
        return pen, contact, dmin, depth
