"""Kinematic-aware interaction features of Inter-VAE, and the decoders' target representation.

Shapes: B sequences, N frames, P object points, 16 MANO joints. Metres, radians.

Frames of reference (the paper's prescriptions, and our choices where it is vague)
------------------------------------------------------------------------------------
* **Object motion relative to the first frame.** The whole scene (object and hand) is moved
  by one rigid transform ``A`` per sequence (:func:`scene_transform`) so the object starts at
  the origin. ``mode='full'`` (``VAEConfig``'s default) removes the whole frame-0 object pose
  (frame-0 object pose = identity): the scene is expressed in the object's own frame, so a
  sequence's yaw is no longer something the latent has to carry (and the global-rotation
  augmentation cancels out). ``mode='translation'`` (this function's default, and that of
  checkpoints made before) only subtracts the frame-0 object translation: rotations stay
  world-aligned. Either way every world-frame quantity below lives in this *scene frame*.
* **Hand translation relative to the object translation**: ``transl_rel = transl - t_o`` per
  frame (MANO ``transl``, which is added after rotating about the rest wrist J0).
* **Root-relative** = minus the posed wrist position (joint 0), translation only; the rotated
  wrist frame is already one of the 16 joint frames.
* Rotations of the hand descriptor and of the target are MANO's LOCAL joint rotations
  (global_orient + 15 hand_pose joints), as 6D = the first two matrix columns.

Blocks
------
* point descriptor (57) per point: canonical p (3) | world ``R_o p + t_o`` (3) |
  root-relative ``p_w - J_0`` (3) | in each joint frame ``R_i^T (p_w - t_i)`` (16 x 3).
* object descriptor (9): 6D(R_o) | t_o.   (= the object target)
* hand descriptor (246): 16 joint 6D (96) | transl_rel (3) | root-relative object
  translation ``t_o - J_0`` (3) | per joint ``T_i^{-1} T_o``: 6D rotation + translation (16 x 9).
* hand target (99): 16 joint 6D (96) | transl_rel (3).

The ablations of the paper's Table abl_vae zero some of these blocks on the encoders' side
(:func:`encoder_inputs`); :func:`scene_targets` gives the targets in a scene frame without a
hand-model pass (R1's pose tokens use it, so they share the VAE's frame code).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from hoflow.hands.base import HandModel, NUM_JOINTS
from hoflow.rotations import (axis_angle_to_matrix, invert_rigid, make_rigid, matrix_to_axis_angle,
                              matrix_to_rot6d, rot6d_to_matrix)

POINT_DIM = 3 + 3 + 3 + 3 * NUM_JOINTS        # 57
OBJECT_DIM = 9
HAND_DIM = 6 * NUM_JOINTS + 3 + 3 + 9 * NUM_JOINTS   # 246
HAND_TARGET_DIM = 6 * NUM_JOINTS + 3           # 99

# Channel layout of the blocks (slices of the last dimension), defined here once; the VAE's
# unit scaling, the losses and the inverse maps below index with these, never with numbers.
# object descriptor == object target (9): 6D rotation | translation t_o
OBJECT_ROT = slice(0, 6)
OBJECT_TRANSL = slice(6, OBJECT_DIM)
# hand descriptor (246) and hand target (99) share their first 99 channels:
# 16 joint 6D rotations | transl_rel
HAND_ROT = slice(0, 6 * NUM_JOINTS)                                   # 0:96
HAND_TRANSL_REL = slice(6 * NUM_JOINTS, HAND_TARGET_DIM)              # 96:99
# descriptor only: root-relative object translation t_o - J_0, then per joint i the 9
# channels [6D(R_i^T R_o) | R_i^T (t_o - t_i)]
HAND_ROOT_REL = slice(HAND_TARGET_DIM, HAND_TARGET_DIM + 3)          # 99:102
HAND_LOCAL_START = HAND_TARGET_DIM + 3                                # 102
HAND_LOCAL_WIDTH = 9


def hand_local_transl(joint: int) -> slice:
    """Channels of ``R_i^T (t_o - t_i)`` of joint ``joint`` (0..15) in the hand descriptor."""
    start = HAND_LOCAL_START + HAND_LOCAL_WIDTH * joint + 6
    return slice(start, start + 3)


# point descriptor (57) blocks: canonical p | world p_w | root-relative p_w - J_0 | joint frames
POINT_CANONICAL = slice(0, 3)
POINT_WORLD = slice(3, 6)
POINT_ROOT_REL = slice(6, 9)
POINT_JOINTS = slice(9, POINT_DIM)

# The translation channels of each block (metres; the VAE rescales exactly these)
OBJECT_TRANSL_CHANNELS = (OBJECT_TRANSL,)
HAND_TRANSL_CHANNELS = (HAND_TRANSL_REL, HAND_ROOT_REL) + tuple(
    hand_local_transl(i) for i in range(NUM_JOINTS))
HAND_TARGET_TRANSL_CHANNELS = (HAND_TRANSL_REL,)

# =============================================================================================
# Scene frame (object motion relative to the first frame)
# =============================================================================================


def scene_transform(object_pose: Tensor, mode: str = "translation") -> Tensor:
    """(B,N,4,4) world-from-object poses -> (B,4,4) transform ``A`` applied to the whole scene
    so that the frame-0 object translation is zero ('translation') or the frame-0 object pose
    is the identity ('full')."""
    first = object_pose[:, 0]
    if mode == "full":
        return invert_rigid(first)
    if mode == "translation":
        eye = torch.eye(3, dtype=first.dtype, device=first.device).expand(first.shape[0], 3, 3)
        return make_rigid(eye, -first[:, :3, 3])
    raise ValueError(f"scene mode: expected 'translation' or 'full', got {mode!r}")


def scene_hand_params(A: Tensor, object_pose: Tensor, global_orient: Tensor, transl: Tensor,
                      rest_wrist: Tensor | None, mode: str) -> tuple[Tensor, Tensor, Tensor]:
    """Object pose and MANO root parameters moved into the scene frame ``A`` (of ``mode``).

    Args: A (B,4,4) from :func:`scene_transform`; object_pose (B,N,4,4); global_orient,
    transl (B,N,3); rest_wrist (B,3) J0 for the sequence's betas (unused, may be None, for
    'translation', where rotations are unchanged).
    Returns (object_pose (B,N,4,4), global_orient (B,N,3), transl_rel (B,N,3) = hand
    translation minus object translation), all in the scene frame."""
    pose = A[:, None] @ object_pose
    if mode == "translation":   # rotation unchanged: skip the axis-angle round trip
        go, tr = global_orient, transl + A[:, None, :3, 3]
    else:
        go, tr = transform_hand_params(A, global_orient, transl, rest_wrist)
    return pose, go, tr - pose[..., :3, 3]


def scene_targets(object_pose: Tensor, global_orient: Tensor, hand_pose: Tensor,
                  transl: Tensor, mode: str, rest_wrist: Tensor | None = None
                  ) -> tuple[Tensor, Tensor]:
    """The decoders' targets in the scene frame of ``mode``, without running a hand model.

    Args: object_pose (B,N,4,4) world-from-object; global_orient (B,N,3), hand_pose (B,N,45),
    transl (B,N,3) MANO parameters; rest_wrist (B,3) J0 (needed for 'full').
    Returns (object target (B,N,9), hand target (B,N,99)), equal to ``features.object`` and
    ``features.hand_target`` of :func:`compute_features` with the same ``mode``."""
    if mode == "full" and rest_wrist is None:
        raise ValueError("scene_targets: mode 'full' needs rest_wrist (the hand's J0)")
    A = scene_transform(object_pose, mode)
    pose, go, transl_rel = scene_hand_params(A, object_pose, global_orient, transl, rest_wrist,
                                             mode)
    return object_descriptor(pose), hand_target(go, hand_pose, transl_rel)


def transform_hand_params(A: Tensor, global_orient: Tensor, transl: Tensor,
                          rest_wrist: Tensor) -> tuple[Tensor, Tensor]:
    """MANO root parameters of the hand moved by the rigid transform ``A``.

    A hand vertex is ``R_g (v - J0) + J0 + transl``; applying ``A = (R_a, t_a)`` gives new
    ``R_g' = R_a R_g`` and ``transl' = R_a (J0 + transl) + t_a - J0``.

    Args: A (B,4,4); global_orient (B,N,3); transl (B,N,3); rest_wrist J0 (B,3) for the
    sequence's betas (``joints[:, 0] - transl`` of any forward pass).
    Returns (global_orient', transl'), both (B,N,3).
    """
    Ra, ta = A[:, None, :3, :3], A[:, None, :3, 3]
    go = matrix_to_axis_angle(Ra @ axis_angle_to_matrix(global_orient))
    j0 = rest_wrist[:, None]
    tr = ((Ra @ (j0 + transl)[..., None])[..., 0]) + ta - j0
    return go, tr


# =============================================================================================
# Descriptor blocks (pure functions: closed-form geometry, tested one by one)
# =============================================================================================


def point_features(canonical: Tensor, object_pose: Tensor, joint_transforms: Tensor) -> Tensor:
    """57-d point descriptor.

    Args: canonical (B,P,3) object-frame points; object_pose (B,N,4,4) world-from-object;
    joint_transforms (B,N,16,4,4) world-from-joint (same world frame as object_pose).
    Returns (B,N,P,57): [p | p_w | p_w - J_0 | R_i^T (p_w - t_i) for i = 0..15].
    """
    B, N = object_pose.shape[:2]
    P = canonical.shape[1]
    R, t = object_pose[..., :3, :3], object_pose[..., :3, 3]
    world = canonical[:, None] @ R.transpose(-1, -2) + t[:, :, None]            # (B,N,P,3)
    Rj, tj = joint_transforms[..., :3, :3], joint_transforms[..., :3, 3]          # (B,N,16,..)
    root_rel = world - tj[:, :, None, 0]
    # R_i^T (p - t_i) for all joints at once: (B,N,P,3) x (B,N,16,3,3) -> (B,N,P,16,3)
    local = torch.einsum("bnpk,bnjkl->bnpjl", world, Rj) - torch.einsum(
        "bnjk,bnjkl->bnjl", tj, Rj)[:, :, None]
    canon = canonical[:, None].expand(B, N, P, 3)
    return torch.cat([canon, world, root_rel, local.reshape(B, N, P, 3 * NUM_JOINTS)], dim=-1)


def point_affine(object_pose: Tensor, joint_transforms: Tensor) -> tuple[Tensor, Tensor]:
    """The 57-d point descriptor as an affine map of the canonical point: ``x = M p + c``.

    Args: object_pose (B,N,4,4), joint_transforms (B,N,16,4,4) (same world frame).
    Returns M (B,N,57,3), c (B,N,57). Blocks: (I, 0) | (R_o, t_o) | (R_o, t_o - J_0) |
    (R_i^T R_o, R_i^T (t_o - t_i)) for each joint i. ``point_features`` equals ``p M^T + c``.
    """
    B, N = object_pose.shape[:2]
    Ro, to = object_pose[..., :3, :3], object_pose[..., :3, 3]
    Rj, tj = joint_transforms[..., :3, :3], joint_transforms[..., :3, 3]
    RjT = Rj.transpose(-1, -2)
    eye = torch.eye(3, dtype=Ro.dtype, device=Ro.device).expand(B, N, 3, 3)
    M = torch.cat([eye, Ro, Ro, (RjT @ Ro[:, :, None]).reshape(B, N, 3 * NUM_JOINTS, 3)], dim=2)
    local_t = (RjT @ (to[:, :, None] - tj)[..., None])[..., 0].reshape(B, N, 3 * NUM_JOINTS)
    c = torch.cat([torch.zeros_like(to), to, to - tj[:, :, 0], local_t], dim=-1)
    return M, c


def object_descriptor(object_pose: Tensor) -> Tensor:
    """(B,N,4,4) -> (B,N,9): 6D rotation | translation. Also the object decoder's target."""
    return torch.cat([matrix_to_rot6d(object_pose[..., :3, :3]), object_pose[..., :3, 3]], -1)


