"""Repair an object mesh so the metrics see the solid it describes (numpy/scipy; manifold3d
for unions, trimesh rays to orient open patches).

Real scanned / CAD meshes describe one solid in many ways that change what a naive metric
computes (measured on the shared OakInk / GraspXL meshes: 106 of 130 are not closed
2-manifolds). :func:`repair_mesh` makes, in this order:

1. **Duplicate vertices merged** (within :data:`MERGE_TOL` = 1 µm, far below any contact
   threshold): STL-style per-face vertices and seams become shared, so topology queries work.
2. **Degenerate faces dropped**: faces with a repeated vertex (after merging). Zero-area faces
   with three distinct vertices are kept: dropping them would open a closed mesh, and they add
   nothing to a winding number or a boolean.
3. **Duplicate faces dropped**: a face listed twice with the same orientation is kept once
   (manifold3d accepts such a mesh and counts its volume twice: the OakInk ``can_s120`` IV
   doubled). A face listed once per orientation (double-sided) is kept once where the
   surface is double-sided (every face of OakInk ``bowl_s107``: the winding number of such a
   mesh is 0 everywhere, so nothing is ever 'inside' and manifold3d gives volume 0), dropped
   in both copies where it is an internal wall (two bodies glued face to face), and kept in
   both copies where it is a zero-thickness fin with free edges (see :func:`_two_sided`).
4. **Winding fixed**: faces are oriented consistently across every edge shared by exactly two
   faces (breadth-first over the face graph). A closed patch with negative volume is flipped
   (an inside-out mesh) unless it lies inside another closed patch (a cavity). An open patch is
   flipped when rays cast along its normals say they point inwards (ray parity, majority vote
   over up to :data:`RAY_SAMPLES` faces).
5. **Overlapping closed bodies united** (manifold3d): 'inside' is the union, and a penetration
   depth must be the depth into the union, not to a face buried inside another body.

What cannot be repaired (boundary edges of an open surface, edges shared by more than two
faces, orientation conflicts of a non-orientable patch) is listed in
:attr:`RepairedMesh.problems`; metrics on such a mesh are flagged approximate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from hoflow.errors import InputError
from hoflow.geometry.distance import check_mesh
from hoflow.geometry.orient import (RAY_SAMPLES, edge_defects, edge_slots, face_normals,
                                    orient_faces, ray_crossings, sample_per_group)

__all__ = ["RepairedMesh", "MeshRepairWarning", "repair_mesh", "MERGE_TOL"]

MERGE_TOL = 1e-6     # metres: vertices closer than this are one vertex
_OVERLAP_TOL = 1e-9  # m^3 (1 mm^3): bodies overlapping less than this are left as they are
_CHECK_SAMPLES = 192  # faces whose two sides are checked by an exact winding number


class MeshRepairWarning(UserWarning):
    """The object mesh could not be fully repaired; metrics on it are approximate."""


@dataclass
class RepairedMesh:
    """``vertices`` (V,3) float64 metres and ``faces`` (F,3) int64 of the repaired mesh;
    ``repairs``: what was changed (one short sentence each, empty if nothing); ``problems``:
    what remains that makes inside/outside (and so IV and depth) approximate."""

    vertices: np.ndarray
    faces: np.ndarray
    repairs: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when the result is closed and consistently oriented (exact inside test)."""
        return not self.problems

    def warning(self, source: str = "object") -> str | None:
        """One line for a user, or None when the repair is complete."""
        if self.complete:
            return None
        return (f"{source}: mesh is not a closed solid after repair ({'; '.join(self.problems)}"
                "); IV and penetration are approximate")


# ------------------------------------------------------------------------------------ steps
def _merge_vertices(v: np.ndarray, f: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray,
                                                                       int]:
    pairs = cKDTree(v).query_pairs(tol, output_type="ndarray")
    if len(pairs) == 0:
        return v, f, 0
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(v), len(v)))
    n, lab = connected_components(g, directed=False)
    # each cluster keeps the position of its lowest-index vertex (no geometry moves)
    first = np.full(n, len(v))
    np.minimum.at(first, lab, np.arange(len(v)))
    return v, first[lab][f], len(v) - n


