"""Random global 3D rotation of whole sequences (the paper's data augmentation).

Rotating the world by R maps the object pose to ``R·T_o`` and a MANO-convention hand
(rotating about its rest wrist J0, then adding ``transl``) to
``global_orient' = R·R_go`` and ``transl' = R (J0 + transl) − J0``, so every hand vertex and
joint is rotated rigidly. Works on the store's batch dicts (``object_rot`` (B,F,3,3),
``object_transl`` (B,F,3), ``{side}_global_orient`` / ``{side}_transl`` (B,F,3)).
"""

from __future__ import annotations

import torch
from torch import Tensor

from hoflow.rotations import (axis_angle_to_matrix, matrix_to_axis_angle,
                              quaternion_to_matrix)


def random_rotations(n: int, generator: torch.Generator | None = None,
                     dtype=torch.float32) -> Tensor:
    """(n,3,3) rotations uniform on SO(3) (normalised Gaussian quaternions)."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    return quaternion_to_matrix(q).to(dtype)


def rotate_batch(batch: dict, R: Tensor, rest_wrist: dict[str, Tensor]) -> dict:
    """Apply world rotations R (B,3,3) to a store batch; ``rest_wrist[side]`` is J0 (3,) or
    (B,3) of the hand model the parameters refer to. Returns a new dict."""
    out = dict(batch)
    Rb = R[:, None]                                                    # (B,1,3,3)
    if "object_rot" in batch:
        out["object_rot"] = Rb @ batch["object_rot"]
        out["object_transl"] = (Rb @ batch["object_transl"][..., None])[..., 0]
    if "object_pose" in batch:
        pose = batch["object_pose"].clone()
        pose[..., :3, :3] = Rb @ pose[..., :3, :3]
        pose[..., :3, 3] = (Rb @ pose[..., :3, 3:])[..., 0]
        out["object_pose"] = pose
    for side, j0 in rest_wrist.items():
        key = f"{side}_global_orient"
        if key not in batch:
            continue
        j0 = j0.to(R.dtype).expand(R.shape[0], 3)[:, None]            # (B,1,3)
        out[key] = matrix_to_axis_angle(Rb @ axis_angle_to_matrix(batch[key]))
        wrist = batch[f"{side}_transl"] + j0
        out[f"{side}_transl"] = (Rb @ wrist[..., None])[..., 0] - j0
    return out


class RandomRotation:
    """Trainer ``augment(batch, generator)`` hook: one uniform SO(3) rotation per sequence.

    ``axis='z'`` restricts to rotations about the up axis (keeps gravity meaningful)."""

    def __init__(self, rest_wrist: dict[str, Tensor], axis: str | None = None):
        self.rest_wrist, self.axis = rest_wrist, axis

    def __call__(self, batch: dict, generator: torch.Generator | None = None) -> dict:
        ref = batch["object_transl"] if "object_transl" in batch else batch["object_pose"]
        B = ref.shape[0]
        if self.axis == "z":
            ang = torch.rand(B, generator=generator) * 2 * torch.pi
            aa = torch.zeros(B, 3)
            aa[:, 2] = ang
            R = axis_angle_to_matrix(aa)
        else:
            R = random_rotations(B, generator)
        return rotate_batch(batch, R.to(ref.device, ref.dtype), self.rest_wrist)
