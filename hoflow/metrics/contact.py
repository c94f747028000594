"""Per-frame hand-object interaction metrics (IV, ID, CR, penetrating) and their reductions
(per sequence: IV/ID/CR per hand, IVU, Phy). Protocol choices: :mod:`hoflow.metrics.protocols`.

Units: metres in; ``volume_cm3`` cm^3, ``depth_cm`` cm, ``contact_ratio`` a fraction 0-1.

Speed: :class:`ObjectEvaluator` builds the object's acceleration structures (AABB tree, KD-tree,
manifold3d solid) once, in the object's canonical frame; hand vertices are moved into that
frame with the inverse pose of each frame. Only vertices within the contact band or inside the
object get exact distances (``MeshSDF.signed_distance(band=...)``).

Exact-volume shortcut (tested against the full boolean): the boolean is skipped, IV = 0, when
the frame is *provably separated*: every hand triangle has a vertex whose signed distance
exceeds that vertex's longest incident edge in the triangle (the SDF is 1-Lipschitz, so the
whole triangle is outside the object), and no object body lies inside the hand. "No hand
vertex penetrates" alone is *not* enough: a thin object part can poke between hand vertices.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import igl
import numpy as np

from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.geometry.distance import MeshSDF, check_mesh, to_object_frame
from hoflow.geometry.repair import MeshRepairWarning, RepairedMesh, repair_mesh
from hoflow.metrics.decimate import decimate_mesh
from hoflow.metrics.protocols import Protocol, get_protocol
from hoflow.metrics.volume import ObjectVolume, ShellVoxelizer, require_watertight_hand

__all__ = ["FrameMetrics", "ObjectEvaluator", "frame_metrics", "frame_metrics_posed",
           "decimate_mesh", "reduce_hand", "object_displacement", "moving_frames", "phy",
           "ivu", "mesh_area_cm2", "evaluation_frames", "iv_method", "IV_METHODS",
           "APPROXIMATE_METHODS"]

IV_METHODS = ("boolean", "proxy", "voxel", "shell", "mixed", "none")
APPROXIMATE_METHODS = frozenset({"proxy", "voxel"})
_SEPARATION_BAND_CAP = 0.02  # m; larger hand edges just mean fewer frames skip the boolean
_VOLUME_THREADS = 4          # at most; capped by os.cpu_count()


@dataclass
class FrameMetrics:
    """Per-frame arrays, each (N,): ``volume_cm3``, ``depth_cm``, ``contact_ratio`` (0-1),
    ``penetrating`` (bool: some hand vertex inside the object); ``protocol`` name,
    ``contact_threshold`` (m) and ``volume_method`` per frame ('boolean', 'proxy', 'voxel',
    'skipped', 'shell', 'none')."""

    volume_cm3: np.ndarray
    depth_cm: np.ndarray
    contact_ratio: np.ndarray
    penetrating: np.ndarray
    protocol: str = "exact"
    contact_threshold: float = CONTACT_THRESHOLD
    volume_method: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.penetrating)


def iv_method(methods) -> str:
    """One name for the IV methods of many frames: the single method of the frames that
    computed a volume ('boolean', 'proxy', 'voxel', 'shell'), 'mixed' if several, 'none' if
    no frame needed one (every frame provably separated or, latenthoi, none penetrating:
    IV is 0 without a volume computation)."""
    used = {m for m in methods if m not in ("skipped", "none")}
    if not used:
        return "none"
    return used.pop() if len(used) == 1 else "mixed"


def mesh_area_cm2(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Surface area of (...,V,3) meshes in cm^2 -> (...)."""
    t = np.asarray(vertices)[..., np.asarray(faces), :]
    cr = np.cross(t[..., 1, :] - t[..., 0, :], t[..., 2, :] - t[..., 0, :])
    return 0.5 * np.linalg.norm(cr, axis=-1).sum(-1) * 1e4


