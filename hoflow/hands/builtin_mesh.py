"""Procedural generator of the built-in hand asset (``hoflow/assets/builtin_hand_right.npz``).

Run once (deterministic; the asset is committed)::

    python -m hoflow.hands.builtin_mesh --out hoflow/assets/builtin_hand_right.npz --force

Construction: our own anthropometric skeleton (MANO's 16-joint tree and rest-frame
conventions, see :mod:`hoflow.hands.builtin`) -> a signed distance function made of tapered
capsules per phalanx, a rounded palm slab, thenar / hypothenar pads and a short wrist stub,
joined by polynomial smooth-min -> sampled on a 1 mm grid -> meshed by
``manifold3d.Manifold.level_set`` (marching tetrahedra, watertight 2-manifold by
construction) -> quadric decimation (libigl) to ~1,000 vertices -> vertices projected back
onto the zero level set -> LBS weights from radius-normalised distances to the bones (softmax)
smoothed over the mesh graph. Everything is designed here from textbook proportions; no data
of the MANO model is used except the rest wrist position J0, which MANO's ``transl`` refers to.

Frame (right hand, metres): fingers point along -x, the palm faces -y (back of the hand +y),
the thumb is on the +z side. Positive rotation about +z flexes the fingers toward the palm.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

__all__ = ["design_skeleton", "hand_sdf", "build_mesh", "skinning_weights",
           "fingertip_vertices", "joint_limits", "build_asset", "main"]

# --------------------------------------------------------------------------------------------
# Skeleton design (right hand). u = distance from J0 toward the fingers (-x), w = lateral
# offset toward the thumb (+z), y = dorsal offset (+y, the back of the hand).
# --------------------------------------------------------------------------------------------

REST_WRIST = np.array([0.09566994, 0.00638343, 0.0061863])  # MANO_RIGHT rest J0 (metres)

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


# --------------------------------------------------------------------------------------------
# Meshing, decimation, projection.
# --------------------------------------------------------------------------------------------

GRID_STEP = 0.001
LEVEL_SET_EDGE = 0.0024
TARGET_FACES = 2200


def _grid(sk: dict):
    lo = np.array([REST_WRIST[0] - 0.205, -0.045, -0.065])
    hi = np.array([REST_WRIST[0] + 0.045, 0.030, 0.115])
    axes = [np.arange(lo[i], hi[i] + GRID_STEP, GRID_STEP) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    vals = hand_sdf(pts, sk).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    return lo, hi, vals


def _mesh_level_set(sk: dict) -> tuple[np.ndarray, np.ndarray]:
    import manifold3d

    # The SDF is sampled once, vectorised, on a 1 mm grid; manifold3d's per-point callback
    # then only interpolates trilinearly (calling the full SDF per point would take minutes).
    lo, hi, vals = _grid(sk)
    shape = np.array(vals.shape)
    neg = -vals

    def inside(x: float, y: float, z: float) -> float:  # manifold3d: positive inside
        g = (np.array([x, y, z]) - lo) / GRID_STEP
        i = np.clip(np.floor(g).astype(int), 0, shape - 2)
        f = g - i
        c = neg[i[0]:i[0] + 2, i[1]:i[1] + 2, i[2]:i[2] + 2]
        c = c[0] * (1 - f[0]) + c[1] * f[0]
        c = c[0] * (1 - f[1]) + c[1] * f[1]
        return float(c[0] * (1 - f[2]) + c[1] * f[2])

    m = manifold3d.Manifold.level_set(inside, list(lo) + list(hi), LEVEL_SET_EDGE)
    mesh = m.to_mesh()
    return np.asarray(mesh.vert_properties[:, :3], float), np.asarray(mesh.tri_verts, np.int64)


def _project(v: np.ndarray, sk: dict, iters: int = 3) -> np.ndarray:
    """Newton steps onto the SDF's zero level set (undoes decimation shrinkage)."""
    eps = 1e-5
    for _ in range(iters):
        d = hand_sdf(v, sk)
        g = np.stack([(hand_sdf(v + eps * e, sk) - d) / eps for e in np.eye(3)], 1)
        v = v - (d / np.maximum((g * g).sum(1), 1e-6))[:, None] * g
    return v


def build_mesh(sk: dict) -> tuple[np.ndarray, np.ndarray]:
    """Rest right-hand skin: (V,3) float64 vertices (metres) and (F,3) int64 faces, closed
    2-manifold, outward winding (level set -> quadric decimation -> surface projection)."""
    import igl

    v, f = _mesh_level_set(sk)
    u, g, _, _ = igl.qslim(np.asfortranarray(v), np.asfortranarray(f.astype(np.int32)),
                           TARGET_FACES)
    u, g = np.asarray(u), np.asarray(g, np.int64)
    used = np.unique(g)
    remap = -np.ones(len(u), np.int64)
    remap[used] = np.arange(len(used))
    return _project(u[used], sk), remap[g]


# --------------------------------------------------------------------------------------------
# Skinning weights, fingertip vertices, joint limits.
# --------------------------------------------------------------------------------------------

PALM_BONE_RADIUS = 0.013
WEIGHT_TEMPERATURE = 0.22   # softmax temperature on radius-normalised bone distance
WEIGHT_SMOOTHING = (4, 0.5)  # (iterations, step) of graph-Laplacian smoothing
WEIGHT_PRUNE = 2e-3


def _segment_distance(p, a, b):
    ba = b - a
    t = np.clip(((p - a) @ ba) / max(ba.dot(ba), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ba), axis=1), t


