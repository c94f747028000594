"""The refinement's skinning against the real hand models, and the hand's contact regions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoflow.hands import load_hand
from hoflow.hands.regions import contact_regions, palm_frame, skinning_weights
from hoflow.refine.rig import (HandRig, forward_kinematics, joint_params, outer_weights,
                               relative_transforms, skin_relative, skin_slots, unpose_lbs)
from hoflow.rotations import axis_angle_to_matrix


def _pose(hand, B, seed):
    g = torch.Generator().manual_seed(seed)
    go = torch.randn(B, 3, generator=g) * 0.6
    hp = hand.random_pose(B, generator=g)
    t = torch.randn(B, 3, generator=g) * 0.1
    return go, hp, t


def _fk(rest_j, go, hp, t):
    rot = axis_angle_to_matrix(torch.cat([go[:, None], hp.view(-1, 15, 3)], 1))
    return forward_kinematics(rot, rest_j.expand(len(go), 16, 3), t)


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("skinning", ["dqs", "lbs"])
def test_slots_reproduce_the_hand_model(side, skinning):
    hand = load_hand("builtin", side=side, skinning=skinning)
    rig = HandRig(hand)
    betas = np.zeros(10, np.float32)
    betas[:2] = [0.8, -0.5]
    rest_v, rest_j = rig.rest(betas)
    go, hp, t = _pose(hand, 6, seed=0)
    out = hand(go, hp, t, torch.as_tensor(betas)[None].expand(6, 10))
    R_w, pos = _fk(rest_j, go, hp, t)
    np.testing.assert_allclose(pos.numpy(), out.joints.numpy(), atol=1e-6)
    V = rig.num_vertices
    rows, verts, w = torch.arange(6), torch.arange(V).expand(6, V), rig.weights.expand(6, V, 16)
    params = joint_params(rig.kind, R_w, pos, rest_j.expand(6, 16, 3))
    base = rest_v.expand(6, V, 3) if rig.kind == "dqs" else unpose_lbs(params, rows, w,
                                                                       out.vertices)
    x = skin_slots(rig.kind, params, rows, w, base)
    np.testing.assert_allclose(x.numpy(), out.vertices.numpy(), atol=2e-6)
    assert verts.shape == (6, V)


def test_relative_skinning_is_exact_at_the_reference_and_close_nearby():
    hand = load_hand("builtin")
    rig = HandRig(hand)
    rest_v, rest_j = rig.rest(np.zeros(10))
    go, hp, t = _pose(hand, 4, seed=1)
    R0, p0 = _fk(rest_j, go, hp, t)
    x0 = hand(go, hp, t).vertices
    V = rig.num_vertices
    rows, w = torch.arange(4), rig.weights.expand(4, V, 16)
    z = outer_weights(w, x0)
    same = skin_relative(relative_transforms(R0, p0, R0, p0), rows, z)
    np.testing.assert_allclose(same.numpy(), x0.numpy(), atol=1e-6)
    g = torch.Generator().manual_seed(2)
    go2, hp2 = go + 0.05 * torch.randn(4, 3, generator=g), hp + 0.05 * torch.randn(4, 45,
                                                                                 generator=g)
    t2 = t + 0.005
    R1, p1 = _fk(rest_j, go2, hp2, t2)
    moved = skin_relative(relative_transforms(R1, p1, R0, p0), rows, z)
    true = hand(go2, hp2, t2).vertices
    err = (moved - true).norm(dim=-1)
    assert (true - x0).norm(dim=-1).max() > 0.01                 # a real move ...
    assert err.max() < 1.5e-3 and err.mean() < 2e-4              # ... followed closely


@pytest.mark.parametrize("side", ["right", "left"])
def test_contact_regions_face_the_palm_side(side):
    hand = load_hand("builtin", side=side)
    with torch.no_grad():
        out = hand(torch.zeros(1, 3), torch.zeros(1, 45), torch.zeros(1, 3))
    v, j = out.vertices[0].double().numpy(), out.joints[0].double().numpy()
    reg = contact_regions(hand)
    _, _, n = palm_frame(j, side)
    # the built-in hand's palm faces -y for both sides (the left is the x-mirror)
    np.testing.assert_allclose(n, [0, -1, 0], atol=0.1)
    palm = v[reg["palm"]]
    assert len(reg["palm"]) > 50 and all(len(reg[f]) > 10 for f in
                                         ("thumb", "index", "middle", "ring", "pinky"))
    # palm vertices lie on the palm side of the wrist-knuckle plane
    assert ((palm - j[0]) @ n).mean() > 0.005
    # every finger pad holds its tip vertex
    for i, f in enumerate(("thumb", "index", "middle", "ring", "pinky")):
        assert int(hand.tip_vertex_ids[i]) in reg[f]
    assert set(reg["all"]) == set(np.concatenate([reg[k] for k in reg if k != "all"]))
    assert skinning_weights(hand).shape == (hand.num_vertices, 16)


@pytest.mark.parametrize("spacing", [1, 2, 3, 4])
def test_knots_interpolate_frames_and_no_knot_sees_a_single_frame(spacing):
    # the correction at frame t is knot values mixed linearly: frame indices themselves
    # (a linear function) are reproduced exactly, the first and last frames are knots, and
    # with spacing >= 2 every knot weighs on at least 2 frames (a knot of one frame, e.g. the
    # last one of a 160-frame clip after a knot at 158, was pushed and pulled unlike its
    # neighbours: the refined wrist's acceleration at the last frame was a median 1.7x the
    # raw motion's, 22.2 against 13.0 mm/frame^2, over 120 held-out hand tracks)
    from hoflow.refine.batch import knots

    for T in range(1, 40):
        left, right, a = knots(T, spacing)
        knot_frame = np.zeros(int(right.max()) + 1)
        for t in range(T):                                   # knots sit on frames
            if a[t] == 0:
                knot_frame[left[t]] = t
        knot_frame[right[-1]] = T - 1
        np.testing.assert_allclose(knot_frame[left] * (1 - a) + knot_frame[right] * a,
                                   np.arange(T), atol=1e-12)
        assert a[0] == 0 and left[0] == 0
        if T >= 3 and spacing >= 2:
            weight = np.zeros(len(knot_frame))
            np.add.at(weight, left, (1 - a) > 0)
            np.add.at(weight, right, a > 0)
            assert weight.min() >= 2, (T, spacing, weight)


def test_object_frame_change_component_major_matches_the_closed_form():
    # Batch.to_object / to_object_cm (what the lattice lookups read): p_obj = R^T (p - t),
    # from scipy's rotations; the component-major layout is (3, Rt*N) in slot-line order
    from scipy.spatial.transform import Rotation

    from hoflow.refine.batch import Batch

    rng = np.random.default_rng(3)
    F, Rt, N = 6, 4, 5
    R = torch.as_tensor(Rotation.random(F, random_state=3).as_matrix(), dtype=torch.float32)
    t = torch.as_tensor(rng.normal(size=(F, 3)), dtype=torch.float32)
    frames = torch.as_tensor([5, 0, 3, 3])
    p = torch.as_tensor(rng.normal(size=(Rt, N, 3)), dtype=torch.float32)
    want = np.einsum("rji,rnj->rni", R[frames].numpy(), (p - t[frames][:, None]).numpy())
    got = Batch.to_object(None, p, frames, R, t)
    cm = Batch.to_object_cm(None, p, frames, R, t)
    np.testing.assert_allclose(got.numpy(), want, atol=1e-5)
    assert cm.shape == (3, Rt * N)
    np.testing.assert_allclose(cm.t().reshape(Rt, N, 3).numpy(), want, atol=1e-5)
