"""Procedural generator of the built-in hand asset (``hoflow/assets/builtin_hand_right.npz``).

Run once (deterministic; the asset is committed)::

    python -m hoflow.hands.builtin_mesh --out hoflow/assets/builtin_hand_right.npz --force

Construction (skeleton and SDF in :mod:`hoflow.hands.builtin_skeleton`, the rest here): our
own anthropometric skeleton (MANO's 16-joint tree and rest-frame conventions, see
:mod:`hoflow.hands.builtin`) -> a signed distance function made of tapered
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
import sys

import numpy as np

from hoflow.hands.builtin_skeleton import (FINGER_JOINTS, REST_WRIST, TIP_ORDER, design_skeleton,
                                           hand_sdf)

__all__ = ["build_mesh", "skinning_weights", "fingertip_vertices", "joint_limits", "build_asset",
           "main"]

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
