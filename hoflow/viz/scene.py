"""Turn a :class:`~hoflow.data.sequence.Sequence` into renderable per-frame geometry.

Every output of :mod:`hoflow.viz` (HTML viewer, video, glTF/OBJ export) starts from a
:class:`Scene`: world-frame hand vertices per present hand, the canonical object mesh with its
per-frame world-from-object pose, triangle faces, and per-hand-vertex contact flags.

Contact: a hand vertex is "in contact" at frame n when its signed distance to the object
surface (negative inside, :class:`hoflow.geometry.distance.MeshSDF`) is below
``contact_threshold`` (4.5 mm by default, the paper's contact radius), so penetrating vertices
count as contact too. Distances are computed in the object's canonical frame (hand vertices
moved by the inverse pose), so the object's acceleration structure is built once.

Colours (shared by the viewer, the video and the glTF export): each hand has its own base
colour (:data:`HAND_RGB`: skin for the right hand, a soft green for the left, so a two-hand
motion shows which is which) and the same red contact highlight (:data:`CONTACT_RGB`).

Up axis: ``metadata["up_axis"]`` of the sequence ("x", "y" or "z"; "z" for GRAB, GraspXL and
the synthetic data). Sequences without one (DexYCB camera frames, object-relative frames) are
shown z-up unless ``up_axis=`` says otherwise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD

__all__ = ["HandTrack", "Scene", "build_scene", "load_sequences", "HAND_RGB", "CONTACT_RGB",
           "hand_rgb", "rgb_hex"]

UP_AXES = ("x", "y", "z")
HAND_RGB = {"right": (0.91, 0.72, 0.59), "left": (0.55, 0.77, 0.53)}   # base colour, RGB 0..1
CONTACT_RGB = (0.89, 0.15, 0.17)                                      # contact highlight


def hand_rgb(side: str) -> np.ndarray:
    """(3,) float64 base colour (RGB in 0..1) of the hand ``side``."""
    return np.array(HAND_RGB.get(side, HAND_RGB["right"]), dtype=np.float64)


def rgb_hex(rgb) -> str:
    """RGB in 0..1 -> "#rrggbb" (each channel truncated to 0..255, as the viewer's colours)."""
    return "#" + "".join(f"{int(float(c) * 255):02x}" for c in rgb)


@dataclass
class HandTrack:
    """One hand over N frames: ``vertices`` (N,V,3) float32 world metres, ``faces`` (F,3) int64,
    ``contact`` (N,V) bool (vertex within the contact threshold of the object)."""

    side: str
    vertices: np.ndarray
    faces: np.ndarray
    contact: np.ndarray


@dataclass
class Scene:
    """Renderable geometry of one sequence. N frames at ``fps``; all lengths in metres.

    ``object_vertices`` (Vo,3) float32 canonical object frame, ``object_faces`` (Fo,3) int64,
    ``object_pose`` (N,4,4) float32 world-from-object, ``hands`` one :class:`HandTrack` per
    present hand, ``up_axis`` 'x' | 'y' | 'z'.
    """

    title: str
    text: str
    fps: float
    object_name: str
    object_vertices: np.ndarray
    object_faces: np.ndarray
    object_pose: np.ndarray
    hands: list[HandTrack] = field(default_factory=list)
    up_axis: str = "z"
    contact_threshold: float = CONTACT_THRESHOLD

    @property
    def num_frames(self) -> int:
        """N, the number of frames."""
        return int(self.object_pose.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to one frame past the last (N / fps)."""
        return self.num_frames / self.fps

    def object_world_vertices(self) -> np.ndarray:
        """(N,Vo,3) float32 object vertices in the world frame: R @ v + t per frame."""
        R, t = self.object_pose[:, :3, :3], self.object_pose[:, :3, 3]
        return (np.einsum("nij,vj->nvi", R, self.object_vertices) + t[:, None]).astype(np.float32)

    def object_world_vertices_at(self, frame: int) -> np.ndarray:
        """(Vo,3) float64 object vertices in the world frame at one frame."""
        T = self.object_pose[frame].astype(np.float64)
        return self.object_vertices.astype(np.float64) @ T[:3, :3].T + T[:3, 3]

    def bounds(self) -> np.ndarray:
        """(2,3) world-frame min / max over every frame of every mesh."""
        pts = [self.object_world_vertices().reshape(-1, 3)]
        pts += [h.vertices.reshape(-1, 3) for h in self.hands]
        allp = np.concatenate(pts)
        return np.stack([allp.min(0), allp.max(0)])

    def focus_bounds(self, pad: float = 0.04) -> np.ndarray:
        """(2,3) box to frame a camera on: the object over all frames plus the hands in the
        frames where they touch it, padded by ``pad`` metres (all bounds if nothing touches)."""
        pts = [self.object_world_vertices().reshape(-1, 3)]
        for h in self.hands:
            touching = h.contact.any(axis=1)
            if touching.any():
                pts.append(h.vertices[touching].reshape(-1, 3))
        if len(pts) == 1 and self.hands:  # nothing touches: keep the hands in view too
            return self.bounds()
        allp = np.concatenate(pts)
        return np.stack([allp.min(0) - pad, allp.max(0) + pad])

    def up_index(self) -> int:
        """Index (0, 1, 2) of the up axis."""
        return UP_AXES.index(self.up_axis)


# --------------------------------------------------------------------------- building

def _hand_models(hand, sides, mano_dir):
    """side -> HandModel from a kind string, one HandModel, or a {side: HandModel} dict."""
    from hoflow.hands import HandModel, load_hand

    if isinstance(hand, HandModel):  # one model serves only its own side
        hand = {getattr(hand, "side", "right"): hand}
    if isinstance(hand, dict):
        missing = [s for s in sides if s not in hand]
        if missing:
            raise InputError("hand", "models", f"a hand model for every side {list(sides)}",
                             got=f"none for {missing}")
        return {s: hand[s] for s in sides}
    if not isinstance(hand, str):
        raise InputError("hand", "kind", "'builtin', 'mano', 'auto' or a HandModel",
                         got=type(hand).__name__)
    return {s: load_hand(hand, side=s, mano_dir=mano_dir) for s in sides}


def contact_flags(hand_vertices: np.ndarray, object_pose: np.ndarray, object_sdf,
                  threshold: float = CONTACT_THRESHOLD) -> np.ndarray:
    """(N,V) bool: hand vertex (N,V,3 world) has signed distance < ``threshold`` to the object.

    ``object_sdf`` is a :class:`~hoflow.geometry.distance.MeshSDF` of the canonical object mesh;
    ``object_pose`` (N,4,4) world-from-object.
    """
    from hoflow.geometry.distance import to_object_frame

    local = to_object_frame(hand_vertices, object_pose)
    lo, hi = object_sdf.bbox[0] - threshold, object_sdf.bbox[1] + threshold
    near = ((local >= lo) & (local <= hi)).all(-1)  # outside the padded box: no contact
    out = np.zeros(local.shape[:-1], bool)
    if near.any():
        # band: vertices provably farther than the threshold only get a cheap lower bound
        d = object_sdf.signed_distance(local[near], band=threshold).distance
        out[near] = d < threshold
    return out


def build_scene(seq, hand="builtin", mano_dir: str | None = None,
                contact_threshold: float = CONTACT_THRESHOLD, title: str | None = None,
                up_axis: str | None = None, device=None) -> Scene:
    """Posed geometry and contact flags of ``seq`` (a Sequence).

    Args:
        hand: 'builtin' | 'mano' | 'auto', a HandModel, or {side: HandModel}.
        mano_dir: folder with MANO_RIGHT.pkl / MANO_LEFT.pkl when ``hand='mano'``.
        contact_threshold: metres; hand vertices closer than this to the object are flagged.
        title: page / video title (default: the prompt, else the object name).
        up_axis: override ``seq.metadata['up_axis']`` ('x', 'y' or 'z').
    """
    import torch

    from hoflow.geometry.distance import MeshSDF

    src = str(seq.metadata.get("source", "sequence"))
    up = up_axis or seq.metadata.get("up_axis") or "z"
    if up not in UP_AXES:
        raise InputError(src, "up_axis", f"one of {UP_AXES}", got=repr(up))
    if not np.isfinite(contact_threshold) or contact_threshold < 0:
        raise InputError("contact_threshold", None, "a non-negative distance in metres",
                         got=contact_threshold)
    models = _hand_models(hand, list(seq.hands), mano_dir)
    sdf = None
    if len(seq.object.faces):
        sdf = MeshSDF(seq.object.vertices, seq.object.faces, source=src)
    tracks = []
    for side, model in models.items():
        with torch.no_grad():
            verts = seq.hand_vertices(model, side, device=device).detach().cpu().numpy()
        verts = verts.astype(np.float32)
        contact = (np.zeros(verts.shape[:2], bool) if sdf is None else
                   contact_flags(verts, seq.object_pose, sdf, contact_threshold))
        tracks.append(HandTrack(side, verts, model.faces.detach().cpu().numpy().astype(np.int64),
                                contact))
    text = seq.text.strip()
    return Scene(title=title if title is not None else (text or seq.object.name),
                 text=text, fps=float(seq.fps), object_name=seq.object.name,
                 object_vertices=np.asarray(seq.object.vertices, np.float32),
                 object_faces=np.asarray(seq.object.faces, np.int64),
                 object_pose=np.asarray(seq.object_pose, np.float32), hands=tracks,
                 up_axis=up, contact_threshold=float(contact_threshold))


def load_sequences(items) -> list:
    """Sequences from a mix of Sequence objects and motion-file paths (one item or a list)."""
    from hoflow.data.sequence import Sequence

    if isinstance(items, (Sequence, str, os.PathLike)):
        items = [items]
    out = []
    for it in items:
        if isinstance(it, Sequence):
            out.append(it)
        elif isinstance(it, (str, os.PathLike)):
            out.append(Sequence.load(Path(it)))
        else:
            raise InputError("sequences", None, "Sequence objects or motion-file paths",
                             got=type(it).__name__)
    if not out:
        raise InputError("sequences", None, "at least one motion file", got="none")
    return out
