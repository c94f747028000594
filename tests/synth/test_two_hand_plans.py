"""Two-hand trajectory planners (no hand model) and the two-hand gates on primitive 'hands'.

Planner checks use the planned poses only: rigid attachment (hand-from-object transform equal
to the grasp while a hand holds), who holds while the object moves, where each hand ends. Gate
checks use spheres as hands against a box, with depths known in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.synth.prompts import BIMANUAL_INTENTS
from hoflow.synth.trajectory import rigid

TABLE = 0.5


class _G:
    """The fields of a Grasp a planner reads."""

    def __init__(self, H, n, verts):
        self.hand_in_object, self.approach_dir, self.vertices = H, np.asarray(n, float), verts


def _grasp(rotvec, t, n):
    H = rigid(Rotation.from_rotvec(rotvec).as_matrix(), np.asarray(t, float))
    verts = np.asarray(t, float) + np.random.default_rng(0).normal(0, 0.02, (50, 3))
    return _G(H, n, verts)


def _moving(obj: np.ndarray) -> np.ndarray:
    box = np.array([[x, y, z] for x in (-.1, .1) for y in (-.1, .1) for z in (-.05, .05)])
    w = np.einsum("nij,vj->nvi", obj[:, :3, :3], box) + obj[:, None, :3, 3]
    return np.linalg.norm(np.diff(w, axis=0), axis=-1).max(1) > 1e-9


def _attached(track, grasp, frames):
    rel = np.einsum("nij,njk->nik", np.linalg.inv(track.object_pose[frames]),
                    track.hand_pose_rigid[frames])
    np.testing.assert_allclose(rel - grasp.hand_in_object, 0.0, atol=1e-9)


@pytest.mark.parametrize("frames", [40, 160])
@pytest.mark.parametrize("intent", BIMANUAL_INTENTS)
def test_bimanual_plan_both_hands_hold_while_it_moves(intent, frames):
    from hoflow.synth.twohand import plan_bimanual
    O0 = rigid(Rotation.from_rotvec([0, 0, 0.4]).as_matrix(), np.array([0.0, 0.0, TABLE + 0.05]))
    grasps = {"right": _grasp([0, 0, 0], [0.15, 0, 0], [1, 0, 0]),
              "left": _grasp([0, 0, np.pi], [-0.15, 0, 0], [-1, 0, 0])}
    tr = plan_bimanual(intent, O0, grasps, np.random.default_rng(3), table_z=TABLE,
                       num_frames=frames)
    mv = _moving(tr.object_pose)
    assert mv.any()
    for side, g in grasps.items():
        h = tr.hands[side]
        assert (h.holding[:-1] & h.holding[1:])[mv].all(), side      # held on every move
        _attached(h, g, np.flatnonzero(h.holding))
        start = h.hand_pose_rigid[0, :3, 3] - (O0 @ g.hand_in_object)[:3, 3]
        assert 0.15 - 1e-9 <= np.linalg.norm(start) <= 0.30 + 1e-9
        assert h.closure.max() == pytest.approx(1.0)
    assert tr.object_pose[:, 2, 3].min() >= O0[2, 3] - 1e-12          # never below the start
    if intent == "bimanual_place":
        for h in tr.hands.values():
            assert not h.holding[-1] and h.closure[-1] < 0.5
        np.testing.assert_allclose(tr.object_pose[-1, 2, 3], O0[2, 3], atol=1e-12)
    else:
        assert all(h.holding[-1] for h in tr.hands.values())


@pytest.mark.parametrize("frames", [40, 160])
def test_handover_plan_passes_the_object_from_right_to_left(frames):
    from hoflow.synth.twohand import plan_handover
    O0 = rigid(np.eye(3), np.array([0.02, 0.0, TABLE + 0.06]))
    giver = _grasp([0.3, 0, 0], [0.06, 0, 0.02], [1, 0, 0])
    receiver = _grasp([0, 0.4, 0], [-0.06, 0, 0.0], [-1, 0, 0])
    tr = plan_handover(O0, giver, receiver, np.random.default_rng(7), table_z=TABLE,
                       num_frames=frames)
    r, l = tr.hands["right"], tr.hands["left"]
    mv = _moving(tr.object_pose)
    held = (r.holding[:-1] & r.holding[1:]) | (l.holding[:-1] & l.holding[1:])
    assert mv.any() and held[mv].all()                     # never moves without a hand
    _attached(r, giver, np.flatnonzero(r.holding))
    _attached(l, receiver, np.flatnonzero(l.holding))
    ph = tr.phases
    first_move = int(np.flatnonzero(mv)[0])
    assert r.holding[first_move] and not l.holding[first_move]     # the right hand lifts it
    b0, b1 = ph["both_holding"]
    assert b1 > b0 and r.holding[b0:b1].all() and l.holding[b0:b1].all()
    assert l.holding[-1] and not r.holding[-1]                      # the left hand ends with it
    assert r.closure[-1] < 0.5 and l.closure[-1] == pytest.approx(1.0)
    # the left hand waits still and open until the object reaches the hand-over pose
    f_ho = ph["carry"][1]
    np.testing.assert_allclose(l.hand_pose_rigid[:f_ho + 1] - l.hand_pose_rigid[0], 0.0, atol=1e-12)
    assert (l.closure[:f_ho + 1] == 0).all()
    # lifted: the lower of the two grasps' vertices stays >= 3 cm above the plane at hand-over
    low = min(giver.vertices[:, 2].min(), receiver.vertices[:, 2].min())
    plane = TABLE - O0[2, 3]
    assert tr.object_pose[f_ho, 2, 3] - O0[2, 3] >= 0.03 + plane - low - 1e-9
    assert ph["receiver_holds"][1] == frames - 1


# ----------------------------------------------------------------------------- gates

@pytest.fixture(scope="module")
def box_and_ball():
    from hoflow.metrics.contact import ObjectEvaluator
    from hoflow.synth.gates import gate_protocol
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    return box, ball, ObjectEvaluator(box.vertices, box.faces, protocol=gate_protocol())


def _hand_on_face(ball, sign: float, n: int, gap: float, pose: np.ndarray):
    """A ball resting on the box's +-x face with ``gap`` m clearance (object frame)."""
    local = np.repeat((ball.vertices + [sign * (0.05 + 0.02 + gap), 0, 0])[None], n, 0)
    world = np.einsum("nij,nvj->nvi", pose[:, :3, :3], local) + pose[:, None, :3, 3]
    return local, world