def joint_rotations(global_orient: Tensor, hand_pose: Tensor) -> Tensor:
    """(B,N,3), (B,N,45) axis-angle -> (B,N,16,3,3) local MANO joint rotations."""
    aa = torch.cat([global_orient[..., None, :], hand_pose.reshape(*hand_pose.shape[:-1], 15, 3)],
                   dim=-2)
    return axis_angle_to_matrix(aa)


def hand_descriptor(global_orient: Tensor, hand_pose: Tensor, transl_rel: Tensor,
                    object_pose: Tensor, joint_transforms: Tensor) -> Tensor:
    """246-d hand-object descriptor.

    Args: global_orient (B,N,3), hand_pose (B,N,45) axis-angle; transl_rel (B,N,3) hand
    translation minus object translation; object_pose (B,N,4,4); joint_transforms
    (B,N,16,4,4) world-from-joint in the same frame as object_pose.
    Returns (B,N,246): 16 x 6D | transl_rel | t_o - J_0 | 16 x [6D(R_i^T R_o), R_i^T (t_o - t_i)].
    """
    B, N = object_pose.shape[:2]
    rot6 = matrix_to_rot6d(joint_rotations(global_orient, hand_pose)).reshape(B, N, -1)
    Ro, to = object_pose[..., :3, :3], object_pose[..., :3, 3]
    Rj, tj = joint_transforms[..., :3, :3], joint_transforms[..., :3, 3]
    root_rel = to - tj[:, :, 0]
    RjT = Rj.transpose(-1, -2)
    local_rot = matrix_to_rot6d(RjT @ Ro[:, :, None])                             # (B,N,16,6)
    local_t = (RjT @ (to[:, :, None] - tj)[..., None])[..., 0]                    # (B,N,16,3)
    local = torch.cat([local_rot, local_t], dim=-1).reshape(B, N, -1)
    return torch.cat([rot6, transl_rel, root_rel, local], dim=-1)