def evaluation_frames(num_frames: int, protocol: "str | Protocol" = "exact") -> np.ndarray:
    """Indices of the frames a protocol evaluates in a ``num_frames``-frame sequence."""
    p = get_protocol(protocol)
    if p.num_frames is None or num_frames <= p.num_frames:
        return np.arange(num_frames)
    return np.round(np.linspace(0, num_frames - 1, p.num_frames)).astype(np.int64)


def _check_hand(hand_vertices, hand_faces) -> tuple[np.ndarray, np.ndarray]:
    hv = np.asarray(hand_vertices, dtype=np.float64)
    if hv.ndim == 2:
        hv = hv[None]
    if hv.ndim != 3 or hv.shape[-1] != 3 or hv.shape[1] == 0 or hv.shape[0] == 0:
        raise InputError("frame_metrics", "hand_vertices", "a non-empty (V, 3) or (N, V, 3) array",
                         got=hv.shape)
    if not np.isfinite(hv).all():
        raise InputError("frame_metrics", "hand_vertices", "finite values", got="NaN/inf")
    _, hf = check_mesh(hv[0], hand_faces, "frame_metrics", "hand")
    return hv, hf


class ObjectEvaluator:
    """Per-frame metrics of hands against one object, structures built once.

    Args:
        vertices (M,3), faces (F,3): the object in its canonical frame, metres.
        protocol: 'exact' | 'latenthoi' | a Protocol.
        contact_threshold: metres; None = the protocol's (4.5 mm exact, 5 mm latenthoi).
        volume_method: exact protocol only: 'auto' | 'boolean' | 'voxel'.
        repair: repair the mesh first (:func:`hoflow.geometry.repair.repair_mesh`: merge
            duplicate vertices, drop degenerate / duplicate faces, fix winding, unite
            overlapping closed bodies); what was done is in :attr:`mesh_repairs`. A mesh that
            is not a closed solid afterwards warns (:class:`MeshRepairWarning`) and sets
            :attr:`approximate_mesh` (as does ``repair=False``: the mesh is not checked).
        name: the object's name in that warning.
    """

    def __init__(self, vertices, faces, protocol: "str | Protocol" = "exact",
                 contact_threshold: float | None = None, volume_method: str = "auto",
                 repair: bool = True, name: str = "object"):
        self.protocol = get_protocol(protocol)
        v, f = check_mesh(vertices, faces, "frame_metrics", "object")
        if repair:
            self.repair = repair_mesh(v, f, name)
            note = self.repair.warning(name)
            if note:
                warnings.warn(note, MeshRepairWarning, stacklevel=2)
        else:   # taken as given: not known to be a closed solid, so flagged approximate
            self.repair = RepairedMesh(v, f, problems=["not checked (repair=False)"])
        v, f = self.repair.vertices, self.repair.faces
        if self.protocol.decimate_faces:
            v, f = decimate_mesh(v, f, self.protocol.decimate_faces)
        self.vertices, self.faces = v, f
        thr = self.protocol.contact_threshold if contact_threshold is None else contact_threshold
        if not (np.isfinite(thr) and thr > 0):
            raise InputError("frame_metrics", "contact_threshold", "a positive length in metres",
                             got=thr)
        self.contact_threshold = float(thr)
        self.volume_method = volume_method
        self.sdf = MeshSDF(v, f, source="object")
        # a mesh the repair found not to be a plain solid (open, self-overlapping) gets the
        # proxy, even where manifold3d would accept it (repair=False: taken as given)
        self.volume = (ObjectVolume(v, f, self.sdf, trust_solid=self.repair.complete or
                                    not repair)
                       if self.protocol.volume == "exact" else None)
        self.shell = (ShellVoxelizer(v, f, self.protocol.volume_pitch)
                      if self.protocol.volume == "latenthoi_shell" else None)
        if self.volume is not None:
            # One vertex per connected body, to detect a body wholly inside the hand.
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components
            r = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
            c = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
            _, lab = connected_components(coo_matrix((np.ones_like(r), (r, c)),
                                                     shape=(len(v), len(v))), directed=False)
            used = np.unique(f)
            _, first = np.unique(lab[used], return_index=True)
            self._body_reps = v[used[first]]

    @property
    def mesh_repairs(self) -> list[str]:
        """What :func:`repair_mesh` changed (one sentence each; empty if nothing)."""
        return list(self.repair.repairs)

    @property
    def approximate_mesh(self) -> bool:
        """True when the mesh is not a closed solid after repair (or was not checked):
        inside/outside, IV and depth are then approximate whatever volume method runs."""
        return not self.repair.complete

    # -- per frame ---------------------------------------------------------------------------
    def evaluate(self, hand_vertices, hand_faces, poses=None, show_progress: bool = False
                 ) -> FrameMetrics:
        """Metrics of (N,V,3) or (V,3) hand vertices (world frame if ``poses`` (N,4,4)
        world-from-object are given, else already in the object frame)."""
        hv, hf = _check_hand(hand_vertices, hand_faces)
        n = len(hv)
        if poses is not None:
            T = np.asarray(poses, dtype=np.float64)
            if T.ndim == 2:
                T = np.broadcast_to(T, (n, 4, 4))
            if T.shape != (n, 4, 4):
                raise InputError("frame_metrics", "object_poses",
                                 f"({n}, 4, 4) poses, one per hand frame", got=T.shape)
            if not np.isfinite(T).all():
                raise InputError("frame_metrics", "object_poses", "finite values", got="NaN/inf")
            local = to_object_frame(hv, T)
        else:
            T, local = None, hv
        p = self.protocol
        exact_vol = p.volume == "exact"
        band = self.contact_threshold
        if exact_vol:
            require_watertight_hand(hf)
            # The band only sets how many distances are exact (any band is correct); frame 0's
            # longest edge (+10 % for skinning stretch) lets most separated frames certify.
            e0 = np.linalg.norm(local[0, hf] - np.roll(local[0, hf], 1, axis=1), axis=-1)
            band = max(band, min(1.1 * float(e0.max()), _SEPARATION_BAND_CAP))
        res = self.sdf.signed_distance(local, band=band)
        d = res.distance                                              # (N,V)
        pen_v = d < 0
        penetrating = pen_v.any(axis=1)
        depth_cm = np.where(penetrating, np.max(np.where(pen_v, -d, 0.0), axis=1), 0.0) * 100.0
        if p.signed_contact:
            contact = (d <= self.contact_threshold).mean(axis=1)
        else:
            contact = (np.abs(d) < self.contact_threshold).mean(axis=1)
        if p.gate_contact:
            contact = np.where(penetrating, contact, 0.0)
        vol = np.zeros(n)
        methods = ["none"] * n
        todo = []  # frames whose volume must be computed
        if exact_vol:
            separated = np.zeros(n, dtype=bool)
            free = np.flatnonzero(~penetrating)   # penetrating frames need the boolean anyway
            if len(free):
                separated[free] = self._separated(local[free], d[free], hf)
            for i in range(n):
                if separated[i] and not self._body_inside_hand(local[i], hf):
                    methods[i] = "skipped"
                else:
                    todo.append(i)
        elif p.volume == "latenthoi_shell":   # reference: IV only on penetrating frames
            todo = [int(i) for i in np.flatnonzero(penetrating)]

        def one(i: int) -> tuple[float, str]:
            if exact_vol:
                return self.volume.intersection(local[i], hf, self.volume_method, p.volume_pitch)
            return self.shell.volume(None if T is None else T[i], hv[i], hf), "shell"

        if exact_vol and todo and self.volume.manifold is None and self.volume_method == "auto":
            _ = self.volume.proxy  # build the lazy proxy once, before the worker threads
        bar = None
        if show_progress:
            from tqdm import tqdm
            bar = tqdm(total=len(todo), desc="volume", leave=False)
        # manifold3d releases the GIL: booleans of different frames run in parallel threads
        workers = min(_VOLUME_THREADS, os.cpu_count() or 1) if exact_vol and len(todo) > 1 else 1
        pool = ThreadPoolExecutor(max_workers=workers)
        try:
            for i, (v, how) in zip(todo, pool.map(one, todo)):
                vol[i], methods[i] = v, how
                if bar is not None:
                    bar.update()
        finally:  # on Ctrl-C / SIGTERM drop the queued frames instead of computing them all
            pool.shutdown(wait=True, cancel_futures=True)
            if bar is not None:
                bar.close()
        return FrameMetrics(volume_cm3=vol * 1e6, depth_cm=depth_cm, contact_ratio=contact,
                            penetrating=penetrating, protocol=p.name,
                            contact_threshold=self.contact_threshold, volume_method=methods)

    @staticmethod
    def _separated(local: np.ndarray, d: np.ndarray, hf: np.ndarray) -> np.ndarray:
        """(K,V,3) hand vertices, (K,V) signed-distance lower bounds -> (K,) bool: every hand
        triangle has a corner whose distance exceeds its longest incident edge in that
        triangle, so (1-Lipschitz SDF) the whole hand surface is outside the object."""
        out = np.empty(len(local), dtype=bool)
        for i in range(len(local)):  # per frame: keeps the (F,3,3) temporaries small
            t = local[i][hf]
            e = np.linalg.norm(t - np.roll(t, -1, axis=1), axis=-1)  # edge k: corner k -> k+1
            longest = np.maximum(e, np.roll(e, 1, axis=1))           # per corner
            out[i] = (d[i][hf] > longest).any(axis=1).all()
        return out

    def _body_inside_hand(self, hand_local: np.ndarray, hf: np.ndarray) -> bool:
        lo, hi = hand_local.min(0), hand_local.max(0)
        reps = self._body_reps[((self._body_reps >= lo) & (self._body_reps <= hi)).all(1)]
        if len(reps) == 0:
            return False
        return bool((igl.winding_number(hand_local, hf, reps) > 0.5).any())


