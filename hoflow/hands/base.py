"""The one hand-model interface used everywhere downstream (features, losses, metrics,
synthesis, viewer). Implementations: :class:`hoflow.hands.mano.MANO` (the official pickle)
and :class:`hoflow.hands.builtin.BuiltinHand` (our own procedural hand).

Conventions (MANO's, so MANO-format pose data drives either model):

* 16 joints in MANO order: 0 wrist, 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb.
* ``global_orient`` (B,3) and ``hand_pose`` (B,45) are axis-angle (radians) per joint in
  world-aligned rest frames; the full pose is *absolute* w.r.t. the flat rest hand
  (i.e. ``flat_hand_mean=True`` semantics after any PCA / mean handling done by the model).
* The hand rotates about its rest wrist joint J0, then ``transl`` (B,3, metres) is added.
* ``keypoints`` (B,21,3) use the manopth / DexYCB / OakInk order:
  wrist, thumb(mcp,pip,dip,tip), index x4, middle x4, ring x4, little x4.
* ``joint_transforms`` (B,16,4,4) are world-from-joint rigid transforms (the paper's T_h^i):
  rotation = the joint's accumulated world rotation, translation = the posed joint position.
  ``inverse(joint_transforms[:, i]) @ p`` expresses a world point in joint i's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

MANO_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
JOINT_NAMES: tuple[str, ...] = (
    "wrist", "index1", "index2", "index3", "middle1", "middle2", "middle3",
    "pinky1", "pinky2", "pinky3", "ring1", "ring2", "ring3", "thumb1", "thumb2", "thumb3",
)
# 16 joints + 5 tips (thumb, index, middle, ring, pinky at 16..20) -> manopth 21-keypoint order.
KEYPOINT_ORDER: tuple[int, ...] = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18,
                                   10, 11, 12, 19, 7, 8, 9, 20)
NUM_JOINTS = 16


@dataclass
class HandOutput:
    """Result of a hand forward pass. Shapes use B = batch, V = vertex count. Metres."""

    vertices: Tensor          # (B, V, 3)
    joints: Tensor            # (B, 16, 3) MANO order
    keypoints: Tensor         # (B, 21, 3) manopth order (joints + fingertip vertices)
    joint_transforms: Tensor  # (B, 16, 4, 4) world-from-joint


class HandModel(nn.Module):
    """Abstract hand model. Subclasses register these buffers / attributes:

    * ``faces`` (F,3) int64 buffer, ``side`` 'right' | 'left', ``num_vertices`` int
    * ``parents`` (16,) int64 buffer (root -1)
    * ``rest_joints`` (16,3) buffer: joint positions of the rest (flat) hand with zero betas
    * ``joint_limits`` (15,3,2) buffer: per finger joint lower/upper bound (radians) of each
      axis-angle component of the absolute pose, anatomically plausible
    * ``tip_vertex_ids`` (5,) int64 buffer: fingertip vertices, thumb/index/middle/ring/pinky
    """

    side: str
    faces: Tensor
    parents: Tensor
    rest_joints: Tensor
    joint_limits: Tensor
    tip_vertex_ids: Tensor

    @property
    def num_vertices(self) -> int:
        """Number of skin vertices V."""
        return int(self.rest_vertices.shape[0])  # type: ignore[attr-defined]

    def forward(self, global_orient: Tensor, hand_pose: Tensor, transl: Tensor | None = None,
                betas: Tensor | None = None) -> HandOutput:  # pragma: no cover - abstract
        """Pose the hand; see the module docstring for conventions and shapes."""
        raise NotImplementedError

    def kinematics(self, global_orient: Tensor, hand_pose: Tensor, transl: Tensor | None = None,
                   betas: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Joints only: ``(joints (B,16,3), joint_transforms (B,16,4,4))``, no skinning.

        Equal to the same fields of :meth:`forward`; implementations override it with a
        path that skips the (V-sized) skinning, which dominates the cost for large batches
        (the VAE's features need joint frames for every frame of every sequence).
        """
        out = self.forward(global_orient, hand_pose, transl, betas)
        return out.joints, out.joint_transforms

    def sealed_faces(self) -> Tensor:
        """Faces of a closed (watertight) surface over the same vertices, for volume metrics.

        Models whose skin is already closed return ``faces``; MANO adds a wrist-cap fan.
        """
        return self.faces

    @staticmethod
    def keypoints_from(joints: Tensor, vertices: Tensor, tip_ids: Tensor) -> Tensor:
        """(B,16,3) joints + (B,V,3) vertices -> (B,21,3) manopth-order keypoints."""
        tips = vertices[:, tip_ids]
        allj = torch.cat([joints, tips], dim=1)
        return allj[:, list(KEYPOINT_ORDER)]