def _canonical(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,3) each face rotated to start at its lowest index, and (F,) bool orientation flag
    (True when its next corner is the lower of the other two)."""
    r = np.argmin(f, axis=1)
    idx = (r[:, None] + np.arange(3)) % 3
    rot = np.take_along_axis(f, idx, axis=1)
    return rot, rot[:, 1] < rot[:, 2]


def _dedupe_faces(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Drop same-orientation duplicates; resolve double-sided faces (see :func:`_two_sided`)."""
    notes = []
    rot, pos = _canonical(f)
    _, first = np.unique(rot, axis=0, return_index=True)   # the same rotated triple
    keep = np.zeros(len(f), bool)
    keep[first] = True
    if (~keep).any():
        notes.append(f"dropped {int((~keep).sum())} duplicate faces")
    f, pos = f[keep], pos[keep]
    _, gid, cnt = np.unique(np.sort(f, axis=1), axis=0, return_inverse=True, return_counts=True)
    gid = gid.reshape(-1)                              # faces with the same vertex set
    pair = cnt[gid] == 2                               # ... listed once per orientation
    if not pair.any():
        return f, notes
    second = pair & ~pos
    k = f[~second]
    drop, keep_both = _two_sided(v, k, pair[~second])
    n_drop, n_one = int(drop.sum()), int((pair[~second] & ~drop & ~keep_both).sum())
    if n_drop:
        notes.append(f"dropped {n_drop} internal double-sided walls ({2 * n_drop} faces)")
    if n_one:
        notes.append(f"made {n_one} double-sided faces single-sided")
    twins = f[second & np.isin(gid, gid[~second][keep_both])]   # second copies kept too
    return np.concatenate([k[~drop], twins]), notes


def _two_sided(v: np.ndarray, f: np.ndarray, is_pair: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """For double-sided faces (``is_pair``, one copy in ``f``): (F,) bool masks of faces to
    drop in both copies, and to keep in both copies; the others keep one copy. Per
    edge-connected region R of such faces, with edge counts taken in ``f``:

    * R has a free edge (only R uses it) and is attached to the rest (an edge keeps >= 2
      faces without R): a zero-thickness fin or flap on a solid. Both copies stay: together
      they enclose nothing and keep every edge closed.
    * R has no free edge, is attached, removing it leaves no edge with one face, and R lies
      inside the rest (ray parity both ways), or removing
      every such region closes the mesh: an internal wall (two bodies glued face to face, a
      layer inside a solid wall). Both copies go.
    * otherwise (a whole double-sided surface or sheet, whose winding number is 0 everywhere:
      nothing would be inside): one copy stays, oriented later.
    """
    key, _ = edge_slots(f, len(v))
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1, 3)
    pf = np.flatnonzero(is_pair)
    e = inv[pf]                                          # (P,3) edge ids of the pair faces
    g = coo_matrix((np.ones(3 * len(pf)), (np.repeat(np.arange(len(pf)), 3),
                                           len(pf) + e.reshape(-1))),
                   shape=(len(pf) + len(uniq),) * 2)
    reg = connected_components(g, directed=False)[1][:len(pf)]
    reg = np.unique(reg, return_inverse=True)[1].reshape(-1)
    n_reg = int(reg.max()) + 1
    # per (region, edge): how many of the region's faces use the edge
    (r_id, e_id), used = (lambda u: (u[0].T, u[1]))(
        np.unique(np.stack([np.repeat(reg, 3), e.reshape(-1)], 1), axis=0, return_counts=True))
    before, after = cnt[e_id], cnt[e_id] - used

    def per_region(mask):
        out = np.zeros(n_reg, bool)
        np.logical_or.at(out, r_id, mask)
        return out
    attached = per_region(after >= 2)
    fin = per_region(before == 1) & attached
    cand = ~per_region(before == 1) & attached & ~per_region(after == 1)
    drop_r = np.zeros(n_reg, bool)
    if cand.any():
        in_cand = np.isin(np.arange(len(f)), pf[cand[reg]])
        rest = f[~in_cand]
        if edge_defects(rest, len(v))[0] == 0 < edge_defects(f, len(v))[0]:
            drop_r = cand      # dropping every candidate closes the mesh: they are walls
        else:                  # parity, as the rest is not oriented yet; all rays at once
            nrm, _ = face_normals(v, f)
            fr = sample_per_group(reg, np.flatnonzero(cand[reg]), RAY_SAMPLES)  # into pf
            c, n = v[f[pf[fr]]].mean(axis=1), nrm[pf[fr]]
            odd = ray_crossings(v, rest, np.concatenate([c, c]),
                                np.concatenate([n, -n])) % 2 == 1
            share = np.bincount(np.tile(reg[fr], 2), weights=odd, minlength=n_reg) / \
                np.maximum(np.bincount(np.tile(reg[fr], 2), minlength=n_reg), 1)
            drop_r = cand & (share > 0.75)
    drop, both = np.zeros(len(f), bool), np.zeros(len(f), bool)
    drop[pf], both[pf] = drop_r[reg], fin[reg]
    return drop, both