def frame_metrics(hand_vertices, hand_faces, object_vertices, object_faces,
                  protocol: "str | Protocol" = "exact", contact_threshold: float | None = None,
                  volume_method: str = "auto") -> FrameMetrics:
    """Per-frame IV / ID / CR / penetrating for one frame or a batch (the public API).

    Args:
        hand_vertices: (V,3) or (N,V,3) metres.  hand_faces: (F,3) shared; for the exact
            protocol it must be watertight (``HandModel.sealed_faces()``), for 'latenthoi'
            the reference uses the plain open ``HandModel.faces``.
        object_vertices: (M,3) shared by all frames, or (N,M,3) per frame (slower: structures
            are rebuilt per frame; prefer :func:`frame_metrics_posed`).  object_faces: (F_o,3).
        protocol: 'exact' (default) or 'latenthoi'.
        contact_threshold: metres; None = the protocol's own (4.5 mm exact, 5 mm latenthoi).
    Returns:
        :class:`FrameMetrics` with (N,) arrays (N = 1 for a single frame).
    """
    hv, _ = _check_hand(hand_vertices, hand_faces)
    ov = np.asarray(object_vertices, dtype=np.float64)
    if ov.ndim == 2:
        return ObjectEvaluator(ov, object_faces, protocol, contact_threshold,
                               volume_method).evaluate(hv, hand_faces)
    if ov.ndim != 3 or ov.shape[0] != hv.shape[0]:
        raise InputError("frame_metrics", "object_vertices",
                         f"(M, 3) or ({hv.shape[0]}, M, 3) matching the hand frames",
                         got=ov.shape)
    parts = [ObjectEvaluator(ov[i], object_faces, protocol, contact_threshold,
                             volume_method).evaluate(hv[i], hand_faces) for i in range(len(hv))]
    return FrameMetrics(*(np.concatenate([getattr(q, k) for q in parts]) for k in
                          ("volume_cm3", "depth_cm", "contact_ratio", "penetrating")),
                        protocol=parts[0].protocol, contact_threshold=parts[0].contact_threshold,
                        volume_method=sum((q.volume_method for q in parts), []))


