"""Which vertices the hand-hand term watches: each hand's vertices within
:data:`HAND_HAND_BAND` of the other hand's bone capsules, chosen at the current pose (no
gradient), without measuring every vertex against every capsule.

Per frame where the two hands come that close (their capsules, from B's bone midpoints), and
per bone segment ``b`` of hand B, the other hand's capsules are ranked by the distance of
``b``'s midpoint ``m`` to them; the :data:`NEAR_CAPSULES` nearest are measured, the rest are
bounded: a point ``p`` is at least ``gap(m) - |p - m|`` from a capsule whose surface is
``gap(m)`` from ``m`` (the capsule distance is 1-Lipschitz), and no capsule skipped is
nearer to ``m`` than the nearest skipped one. So

* **cull**: at :data:`~hoflow.refine.select.SEGMENT_SAMPLES` points along each of B's bones
  (as :func:`hoflow.refine.select.vertex_bounds` does for the object) the distance is the
  near capsules' smallest, or the skipped bound (``|p - m|`` <= half the bone's length) when
  that is smaller; :func:`~hoflow.refine.select.sample_bounds` turns it into a lower bound at
  every vertex of B, and only vertices below the band are skinned;
* **exact**: a skinned vertex's distance is the near capsules' smallest; where that is not
  below the band but the skipped bound is (rare), every capsule is measured.

The skinned vertices' distances are exact; the cull's bounds are never above those of
measuring every capsule at the samples, so it skins all the vertices that did and a few more.
(Measuring every capsule kept a few fewer: 1-4 vertices at the band's edge in some of the
selections of a held-out 2-hand sequence, that its cull, with the same skinning slack,
ruled out.) Hand-hand selection CPU time over one refinement, every capsule measured -> this:
1.03 -> 0.85 s (two hands carrying a salad bowl), 0.58 -> 0.44 s (a pebble passed between
the hands), 4.70 -> 4.42 s (two hands gripping one bottle from both sides, interpenetrating).
"""

from __future__ import annotations

import torch
from torch import Tensor

from hoflow.refine.rig import CAPSULE_SEGMENTS, segment_distance, skin_slots
from hoflow.refine.select import (Slots, bound_constants, make_slots, sample_bounds,
                                  segment_samples)

__all__ = ["hand_hand_slots", "HAND_HAND_BAND", "HAND_HAND_CAPSULES", "NEAR_CAPSULES"]

HAND_HAND_BAND = 0.006   # m: vertices this close to the other hand's capsules are watched
HAND_HAND_CAPSULES = 2   # the other hand's capsules each watched vertex is tested against
NEAR_CAPSULES = 4        # capsules measured per bone segment at the selection (the rest bounded)


def hand_hand_slots(b, params: Tensor, kp: Tensor) -> Slots:
    """Slots of the vertices of each hand within :data:`HAND_HAND_BAND` of the other
    hand's capsules at the pose of ``params`` (:func:`hoflow.refine.rig.joint_params`) with
    keypoints ``kp`` (R,21,3), for the batch ``b`` (:class:`hoflow.refine.batch.Batch`);
    ``other``: the other hand's row of each slot line; ``bone``: (each watched vertex's
    :data:`HAND_HAND_CAPSULES` nearest capsules of the other hand (Rh,N,K),)."""
    dev = b.device
    z = torch.zeros(0, dtype=torch.long, device=dev)
    other = {t: u for t, (i, s) in enumerate(b.tracks)
             for u, (j, s2) in enumerate(b.tracks) if i == j and s != s2}
    partner = torch.full((b.num_rows,), -1, dtype=torch.long, device=dev)
    seg = torch.as_tensor(CAPSULE_SEGMENTS, device=dev)
    rows_b, verts_b = [], []
    with torch.no_grad():
        for t_id, u_id in other.items():
            rb = torch.nonzero(b.row_track == t_id).flatten()
            ra = torch.nonzero(b.row_track == u_id).flatten()   # same frames, in order
            partner[rb] = ra
            rig_a, rig_b = b.rigs[b.tracks[u_id][1]], b.rigs[b.tracks[t_id][1]]
            found = _near_vertices(b, params, kp, rb, ra, rig_a, rig_b, partner, seg)
            if found is not None:
                rows_b.append(found[0])
                verts_b.append(found[1])
    out = make_slots(torch.cat(rows_b) if rows_b else z, torch.cat(verts_b) if verts_b else z)[0]
    out = b.fill(out)
    out.other = partner[out.rows]
    # each watched vertex's nearest capsules of the other hand (their axes: ranked by their
    # surfaces instead, 258 held-out samples gave IV_hh 0.147 -> 0.221 cm^3, the swing of two
    # chaotic salad-bowl sequences, and 2-hand sequences took 15 % longer), kept until the
    # next selection
    if len(out):
        ra = out.other
        x = skin_slots(b.kind, params, out.rows, out.weights, out.base)
        a0, a1 = kp[ra][:, seg[:, 0]], kp[ra][:, seg[:, 1]]
        d = segment_distance(x[:, :, None], a0[:, None], a1[:, None])          # (Rh,N,C)
        out.bone = (d.topk(min(HAND_HAND_CAPSULES, d.shape[-1]), dim=-1,
                           largest=False).indices,)
    return out


