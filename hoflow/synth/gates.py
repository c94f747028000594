"""The quality gates every synthetic sequence passes (see :mod:`hoflow.synth.generate`).

Measured with :class:`hoflow.metrics.contact.ObjectEvaluator` under the 'exact' protocol's
distances without volume (:func:`gate_protocol`): every frame's deepest hand vertex is at most
``MAX_PENETRATION`` (5 mm) inside the object; every holding frame has a contact ratio (share
of hand vertices with signed distance <= ``CONTACT_THRESHOLD``, 4.5 mm) above
``MIN_CONTACT_RATIO`` (1 %); the object never sinks more than ``OBJECT_TABLE_TOL`` and the
hand more than ``HAND_TABLE_TOL`` below the support plane.

Two-hand sequences (:func:`two_hand_gates`) pass those gates for each hand (on its own holding
frames) and two more: **hand-hand** -- no vertex of either hand more than
``MAX_HAND_HAND_PENETRATION`` (2 mm) inside the other on any frame
(:func:`hoflow.metrics.hand_hand.hand_hand_frames`, depths only, each distinct pair of
object-frame hand poses once); **support** -- the object
never moves without a hand holding it: on every pair of consecutive frames between which an
object vertex moves more than ``MOVE_EPS`` (0.01 mm), at least ``min_holders`` hands (2 for the
bimanual intents, 1 for the hand-over) are planned as holding on both frames *and* measured in
contact (contact ratio above ``MIN_CONTACT_RATIO``) on both.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

__all__ = ["gate_protocol", "quality_gates", "hand_frame_values", "two_hand_gates",
           "unsupported_moves", "MIN_CONTACT_RATIO", "MAX_PENETRATION", "OBJECT_TABLE_TOL",
           "HAND_TABLE_TOL", "MAX_HAND_HAND_PENETRATION", "MOVE_EPS"]

# m: deepest allowed hand vertex inside the object, for an accepted grasp
# (hoflow.synth.grasp) and on every frame of a sequence
MAX_PENETRATION = 0.005
MIN_CONTACT_RATIO = 0.01
OBJECT_TABLE_TOL = 0.001      # m
HAND_TABLE_TOL = 0.003        # m
MAX_HAND_HAND_PENETRATION = 0.002   # m: deepest vertex of one hand inside the other
MOVE_EPS = 1e-5               # m: an object vertex moving more than this between frames moves


def gate_protocol():
    """The 'exact' metric protocol without the volume computation (renamed 'synth_gate')."""
    from hoflow.metrics.protocols import PROTOCOLS
    return replace(PROTOCOLS["exact"], name="synth_gate", volume="none")


def quality_gates(hand_local: np.ndarray, hand_world: np.ndarray, object_pose: np.ndarray,
                  holding: np.ndarray, evaluator, hand_faces: np.ndarray,
                  object_vertices: np.ndarray, table_z: float) -> tuple[bool, str, dict, np.ndarray]:
    """Check one sequence of N frames.

    Args:
        hand_local: (N,V,3) hand vertices in the object frame; hand_world: (N,V,3) world.
        object_pose: (N,4,4); holding: (N,) bool; evaluator: ObjectEvaluator of the object.
    Frames whose object-frame hand is identical (rigid holding) are evaluated once.
    Returns (passed, reason, stats, contact (N,) bool: some vertex within 4.5 mm).
    """
    depth, cr, evaluated = hand_frame_values(hand_local, evaluator, hand_faces)
    return _hand_checks(depth, cr, evaluated, hand_world, object_pose, holding, object_vertices,
                        table_z)


def _hand_checks(depth, cr, evaluated, hand_world, object_pose, holding, object_vertices,
                 table_z) -> tuple[bool, str, dict, np.ndarray]:
    """The one-hand gates on per-frame ``depth`` (m) and contact ratio ``cr`` (N,)."""
    obj_z = (np.einsum("nij,vj->nvi", object_pose[:, :3, :3], object_vertices)[..., 2]
             + object_pose[:, None, 2, 3]).min(1)
    hand_z = hand_world[..., 2].min(1)
    stats = {"max_penetration_mm": round(float(depth.max()) * 1000, 3),
             "min_holding_contact_ratio": round(float(cr[holding].min()), 4) if holding.any() else 0.0,
             "mean_holding_contact_ratio": round(float(cr[holding].mean()), 4) if holding.any() else 0.0,
             "holding_frames": int(holding.sum()), "evaluated_frames": evaluated,
             "min_object_height_mm": round(float(obj_z.min() - table_z) * 1000, 3),
             "min_hand_height_mm": round(float(hand_z.min() - table_z) * 1000, 3)}
    contact = cr > 0
    if depth.max() > MAX_PENETRATION:
        return False, "penetration", stats, contact
    if not holding.any() or cr[holding].min() <= MIN_CONTACT_RATIO:
        return False, "low_contact", stats, contact
    if obj_z.min() < table_z - OBJECT_TABLE_TOL:
        return False, "object_below_table", stats, contact
    if hand_z.min() < table_z - HAND_TABLE_TOL:
        return False, "hand_below_table", stats, contact
    return True, "ok", stats, contact


def hand_frame_values(hand_local: np.ndarray, evaluator, hand_faces: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-frame penetration depth (N,) metres and contact ratio (N,) of one hand, and how many
    distinct object-frame hand poses were evaluated (rigidly held frames share one).

    Args: hand_local (N,V,3) hand vertices in the object frame; evaluator: ObjectEvaluator.
    """
    n = len(hand_local)
    key = np.round(hand_local[:, :8].reshape(n, -1), 7)   # 8 vertices pin down the pose
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    fm = evaluator.evaluate(hand_local[first], hand_faces)
    depth = (fm.depth_cm / 100.0)[inverse.ravel()]
    cr = fm.contact_ratio[inverse.ravel()]
    return depth, cr, int(len(first))


