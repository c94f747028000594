"""Evaluator features (hoflow.evaluator.features) against closed-form geometry."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.evaluator.features import (FEATURE_DIM, feature_columns, motion_features,
                                       pad_features, yaw_rotate)
from hoflow.hands import load_hand

N = 6
COLS = feature_columns()


def _sequence(r0=None, t0=(0.1, -0.2, 0.5), left=False, hand_offset=(0.0, 0.0, 0.0), seed=0):
    """Object starting at pose (r0, t0), turning about x and rising; a right hand near it."""
    rng = np.random.default_rng(seed)
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    obj = ObjectInfo.from_mesh("box", box.vertices, box.faces)
    r0 = Rotation.from_rotvec([0.2, -0.4, 1.1]) if r0 is None else r0
    pose = np.tile(np.eye(4, dtype=np.float32), (N, 1, 1))
    for i in range(N):
        pose[i, :3, :3] = (r0 * Rotation.from_rotvec([0.1 * i, 0, 0])).as_matrix()
        pose[i, :3, 3] = np.asarray(t0) + np.array([0.0, 0.01 * i, 0.02 * i])

    def hand(shift):
        return HandParams(rng.normal(size=(N, 3)) * 0.5, np.abs(rng.normal(size=(N, 45))) * 0.2,
                          pose[:, :3, 3] + np.array([0.08, 0.0, 0.02]) + shift,
                          hand_model="builtin")
    hands = {"right": hand(np.asarray(hand_offset))}
    if left:
        hands["left"] = hand(np.array([-0.16, 0.0, 0.0]))
    return Sequence(fps=20.0, text="lift the box", object=obj, object_pose=pose, hands=hands)


def test_object_columns_are_relative_to_frame_zero():
    seq = _sequence()
    f = motion_features(seq, frame_step=1)
    assert f.shape == (N, FEATURE_DIM) and FEATURE_DIM == 137
    r0 = seq.object_pose[0, :3, :3].astype(np.float64)
    for i in range(N):
        rel = r0.T @ seq.object_pose[i, :3, :3]
        np.testing.assert_allclose(f[i, COLS["object_transl"]],
                                   r0.T @ (seq.object_pose[i, :3, 3] - seq.object_pose[0, :3, 3]),
                                   atol=1e-6)
        np.testing.assert_allclose(f[i, COLS["object_rot6d"]],
                                   np.concatenate([rel[:, 0], rel[:, 1]]), atol=1e-6)
    # the relative rotation is the known turn about x: 0.1 rad per frame
    ang = Rotation.from_matrix(r0.T @ seq.object_pose[3, :3, :3]).as_rotvec()
    np.testing.assert_allclose(ang, [0.3, 0, 0], atol=1e-5)


def test_hand_shift_moves_keypoints_by_the_rotated_offset():
    d = np.array([0.03, -0.02, 0.05])
    a = motion_features(_sequence(), frame_step=1)
    b = motion_features(_sequence(hand_offset=d), frame_step=1)
    r0 = _sequence().object_pose[0, :3, :3].astype(np.float64)
    kp = COLS["right_keypoints"]
    delta = (b[:, kp] - a[:, kp]).reshape(N, 21, 3)
    np.testing.assert_allclose(delta, np.broadcast_to(r0.T @ d, (N, 21, 3)), atol=1e-5)
    np.testing.assert_array_equal(a[:, COLS["right_present"]], 1.0)
    # no left hand: zeros and an absent flag
    assert not a[:, COLS["left_keypoints"]].any() and not a[:, COLS["left_present"]].any()


def test_keypoints_are_the_hand_models_in_the_scene_frame():
    seq = _sequence(left=True)
    f = motion_features(seq, frame_step=2)
    idx = np.arange(0, N, 2)
    assert len(f) == len(idx)
    T0 = seq.object_pose[0].astype(np.float64)
    for side in ("right", "left"):
        h = seq.hands[side]
        with torch.no_grad():
            kp = load_hand("builtin", side=side)(
                torch.as_tensor(h.global_orient[idx]), torch.as_tensor(h.hand_pose[idx]),
                torch.as_tensor(h.transl[idx]), torch.zeros(len(idx), 10)).keypoints.numpy()
        want = (kp - T0[:3, 3]) @ T0[:3, :3]
        np.testing.assert_allclose(f[:, COLS[f"{side}_keypoints"]].reshape(-1, 21, 3), want,
                                   atol=1e-5)
        np.testing.assert_array_equal(f[:, COLS[f"{side}_present"]], 1.0)


def test_features_ignore_the_world_frame():
    # the same motion in another world frame (every pose and the hand moved by one rigid W):
    # global_orient' = W_R R, transl' = W_R (transl + J0) + W_t - J0
    seq = _sequence()
    w_r, w_t = Rotation.from_rotvec([0.3, 0.5, -0.7]), np.array([0.4, -1.0, 0.2])
    moved = _sequence()
    W = np.eye(4)
    W[:3, :3], W[:3, 3] = w_r.as_matrix(), w_t
    moved.object_pose = (W @ seq.object_pose).astype(np.float32)
    h = moved.hands["right"]
    j0 = load_hand("builtin", side="right").rest_joints[0].numpy().astype(np.float64)
    h.global_orient = (w_r * Rotation.from_rotvec(h.global_orient)).as_rotvec().astype(np.float32)
    h.transl = ((h.transl + j0) @ w_r.as_matrix().T + w_t - j0).astype(np.float32)
    np.testing.assert_allclose(motion_features(moved, 1), motion_features(seq, 1), atol=2e-5)


def test_yaw_rotate_is_the_object_turned_about_its_vertical_axis():
    # turning the canonical mesh by R_z (object pose T_t R_z^T, hands unchanged) is yaw_rotate
    seq = _sequence(left=True)
    a = 0.7
    rz = np.eye(4)
    rz[:3, :3] = Rotation.from_rotvec([0, 0, a]).as_matrix()
    turned = _sequence(left=True)
    turned.object_pose = (seq.object_pose @ rz.T).astype(np.float32)
    want = motion_features(turned, 1)
    got = yaw_rotate(torch.as_tensor(motion_features(seq, 1))[None], torch.tensor([a]))[0]
    np.testing.assert_allclose(got.numpy(), want, atol=2e-5)


def test_pad_features_repeats_the_last_frame():
    x, n = pad_features([np.ones((2, 3)), np.arange(12.0).reshape(4, 3)])
    assert x.shape == (2, 4, 3) and n.tolist() == [2, 4]
    np.testing.assert_array_equal(x[0, 2:], 1.0)
    with pytest.raises(Exception, match="frame_step"):
        motion_features(_sequence(), frame_step=0)