def frame_metrics_posed(hand_vertices, hand_faces, object_vertices, object_faces, object_poses,
                        protocol: "str | Protocol" = "exact",
                        contact_threshold: float | None = None) -> FrameMetrics:
    """As :func:`frame_metrics` with the object's canonical (M,3) mesh and (N,4,4)
    world-from-object poses; world-frame (N,V,3) hand vertices. Much faster than per-frame
    object vertices (structures built once)."""
    return ObjectEvaluator(object_vertices, object_faces, protocol,
                           contact_threshold).evaluate(hand_vertices, hand_faces, object_poses)


# -- reductions --------------------------------------------------------------------------------
def reduce_hand(fm: FrameMetrics, protocol: "str | Protocol" = "exact") -> dict[str, float]:
    """One hand's sequence values: IV (cm^3) and ID (cm) averaged over penetrating frames
    (0 if none); CR (fraction) over all frames (exact) or penetrating frames (latenthoi)."""
    p = get_protocol(protocol)
    pen = np.asarray(fm.penetrating, dtype=bool)

    def over_pen(x):
        return float(np.mean(x[pen])) if pen.any() else 0.0
    cr = over_pen(fm.contact_ratio) if p.cr_over_penetrating else float(np.mean(fm.contact_ratio))
    return {"IV": over_pen(fm.volume_cm3), "ID": over_pen(fm.depth_cm), "CR": cr,
            "penetrating_frames": float(pen.mean()) if len(pen) else 0.0}