def test_two_hand_gates_pass_reject_hand_hand_and_unsupported(box_and_ball):
    from hoflow.synth.gates import two_hand_gates, unsupported_moves
    box, ball, ev = box_and_ball
    n = 6
    pose = np.tile(np.eye(4), (n, 1, 1))
    pose[:, 2, 3] = 0.6 + np.array([0, 0, 0.01, 0.02, 0.03, 0.03])   # moves on frames 1->4
    faces = np.asarray(ball.faces)
    hold = np.ones(n, bool)

    def hands(hold_l=hold, hold_r=hold):
        lr, wr = _hand_on_face(ball, 1.0, n, 0.001, pose)
        ll, wl = _hand_on_face(ball, -1.0, n, 0.001, pose)
        return {"right": (lr, wr, hold_r, faces), "left": (ll, wl, hold_l, faces)}

    ok, why, st, contact = two_hand_gates(hands(), pose, ev, box.vertices, 0.5, min_holders=2)
    assert ok and why == "ok" and contact["left"].all() and st["unsupported_moves"] == 0
    assert st["hand_hand_max_depth_mm"] == 0.0 and set(st) >= {"right", "left"}
    # left hand on the right hand's face, 1 cm into the right ball: hand-hand interpenetration
    h = hands()
    lr, wr, _, _ = h["right"]
    ll = lr + [0.0, 0.0, 0.03]                     # 3 cm up, radius 2 cm: 1 cm overlap
    wl = ll + pose[:, None, :3, 3]
    h["left"] = (ll, wl, hold, faces)
    ok, why, st, _ = two_hand_gates(h, pose, ev, box.vertices, 0.5)
    assert not ok and why == "hand_hand" and st["hand_hand_max_depth_mm"] == pytest.approx(
        10.0, abs=1.5)
    # the left hand lets go on frame 3 while the object still moves: bimanual needs both
    hold_l = hold.copy()
    hold_l[3:] = False
    ok, why, st, _ = two_hand_gates(hands(hold_l=hold_l), pose, ev, box.vertices, 0.5,
                                    min_holders=2)
    assert not ok and why == "unsupported" and st["unsupported_moves"] == 2   # moves 2->3, 3->4
    ok, why, _, _ = two_hand_gates(hands(hold_l=hold_l), pose, ev, box.vertices, 0.5,
                                   min_holders=1)
    assert ok                                                         # one hand is enough
    held = np.stack([np.zeros(n, bool), np.zeros(n, bool)])
    np.testing.assert_array_equal(unsupported_moves(pose, box.vertices, held), [1, 2, 3])
