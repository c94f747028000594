"""Linear blend skinning (LBS) over a kinematic tree, shared by the hand models.

Conventions (MANO's / smplx's):

* ``rot_mats[:, j]`` is joint j's rotation *relative to its parent*, expressed in the
  world-aligned rest frame (rest = identity everywhere). ``rot_mats[:, 0]`` is the global
  orientation, applied about the rest root joint.
* ``parents`` lists each joint's parent (root -1) and must be topologically sorted
  (``parents[j] < j``), as MANO's is.
* All lengths in metres; tensors are batched over B; device/dtype follow the inputs.

Typical use::

    world_from_joint, skin = forward_kinematics(rot_mats, rest_joints, parents)
    verts = skin_vertices(rest_vertices, weights, skin)       # (B,V,3)
    # or, in one call:
    verts, world_from_joint = lbs(rest_vertices, rest_joints, rot_mats, parents, weights)

``world_from_joint`` (B,J,4,4): rotation = accumulated world rotation of the joint,
translation = posed joint position. Add a global translation afterwards with
:func:`translate_transforms`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["forward_kinematics", "skin_vertices", "lbs", "pose_feature", "translate_transforms"]


def _parents_list(parents: Tensor | Sequence[int]) -> list[int]:
    plist = [int(p) for p in (parents.tolist() if isinstance(parents, Tensor) else parents)]
    for j, p in enumerate(plist):
        if (j == 0 and p != -1) or (j > 0 and not 0 <= p < j):
            raise ValueError(f"parents must be topologically sorted with root -1 at index 0, "
                             f"got parents[{j}] = {p}")
    return plist


def forward_kinematics(rot_mats: Tensor, rest_joints: Tensor,
                       parents: Tensor | Sequence[int]) -> tuple[Tensor, Tensor]:
    """Compose the kinematic chain.

    Args:
        rot_mats: (B,J,3,3) per-joint rotations relative to the parent (rest frames are
            world-aligned).
        rest_joints: (B,J,3) or (J,3) rest joint positions (metres), e.g. regressed from the
            shaped template.
        parents: (J,) parent indices, root -1, topologically sorted.

    Returns:
        world_from_joint: (B,J,4,4) rigid transforms; ``[..., :3, :3]`` is the joint's
            accumulated world rotation, ``[..., :3, 3]`` the posed joint position.
        skin_transforms: (B,J,4,4) = ``world_from_joint @ translate(-rest_joint)``: maps a rest
            point rigidly attached to joint j to its posed position (what LBS blends).
    """
    plist = _parents_list(parents)
    batch = rot_mats.shape[0]
    if rest_joints.dim() == 2:
        rest_joints = rest_joints.unsqueeze(0).expand(batch, -1, -1)
    # Offset of each joint from its parent at rest (root: its absolute position).
    offsets = rest_joints.clone()
    offsets[:, 1:] = rest_joints[:, 1:] - rest_joints[:, plist[1:]]

    rots: list[Tensor] = []
    trans: list[Tensor] = []
    for j, p in enumerate(plist):
        if p < 0:
            rots.append(rot_mats[:, j])
            trans.append(offsets[:, j])
        else:
            rots.append(rots[p] @ rot_mats[:, j])
            trans.append(trans[p] + (rots[p] @ offsets[:, j, :, None])[..., 0])
    world_rot = torch.stack(rots, dim=1)              # (B,J,3,3)
    world_pos = torch.stack(trans, dim=1)             # (B,J,3)

    world_from_joint = _make_rigid(world_rot, world_pos)
    # skin = [R | pos - R @ rest]
    skin_t = world_pos - (world_rot @ rest_joints[..., None])[..., 0]
    skin_transforms = _make_rigid(world_rot, skin_t)
    return world_from_joint, skin_transforms


def skin_vertices(vertices: Tensor, weights: Tensor, skin_transforms: Tensor) -> Tensor:
    """Blend per-joint transforms: (B,V,3) or (V,3) rest-pose vertices, (V,J) weights,
    (B,J,4,4) skin transforms -> (B,V,3) posed vertices."""
    batch = skin_transforms.shape[0]
    if vertices.dim() == 2:
        vertices = vertices.unsqueeze(0).expand(batch, -1, -1)
    num_joints = skin_transforms.shape[1]
    # (V,J) @ (B,J,12) -> (B,V,12): blend the top 3 rows of the 4x4 transforms.
    blended = torch.matmul(weights, skin_transforms[:, :, :3, :].reshape(batch, num_joints, 12))
    blended = blended.view(batch, -1, 3, 4)
    return (blended[..., :3] @ vertices[..., None])[..., 0] + blended[..., 3]


def pose_feature(rot_mats: Tensor) -> Tensor:
    """(B,J,3,3) -> (B,(J-1)*9): flattened ``R - I`` of the non-root joints, the input of
    MANO/SMPL pose-corrective blend shapes (row-major, as smplx)."""
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


def lbs(rest_vertices: Tensor, rest_joints: Tensor, rot_mats: Tensor,
        parents: Tensor | Sequence[int], weights: Tensor,
        vertex_offsets: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Pose a (shaped) rest mesh.

    Args:
        rest_vertices: (B,V,3) or (V,3) rest vertices (shape blend shapes already applied).
        rest_joints: (B,J,3) or (J,3) rest joints matching ``rest_vertices``.
        rot_mats: (B,J,3,3) relative joint rotations.
        parents: (J,) parents, root -1.
        weights: (V,J) skinning weights, rows summing to 1.
        vertex_offsets: optional (B,V,3) rest-space offsets added before skinning
            (pose-corrective blend shapes).

    Returns:
        vertices (B,V,3) and world_from_joint (B,J,4,4) (no global translation).
    """
    world_from_joint, skin = forward_kinematics(rot_mats, rest_joints, parents)
    verts = rest_vertices if vertex_offsets is None else rest_vertices + vertex_offsets
    return skin_vertices(verts, weights, skin), world_from_joint


def translate_transforms(transforms: Tensor, transl: Tensor) -> Tensor:
    """Add a (B,3) world translation to (B,J,4,4) world-from-joint transforms."""
    out = transforms.clone()
    out[..., :3, 3] = out[..., :3, 3] + transl[:, None, :]
    return out


def _make_rigid(rot: Tensor, trans: Tensor) -> Tensor:
    top = torch.cat([rot, trans[..., None]], dim=-1)                      # (...,3,4)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=rot.dtype, device=rot.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)