def unsupported_moves(object_pose: np.ndarray, object_vertices: np.ndarray, held: np.ndarray,
                      min_holders: int = 1) -> np.ndarray:
    """Indices t of the moves t -> t+1 (some object vertex moves > ``MOVE_EPS``) on which fewer
    than ``min_holders`` hands hold the object on both frames.

    Args: object_pose (N,4,4) world-from-object; object_vertices (V,3) canonical;
    held: (H,N) bool per hand and frame (planned holding and measured contact).
    """
    w = np.matmul(object_vertices[None], np.swapaxes(object_pose[:, :3, :3], 1, 2)) + \
        object_pose[:, None, :3, 3]
    moving = np.linalg.norm(np.diff(w, axis=0), axis=-1).max(1) > MOVE_EPS      # (N-1,)
    holders = (np.asarray(held)[:, :-1] & np.asarray(held)[:, 1:]).sum(0)
    return np.flatnonzero(moving & (holders < min_holders))


def two_hand_gates(hands: dict, object_pose: np.ndarray, evaluator, object_vertices: np.ndarray,
                   table_z: float, min_holders: int = 1) -> tuple[bool, str, dict, dict]:
    """Check one two-hand sequence of N frames (module docstring).

    Args:
        hands: side -> (hand_local (N,V,3) object frame, hand_world (N,V,3), holding (N,) bool,
            faces (F,3) of a closed hand surface).
        object_pose (N,4,4); evaluator: ObjectEvaluator of the object; object_vertices (V,3);
        table_z: support plane height; min_holders: hands that must hold on every moving frame.
    Returns (passed, reason, stats, contact: side -> (N,) bool). ``stats`` holds each hand's
    :func:`quality_gates` stats under its side, their worst values at the top level
    (max_penetration_mm, min_holding_contact_ratio, ...), hand_hand_max_depth_mm and
    unsupported_moves. Reasons: the per-hand ones, 'hand_hand', 'unsupported'.
    """
    from hoflow.metrics.hand_hand import hand_hand_frames
    per, contact, held = {}, {}, []
    why_first = None
    for side, (local, world, holding, faces) in hands.items():
        depth, cr, evaluated = hand_frame_values(local, evaluator, faces)
        ok, why, st, c = _hand_checks(depth, cr, evaluated, world, object_pose, holding,
                                      object_vertices, table_z)
        per[side], contact[side] = st, c
        held.append(holding & (cr > MIN_CONTACT_RATIO))
        if not ok and why_first is None:
            why_first = why
    (lr, _, _, fr), (ll, _, _, fl) = hands["right"], hands["left"]
    # in the object frame (distances are the same), each distinct two-hand pose once
    n = len(lr)
    key = np.round(np.concatenate([lr[:, :8], ll[:, :8]], 1).reshape(n, -1), 7)
    _, first = np.unique(key, axis=0, return_index=True)
    hh = hand_hand_frames(lr[first], fr, ll[first], fl, volume=False)
    bad_moves = unsupported_moves(object_pose, object_vertices, np.stack(held), min_holders)
    stats = {"max_penetration_mm": max(p["max_penetration_mm"] for p in per.values()),
             "min_holding_contact_ratio": min(p["min_holding_contact_ratio"] for p in per.values()),
             "mean_holding_contact_ratio": round(float(np.mean(
                 [p["mean_holding_contact_ratio"] for p in per.values()])), 4),
             "holding_frames": max(p["holding_frames"] for p in per.values()),
             "evaluated_frames": sum(p["evaluated_frames"] for p in per.values()),
             "min_object_height_mm": min(p["min_object_height_mm"] for p in per.values()),
             "min_hand_height_mm": min(p["min_hand_height_mm"] for p in per.values()),
             "hand_hand_max_depth_mm": round(float(hh.depth_cm.max()) * 10, 3),
             "hand_hand_frames": int(len(first)),
             "unsupported_moves": int(len(bad_moves)), **per}
    if why_first is not None:
        return False, why_first, stats, contact
    if hh.depth_cm.max() / 100.0 > MAX_HAND_HAND_PENETRATION:
        return False, "hand_hand", stats, contact
    if len(bad_moves):
        return False, "unsupported", stats, contact
    return True, "ok", stats, contact
