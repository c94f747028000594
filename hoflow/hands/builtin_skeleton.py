"""The built-in hand's design: an anthropometric skeleton and a signed distance function.

Used by :mod:`hoflow.hands.builtin_mesh` to build the committed asset (see there for the whole
construction). MANO's 16-joint tree and rest-frame conventions (:mod:`hoflow.hands.builtin`);
the proportions are our own, from textbook anthropometry.

Frame (right hand, metres): fingers point along -x, the palm faces -y (back of the hand +y),
the thumb is on the +z side. Positive rotation about +z flexes the fingers toward the palm.
"""

from __future__ import annotations

import math

import numpy as np

from hoflow.hands.mano_arrays import MANO_RIGHT_REST_J0

__all__ = ["design_skeleton", "hand_sdf", "REST_WRIST", "FINGERS", "FINGER_JOINTS", "TIP_ORDER"]

# --------------------------------------------------------------------------------------------
# Skeleton design (right hand). u = distance from J0 toward the fingers (-x), w = lateral
# offset toward the thumb (+z), y = dorsal offset (+y, the back of the hand).
# --------------------------------------------------------------------------------------------

# The only MANO number in the design: its zero-beta rest wrist J0, which MANO's ``transl``
# refers to, so MANO-convention parameters place the built-in hand's wrist right.
REST_WRIST = MANO_RIGHT_REST_J0

# name: (mcp_u, mcp_w, splay_deg toward thumb, (L_prox, L_mid, L_dist to tip),
#        radii at (mcp, pip, dip, tip))
FINGERS = {
    "index": (0.086, 0.0265, 7.0, (0.041, 0.025, 0.0215), (0.0106, 0.0097, 0.0088, 0.0079)),
    "middle": (0.090, 0.0055, 1.0, (0.045, 0.028, 0.0230), (0.0108, 0.0099, 0.0090, 0.0081)),
    "ring": (0.086, -0.0145, -5.5, (0.042, 0.027, 0.0225), (0.0103, 0.0094, 0.0086, 0.0077)),
    "pinky": (0.078, -0.0330, -12.0, (0.033, 0.020, 0.0200), (0.0093, 0.0084, 0.0077, 0.0070)),
}
# MANO joint slots of each finger's (mcp, pip, dip) joints, and of the tip keypoints 16..20.
FINGER_JOINTS = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9),
                 "ring": (10, 11, 12), "thumb": (13, 14, 15)}
TIP_ORDER = ("thumb", "index", "middle", "ring", "pinky")

# Thumb: CMC position (u, w, y), in-palm-plane angle from the index direction, palmar pitch,
# lengths (metacarpal, proximal, distal to tip), radii at (cmc, mcp, ip, tip).
THUMB_CMC = (0.024, 0.024, -0.012)
THUMB_ANGLE_DEG, THUMB_PITCH_DEG = 50.0, 12.0
THUMB_LENGTHS = (0.041, 0.032, 0.0285)
THUMB_RADII = (0.0140, 0.0125, 0.0115, 0.0101)
# The thumb pad faces between the palm (-y) and the fingers; flexion turns the thumb toward
# this direction, so a fist brings the thumb pad onto the index / middle fingers.
THUMB_PAD_MIX = 0.5  # 0 = pure palmar flexion, 1 = within the palm plane (toward the fingers)

PALM_POLYGON_UW = np.array([  # palm outline in (u, w), counter-clockwise seen from +y
    (-0.012, -0.0255), (0.015, -0.0350), (0.050, -0.0430), (0.078, -0.0430),
    (0.089, -0.0330), (0.096, -0.0120), (0.098, 0.0060), (0.094, 0.0250),
    (0.084, 0.0370), (0.050, 0.0350), (0.015, 0.0300), (-0.012, 0.0260)])
PALM_Y_RANGE = (-0.0155, 0.0090)   # palmar / dorsal surface heights of the palm slab
PALM_ROUND = 0.0075
WRIST_STUB = (-0.024, 0.004)       # u range of the forearm stub the skin ends with
WRIST_SEMI_AXES = (0.0265, 0.0175)  # half width (w) and half thickness (y)


