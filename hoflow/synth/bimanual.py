"""Grasps for two hands: opposed palm grasps of a large object, and a second (receiving) grasp
that keeps clear of the hand already holding the object.

**Bimanual support grasp** (:func:`sample_bimanual`, large objects of
:mod:`hoflow.synth.objects_large`, object canonical frame, z up, object bottom on the plane):

1. Pick a horizontal direction ``d`` through the object's vertical axis (across its narrowest
   width, ~17 deg noise, or at right angles to it with probability 0.3) and a palm height
   ``z`` above the object's bottom in [6.4 cm, max(6.4 cm, min(h - 1.2 cm, 0.7 h))]: the hand is
   held sideways, thumb up, and its little-finger edge reaches ~6 cm below the palm centre.
2. For each hand (right along ``+d``, left along ``-d``): the palm point ``p`` is the outermost
   surface point on the horizontal ray at height ``z`` (exact signed distances along the ray,
   then the closest surface point), ``n`` its face normal; the palm faces ``-n``, the fingers
   run along the horizontal tangent ``z x n`` (sign chosen so the thumb points up, ~11 deg
   noise about ``n``).
3. Slide the open hand out along ``n`` until it clears the object and close every finger until
   contact (:meth:`hoflow.synth.grasp.GraspSampler.search` with that placement), then verify
   with exact distances: deepest vertex <= ``MAX_PENETRATION`` (5 mm), no vertex more than 2 mm
   below the plane, at least two finger pads touching (within ``CONTACT_EPS``) and a contact
   ratio (vertices within 4 mm) of at least ``MIN_SUPPORT_CONTACT`` (2 %). The object is held
   by the two palms pressing against each other, so no thumb opposition is needed; instead the
   two contact normals must oppose (``n_r . n_l <= -0.5``, at least 120 deg apart).

**Receiving grasp** (:func:`sample_clear_grasp`, the hand-over): ordinary one-hand grasps
(:meth:`GraspSampler.attempt`) of the other hand, made in the air (``in_air``: the support
plane is no obstacle and the palm may come from below), with the palm drawn only on exposed
faces turned away from the holding hand (``n . n_1 <= 0``) and at least 3 cm from its
vertices, kept only when
every vertex is at least ``HANDOVER_CLEARANCE`` (1 cm) from the holding hand's vertices
(object frame) and the two approach directions are not on the same side (``n_1 . n_2 <= 0``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from hoflow.synth.gates import MAX_PENETRATION
from hoflow.synth.grasp import CONTACT_EPS, TABLE_TOLERANCE, Grasp, GraspSampler
from hoflow.synth.grasp_hand import FINGERS, unit

__all__ = ["BimanualGrasp", "sample_bimanual", "sample_clear_grasp", "support_placement",
           "MIN_SUPPORT_CONTACT", "HANDOVER_CLEARANCE", "MIN_PALM_HEIGHT"]

MIN_SUPPORT_CONTACT = 0.02   # share of hand vertices within CONTACT_EPS for a support grasp
HANDOVER_CLEARANCE = 0.01    # m: least distance between the two hands' grasps (hand-over)
MIN_PALM_HEIGHT = 0.064      # m above the object's bottom (the sideways hand clears the table)
_OPPOSED = -0.5              # most n_r . n_l of the two support contact normals (120 deg)


@dataclass
class BimanualGrasp:
    """Two support grasps of one object: ``grasps`` side -> :class:`Grasp` (object frame),
    ``direction`` (3,) the horizontal axis +d (towards the right hand), ``height`` (m above the
    object's bottom) and ``attempts`` (pair placements tried)."""

    grasps: dict
    direction: np.ndarray
    height: float
    attempts: int


def _ray_exit(sampler: GraspSampler, d: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Outermost surface point (3,) and its face normal (3,) on the horizontal ray at height
    ``z`` (object frame) from the vertical axis through the bbox centre along ``d``."""
    v = sampler.v
    reach = float(np.linalg.norm(v[:, :2], axis=1).max()) + 0.02
    s = np.linspace(0.0, reach, 160)
    pts = np.zeros((len(s), 3))
    pts[:, :2] = s[:, None] * d[None, :2]
    pts[:, 2] = z
    sd = sampler.exact.signed_distance(pts).distance
    inside = np.flatnonzero(sd <= 0)
    if len(inside) == 0 or inside[-1] == len(s) - 1:
        return None
    res = sampler.exact.signed_distance(pts[inside[-1] + 1][None])
    n = sampler.face_normals[res.face[0]]
    return res.closest[0], n


def support_placement(sampler: GraspSampler, d: np.ndarray, z: float, rng: np.random.Generator):
    """Palm placement (p (3,), n (3,), R (3,3)) of ``sampler``'s hand on the side of the object
    along ``d`` at height ``z`` (module docstring, step 2), or None when the ray misses."""
    hit = _ray_exit(sampler, d, z)
    if hit is None:
        return None
    p, n = hit
    gh = sampler.gh
    t = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(t) < 0.3:            # a normal close to vertical: no sideways palm here
        return None
    t = unit(t)
    ang = rng.normal(0.0, 0.2)             # rotate the finger direction about n
    t = np.cos(ang) * t + np.sin(ang) * np.cross(n, t)
    src = np.stack([-gh.palm_normal, gh.finger_dir, np.cross(-gh.palm_normal, gh.finger_dir)], 1)
    for sign in (1.0, -1.0):
        tt = sign * t
        R = np.stack([n, tt, np.cross(n, tt)], 1) @ src.T
        if (R @ gh.lateral)[2] > 0:        # thumb side up
            return p, n, R
    return None


def _verify_support(sampler: GraspSampler, cand: dict) -> tuple[Grasp | None, str]:
    gh = sampler.gh
    R, t, levels, n = cand["R"], cand["t"], cand["levels"], cand["n"]
    pose = gh.pose_at(levels, cand["thumb_path"])
    v = gh.forward(pose[None])[0] @ R.T + t
    if v[:, 2].min() < sampler.table_z - TABLE_TOLERANCE:
        return None, "below_table"
    sd = sampler.exact.signed_distance(v, band=0.02).distance
    depth = float(max(0.0, -sd.min()))
    if depth > MAX_PENETRATION:
        return None, "penetration"
    touch = np.array([sd[gh.groups[f][gh.pads[f]]].min() <= CONTACT_EPS for f in FINGERS])
    ratio = float((sd <= CONTACT_EPS).mean())
    if touch.sum() < 2 or ratio < MIN_SUPPORT_CONTACT:
        return None, "few_contacts"
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = R, t
    return Grasp(H, pose, gh.open_pose.copy(), n.copy(), np.asarray(levels), touch, depth,
                 ratio, v, 1), "ok"


def _direction(sampler: GraspSampler, rng: np.random.Generator) -> np.ndarray:
    ang = np.linspace(0, np.pi, 12, endpoint=False)
    proj = sampler.v[:, :2] @ np.stack([np.cos(ang), np.sin(ang)])
    a = ang[int(np.argmin(proj.max(0) - proj.min(0)))] + rng.normal(0.0, 0.3)
    if rng.random() < 0.3:
        a += np.pi / 2
    a += np.pi if rng.random() < 0.5 else 0.0
    return np.array([np.cos(a), np.sin(a), 0.0])


def sample_bimanual(samplers: dict, rng: np.random.Generator, max_attempts: int = 40
                    ) -> tuple[BimanualGrasp | None, dict]:
    """Opposed support grasps for 'right' and 'left' (``samplers``: side -> GraspSampler of
    the same object); up to ``max_attempts`` pair placements. Returns (pair or None,
    reason -> count); reasons are per hand attempt ('ok', 'miss', 'below_table',
    'no_clearance', 'penetration', 'few_contacts') plus 'not_opposed' per pair."""
    reasons: dict[str, int] = {}
    sr = samplers["right"]
    h = float(sr.v[:, 2].max() - sr.v[:, 2].min())
    for k in range(1, max_attempts + 1):
        d = _direction(sr, rng)
        hi = max(MIN_PALM_HEIGHT, min(h - 0.012, 0.7 * h))
        z = sr.table_z + rng.uniform(MIN_PALM_HEIGHT, hi) if hi > MIN_PALM_HEIGHT else \
            sr.table_z + MIN_PALM_HEIGHT
        grasps = {}
        for side, sign in (("right", 1.0), ("left", -1.0)):
            s = samplers[side]
            placement = support_placement(s, sign * d, z, rng)
            if placement is None:
                why, g = "miss", None
            else:
                cand, why = s.search(rng, placement)
                g, why = (None, why) if "levels" not in cand else _verify_support(s, cand)
            reasons[why] = reasons.get(why, 0) + 1
            if g is None:
                break
            grasps[side] = g
        if len(grasps) < 2:
            continue
        if grasps["right"].approach_dir @ grasps["left"].approach_dir > _OPPOSED:
            reasons["not_opposed"] = reasons.get("not_opposed", 0) + 1
            continue
        for g in grasps.values():
            g.attempts = k
        return BimanualGrasp(grasps, d, float(z - sr.table_z), k), reasons
    return None, reasons


def sample_clear_grasp(sampler: GraspSampler, rng: np.random.Generator, holding: Grasp,
                       max_attempts: int = 40, clearance: float = HANDOVER_CLEARANCE,
                       in_air: bool = True) -> tuple[Grasp | None, dict]:
    """A one-hand grasp of ``sampler``'s hand that keeps ``clearance`` (m) from the grasp
    ``holding`` of the other hand (object frame) and approaches from another side; up to
    ``max_attempts`` placements. ``in_air``: the object is held up, so the support plane is
    no obstacle. Returns (grasp or None, reason -> count); extra reasons 'hand_clash',
    'same_side' and 'no_free_side'."""
    reasons: dict[str, int] = {}
    tree = cKDTree(holding.vertices)
    centres = sampler.v[sampler.f].mean(1)
    free = (sampler.face_normals @ holding.approach_dir <= 0.0) & \
        (tree.query(centres, k=1)[0] >= 0.03)
    sampler = copy.copy(sampler)                    # same structures, other palm faces
    if in_air:
        sampler.table_z = -np.inf
        free &= sampler.sdf_fast(centres + 0.04 * sampler.face_normals) >= 0.025   # exposed
        w = sampler.area * free
    else:
        w = sampler.palm_weights * free
    if w.sum() <= 0:
        return None, {"no_free_side": 1}
    sampler.palm_weights = w / w.sum()
    for k in range(1, max_attempts + 1):
        g, why = sampler.attempt(rng)
        if g is not None:
            if g.approach_dir @ holding.approach_dir > 0.0:
                g, why = None, "same_side"
            elif tree.query(g.vertices, k=1)[0].min() < clearance:
                g, why = None, "hand_clash"
        reasons[why] = reasons.get(why, 0) + 1
        if g is not None:
            g.attempts = k
            return g, reasons
    return None, reasons