def skinning_weights(v: np.ndarray, f: np.ndarray, sk: dict) -> np.ndarray:
    """(V,16) LBS weights, rows summing to 1.

    Each joint owns the bone leaving it (joint -> child or tip); the wrist owns the palm
    (wrist -> each knuckle, wrist -> thumb CMC, and the wrist stub). Distances are divided by
    the bone's local radius so thin fingers and the thick palm compete fairly; a softmax turns
    them into weights, and a few graph-Laplacian steps smooth the blend across joints.
    """
    j, end, rad = sk["joints"], sk["bone_end"], sk["bone_radius"]
    nd = np.zeros((len(v), 16))
    palm_targets = [j[1], j[4], j[7], j[10], j[13], j[0] + np.array([0.03, 0.0, 0.0])]
    nd[:, 0] = np.min([_segment_distance(v, j[0], t)[0] for t in palm_targets], 0) \
        / PALM_BONE_RADIUS
    for jid in range(1, 16):
        d, t = _segment_distance(v, j[jid], end[jid])
        nd[:, jid] = d / (rad[jid, 0] + (rad[jid, 1] - rad[jid, 0]) * t)
    logits = -(nd - nd.min(1, keepdims=True)) / WEIGHT_TEMPERATURE
    w = np.exp(logits)
    w /= w.sum(1, keepdims=True)
    # Graph smoothing over mesh edges (uniform Laplacian).
    import scipy.sparse as sp
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v),) * 2).tocsr()
    adj = ((adj + adj.T) > 0).astype(float)
    deg = np.asarray(adj.sum(1)).ravel()
    iters, step = WEIGHT_SMOOTHING
    for _ in range(iters):
        w = (1 - step) * w + step * (adj @ w) / deg[:, None]
    w[w < WEIGHT_PRUNE] = 0.0
    return w / w.sum(1, keepdims=True)


def fingertip_vertices(v: np.ndarray, sk: dict) -> np.ndarray:
    """(5,) vertex ids of the fingertips (thumb, index, middle, ring, pinky): the vertex
    farthest along each distal bone's direction among those near the tip."""
    ids = []
    for k, name in enumerate(TIP_ORDER):
        dist_joint = FINGER_JOINTS[name][2]
        d = sk["bone_end"][dist_joint] - sk["joints"][dist_joint]
        d /= np.linalg.norm(d)
        near = np.linalg.norm(v - sk["tips"][k], axis=1) < 0.012
        score = np.where(near, (v - sk["joints"][dist_joint]) @ d, -np.inf)
        ids.append(int(np.argmax(score)))
    return np.array(ids, np.int64)


# Local ranges (radians) of (twist, abduction, flexion) per joint, about the joint's local axes
# (``design_skeleton()['axes']``). Rows follow MANO order of joints 1..15. Flexion follows
# anatomical ranges; twist / abduction are as tight as possible while still containing MANO's
# mean hand pose (``hands_mean``), whose distal twists reach -0.35 rad.
_MCP = ((-0.40, 0.20), (-0.30, 0.30), (-0.30, 1.50))
_PIP = ((-0.30, 0.15), (-0.10, 0.10), (-0.10, 1.65))
_DIP = ((-0.40, 0.15), (-0.12, 0.18), (-0.15, 1.25))
_THUMB = (((-0.30, 0.60), (-0.60, 0.40), (-0.40, 0.85)),   # CMC: pronation, abd., flexion
          ((-0.35, 0.15), (-0.35, 0.25), (-0.40, 0.90)),   # MCP
          ((-0.12, 0.20), (-0.20, 0.45), (-0.30, 1.20)))   # IP
LOCAL_RANGES = np.array([_MCP, _PIP, _DIP] * 4 + list(_THUMB))  # (15,3,2)


def joint_limits(sk: dict) -> np.ndarray:
    """(15,3,2) world-axis-angle component bounds: the axis-aligned box around every pose
    ``sum_k theta_k * axis_k`` with theta_k in LOCAL_RANGES (exact box of that zonotope)."""
    out = np.zeros((15, 3, 2))
    for i in range(15):
        axes = sk["axes"][i + 1]              # rows: twist, abduction, flexion (unit vectors)
        lo_hi = LOCAL_RANGES[i]               # (3 local, 2)
        contrib = axes[:, :, None] * lo_hi[:, None, :]   # (local, world comp, 2)
        out[i, :, 0] = contrib.min(-1).sum(0)
        out[i, :, 1] = contrib.max(-1).sum(0)
    return out


def build_asset() -> dict:
    """Everything the runtime model needs, as numpy arrays (right hand)."""
    sk = design_skeleton()
    v, f = build_mesh(sk)
    return {
        "vertices": v.astype(np.float64), "faces": f.astype(np.int64),
        "weights": skinning_weights(v, f, sk), "rest_joints": sk["joints"],
        "tip_vertex_ids": fingertip_vertices(v, sk), "joint_limits": joint_limits(sk),
        "joint_axes": sk["axes"][1:], "local_ranges": LOCAL_RANGES,
        "parents": np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14], np.int64),
        "format_version": np.array(1),
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate the asset (``--out PATH [--force]``); returns the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m hoflow.hands.builtin_mesh",
        description="Regenerate the built-in hand asset (deterministic, ~1 minute).",
        epilog="example: python -m hoflow.hands.builtin_mesh "
               "--out hoflow/assets/builtin_hand_right.npz --force")
    parser.add_argument("--out", required=True, help="output .npz path")
    parser.add_argument("--force", action="store_true", help="overwrite an existing file")
    args = parser.parse_args(argv)
    from hoflow.errors import HoflowError
    from hoflow.utils.io import atomic_save_npz, check_writable
    try:
        check_writable(args.out, args.force)
        asset = build_asset()
        atomic_save_npz(args.out, asset, force=args.force)
    except HoflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {len(asset['vertices'])} vertices, {len(asset['faces'])} faces")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