def _dir(angle_deg: float, pitch_deg: float = 0.0) -> np.ndarray:
    """World direction of a bone at ``angle`` toward +z from -x, pitched toward -y."""
    a, p = math.radians(angle_deg), math.radians(pitch_deg)
    return np.array([-math.cos(a) * math.cos(p), -math.sin(p), math.sin(a) * math.cos(p)])


def _uwy(u: float, w: float, y: float = 0.0) -> np.ndarray:
    return REST_WRIST + np.array([-u, y, w])


def design_skeleton() -> dict:
    """Rest joints (16,3), tip points (5,3), per-joint bone segments and radii, and per-joint
    local (twist, abduction, flexion) axes, all in metres / unit vectors, right hand."""
    joints = np.zeros((16, 3))
    joints[0] = REST_WRIST
    tips, axes = {}, np.zeros((16, 3, 3))
    bone_end, bone_r = np.zeros((16, 3)), np.zeros((16, 2))
    palmar = np.array([0.0, -1.0, 0.0])
    for name, (u, w, splay, lengths, radii) in FINGERS.items():
        d = _dir(splay)
        p = _uwy(u, w)
        ids = FINGER_JOINTS[name]
        for k, jid in enumerate(ids):
            joints[jid] = p
            # The last bone stops one tip radius short: its rounded cap ends at the tip.
            p = p + (lengths[k] - (radii[3] if k == 2 else 0.0)) * d
            bone_end[jid] = p
            bone_r[jid] = radii[k], radii[k + 1]
            flex = np.cross(d, palmar)
            axes[jid] = np.stack([-d, np.cross(flex, -d), flex])  # twist, abduction, flexion
        tips[name] = p + radii[3] * d
    d = _dir(THUMB_ANGLE_DEG, THUMB_PITCH_DEG)
    toward_fingers = np.cross(d, np.array([0.0, 1.0, 0.0]))  # in-plane normal, points to -x/-z
    toward_fingers /= np.linalg.norm(toward_fingers)
    pad = (1 - THUMB_PAD_MIX) * palmar + THUMB_PAD_MIX * toward_fingers
    pad -= pad.dot(d) * d
    pad /= np.linalg.norm(pad)
    flex = np.cross(d, pad)
    p = _uwy(*THUMB_CMC)
    for k, jid in enumerate(FINGER_JOINTS["thumb"]):
        joints[jid] = p
        p = p + (THUMB_LENGTHS[k] - (THUMB_RADII[3] if k == 2 else 0.0)) * d
        bone_end[jid] = p
        bone_r[jid] = THUMB_RADII[k], THUMB_RADII[k + 1]
        axes[jid] = np.stack([-d, np.cross(flex, -d), flex])
    tips["thumb"] = p + THUMB_RADII[3] * d
    axes[0] = np.eye(3)
    return {"joints": joints, "tips": np.stack([tips[n] for n in TIP_ORDER]),
            "bone_end": bone_end, "bone_radius": bone_r, "axes": axes}


# --------------------------------------------------------------------------------------------
# Signed distance function (negative inside), vectorised over (N,3) points.
# --------------------------------------------------------------------------------------------

def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (blend radius ~k metres)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _round_cone(p, a, b, ra, rb):
    ba = b - a
    t = np.clip(((p - a) @ ba) / ba.dot(ba), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ba), axis=1) - (ra + (rb - ra) * t)