def hand_target(global_orient: Tensor, hand_pose: Tensor, transl_rel: Tensor) -> Tensor:
    """(B,N,3), (B,N,45), (B,N,3) -> (B,N,99): 16 local joint 6D rotations | transl_rel."""
    B, N = global_orient.shape[:2]
    rot6 = matrix_to_rot6d(joint_rotations(global_orient, hand_pose)).reshape(B, N, -1)
    return torch.cat([rot6, transl_rel], dim=-1)


# =============================================================================================
# Inverse: decoder outputs -> MANO parameters + object poses (in the scene frame)
# =============================================================================================


def object_from_target(obj9: Tensor) -> Tensor:
    """(B,N,9) 6D rotation | translation -> (B,N,4,4) object poses (Gram-Schmidt)."""
    return make_rigid(rot6d_to_matrix(obj9[..., OBJECT_ROT]), obj9[..., OBJECT_TRANSL])


def hand_from_target(hand99: Tensor) -> dict[str, Tensor]:
    """(B,N,99) -> dict(global_orient (B,N,3), hand_pose (B,N,45), transl_rel (B,N,3))."""
    *lead, _ = hand99.shape
    rot6 = hand99[..., HAND_ROT].reshape(*lead, NUM_JOINTS, 6)
    aa = matrix_to_axis_angle(rot6d_to_matrix(rot6))
    return {"global_orient": aa[..., 0, :], "hand_pose": aa[..., 1:, :].reshape(*lead, 45),
            "transl_rel": hand99[..., HAND_TRANSL_REL]}