def object_displacement(object_vertices, poses) -> np.ndarray:
    """(N,) mean object-vertex displacement (m) between consecutive frames; entry 0 is 0.
    Frame by frame, (R_i - R_{i-1}) v + (t_i - t_{i-1}): memory O(M), not O(N M) (a
    327,680-face object over 160 frames needed 1.2 GB and 8 s as one einsum)."""
    ov = np.asarray(object_vertices, dtype=np.float64)
    T = np.asarray(poses, dtype=np.float64)
    out = np.zeros(len(T))
    for i in range(1, len(T)):
        dR, dt = T[i, :3, :3] - T[i - 1, :3, :3], T[i, :3, 3] - T[i - 1, :3, 3]
        if dR.any() or dt.any():
            out[i] = np.linalg.norm(ov @ dR.T + dt, axis=1).mean()
    return out


def moving_frames(displacement: np.ndarray, protocol: "str | Protocol" = "exact",
                  frame_dt: float | None = None) -> np.ndarray:
    """(N,) bool: frames where the object moves. latenthoi: displacement > 1 cm between
    evaluated frames; exact: displacement / frame_dt > 6.25 cm/s (frame_dt in seconds)."""
    p = get_protocol(protocol)
    if p.moving_displacement is not None:
        return displacement > p.moving_displacement
    if frame_dt is None or not frame_dt > 0:
        raise InputError("moving_frames", "frame_dt", "the time between frames in seconds",
                         got=frame_dt)
    return displacement / frame_dt > p.moving_speed


def phy(cr_right: np.ndarray, cr_left: np.ndarray, mask: np.ndarray | None = None,
        rule: str = "either_1pct") -> float:
    """Share (0-1) of frames (within ``mask``, default all) in contact by ``rule``:
    'either_1pct' (paper: CR_r > 1 % or CR_l > 1 %) or 'sum_2pct' (reference:
    CR_l + CR_r > 2 %). NaN when the mask selects no frame."""
    r, l = np.asarray(cr_right, float), np.asarray(cr_left, float)
    m = np.ones(len(r), bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        return float("nan")
    if rule == "either_1pct":
        ok = (r > 0.01) | (l > 0.01)
    elif rule == "sum_2pct":
        ok = (r + l) > 0.02
    else:
        raise InputError("phy", "rule", "'either_1pct' or 'sum_2pct'", got=rule)
    return float(ok[m].mean())


def ivu(iv_right: float, iv_left: float, cr_right: float, cr_left: float,
        area_right_cm2: float, area_left_cm2: float) -> float:
    """Pooled IVU (paper): (IV_r + IV_l) / (CR_r M_r + CR_l M_l) in cm (IV cm^3, CR fraction,
    M cm^2). NaN when there is no contact."""
    den = cr_right * area_right_cm2 + cr_left * area_left_cm2
    return float((iv_right + iv_left) / den) if den > 0 else float("nan")
