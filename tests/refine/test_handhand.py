"""The hand-hand term's vertex selection (:mod:`hoflow.refine.handhand`) against brute force:
every vertex of the real hand models measured against every bone capsule of the other hand,
with a point-to-segment distance written here from its formula."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _refine_scenes import FPS, sphere

from hoflow.config import RefineConfig
from hoflow.data.sequence import HandParams, Sequence
from hoflow.hands import load_hand
from hoflow.refine.batch import Batch
from hoflow.refine.core import _rig, object_lattice
from hoflow.refine.handhand import HAND_HAND_BAND, HAND_HAND_CAPSULES
from hoflow.refine.rig import CAPSULE_SEGMENTS
from hoflow.refine.sdf import SDFBank

T = 6


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|p - closest point of segment a-b|: p (V,3), a / b (C,3) -> (V,C)."""
    ab = b - a
    t = np.einsum("vck,ck->vc", p[:, None] - a[None], ab) / np.einsum("ck,ck->c", ab, ab)
    q = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - q, axis=-1)


def _scene(gap: float, seed: int) -> Sequence:
    """A right hand and a left hand turned palm up ``gap`` m under it (negative: the palms
    overlap), with random finger poses, the object far away."""
    rng = np.random.default_rng(seed)
    obj = np.tile(np.eye(4), (T, 1, 1))
    obj[:, :3, 3] = [0.0, -0.3, 0.0]
    z = np.zeros((T, 3))
    pose = lambda: rng.uniform(-0.3, 0.3, (T, 45)) * (rng.uniform(size=(T, 45)) < 0.5)  # noqa
    shift = np.c_[rng.uniform(-0.02, 0.02, T), np.full(T, gap), rng.uniform(-0.02, 0.02, T)]
    hands = {"right": HandParams(z, pose(), z, hand_model="builtin"),
             "left": HandParams(np.tile([np.pi, 0, 0], (T, 1)), pose(), shift,
                                hand_model="builtin")}
    return Sequence(FPS, "two hands", sphere(), obj.astype(np.float32), hands)


def _brute_force(seq: Sequence, hands: dict, rigs: dict):
    """{(side, frame, vertex): distance} of every vertex within the band + 1e-5 m of the
    other hand's capsules, and each such vertex's distances to their axes, from the models."""
    verts, kp = {}, {}
    with torch.no_grad():
        for side, h in hands.items():
            hp = seq.hands[side]
            out = h(*(torch.as_tensor(x, dtype=torch.float32) for x in
                      (hp.global_orient, hp.hand_pose, hp.transl)))
            v = out.vertices.double().numpy()
            verts[side] = v
            kp[side] = np.concatenate([out.joints.double().numpy(),
                                       v[:, h.tip_vertex_ids.numpy()]], 1)
    seg = np.asarray(CAPSULE_SEGMENTS)
    near, nearest = {}, {}
    for side, other in (("right", "left"), ("left", "right")):
        rad = rigs[other].capsule_radius.double().numpy()
        for f in range(T):
            d = _point_segment(verts[side][f], kp[other][f][seg[:, 0]], kp[other][f][seg[:, 1]])
            d = d - rad
            for v in np.flatnonzero(d.min(1) < HAND_HAND_BAND + 1e-5):
                near[(side, f, int(v))] = float(d[v].min())
                nearest[(side, f, int(v))] = d[v] + rad         # distances to the axes
    return near, nearest


@pytest.mark.parametrize("gap,seed", [(-0.025, 0), (-0.015, 1), (0.0, 2)])
def test_selection_matches_every_vertex_against_every_capsule(gap, seed):
    hands = {s: load_hand("builtin", s) for s in ("right", "left")}
    seq = _scene(gap, seed)
    cfg = RefineConfig()
    rigs = {s: _rig(h, cfg, "cpu") for s, h in hands.items()}
    b = Batch([seq], rigs, hands, SDFBank([object_lattice(seq.object, cfg)]), [0], cfg,
              torch.device("cpu"))
    near, nearest = _brute_force(seq, hands, rigs)
    assert len(near) > 200                                   # the hands do meet
    side_of = {t: s for t, (_, s) in enumerate(b.tracks)}
    got = {}
    hh = b.hh
    for line in range(len(hh)):
        r = int(hh.rows[line])
        for col in torch.nonzero(hh.mask[line] > 0).flatten().tolist():
            key = (side_of[int(b.row_track[r])], int(b.row_frame[r]), int(hh.verts[line, col]))
            got[key] = tuple(hh.bone[0][line, col].tolist())
    inside = {k for k, d in near.items() if d < HAND_HAND_BAND - 1e-5}
    assert inside <= set(got)                                # nothing within the band missed
    assert set(got) <= set(near)                             # nothing outside it watched
    # the capsules the energy tests each vertex against: those of the nearest axes (ties,
    # such as the two segments meeting at a joint, either way)
    for k in inside:
        axes = nearest[k]
        np.testing.assert_allclose(np.sort(axes[list(got[k])]),
                                   np.sort(axes)[:HAND_HAND_CAPSULES], atol=1e-6)