def _polygon_sdf(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """2D signed distance from (N,2) points to a simple polygon (negative inside)."""
    d = np.full(len(q), np.inf)
    inside = np.zeros(len(q), dtype=bool)
    for i in range(len(poly)):
        a, b = poly[i], poly[i - 1]
        e, w = b - a, q - a
        t = np.clip((w @ e) / e.dot(e), 0, 1)
        d = np.minimum(d, np.linalg.norm(w - t[:, None] * e, axis=1))
        c1 = q[:, 1] >= a[1]
        c2 = q[:, 1] < b[1]
        c3 = e[0] * w[:, 1] > e[1] * w[:, 0]
        flip = (c1 & c2 & c3) | (~c1 & ~c2 & ~c3)
        inside ^= flip
    return np.where(inside, -d, d)


def _palm_sdf(p: np.ndarray) -> np.ndarray:
    rel = p - REST_WRIST
    u, y, w = -rel[:, 0], rel[:, 1], rel[:, 2]
    r = PALM_ROUND
    d2 = _polygon_sdf(np.stack([u, w], 1), PALM_POLYGON_UW)
    yc, hy = 0.5 * (PALM_Y_RANGE[0] + PALM_Y_RANGE[1]), 0.5 * (PALM_Y_RANGE[1] - PALM_Y_RANGE[0])
    q = np.stack([d2 + r, np.abs(y - yc) - hy + r], 1)
    slab = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0) - r
    # Wrist stub: an elliptic cylinder along u with rounded ends (approximate SDF).
    sw, sy = WRIST_SEMI_AXES
    radial = (np.sqrt((w / sw) ** 2 + ((y + 0.003) / sy) ** 2) - 1.0) * min(sw, sy)
    mid, half = 0.5 * (WRIST_STUB[0] + WRIST_STUB[1]), 0.5 * (WRIST_STUB[1] - WRIST_STUB[0])
    cap = 0.011  # rounding of the stub's proximal end
    q2 = np.stack([radial + cap, np.abs(u - mid) - half + cap], 1)
    stub = np.linalg.norm(np.maximum(q2, 0), axis=1) + np.minimum(q2.max(1), 0) - cap
    d = _smin(slab, stub, 0.012)
    # Hypothenar pad (little-finger side of the palm, palmar half).
    d = _smin(d, _round_cone(p, _uwy(0.012, -0.026, -0.007), _uwy(0.068, -0.033, -0.007),
                             0.0095, 0.0085), 0.008)
    return d


def _web_sdf(p: np.ndarray, sk: dict) -> np.ndarray:
    """Palmar skin webs between the finger bases: the palm's palmar side reaches ~1.5 cm past
    the knuckles, so the free fingers start there (as on a real hand), not at the MCP."""
    j = sk["joints"]
    d = np.full(len(p), np.inf)
    for a, b in ((1, 4), (4, 10), (10, 7)):
        for t in (0.0, 0.35):
            pa = j[a] + t * (sk["bone_end"][a] - j[a]) + np.array([0, -0.0035, 0])
            pb = j[b] + t * (sk["bone_end"][b] - j[b]) + np.array([0, -0.0035, 0])
            d = np.minimum(d, _round_cone(p, pa, pb, 0.0062 - 0.004 * t, 0.0062 - 0.004 * t))
    return d


def hand_sdf(p: np.ndarray, sk: dict | None = None) -> np.ndarray:
    """Signed distance (metres, negative inside) of the rest right hand at (N,3) points."""
    sk = sk or design_skeleton()
    j, end, rad = sk["joints"], sk["bone_end"], sk["bone_radius"]
    palm = _smin(_palm_sdf(p), _web_sdf(p, sk), 0.006)
    parts = []
    for name, ids in FINGER_JOINTS.items():
        f = np.full(len(p), np.inf)
        for jid in ids:
            f = np.minimum(f, _round_cone(p, j[jid], end[jid], *rad[jid]))
        if name == "thumb":
            # Thenar eminence: the muscle pad between the thumb metacarpal and the palm.
            cmc, mcp = j[13], j[14]
            centre_a = cmc + np.array([-0.008, -0.004, -0.006])
            centre_b = 0.3 * cmc + 0.7 * mcp + np.array([-0.010, -0.005, -0.009])
            f = _smin(f, _round_cone(p, centre_a, centre_b, 0.0150, 0.0120), 0.012)
            # First web space: skin from the index knuckle to the thumb's proximal phalanx.
            web_a = j[1] + np.array([0.014, -0.006, 0.002])
            web_b = j[14] + 0.4 * (end[14] - j[14]) + np.array([0.0, -0.001, -0.003])
            f = _smin(f, _round_cone(p, web_a, web_b, 0.0060, 0.0072), 0.010)
            parts.append(_smin(palm, f, 0.014))
        else:
            parts.append(_smin(palm, f, 0.006))
    # Hard union between digits keeps the gaps between neighbouring fingers open.
    return np.min(np.stack(parts), axis=0)
