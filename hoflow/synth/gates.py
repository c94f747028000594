"""The quality gates every synthetic sequence passes (see :mod:`hoflow.synth.generate`).

Measured with :class:`hoflow.metrics.contact.ObjectEvaluator` under the 'exact' protocol's
distances without volume (:func:`gate_protocol`): every frame's deepest hand vertex is at most
``MAX_PENETRATION`` (5 mm) inside the object; every holding frame has a contact ratio (share
of hand vertices with signed distance <= ``CONTACT_THRESHOLD``, 4.5 mm) above
``MIN_CONTACT_RATIO`` (1 %); the object never sinks more than ``OBJECT_TABLE_TOL`` and the
hand more than ``HAND_TABLE_TOL`` below the support plane.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

__all__ = ["gate_protocol", "quality_gates", "MIN_CONTACT_RATIO", "MAX_PENETRATION",
           "OBJECT_TABLE_TOL", "HAND_TABLE_TOL"]

# m: deepest allowed hand vertex inside the object, for an accepted grasp
# (hoflow.synth.grasp) and on every frame of a sequence
MAX_PENETRATION = 0.005
MIN_CONTACT_RATIO = 0.01
OBJECT_TABLE_TOL = 0.001      # m
HAND_TABLE_TOL = 0.003        # m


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
    n = len(hand_local)
    key = np.round(hand_local[:, :8].reshape(n, -1), 7)   # 8 vertices pin down the pose
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    fm = evaluator.evaluate(hand_local[first], hand_faces)
    depth = (fm.depth_cm / 100.0)[inverse.ravel()]
    cr = fm.contact_ratio[inverse.ravel()]
    obj_z = (np.einsum("nij,vj->nvi", object_pose[:, :3, :3], object_vertices)[..., 2]
             + object_pose[:, None, 2, 3]).min(1)
    hand_z = hand_world[..., 2].min(1)
    stats = {"max_penetration_mm": round(float(depth.max()) * 1000, 3),
             "min_holding_contact_ratio": round(float(cr[holding].min()), 4) if holding.any() else 0.0,
             "mean_holding_contact_ratio": round(float(cr[holding].mean()), 4) if holding.any() else 0.0,
             "holding_frames": int(holding.sum()), "evaluated_frames": int(len(first)),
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
