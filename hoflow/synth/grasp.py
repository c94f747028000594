"""Grasp synthesis: place the palm on the object, close each finger until contact, check it.

Works with any :class:`hoflow.hands.HandModel` (built-in or MANO): everything the search needs
(palm frame, per-finger vertex groups, finger closing directions) is derived from the model's
rest joints, joint limits and a few forward passes (:class:`hoflow.synth.grasp_hand.GraspHand`,
built once per model).

Algorithm (object canonical frame, z up, object resting on the plane z = min object z):

1. Sample a palm point p on the surface (area-weighted) whose normal n is not facing down, is
   at least 1.5 cm above the plane and is exposed (4 cm out along n is free space, so not the
   inside of a cup). The palm faces -n; the fingers point along the object's thinnest
   tangent direction (so they wrap around it), random sign, ~20 deg (1 sd) noise.
2. Slide the open hand (thumb abducted) along n and keep the first offset where the whole
   hand clears the object and the table by a sampled gap (2-12 mm).
3. Close each finger along its closing path (joint-limit flexion; for the thumb six paths
   toward different opposition targets). The finger vertices along every path are tabulated
   once per hand at 121 levels (the fingers are independent kinematic chains, so any
   combination of per-finger levels is read from the tables without a forward pass). Per
   finger: the first coarse level (every 10th) with a vertex within ``CONTACT_EPS`` of the
   object (or the table, an obstacle), then the deepest fine level around it whose squeeze
   into the surface stays under 0.5-2 mm (soft finger pads). A finger *touches* when its
   distal pad (within 4.5 cm of the tip) is within ``CONTACT_EPS``; the thumb path whose
   contact best opposes the fingers is kept. If the thumb and two fingers do not touch, or do
   not oppose, the same palm placement is retried once with the hand turned 180 deg about n.
4. Verify with exact signed distances (:class:`hoflow.geometry.distance.MeshSDF`): reject when
   the deepest hand vertex is more than ``MAX_PENETRATION`` (5 mm) inside the object, when the
   thumb and at least two other fingers are not in contact, when the thumb does not oppose the
   fingers (its contact normal less than 90 deg away from their mean contact normal, both
   projected on the plane across the approach direction: the palm takes the load along it),
   or when the hand dips more than 2 mm below the support plane.

The search uses a trilinear SDF lattice (:class:`hoflow.geometry.sdf_grid.SDFGrid`, ~5 mm
cells, at most 40^3 nodes) for speed; only the acceptance test uses exact distances.
Deterministic given the rng.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from hoflow.geometry.distance import MeshSDF
from hoflow.geometry.sdf_grid import SDFGrid
from hoflow.synth.gates import MAX_PENETRATION
from hoflow.synth.grasp_hand import FINGERS, GraspHand, unit

# m: a finger touches when a vertex is this close while closing: 0.5 mm inside the shared
# contact distance (hoflow.geometry.contact.CONTACT_THRESHOLD, 4.5 mm) that the sequence gates
# and the metrics use, so a finger the sampler counts as touching is in contact there too.
CONTACT_EPS = 0.004
TABLE_TOLERANCE = 0.002   # m: how far a hand vertex may dip below the support plane


# ----------------------------------------------------------------------------- grasp search

@dataclass
class Grasp:
    """An accepted grasp in the object's canonical frame.

    hand_in_object: (4,4) object-from-rest-hand rigid transform (apply to the posed hand's
    zero-global-orient vertices). hand_pose: (45,) absolute axis-angle. open_pose: (45,).
    approach_dir: (3,) unit, from the object toward the palm (object frame). levels: (5,).
    finger_contact: (5,) bool, FINGERS order. max_penetration, contact_ratio: exact, metres /
    fraction of hand vertices within CONTACT_EPS. vertices: (V,3) hand in the object frame.
    """

    hand_in_object: np.ndarray
    hand_pose: np.ndarray
    open_pose: np.ndarray
    approach_dir: np.ndarray
    levels: np.ndarray
    finger_contact: np.ndarray
    max_penetration: float
    contact_ratio: float
    vertices: np.ndarray
    attempts: int


class GraspSampler:
    """Samples grasps of one object with one hand.

    Args:
        gh: :class:`GraspHand`.  vertices (V,3), faces (F,3): object mesh, canonical frame.
        max_res: most grid nodes per axis (40: ~8 mm cells for 25 cm objects; the large
            two-hand objects use 64, ~7 mm at 40 cm, so their 8 mm walls are resolved).
    """

    def __init__(self, gh: GraspHand, vertices: np.ndarray, faces: np.ndarray,
                 max_res: int = 40):
        self.gh = gh
        self.v, self.f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
        self.exact = MeshSDF(self.v, self.f)
        ext = float((self.v.max(0) - self.v.min(0)).max())
        # ~5 mm cells (at most max_res^3 nodes, ~8 mm for the largest objects at 40): the grid
        # only guides the search, the acceptance test is exact.
        res = int(np.clip(np.ceil((ext + 0.06) / 0.005), 24, max_res))
        self.grid = self._grid(res, padding=0.03, band=0.015)
        self.table_z = float(self.v[:, 2].min())
        tri = self.v[self.f]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.area = 0.5 * np.linalg.norm(cr, axis=1)
        self.face_normals = cr / np.maximum(2 * self.area[:, None], 1e-12)
        self.centroid = (tri.mean(1) * self.area[:, None]).sum(0) / self.area.sum()
        self.palm_weights = self._palm_faces()

    def for_hand(self, gh: GraspHand) -> "GraspSampler":
        """A sampler of the same object for another hand (e.g. the left one): the object's
        distance structures are shared, not rebuilt."""
        other = copy.copy(self)
        other.gh = gh
        return other

    def _grid(self, res: int, padding: float, band: float) -> SDFGrid:
        """SDF lattice over the bbox + padding. Nodes farther than ``band`` from the surface
        hold a lower bound (>= band) instead of the exact distance (much cheaper to build);
        the search only compares distances against thresholds below 2 cm."""
        lo, hi = self.v.min(0) - padding, self.v.max(0) + padding
        axes = [np.linspace(lo[i], hi[i], res) for i in range(3)]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        pts = np.stack([xx, yy, zz], axis=-1)              # [z, y, x] node order (grid_sample)
        sdf = self.exact.signed_distance(pts, band=band).distance
        return SDFGrid(torch.as_tensor(sdf, dtype=torch.float32),
                       torch.as_tensor(lo, dtype=torch.float32),
                       torch.as_tensor(hi, dtype=torch.float32))

    def sdf_fast(self, pts: np.ndarray) -> np.ndarray:
        """Trilinear grid signed distance of (P,3) object-frame points (metres)."""
        return self.grid.sample(torch.as_tensor(pts, dtype=torch.float32)).numpy()

    # -- candidate placement -----------------------------------------------------------------
    def _palm_faces(self) -> np.ndarray:
        """Sampling weights (F,) of faces a palm can be placed against: not facing down, not
        at the table, and exposed (4 cm out along the normal is >= 2.5 cm from the object,
        which excludes the inside of cups and bowls and narrow gaps)."""
        tri = self.v[self.f]
        c = tri.mean(1)
        ok = (self.face_normals[:, 2] > -0.3) & (c[:, 2] > self.table_z + 0.015)
        ok &= self.sdf_fast(c + 0.04 * self.face_normals) >= 0.025
        if not ok.any():
            ok[:] = True
        w = self.area * ok
        return w / w.sum()

    def _surface_point(self, rng: np.random.Generator):
        fi = int(rng.choice(len(self.f), p=self.palm_weights))
        tri = self.v[self.f[fi]]
        r1, r2 = rng.random(), rng.random()
        s = np.sqrt(r1)
        p = (1 - s) * tri[0] + s * (1 - r2) * tri[1] + s * r2 * tri[2]
        return p, self.face_normals[fi]

    def _orientation(self, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Rotation taking the rest palm normal to -n and the finger direction along the
        object's thinnest tangent direction (random sign, ~20 deg noise)."""
        # Tangent basis and the object's width along tangent directions through the centroid.
        a = unit(np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0]))
        b = np.cross(n, a)
        ang = np.linspace(0, np.pi, 12, endpoint=False)
        dirs = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
        proj = self.v @ dirs.T
        width = proj.max(0) - proj.min(0)
        th = ang[int(np.argmin(width))] + rng.normal(0, 0.35) + (np.pi if rng.random() < .5 else 0)
        t = np.cos(th) * a + np.sin(th) * b
        gh = self.gh
        src = np.stack([-gh.palm_normal, gh.finger_dir, np.cross(-gh.palm_normal, gh.finger_dir)], 1)
        dst = np.stack([n, t, np.cross(n, t)], 1)
        return dst @ src.T           # R @ (-palm_normal) = n  =>  palm faces -n

    # -- one attempt -------------------------------------------------------------------------
    def obstacle(self, pts: np.ndarray) -> np.ndarray:
        """Fast distance to the nearest obstacle (object SDF or the support plane), (P,)."""
        return np.minimum(self.sdf_fast(pts), pts[:, 2] - self.table_z)

    def attempt(self, rng: np.random.Generator) -> tuple[Grasp | None, str]:
        """One placement + closing + acceptance test -> (grasp or None, reason)."""
        cand, why = self.search(rng)
        if why in ("no_opposition", "few_contacts"):
            # Same palm point, hand turned 180 deg about the normal: the thumb and fingers
            # swap sides, which often turns a failed closure into an opposed one.
            p, n, R = cand["placement"]
            flip = 2.0 * np.outer(n, n) - np.eye(3)               # rotation by pi about n
            cand2, why2 = self.search(rng, (p, n, flip @ R))
            if why2 == "ok":
                cand, why = cand2, why2
        if why != "ok":
            return None, why
        return self._verify(cand["R"], cand["t"], cand["levels"], cand["n"], cand["thumb_path"])

    def search(self, rng: np.random.Generator, placement=None) -> tuple[dict, str]:
        """Placement and finger closing on the SDF grid -> (candidate dict, reason); reason
        'ok' means it is worth the exact acceptance test. The candidate holds R (3,3), t (3,),
        levels (5,), thumb_path, n (3,) and placement (p, n, R) when the search got that far.
        ``placement`` (p (3,), n (3,), R (3,3)) skips step 1."""
        gh = self.gh
        open_v = gh.open_vertices
        # 1. Draw placements until the open hand clears the table (cheap, no distances).
        for _ in range(12 if placement is None else 1):
            p, n, R = placement or (*self._surface_point(rng), None)
            if placement is None:
                R = self._orientation(n, rng)
            if ((open_v - gh.palm_center) @ R.T + p + 0.01 * n)[:, 2].min() > self.table_z + 0.003:
                break
        else:
            return {}, "below_table"
        # 2. Palm offset: put the palm centre on p + n*o, scan o, keep the first clear one.
        gap = rng.uniform(0.002, 0.012)
        offs = np.linspace(-0.01, 0.08, 31)
        # Every 3rd vertex (~3 mm apart, well inside the gap range); exact test comes later.
        base = (open_v[::3] - gh.palm_center) @ R.T + p
        pts = base[None] + offs[:, None, None] * n
        d = self.obstacle(pts.reshape(-1, 3)).reshape(len(offs), -1).min(1)
        clear = np.flatnonzero(d >= gap)
        if len(clear) == 0:
            return {}, "no_clearance"
        t = p - gh.palm_center @ R.T + offs[clear[0]] * n
        # 3. Close every finger path from the tables: coarse levels, then the fine levels
        # around the first contact. A finger stops at the object or at the table (an
        # obstacle, not a contact) and presses in by at most ``squeeze`` (soft finger pads).
        squeeze = rng.uniform(0.0005, 0.002)
        L, step = gh.LEVELS, gh.COARSE_STEP
        coarse = gh.coarse_levels
        paths = [(f, k) for f in FINGERS for k in range(len(gh.paths[f]))]
        # Coarse pass on every 2nd finger vertex (the fine pass below uses all of them).
        blocks = self._dist_blocks(gh.coarse_tables, R, t)
        first = [np.flatnonzero(b.min(1) <= CONTACT_EPS) for b in blocks]
        hit = [i for i, h in enumerate(first) if len(h)]
        # Fine window: the 2*step+1 levels around the first coarse contact (same length for
        # every path so all windows go through one grid query).
        fine = {i: np.arange(2 * step + 1) + int(np.clip(coarse[first[i][0]] - step, 0,
                                                          L - 2 * step - 1)) for i in hit}
        level = {pk: 0.5 for pk in paths}              # a finger that touches nothing relaxes
        touched, where = {pk: False for pk in paths}, {}
        fblocks = self._dist_blocks([gh.tables[paths[i][0]][paths[i][1], fine[i]] for i in hit],
                                    R, t) if hit else []
        for i, b in zip(hit, fblocks):
            f, k = paths[i]
            ok = np.flatnonzero(b.min(1) >= -squeeze)
            j = ok[-1] if len(ok) else 0
            level[f, k] = fine[i][j] / (L - 1)
            pad = b[j, gh.pads[f]]
            if len(ok) and pad.min() <= CONTACT_EPS:
                touched[f, k] = True
                where[f, k] = gh.tables[f][k, fine[i][j], np.flatnonzero(gh.pads[f])[pad.argmin()]] @ R.T + t
        # Early rejections from the grid search (cheap): thumb + two fingers must touch.
        thumbs = [k for k in range(len(gh.paths["thumb"])) if touched["thumb", k]]
        others = [f for f in FINGERS[1:] if touched[f, 0]]
        cand = {"R": R, "t": t, "n": n, "thumb_path": thumbs[0] if thumbs else 0,
                "placement": (p, n, R)}
        cand["levels"] = np.array([level[f, cand["thumb_path"] if f == "thumb" else 0]
                                   for f in FINGERS])
        if not thumbs or len(others) < 2:
            return cand, "few_contacts"
        # Opposition: pick the contacting thumb path whose contact normal best opposes the
        # fingers' mean contact normal, both projected on the plane across the approach
        # direction (exact closest faces of the contact points).
        pts = np.stack([where[f, 0] for f in others] + [where["thumb", k] for k in thumbs])
        nrm = self.face_normals[self.exact.signed_distance(pts).face]
        nrm = nrm - (nrm @ n)[:, None] * n             # lateral part (the palm pushes along -n)
        fingers_n = unit(nrm[:len(others)].mean(0) + 1e-9)
        dots = unit(nrm[len(others):] + 1e-9) @ fingers_n
        cand["thumb_path"] = tp = thumbs[int(np.argmin(dots))]
        cand["levels"] = np.array([level[f, tp if f == "thumb" else 0] for f in FINGERS])
        if dots.min() >= 0.0:
            return cand, "no_opposition"
        return cand, "ok"

    def _dist_blocks(self, tabs: list, R: np.ndarray, t: np.ndarray) -> list:
        """List of (C,Vf_i,3) rest-hand vertex tables -> list of (C,Vf_i) obstacle distances
        after the placement (R,t), computed in one grid query."""
        pts = np.concatenate([tb.reshape(-1, 3) for tb in tabs])
        d = self.obstacle(pts @ R.T.astype(np.float32) + t.astype(np.float32))
        out, o = [], 0
        for tb in tabs:
            c, v = tb.shape[:2]
            out.append(d[o:o + c * v].reshape(c, v))
            o += c * v
        return out

    def _verify(self, R, t, levels, n, thumb_path: int) -> tuple[Grasp | None, str]:
        gh = self.gh
        pose = gh.pose_at(levels, thumb_path)
        v = gh.forward(pose[None])[0] @ R.T + t
        if v[:, 2].min() < self.table_z - TABLE_TOLERANCE:
            return None, "below_table"
        res = self.exact.signed_distance(v, band=0.02)
        sd = res.distance
        depth = float(max(0.0, -sd.min()))
        if depth > MAX_PENETRATION:
            return None, "penetration"
        pads = {f: gh.groups[f][gh.pads[f]] for f in FINGERS}
        touch = np.array([sd[pads[f]].min() <= CONTACT_EPS for f in FINGERS])
        if not touch[0] or touch[1:].sum() < 2:
            return None, "few_contacts"
        normals = []
        for i, f in enumerate(FINGERS):
            if touch[i]:
                k = pads[f][int(np.argmin(sd[pads[f]]))]
                normals.append(self.face_normals[res.face[k]])
        lateral = np.array(normals) - (np.array(normals) @ n)[:, None] * n   # as in search()
        others = unit(lateral[1:].mean(0) + 1e-9)
        if unit(lateral[0] + 1e-9) @ others >= 0.0:
            return None, "no_opposition"
        H = np.eye(4)
        H[:3, :3], H[:3, 3] = R, t
        return Grasp(H, pose, gh.open_pose.copy(), n.copy(), np.asarray(levels), touch, depth,
                     float((sd <= CONTACT_EPS).mean()), v, 1), "ok"

    def sample(self, rng: np.random.Generator, max_attempts: int = 40) -> tuple[Grasp | None, dict]:
        """Try up to ``max_attempts`` placements; returns (grasp or None, reason -> count)."""
        reasons: dict[str, int] = {}
        for k in range(1, max_attempts + 1):
            g, why = self.attempt(rng)
            reasons[why] = reasons.get(why, 0) + 1
            if g is not None:
                g.attempts = k
                return g, reasons
        return None, reasons