def _near_vertices(b, params, kp, rb, ra, rig_a, rig_b, partner, seg):
    """(rows, vertices) of hand B (rows ``rb``) within the band of hand A's capsules (rows
    ``ra``, frame by frame), or None."""
    a0, a1 = kp[ra][:, seg[:, 0]], kp[ra][:, seg[:, 1]]                       # (T,C,3)
    b0, b1 = kp[rb][:, seg[:, 0]], kp[rb][:, seg[:, 1]]
    mid = 0.5 * (b0 + b1)                                                     # (T,C,3)
    gap = segment_distance(mid[:, :, None], a0[:, None], a1[:, None])         # (T,Cb,Ca)
    half_len = 0.5 * (b0 - b1).norm(dim=-1)                                   # (T,C)
    reach = rig_b.capsule_outer + half_len
    close = (gap - reach[..., None] - rig_a.capsule_radius).amin((1, 2)) < HAND_HAND_BAND
    idx = torch.nonzero(close).flatten()
    if not len(idx):
        return None
    n, C = len(idx), gap.shape[-1]
    radius = rig_a.capsule_radius
    surf = gap[idx] - radius                                                  # (n,Cb,Ca)
    K = min(NEAR_CAPSULES, C)
    ranked = surf.topk(min(K + 1, C), dim=-1, largest=False)
    near = ranked.indices[..., :K]                                            # (n,Cb,K)
    skip = (ranked.values[..., K] if K < C
            else torch.full(near.shape[:2], float("inf"), device=near.device))  # (n,Cb)
    line_n = torch.arange(n, device=near.device)[:, None, None]
    a0n, a1n = a0[idx][line_n, near], a1[idx][line_n, near]                   # (n,Cb,K,3)
    # cull: samples along B's bones against the near capsules, or the skipped bound
    pts, half = segment_samples(kp[rb[idx]])                                  # (n,Cb,F,3)
    ds = segment_distance(pts[:, :, :, None], a0n[:, :, None], a1n[:, :, None]
                          ) - radius[near][:, :, None]                        # (n,Cb,F,K)
    ds = torch.minimum(ds.min(-1).values, (skip - half_len[idx])[..., None])
    lb = sample_bounds(ds.reshape(n, -1), half, bound_constants(rig_b))      # (n,V)
    line, v = torch.nonzero(lb < HAND_HAND_BAND, as_tuple=True)
    where = torch.full((b.num_rows,), -1, dtype=torch.long, device=idx.device)
    where[rb[idx]] = torch.arange(n, device=idx.device)
    rows_out, verts_out = [], []
    for sl in make_slots(rb[idx][line], v, buckets=2):
        if not len(sl):
            continue
        b.fill(sl)
        x = skin_slots(b.kind, params, sl.rows, sl.weights, sl.base)          # (Rt,N,3)
        li = where[sl.rows][:, None]                                          # (Rt,1)
        sv = rig_b.vertex_segment[sl.verts]                                   # (Rt,N)
        nv = near[li, sv]                                                     # (Rt,N,K)
        d = (segment_distance(x[:, :, None], a0n[li, sv], a1n[li, sv]) - radius[nv]
             ).min(-1).values                                                 # (Rt,N)
        bound = skip[li, sv] - (x - mid[idx][li, sv]).norm(dim=-1)
        r, c = torch.nonzero((d >= HAND_HAND_BAND) & (bound < HAND_HAND_BAND) & (sl.mask > 0),
                             as_tuple=True)
        if len(r):      # a skipped capsule may be nearer: measure them all
            pa = partner[sl.rows[r]]
            full = segment_distance(x[r, c][:, None], kp[pa][:, seg[:, 0]], kp[pa][:, seg[:, 1]])
            d[r, c] = (full - radius).min(-1).values
        r, c = torch.nonzero((d < HAND_HAND_BAND) & (sl.mask > 0), as_tuple=True)
        rows_out.append(sl.rows[r])
        verts_out.append(sl.verts[r, c])
    if not rows_out:
        return None
    return torch.cat(rows_out), torch.cat(verts_out)