def _unite(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Replace overlapping closed bodies by their union (cavities kept); unchanged if the
    bodies are disjoint or manifold3d rejects one of them."""
    import manifold3d as m3

    from hoflow.geometry.solid import manifold_arrays, to_manifold

    nv = len(v)
    key, _ = edge_slots(f, nv)
    r = np.repeat(np.arange(len(f)), 3)
    _, inv = np.unique(key, return_inverse=True)
    g = coo_matrix((np.ones(len(r)), (r, len(f) + inv.reshape(-1))),
                   shape=(len(f) + inv.max() + 1,) * 2)
    _, lab = connected_components(g, directed=False)
    body = lab[:len(f)]
    ids = np.unique(body)
    if len(ids) < 2:
        return v, f, None
    pos, neg, total = [], [], 0.0
    for b in ids:
        fb = f[body == b]
        used, local = np.unique(fb, return_inverse=True)
        man = to_manifold(v[used], local.reshape(-1, 3), allow_negative=True)
        if man is None:
            return v, f, None
        if man.volume() > 0:
            pos.append(man)
            total += man.volume()
        else:
            neg.append(to_manifold(v[used], local.reshape(-1, 3)[:, ::-1]))
    if not pos or any(m is None for m in neg):
        return v, f, None
    union = m3.Manifold.batch_boolean(pos, m3.OpType.Add)
    if total - union.volume() <= max(_OVERLAP_TOL, 1e-6 * total):
        return v, f, None
    if neg:
        union = union - m3.Manifold.batch_boolean(neg, m3.OpType.Add)
    uv, uf = manifold_arrays(union)
    return uv, uf, f"united {len(pos)} overlapping closed bodies into one solid"


def _check_solid(v: np.ndarray, f: np.ndarray) -> str | None:
    """Why a closed, balanced mesh is still not a plain solid, or None. Its winding number
    is then an integer off the surface: just in front of / behind a face it must be 0 / 1,
    or 0 / 0 for a zero-thickness fin outside. 1 / 1 is a sheet buried inside the solid (a
    depth would be measured to it), 1 / 2 overlapping parts (the volume counts twice), -1 / 0
    a part facing inwards. Checked exactly at :data:`_CHECK_SAMPLES` seeded faces."""
    import igl

    t = v[f]
    volume = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()) / 6.0
    if not volume > 1e-9 * float(np.prod(np.ptp(v, axis=0)) or 1.0):
        return "the closed surface encloses no volume (flat, double-sided or inside out)"
    nrm, good = face_normals(v, f)
    sel = sample_per_group(np.zeros(len(f), np.int64), np.flatnonzero(good), _CHECK_SAMPLES)
    eps = 1e-6 * float(np.ptp(v, axis=0).max())
    c = t[sel].mean(axis=1)
    w = np.round(igl.winding_number(v, f, np.concatenate([c + eps * nrm[sel],
                                                          c - eps * nrm[sel]])))
    front, back = w[:len(sel)], w[len(sel):]
    buried = (front == 1) & (back == 1)
    other = ~((front == 0) & (back <= 1)) & ~buried
    if buried.any() or other.any():
        what = [f"{int(buried.sum())} buried inside the solid"] if buried.any() else []
        what += [f"{int(other.sum())} in overlapping or inward-facing parts"] if other.any() \
            else []
        return f"of {len(sel)} sampled faces, {' and '.join(what)}"
    return None


# ------------------------------------------------------------------------------------ entry
def repair_mesh(vertices, faces, source: str = "object", merge_tol: float = MERGE_TOL
                ) -> RepairedMesh:
    """Repair a (V,3) metres / (F,3) mesh for metrics (module docstring): merge duplicate
    vertices, drop degenerate and duplicate faces, fix winding, unite overlapping closed
    bodies. Returns a :class:`RepairedMesh` (unreferenced vertices removed).

    Raises:
        InputError: bad arrays, or nothing but degenerate faces.
    """
    v, f = check_mesh(vertices, faces, source, "object")
    repairs: list[str] = []
    v, f, merged = _merge_vertices(v, f, merge_tol)
    if merged:
        repairs.append(f"merged {merged} duplicate vertices")
    deg = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if deg.any():
        f = f[~deg]
        repairs.append(f"dropped {int(deg.sum())} degenerate faces")
    if len(f) == 0:
        raise InputError(source, "faces", "at least one non-degenerate triangle",
                         got="only faces with repeated vertices")
    f, notes = _dedupe_faces(v, f)
    repairs += notes
    f, notes, problems = orient_faces(v, f)
    repairs += notes
    bnd, _, unclosed = edge_defects(f, len(v))
    if not problems and not bnd and not unclosed:
        v, f, note = _unite(v, f)
        if note:
            repairs.append(note)
    used, f = np.unique(f, return_inverse=True)
    v, f = v[used], f.reshape(-1, 3).astype(np.int64)
    bnd, _, unclosed = edge_defects(f, len(v))
    if bnd:
        problems.append(f"{bnd} boundary edges (open surface)")
    if unclosed:
        problems.append(f"{unclosed} edges where the surface does not close (shared by an "
                        "odd number of faces or by faces that disagree in orientation)")
    if not problems:
        note = _check_solid(v, f)
        if note:
            problems.append(note)
    return RepairedMesh(np.ascontiguousarray(v), np.ascontiguousarray(f), repairs, problems)
