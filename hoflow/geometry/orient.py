"""Face orientation of triangle meshes: consistent winding across shared edges, outward
normals, and ray-parity inside tests that do not depend on the winding (numpy/scipy; trimesh
rays, embree when installed).

Used by :func:`hoflow.geometry.repair.repair_mesh`. Conventions: (F,3) int64 faces, face ``i``
has edge slots ``3i + k`` running from corner ``k`` to corner ``k + 1``; metres.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

__all__ = ["edge_slots", "edge_counts", "edge_defects", "orient_faces", "ray_crossings",
           "face_normals", "sample_per_group", "RAY_SAMPLES"]

RAY_SAMPLES = 24     # faces per open patch whose normals are tested by ray parity
_FLIP_MARGIN = 0.2   # flip an open patch when inward votes beat outward by 20 % of samples


def edge_slots(f: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """(3F,) undirected edge key per face corner slot (face i, edge k: corner k -> k+1) and
    (3F,) bool: the slot's direction runs from the lower to the higher vertex index."""
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return lo * np.int64(nv) + hi, a < b


def edge_counts(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(3F,) number of faces sharing the edge of each face slot (1: boundary, 2: manifold)."""
    key, _ = edge_slots(np.asarray(faces, dtype=np.int64), num_vertices)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return cnt[inv.reshape(-1)]


def edge_defects(f: np.ndarray, nv: int) -> tuple[int, int, int]:
    """(boundary edges, non-manifold edges (> 2 faces), unclosed edges). An edge is unclosed
    when it is not a boundary edge yet not as many faces traverse it one way as the other:
    the winding number then jumps by a non-integer across the surface there, so inside /
    outside is not exact (a balanced edge, even one shared by 4 faces, is fine)."""
    key, up = edge_slots(f, nv)
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    net = np.bincount(inv, weights=np.where(up, 1.0, -1.0), minlength=len(uniq))
    return (int((cnt == 1).sum()), int((cnt > 2).sum()),
            int(((np.abs(net) > 0.5) & (cnt > 1)).sum()))


def orient_faces(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, list[str], list[str]]:
    """Consistent orientation over manifold edges, then outward per patch (module docs)."""
    nf, nv = len(f), len(v)
    key, up = edge_slots(f, nv)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    uniq, start, cnt = np.unique(ks, return_index=True, return_counts=True)
    two = start[cnt == 2]
    sa, sb = order[two], order[two + 1]           # the two slots of each manifold edge
    fa, fb = sa // 3, sb // 3
    parity = (up[sa] == up[sb]).astype(np.int8)    # same direction: one face must flip
    ok = fa != fb
    fa, fb, parity = fa[ok], fb[ok], parity[ok]
    g = coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(nf, nf))
    n_patch, patch = connected_components(g, directed=False)
    # BFS from a virtual root joined to the first face of every patch
    roots = np.unique(patch, return_index=True)[1]
    rows = np.concatenate([fa, np.full(len(roots), nf)])
    cols = np.concatenate([fb, roots])
    tree_g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nf + 1, nf + 1))
    bfs, pred = breadth_first_order(tree_g, nf, directed=False, return_predecessors=True)
    pk = np.minimum(fa, fb).astype(np.int64) * (nf + 1) + np.maximum(fa, fb)
    srt = np.argsort(pk)
    pk, par_sorted = pk[srt], parity[srt]
    nodes = bfs[1:]
    p = pred[nodes]
    edge_par = np.zeros(len(nodes), dtype=np.int8)
    real = p != nf                                 # tree edges between two faces
    if real.any():
        q = np.minimum(p[real], nodes[real]).astype(np.int64) * (nf + 1) + \
            np.maximum(p[real], nodes[real])
        edge_par[real] = par_sorted[np.searchsorted(pk, q)]
    flip_l = [0] * (nf + 1)
    for node, pa, e in zip(nodes.tolist(), p.tolist(), edge_par.tolist()):
        flip_l[node] = flip_l[pa] ^ e              # parents come first in BFS order
    flip = np.asarray(flip_l[:nf], dtype=bool)
    repairs, problems = [], []
    f = np.where(flip[:, None], f[:, ::-1], f)
    conflicts = int(((flip[fa] ^ flip[fb]) != parity.astype(bool)).sum())
    if conflicts:
        problems.append(f"{conflicts} edges whose faces cannot be oriented consistently")
    # which patches are closed: all their slots sit on manifold edges
    slot_two = np.zeros(3 * nf, bool)
    slot_two[order[np.repeat(cnt == 2, cnt)]] = True
    closed_patch = np.ones(n_patch, bool)
    np.logical_and.at(closed_patch, patch, slot_two.reshape(nf, 3).all(axis=1))
    outward = _outward_flips(v, f, patch, n_patch, closed_patch)
    f = np.where(outward[patch][:, None], f[:, ::-1], f)
    changed = int((flip ^ outward[patch]).sum())   # net, against the input orientation
    if changed:
        repairs.append(f"flipped {changed} faces (winding made consistent and outward)")
    return f, repairs, problems


def _signed_volumes(v, f, patch, n_patch) -> np.ndarray:
    t = v[f]
    six = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))
    return np.bincount(patch, weights=six, minlength=n_patch) / 6.0


def _outward_flips(v, f, patch, n_patch, closed_patch) -> np.ndarray:
    """(n_patch,) bool: patches to flip so their normals point out of the solid."""
    import igl

    flip = np.zeros(n_patch, bool)
    vol = _signed_volumes(v, f, patch, n_patch)
    neg = np.flatnonzero(closed_patch & (vol < 0))
    pos = closed_patch & (vol > 0)
    if len(neg):
        first_face = np.unique(patch, return_index=True)[1]
        probe = v[f[first_face[neg]]].mean(axis=1)
        inside = np.zeros(len(neg), bool)
        if pos.any():   # a negative patch inside a positive closed one is a cavity: keep it
            inside = igl.winding_number(v, f[pos[patch]], probe) > 0.5
        flip[neg[~inside]] = True
    open_p = np.flatnonzero(~closed_patch)
    if len(open_p):   # a clear majority only: parity is noisy on open surfaces
        votes, n = _ray_votes(v, f, patch, open_p)
        flip[open_p[votes < -np.maximum(1.0, _FLIP_MARGIN * n)]] = True
    return flip


def ray_crossings(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray,
                  dirs: np.ndarray) -> np.ndarray:
    """(R,) number of distinct surface crossings of rays from (R,3) ``origins`` along (R,3)
    unit ``dirs``. Parity is a winding-free inside test: odd = inside a closed surface.
    A hit on a shared edge or vertex is reported once per face: hits at the same distance
    (to 1e-9 of the mesh size) count once."""
    import trimesh

    if len(origins) == 0:
        return np.zeros(0, np.int64)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loc, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    if len(ray) == 0:
        return np.zeros(len(origins), np.int64)
    t = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
    res = 1e-9 * max(float(np.ptp(vertices, axis=0).max()), 1e-9)
    keys = np.unique(np.stack([ray, np.round(t / res).astype(np.int64)], axis=1), axis=0)
    return np.bincount(keys[:, 0], minlength=len(origins))


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,3) unit normals (right-hand rule) and (F,) bool: the face has a usable area."""
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    a = np.linalg.norm(n, axis=1)
    good = a > 1e-18
    return n / np.where(good, a, 1.0)[:, None], good


def sample_per_group(group: np.ndarray, candidates: np.ndarray, k: int,
                     seed: int = 0) -> np.ndarray:
    """Up to ``k`` random (seeded) indices from ``candidates`` per value of ``group[idx]``,
    grouped by that value (vectorised: no loop over groups)."""
    rng = np.random.default_rng(seed)
    idx = candidates[rng.permutation(len(candidates))]
    idx = idx[np.argsort(group[idx], kind="stable")]
    g = group[idx]
    rank = np.arange(len(idx)) - np.searchsorted(g, g, side="left")
    return idx[rank < k]


def _ray_votes(v, f, patch, which) -> tuple[np.ndarray, np.ndarray]:
    """Per patch in ``which``: the sum over up to RAY_SAMPLES faces of +1 (normal points out:
    an even number of crossings along +n and an odd number along -n), -1 (the reverse) or 0,
    and the number of faces sampled."""
    nrm, good = face_normals(v, f)
    slot = np.full(int(patch.max()) + 1, -1)
    slot[which] = np.arange(len(which))
    sel = sample_per_group(patch, np.flatnonzero((slot[patch] >= 0) & good), RAY_SAMPLES)
    votes = np.zeros(len(which))
    count = np.bincount(slot[patch[sel]], minlength=len(which)).astype(float)
    if len(sel) == 0:
        return votes, count
    c, n = v[f[sel]].mean(axis=1), nrm[sel]
    eps = max(1e-7, 1e-5 * float(np.ptp(v, axis=0).max()))   # step off the face itself
    hits = ray_crossings(v, f, np.concatenate([c + eps * n, c - eps * n]),
                         np.concatenate([n, -n]))
    out_fwd, in_bwd = hits[:len(sel)] % 2 == 0, hits[len(sel):] % 2 == 1
    vote = np.where(out_fwd & in_bwd, 1, np.where(~out_fwd & ~in_bwd, -1, 0))
    np.add.at(votes, slot[patch[sel]], vote)
    return votes, count
