"""Scenes for the refinement tests (a support module, imported as ``_refine_scenes``; a
conftest is not importable by name once two folders have one): a sphere of known radius (closed-form distance) and the
built-in hand placed against it, as Sequences of a few frames."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.hands import load_hand
from hoflow.hands.regions import contact_regions

RADIUS = 0.04          # m
FRAMES = 8
FPS = 20.0
SPEED = 0.1            # m/s along x when the object moves (5 mm per frame)


def sphere(radius: float = RADIUS) -> ObjectInfo:
    """An icosphere (subdivision 4: its faces lie within 0.02 mm of the true sphere)."""
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return ObjectInfo.from_mesh("sphere", s.vertices, s.faces)


def hand_vertices(seq: Sequence, hand) -> np.ndarray:
    """(T,V,3) world vertices of the sequence's right hand (the real model)."""
    with torch.no_grad():
        return seq.hand_vertices(hand, "right").double().numpy()


def sphere_distance(seq: Sequence, hand, radius: float = RADIUS) -> np.ndarray:
    """(T,V) closed-form signed distance (m) of the hand vertices to the sphere."""
    c = seq.object_pose[:, :3, 3].astype(np.float64)
    return np.linalg.norm(hand_vertices(seq, hand) - c[:, None], axis=-1) - radius


def make_scene(hand, gap: float, moving: bool, radius: float = RADIUS,
               frames: int = FRAMES) -> Sequence:
    """The flat built-in hand with its palm facing a sphere whose nearest hand vertex is
    ``gap`` metres away (negative: that deep inside). ``moving``: sphere and hand translate
    together at :data:`SPEED` (the object is held), else both are still."""
    with torch.no_grad():
        v = hand(torch.zeros(1, 3), torch.zeros(1, 45), torch.zeros(1, 3)).vertices[0].numpy()
    palm = v[contact_regions(hand)["palm"]].astype(np.float64)
    c = np.array([palm[:, 0].mean(), 0.0, palm[:, 2].mean()])
    lo, hi = palm[:, 1].min() - radius - 0.05, palm[:, 1].min()     # centre below the palm
    for _ in range(60):                                             # bisect on the gap
        c[1] = 0.5 * (lo + hi)
        if (np.linalg.norm(v - c, axis=1) - radius).min() > gap:
            lo = c[1]
        else:
            hi = c[1]
    return _sequence(c, np.zeros(3), np.zeros(45), np.zeros(3), moving, radius, frames)


def grasp_scene(grasp, radius: float, moving: bool, frames: int = FRAMES) -> Sequence:
    """A synthesised grasp (hoflow.synth.grasp.Grasp of a sphere centred at the origin) as a
    sequence: the hand's rest-frame transform becomes global_orient / transl."""
    from hoflow.rotations import matrix_to_axis_angle

    H = np.asarray(grasp.hand_in_object, np.float64)
    go = matrix_to_axis_angle(torch.as_tensor(H[:3, :3])).numpy()
    return _sequence(np.zeros(3), go, grasp.hand_pose, H[:3, 3], moving, radius, frames,
                     rotation=H[:3, :3])


def _sequence(centre, go, pose, transl, moving, radius, frames, rotation=None) -> Sequence:
    hand = load_hand("builtin", side="right")
    j0 = hand.rest_joints[0].double().numpy()
    shift = np.arange(frames)[:, None] * np.array([SPEED / FPS, 0, 0]) * float(moving)
    obj = np.tile(np.eye(4), (frames, 1, 1))
    obj[:, :3, 3] = centre + shift
    if rotation is not None:            # hand given in the object frame: v = R v_rest + t
        transl = transl + rotation @ j0 - j0
    hp = HandParams(np.tile(go, (frames, 1)), np.tile(pose, (frames, 1)),
                    np.asarray(transl)[None] + shift, hand_model="builtin")
    return Sequence(FPS, "test", sphere(radius), obj.astype(np.float32), {"right": hp},
                    metadata={"source": "test scene"})