def params_from_targets(obj9: Tensor, hand99: Tensor) -> dict[str, Tensor]:
    """Decoded targets -> object_pose (B,N,4,4) and MANO global_orient, hand_pose, transl
    (transl = transl_rel + object translation), all in the scene frame. Move them back to the
    original world with :func:`transform_hand_params` and ``A^{-1}`` when ``A`` is known."""
    out = hand_from_target(hand99)
    out["object_pose"] = object_from_target(obj9)
    out["transl"] = out["transl_rel"] + obj9[..., OBJECT_TRANSL]
    return out


# =============================================================================================
# Everything at once, from raw sequence tensors
# =============================================================================================


@dataclass
class InteractionFeatures:
    """Inputs and targets of Inter-VAE for one batch (all in the scene frame)."""

    point_maps: Tensor      # (B,N,57,3) M of the point descriptors x = M p + c
    point_offsets: Tensor   # (B,N,57)   c
    object: Tensor          # (B,N,9) object descriptor == object target
    hand: Tensor            # (B,N,246) hand descriptor
    hand_target: Tensor     # (B,N,99)
    object_pose: Tensor     # (B,N,4,4)
    global_orient: Tensor   # (B,N,3)
    transl_rel: Tensor      # (B,N,3)
    scene: Tensor           # (B,4,4) world -> scene transform A
    rest_wrist: Tensor      # (B,3) J0 for the sequence's betas
    vertices_rel: Tensor | None = None  # (B,N,V,3) hand vertices minus object translation


