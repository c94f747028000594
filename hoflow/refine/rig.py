"""The refinement's skinning: a hand model evaluated only at the vertices an energy term
needs, differentiable, for thousands of frames per step.

Re-running a whole hand model (dual-quaternion skinning of all 1,102 vertices of the built-in
hand) for every frame at every step costs ~0.2-0.4 s per 160 frames forward + backward on a
2-core CPU, the whole time budget. So:

* the kinematic chain (:func:`forward_kinematics`: axis-angle per joint, world-aligned rest
  frames, MANO's tree, as :mod:`hoflow.hands.lbs`) runs at every step on 16 joints;
* only **pairs** (row = one hand in one frame, vertex) are skinned: the vertices near the
  object, the contact regions on held frames, a few vertices for smoothness;
* pairs are laid out as **slots**: a few rows, each with the same number of vertices
  (padded), so one batched matmul ``(rows, N, 16) @ (rows, 16, C)`` blends every vertex's
  joint transforms (no gather / scatter of per-vertex transforms, which dominated);
* **kind 'dqs'** (the built-in hand's default): exact dual-quaternion skinning of the shaped
  rest vertex with the model's own weights and antipodality rule, equal to
  :class:`hoflow.hands.builtin.BuiltinHand` to float precision;
* **kind 'lbs'** (MANO, the built-in hand with ``skinning='lbs'``, any other model with LBS
  weights): the real model runs once at the generated pose; each vertex is *unposed* through
  its blended transform at that pose and re-posed by the blend at the current pose. Exact at
  the start; MANO's pose blend shapes stay frozen at the generated pose (mm-sized offsets
  that change slowly).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from hoflow.hands.base import MANO_PARENTS, HandModel
from hoflow.hands.regions import contact_regions, skinning_weights
from hoflow.rotations import matrix_to_quaternion

__all__ = ["HandRig", "forward_kinematics", "joint_params", "skin_slots", "skin_relative",
           "relative_transforms", "outer_weights", "unpose_lbs",
           "segment_distance", "CAPSULE_SEGMENTS"]

# keypoints = 16 joints (MANO order) + 5 tips (thumb, index, middle, ring, pinky = 16..20):
# bones, last joint -> tip, and the knuckle line across the palm
CAPSULE_SEGMENTS: tuple[tuple[int, int], ...] = tuple(
    [(MANO_PARENTS[j], j) for j in range(1, 16)]
    + [(15, 16), (3, 17), (6, 18), (12, 19), (9, 20), (1, 4), (4, 10), (10, 7)])


def forward_kinematics(rot: Tensor, rest: Tensor, transl: Tensor) -> tuple[Tensor, Tensor]:
    """(R,16,3,3) relative joint rotations, (R,16,3) rest joints, (R,3) translation ->
    world rotations (R,16,3,3) and posed joint positions (R,16,3), metres (one batched
    matmul per tree depth: 3 below the wrist for MANO's tree).

    MANO's tree is 5 chains of 3 joints below the wrist, joints 1 + 3 f + level, so each
    depth is the strided slice ``level::3`` (no gathers, ~2x faster than a generic walk)."""
    R0, p0 = rot[:, 0], rest[:, 0] + transl
    Rs, ps = [R0[:, None]], [p0[:, None]]
    Rp, pp, rp = R0[:, None], p0[:, None], rest[:, :1]
    for level in (1, 2, 3):
        rj = rest[:, level::3]                                          # (R,5,3)
        pp = pp + (Rp @ (rj - rp)[..., None])[..., 0]
        Rp = Rp @ rot[:, level::3]                                      # (R,5,3,3)
        rp = rj
        Rs.append(Rp)
        ps.append(pp)
    R, n = len(rot), 5
    R_w = torch.cat([Rs[0], torch.stack(Rs[1:], 2).reshape(R, 3 * n, 3, 3)], 1)
    pos = torch.cat([ps[0], torch.stack(ps[1:], 2).reshape(R, 3 * n, 3)], 1)
    return R_w, pos


# the slices above are MANO's tree (checked once here)
assert all(MANO_PARENTS[1 + 3 * f] == 0 and MANO_PARENTS[2 + 3 * f] == 1 + 3 * f
           and MANO_PARENTS[3 + 3 * f] == 2 + 3 * f for f in range(5))


def _qmul(a: Tensor, b: Tensor) -> Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], -1)


def joint_params(kind: str, R_w: Tensor, pos: Tensor, rest: Tensor) -> Tensor:
    """Per (row, joint) skinning parameters, flattened (R*16, C) for :func:`skin_pairs`:
    'dqs': the unit dual quaternion (8) of the skin transform ``[R | p - R rest]``, signs
    chosen as :func:`hoflow.hands.builtin.dual_quaternion_skinning` does (each joint in its
    parent's hemisphere); 'lbs': the transform's top 3 rows (12)."""
    t = pos - (R_w @ rest[..., None])[..., 0]                          # (R,16,3)
    if kind == "lbs":
        return torch.cat([R_w.flatten(-2), t], -1).reshape(-1, 12)
    q = matrix_to_quaternion(R_w)                                      # (R,16,4) wxyz
    with torch.no_grad():
        signs = [torch.ones_like(q[:, 0, 0])]
        for j in range(1, 16):
            p = MANO_PARENTS[j]
            dot = (q[:, j] * q[:, p]).sum(-1) * signs[p]
            signs.append(torch.where(dot < 0, -1.0, 1.0).to(q.dtype))
        sign = torch.stack(signs, 1)[..., None]
    q = q * sign
    qd = 0.5 * _qmul(torch.cat([torch.zeros_like(t[..., :1]), t], -1), q)
    return torch.cat([q, qd], -1).reshape(-1, 8)


def skin_slots(kind: str, params: Tensor, rows: Tensor, weights: Tensor, base: Tensor) -> Tensor:
    """World positions (Rt,N,3) of N vertices on each of Rt rows: ``params`` (R*16, C) from
    :func:`joint_params`, ``rows`` (Rt,) the row of each slot line, ``weights`` (Rt,N,16) the
    vertices' skinning weights, ``base`` (Rt,N,3) the shaped rest vertex ('dqs') or the
    unposed point of :func:`unpose_lbs` ('lbs'). One batched matmul blends the transforms."""
    C = params.shape[-1]
    P = params.view(-1, 16, C).index_select(0, rows)                        # (Rt,16,C)
    if kind == "lbs":
        blended = torch.bmm(weights, P)                                     # (Rt,N,C)
        A = blended[..., :9].reshape(*blended.shape[:2], 3, 3)
        return (A * base[..., None, :]).sum(-1) + blended[..., 9:]
    # dual quaternions blended component-major, (Rt,8,N): the DQS formula then runs on whole
    # (Rt,N) planes; on (Rt,N,3) arrays (crosses, norms over the last axis, stride-4 slices)
    # the same arithmetic took ~1.9x as long on a CPU
    w, r0, r1, r2, wd, d0, d1, d2 = torch.bmm(P.transpose(1, 2), weights.transpose(1, 2)
                                              ).unbind(1)
    inv = torch.rsqrt(w * w + r0 * r0 + r1 * r1 + r2 * r2)                  # unit real part
    w, r0, r1, r2, wd, d0, d1, d2 = (t * inv for t in (w, r0, r1, r2, wd, d0, d1, d2))
    b0, b1, b2 = base.unbind(-1)
    # rotated = b + 2 r x (r x b + w b); translation = 2 (w d - wd r + r x d)
    c0 = r1 * b2 - r2 * b1 + w * b0
    c1 = r2 * b0 - r0 * b2 + w * b1
    c2 = r0 * b1 - r1 * b0 + w * b2
    x0 = b0 + 2.0 * (r1 * c2 - r2 * c1 + w * d0 - wd * r0 + r1 * d2 - r2 * d1)
    x1 = b1 + 2.0 * (r2 * c0 - r0 * c2 + w * d1 - wd * r1 + r2 * d0 - r0 * d2)
    x2 = b2 + 2.0 * (r0 * c1 - r1 * c0 + w * d2 - wd * r2 + r0 * d1 - r1 * d0)
    return torch.stack([x0, x1, x2], -1)


def relative_transforms(R_w: Tensor, pos: Tensor, R_ref: Tensor, pos_ref: Tensor) -> Tensor:
    """(R,64,3): each joint's rigid motion from a reference pose (R,16,3,3) / (R,16,3) to
    the current one, ``x -> A x + t`` with ``A = R R_ref^T``, ``t = p - A p_ref``, laid out
    so that a point's new position is ``sum_(j,k) Z[j,k] M[j*4+k]`` with ``Z[j,k] = w_j
    [x_ref; 1]_k`` (:func:`skin_relative`): rows ``j*4 + k`` hold ``A[:, k]`` (k < 3) and
    ``t`` (k = 3), as row vectors."""
    A = R_w @ R_ref.transpose(-1, -2)
    t = pos - (A @ pos_ref[..., None])[..., 0]
    return torch.cat([A.transpose(-1, -2), t[..., None, :]], -2).reshape(len(A), 64, 3)


def outer_weights(weights: Tensor, x_ref: Tensor) -> Tensor:
    """(Rt,64,N) ``Z[j*4+k, n] = w_j [x_ref; 1]_k`` of slot vertices (stored transposed:
    the batched matmul of :func:`skin_relative` is ~4x faster that way on a CPU): weights
    (Rt,N,16), exact reference positions (Rt,N,3). Fixed between refreshes."""
    xh = torch.cat([x_ref, torch.ones_like(x_ref[..., :1])], -1)              # (Rt,N,4)
    z = weights.transpose(1, 2)[:, :, None, :] * xh.transpose(1, 2)[:, None]  # (Rt,16,4,N)
    return z.reshape(len(weights), 64, weights.shape[1])


def skin_relative(rel: Tensor, rows: Tensor, z: Tensor) -> Tensor:
    """Positions (Rt,N,3) of slot vertices moved from their reference positions by the linear
    blend of their joints' motions (``rel`` (R,64,3), :func:`relative_transforms`, possibly
    composed with a change of frame; ``z`` (Rt,64,N), :func:`outer_weights`): one batched
    matmul per slot set, forward and backward. Exact at the reference; for a move of angle
    ``a`` from it the difference from re-skinning is ~0.1 a r (dual-quaternion vs linear
    blending at a bent joint, r = 1 cm: 0.2 mm at 0.2 rad): the refinement re-skins exactly
    every few steps."""
    return torch.bmm(rel.index_select(0, rows).transpose(1, 2), z).transpose(1, 2)


def unpose_lbs(params: Tensor, rows: Tensor, weights: Tensor, posed: Tensor) -> Tensor:
    """The points (Rt,N,3) that :func:`skin_slots` ('lbs') maps to ``posed`` (Rt,N,3) under
    ``params``: the inverse of each vertex's blended affine map (no gradient)."""
    with torch.no_grad():
        blended = torch.bmm(weights, params.view(-1, 16, 12).index_select(0, rows))
        A = blended[..., :9].reshape(*blended.shape[:2], 3, 3)
        return torch.linalg.solve(A, (posed - blended[..., 9:])[..., None])[..., 0]


def segment_distance(points: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Distance of points (...,3) to segments a-b (...,3) (broadcast), metres."""
    ab = b - a
    t = (((points - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return (points - a - t[..., None] * ab).norm(dim=-1)


class HandRig:
    """What the refinement needs of one hand model (tensors on ``device``).

    Attributes: ``kind`` 'dqs' | 'lbs' (see the module docstring); ``weights`` (V,16)
    skinning weights (rows summing to 1); ``regions`` (C,) int64
    contact-region vertices (pads + palm, :func:`hoflow.hands.regions.contact_regions`);
    ``smooth_ids`` (S,) vertices of the smoothness terms (the 5 tips first, then
    farthest-point samples of the rest hand); ``tip_ids`` (5,); ``capsule_radius`` (23,)
    metres, one per :data:`CAPSULE_SEGMENTS` (the 25th percentile of the rest-skin distance
    of the vertices nearest each segment: an inner proxy of the hand's volume, for hand-hand
    penetration); ``capsule_outer`` (23,) metres: no vertex of a segment is farther from it
    (+ 5 mm), for culling; ``vertex_segment`` (V,) / ``vertex_fraction`` (V,): each vertex's nearest
    segment and where along it its closest point lies (the vertex's "bone point", toward
    which a skin vertex is pushed out of an object); ``vertex_radius`` (V,) its distance to
    the bone point at rest (metres); ``limits`` (15,3,2) joint limits
    (radians); ``num_vertices``.
    """

    def __init__(self, hand: HandModel, smooth_vertices: int = 32, device="cpu"):
        self.side = hand.side
        self.hand = hand
        self.kind = "dqs" if getattr(hand, "skinning", None) == "dqs" else "lbs"
        w = skinning_weights(hand).detach().float()
        self.weights = (w / w.sum(1, keepdim=True)).to(device)
        dev = hand.rest_joints.device
        with torch.no_grad():
            z = torch.zeros(1, 3, device=dev)
            rest = hand(z, torch.zeros(1, 45, device=dev), z)
        v = rest.vertices[0].double().cpu().numpy()
        tips = hand.tip_vertex_ids.detach().cpu().numpy()
        self.tip_ids = torch.as_tensor(tips, dtype=torch.int64, device=device)
        self.regions = torch.as_tensor(contact_regions(hand)["all"], device=device)
        self.smooth_ids = torch.as_tensor(_farthest(v, tips, max(smooth_vertices, 5)),
                                          device=device)
        kp = np.concatenate([rest.joints[0].double().cpu().numpy(), v[tips]])
        radius, outer, seg, frac, vrad = _capsules(v, kp)
        self.vertex_radius = torch.as_tensor(vrad, dtype=torch.float32, device=device)
        self.capsule_radius = torch.as_tensor(radius, dtype=torch.float32, device=device)
        self.capsule_outer = torch.as_tensor(outer, dtype=torch.float32, device=device)
        self.vertex_segment = torch.as_tensor(seg, device=device)
        self.vertex_fraction = torch.as_tensor(frac, dtype=torch.float32, device=device)
        self.limits = hand.joint_limits.detach().float().to(device)
        self.num_vertices = len(v)
        self._bound_constants = None   # select.bound_constants, made on first use

    def rest(self, betas: np.ndarray, device="cpu") -> tuple[Tensor, Tensor]:
        """Shaped rest (zero pose, zero translation) vertices (V,3) and joints (16,3) for
        (10,) ``betas``, from one forward pass of the model."""
        dev = self.hand.rest_joints.device
        with torch.no_grad():
            z = torch.zeros(1, 3, device=dev)
            out = self.hand(z, torch.zeros(1, 45, device=dev), z,
                            torch.as_tensor(np.asarray(betas), dtype=torch.float32,
                                            device=dev)[None])
        return out.vertices[0].float().to(device), out.joints[0].float().to(device)


def _farthest(v: np.ndarray, first: np.ndarray, n: int) -> np.ndarray:
    """``first`` then farthest-point samples of (V,3) ``v`` up to ``n`` indices."""
    chosen = list(int(i) for i in first)
    d = np.min(np.linalg.norm(v[:, None] - v[chosen][None], axis=-1), axis=1)
    while len(chosen) < min(n, len(v)):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return np.asarray(chosen, dtype=np.int64)


def _capsules(v: np.ndarray, kp: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per capsule segment its inner radius (C,) and outer radius (C,: the farthest of its
    vertices plus 5 mm for the skin's give at bent joints); per vertex its nearest segment
    (V,), the fraction (V,) of the way along it of the vertex's closest point, and the
    vertex's distance (V,) to that point, at rest."""
    seg = np.asarray(CAPSULE_SEGMENTS)
    a, b = kp[seg[:, 0]][None], kp[seg[:, 1]][None]                         # (1,C,3)
    d = segment_distance(torch.as_tensor(v)[:, None], torch.as_tensor(a),
                         torch.as_tensor(b)).numpy()                            # (V,C)
    near = d.argmin(1)
    ab = (b - a)[0][near]
    frac = np.clip(((v - a[0][near]) * ab).sum(1) / (ab * ab).sum(1), 0.0, 1.0)
    has = [(near == c).any() for c in range(len(seg))]
    radius = np.array([np.percentile(d[near == c, c], 25) if has[c] else 0.005
                       for c in range(len(seg))])
    outer = np.array([d[near == c, c].max() if has[c] else 0.0 for c in range(len(seg))])
    return radius, outer + 0.005, near.astype(np.int64), frac, d[np.arange(len(v)), near]