def compute_features(hand_model: HandModel, object_pose: Tensor, canonical: Tensor,
                     global_orient: Tensor, hand_pose: Tensor, transl: Tensor,
                     betas: Tensor | None = None, mode: str = "translation"
                     ) -> InteractionFeatures:
    """All Inter-VAE inputs and targets for B sequences of N frames of ONE right hand.

    Args: hand_model: a right :class:`HandModel` (left hands are mirrored to right ones
    before this, as in the paper); object_pose (B,N,4,4) world-from-object; canonical (B,P,3);
    global_orient (B,N,3), hand_pose (B,N,45), transl (B,N,3) MANO parameters; betas (B,10).

    The ground-truth hand vertices of this pass are kept (``vertices_rel``, in the frame the
    mesh loss uses) so the loss does not run the hand model on the targets a second time.
    """
    B, N = object_pose.shape[:2]
    A = scene_transform(object_pose, mode)
    flat_betas = None if betas is None else betas[:, None].expand(B, N, -1).reshape(B * N, -1)
    out = hand_model(global_orient.reshape(B * N, 3), hand_pose.reshape(B * N, 45),
                     transl.reshape(B * N, 3), flat_betas)
    rest_wrist = (out.joints[:, 0] - transl.reshape(B * N, 3)).reshape(B, N, 3)[:, 0]
    joints_T = A[:, None, None] @ out.joint_transforms.reshape(B, N, NUM_JOINTS, 4, 4)
    pose, go, transl_rel = scene_hand_params(A, object_pose, global_orient, transl, rest_wrist,
                                             mode)
    V = out.vertices.shape[1]
    verts = out.vertices.reshape(B, N, V, 3) @ A[:, None, :3, :3].transpose(-1, -2)
    verts_rel = verts + (A[:, None, None, :3, 3] - pose[:, :, None, :3, 3])
    M, c = point_affine(pose, joints_T)
    return InteractionFeatures(
        point_maps=M, point_offsets=c,
        object=object_descriptor(pose),
        hand=hand_descriptor(go, hand_pose, transl_rel, pose, joints_T),
        hand_target=hand_target(go, hand_pose, transl_rel),
        object_pose=pose, global_orient=go, transl_rel=transl_rel, scene=A,
        rest_wrist=rest_wrist, vertices_rel=verts_rel)


def rest_wrist_of(hand_model: HandModel, betas: Tensor | None, batch: int,
                  like: Tensor) -> Tensor:
    """(B,3) rest wrist J0 of ``hand_model`` for ``betas`` (B,10) or zero betas (None): the
    point MANO rotates the hand about (``joints[:, 0] - transl`` of any forward pass)."""
    zeros = like.new_zeros(batch, 3)
    joints, _ = hand_model.kinematics(zeros, like.new_zeros(batch, 45), zeros, betas)
    return joints[:, 0]


def encoder_inputs(feats: InteractionFeatures, object_kinematics: bool = True,
                   hand_kinematics: bool = True) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The encoders' inputs with the ablations of the paper's Table abl_vae applied.

    Returns (point maps (B,N,57,3), point offsets (B,N,57), object descriptor (B,N,9), hand
    descriptor (B,N,246)); with both switches on, exactly ``feats``' own tensors. A removed
    block is zero (for the points: its rows of M and c, so x = M p + c is 0 there):

    * ``object_kinematics=False``: no world-frame points (:data:`POINT_WORLD`); the object
      descriptor holds the axis-angle rotation (channels 0:3, 3:6 zero) and the translation
      instead of the 6D rotation.
    * ``hand_kinematics=False``: no root-relative and joint-frame points
      (:data:`POINT_ROOT_REL`, :data:`POINT_JOINTS`); the hand descriptor keeps its first 99
      channels (joint 6D rotations, hand translation) and zeros the object pose relative to
      the root and to each joint.

    The targets (``feats.object``, ``feats.hand_target``) are never changed."""
    M, c, obj, hand = feats.point_maps, feats.point_offsets, feats.object, feats.hand
    if object_kinematics and hand_kinematics:
        return M, c, obj, hand
    drop = ([] if object_kinematics else [POINT_WORLD]) + (
        [] if hand_kinematics else [POINT_ROOT_REL, POINT_JOINTS])
    keep = torch.ones(POINT_DIM, dtype=M.dtype, device=M.device)
    for sl in drop:
        keep[sl] = 0
    M, c = M * keep[:, None], c * keep
    if not object_kinematics:
        aa = matrix_to_axis_angle(feats.object_pose[..., :3, :3])
        obj = torch.cat([aa, torch.zeros_like(aa), obj[..., OBJECT_TRANSL]], dim=-1)
    if not hand_kinematics:
        hand = torch.cat([hand[..., :HAND_TARGET_DIM],
                          torch.zeros_like(hand[..., HAND_TARGET_DIM:])], dim=-1)
    return M, c, obj, hand
