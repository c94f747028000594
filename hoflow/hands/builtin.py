"""The built-in hand: our own freely redistributable, procedurally generated hand model.

It is the default hand everywhere when no MANO files are given, and follows MANO's
conventions so MANO-format pose data (``global_orient`` (B,3), ``hand_pose`` (B,45)) drives it
meaningfully:

* **Joints**: MANO's 16-joint tree and order (0 wrist, 1-3 index, 4-6 middle, 7-9 pinky,
  10-12 ring, 13-15 thumb), see :mod:`hoflow.hands.base`.
* **Pose**: axis-angle per joint (radians) relative to the parent, in world-aligned rest
  frames; zero pose = the flat rest hand (MANO ``flat_hand_mean=True`` semantics). The hand
  rotates about its rest wrist J0, then ``transl`` (metres) is added.
* **Rest frame (right hand)**, the same as MANO_RIGHT's template: rest wrist
  J0 = (0.0957, 0.0064, 0.0062) m (MANO's, so dataset ``transl`` places the wrist identically);
  fingers point along **-x**, the palm faces **-y** (back of the hand +y), the thumb lies on the
  **+z** side (index at +z, pinky at -z). Positive rotation about **+z** flexes a finger
  toward the palm, which is why MANO's ``hands_mean`` (large positive 3rd components) curls
  the fingers. The left hand is the exact mirror x -> -x (faces re-wound), so a pose mirrored as
  (x, y, z) -> (x, -y, -z) gives the x-mirrored result, as with MANO_LEFT.
* **Proportions**: adult, J0 to middle fingertip ~0.185 m, palm width ~0.085 m, thumb CMC on
  the palmar side (-y), thumb pointing ~44 deg from the index toward +z and ~12 deg palmar.

Per-joint local axes (``joint_axes`` (15,3,3), rows = twist, abduction, flexion unit vectors in
world rest coordinates): fingers flex about ``cross(d, -y)`` (d = finger direction, ~+z);
the thumb flexes about ``cross(d, pad)`` where ``pad`` points between the palm and the
fingers, so thumb flexion brings the thumb pad toward the index / middle pads. Any local
(twist, abduction, flexion) angle triple maps to the MANO axis-angle ``sum_k angle_k * axis_k``
(:meth:`BuiltinHand.local_to_pose`); ``local_ranges`` (15,3,2) are the anatomical ranges of
those local angles and ``joint_limits`` (15,3,2) is the exact axis-aligned box they span in
absolute axis-angle components (flexion ~[-0.3, 1.5] MCP, [-0.1, 1.65] PIP, [-0.15, 1.25] DIP;
abduction up to +-0.3 at the MCPs; the thumb's ranges are wider). To "close each finger along
its joint limits", scale the flexion component toward ``local_ranges[:, 2, 1]``
(:meth:`BuiltinHand.flexion_pose` does this for a fist).

**Shape** (``betas`` (B,10), optional): ``betas[:, 0]`` scales the whole hand about J0 by
``1 + 0.05 * b0``; ``betas[:, 1]`` lengthens every finger bone (not the palm) by
``1 + 0.05 * b1``; ``betas[:, 2:]`` are accepted and ignored. This is a simple stand-in, not
MANO's PCA shape space.

The skin is closed (no wrist opening), so :meth:`sealed_faces` returns ``faces``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from hoflow.errors import InputError
from hoflow.hands.base import MANO_PARENTS, HandModel, HandOutput
from hoflow.hands.lbs import forward_kinematics, skin_vertices, translate_transforms
from hoflow.rotations import axis_angle_to_matrix, matrix_to_quaternion, quaternion_to_matrix

ASSET_PATH = Path(__file__).resolve().parent.parent / "assets" / "builtin_hand_right.npz"
MIRROR = np.array([-1.0, 1.0, 1.0])          # x -> -x for positions
MIRROR_AXIS = np.array([1.0, -1.0, -1.0])    # rotation vectors under that reflection
SHAPE_STEP = 0.05                            # relative size change per unit of betas[0/1]

# A relaxed fist in local (twist, abduction, flexion) radians per joint (MANO order 1..15),
# inside ``local_ranges``: used by :meth:`BuiltinHand.flexion_pose` (amount=1).
_FIST_FINGER = ((0.0, 0.0, 1.35), (0.0, 0.0, 1.55), (0.0, 0.0, 1.0))
_FIST_THUMB = ((-0.05, 0.08, 0.0), (-0.05, -0.1, 0.85), (-0.05, -0.15, 0.8))
FIST_LOCAL = np.array(list(_FIST_FINGER) * 4 + list(_FIST_THUMB))   # (15,3)


def _qmul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of (...,4) wxyz quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw],
                       dim=-1)


def dual_quaternion_skinning(vertices: Tensor, weights: Tensor, skin_transforms: Tensor) -> Tensor:
    """Dual-quaternion skinning (Kavan et al. 2007): (B,V,3) rest vertices, (V,J) weights,
    (B,J,4,4) rigid skin transforms -> (B,V,3). Unlike linear blending it does not collapse
    the skin at strongly bent joints (a linear blend of two rotations shrinks toward the
    joint axis: to cos(45 deg) = 0.71 of the radius at a 90 deg bend).
    """
    q = matrix_to_quaternion(skin_transforms[..., :3, :3])                 # (B,J,4) wxyz
    t = skin_transforms[..., :3, 3]
    qd = 0.5 * _qmul(torch.cat([torch.zeros_like(t[..., :1]), t], -1), q)  # dual parts
    # Antipodality: flip each joint's quaternion into the hemisphere of the vertex's
    # dominant joint so the blend takes the short way round.
    pivot = q[:, weights.argmax(1)]                                        # (B,V,4)
    sign = torch.sign(torch.einsum("bvc,bjc->bvj", pivot, q))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    ws = weights[None] * sign                                              # (B,V,J)
    br, bd = ws @ q, ws @ qd                                               # (B,V,4)
    norm = br.norm(dim=-1, keepdim=True)
    br, bd = br / norm, bd / norm
    conj = br * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=br.dtype, device=br.device)
    trans = 2.0 * _qmul(bd, conj)[..., 1:]
    return (quaternion_to_matrix(br) @ vertices[..., None])[..., 0] + trans


@lru_cache(maxsize=4)
def _load_asset(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), "builtin hand asset",
                         "the packaged builtin_hand_right.npz (regenerate with "
                         "`python -m hoflow.hands.builtin_mesh --out <path>`)", got="missing file")
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class BuiltinHand(HandModel):
    """Procedural MANO-compatible hand (see the module docstring for frames and limits).

    Args:
        side: 'right' or 'left' (the left hand is the exact x-mirror of the right).
        dtype: floating dtype of the buffers (move devices with ``.to(device)``).
        asset_path: override the packaged ``hoflow/assets/builtin_hand_right.npz``.
        skinning: 'dqs' (default: dual-quaternion blending of the same weights, keeps bent
            joints full) or 'lbs' (linear blend skinning, as MANO).

    Buffers: ``rest_vertices`` (V,3), ``faces`` (F,3) int64, ``weights`` (V,16),
    ``parents`` (16,), ``rest_joints`` (16,3), ``joint_limits`` (15,3,2), ``joint_axes``
    (15,3,3), ``local_ranges`` (15,3,2), ``tip_vertex_ids`` (5,) thumb/index/middle/ring/pinky.
    """

    def __init__(self, side: str = "right", dtype: torch.dtype = torch.float32,
                 asset_path: str | Path | None = None, skinning: str = "dqs"):
        super().__init__()
        if skinning not in ("dqs", "lbs"):
            raise InputError("BuiltinHand", "skinning", "'dqs' or 'lbs'", got=repr(skinning))
        self.skinning = skinning
        if side not in ("right", "left"):
            raise InputError("BuiltinHand", "side", "'right' or 'left'", got=repr(side))
        a = _load_asset(str(asset_path or ASSET_PATH))
        verts, faces = a["vertices"], a["faces"]
        joints, limits, axes = a["rest_joints"], a["joint_limits"], a["joint_axes"]
        if side == "left":
            verts, joints = verts * MIRROR, joints * MIRROR
            faces = faces[:, [0, 2, 1]]                   # re-wind: keep normals outward
            axes = axes * MIRROR_AXIS
            # Component bounds of the mirrored pose (x, -y, -z): negate and swap y, z bounds.
            limits = limits.copy()
            limits[:, 1:] = -limits[:, 1:, ::-1]
        self.side = side
        f = dict(dtype=dtype)
        self.register_buffer("rest_vertices", torch.tensor(verts, **f))
        self.register_buffer("faces", torch.tensor(faces, dtype=torch.int64))
        self.register_buffer("weights", torch.tensor(a["weights"], **f))
        self.register_buffer("parents", torch.tensor(MANO_PARENTS, dtype=torch.int64))
        self.register_buffer("rest_joints", torch.tensor(joints, **f))
        self.register_buffer("joint_limits", torch.tensor(limits, **f))
        self.register_buffer("joint_axes", torch.tensor(axes, **f))
        self.register_buffer("local_ranges", torch.tensor(a["local_ranges"], **f))
        self.register_buffer("tip_vertex_ids", torch.tensor(a["tip_vertex_ids"],
                                                            dtype=torch.int64))
        self.register_buffer("fist_local", torch.tensor(FIST_LOCAL, **f))

    # ----------------------------------------------------------------------------------------
    # Forward pass
    # ----------------------------------------------------------------------------------------

    def forward(self, global_orient: Tensor, hand_pose: Tensor, transl: Tensor | None = None,
                betas: Tensor | None = None) -> HandOutput:
        """Pose the hand.

        Args:
            global_orient: (B,3) axis-angle of the wrist, applied about the rest J0.
            hand_pose: (B,45) or (B,15,3) per-joint axis-angle (MANO order, absolute w.r.t.
                the flat hand).
            transl: (B,3) metres, added last (optional).
            betas: (B,k) k >= 2 optional simple shape, see the module docstring.

        Returns:
            HandOutput with vertices (B,V,3), joints (B,16,3), keypoints (B,21,3) and
            joint_transforms (B,16,4,4) world-from-joint, metres.
        """
        batch = self._check(global_orient, hand_pose, transl, betas)
        pose = torch.cat([global_orient.reshape(batch, 1, 3), hand_pose.reshape(batch, 15, 3)],
                         dim=1).to(self.rest_vertices.dtype)
        rot = axis_angle_to_matrix(pose)                                  # (B,16,3,3)
        verts, joints = self.shaped_rest(betas, batch)
        world_from_joint, skin = forward_kinematics(rot, joints, self.parents)
        if self.skinning == "dqs":
            verts = dual_quaternion_skinning(verts, self.weights, skin)
        else:
            verts = skin_vertices(verts, self.weights, skin)
        if transl is not None:
            transl = transl.to(verts.dtype)
            verts = verts + transl[:, None]
            world_from_joint = translate_transforms(world_from_joint, transl)
        posed_joints = world_from_joint[:, :, :3, 3]
        keypoints = self.keypoints_from(posed_joints, verts, self.tip_vertex_ids)
        return HandOutput(vertices=verts, joints=posed_joints, keypoints=keypoints,
                          joint_transforms=world_from_joint)

    def shaped_rest(self, betas: Tensor | None, batch: int) -> tuple[Tensor, Tensor]:
        """(B,V,3) rest vertices and (B,16,3) rest joints for ``betas`` (None = template).

        Each joint j gets a linear map A_j = s * (I + (l - 1) d_j d_j^T) (s = global scale,
        l = finger length factor along its bone direction d_j; A_0 = s I for the palm). Joints
        follow the chain J'_j = J'_p + A_p (J_j - J_p); vertices blend the per-joint maps with
        the skinning weights: v' = sum_j w_j (J'_j + A_j (v - J_j)).
        """
        v0, j0 = self.rest_vertices, self.rest_joints
        if betas is None:
            return v0.expand(batch, -1, -1), j0.expand(batch, -1, -1)
        betas = betas.to(v0.dtype)
        scale = (1.0 + SHAPE_STEP * betas[:, 0]).clamp_min(0.5)            # (B,)
        length = (1.0 + SHAPE_STEP * betas[:, 1]).clamp_min(0.5)           # (B,)
        eye = torch.eye(3, dtype=v0.dtype, device=v0.device)
        child = {p: j for j, p in reversed(list(enumerate(MANO_PARENTS))) if p >= 0}
        maps, shaped = [], [j0[0].expand(batch, 3)]
        for j, p in enumerate(MANO_PARENTS):
            if j == 0:
                a = scale[:, None, None] * eye
            else:
                # Bone direction = toward the child joint (last joints: their twist axis; the
                # sign of d is irrelevant in d d^T, so the mirrored left axes work as well).
                d = (j0[child[j]] - j0[j]) if j in child else -self.joint_axes[j - 1, 0]
                d = d / d.norm()
                a = scale[:, None, None] * (eye + (length - 1.0)[:, None, None] * torch.outer(d, d))
                shaped.append(shaped[p] + (maps[p] @ (j0[j] - j0[p])[:, None])[..., 0])
            maps.append(a)
        A = torch.stack(maps, 1)                                           # (B,16,3,3)
        J = torch.stack(shaped, 1)                                         # (B,16,3)
        local = v0[None, :, None, :] - j0[None, None]                      # (1,V,16,3)
        per_joint = J[:, None] + torch.einsum("bjkl,bvjl->bvjk", A, local.expand(batch, -1, -1, -1))
        verts = (self.weights[None, :, :, None] * per_joint).sum(2)
        return verts, J

    def sealed_faces(self) -> Tensor:
        """The skin is already closed: returns ``faces`` (F,3)."""
        return self.faces

    # ----------------------------------------------------------------------------------------
    # Pose helpers
    # ----------------------------------------------------------------------------------------

    def local_to_pose(self, local: Tensor) -> Tensor:
        """(...,15,3) local (twist, abduction, flexion) radians -> (...,45) MANO axis-angle."""
        return torch.einsum("...jk,jkc->...jc", local.to(self.joint_axes.dtype),
                            self.joint_axes).reshape(*local.shape[:-2], 45)

    def flexion_pose(self, amount: float | Tensor) -> Tensor:
        """Fist-closing hand pose: ``amount`` 0 = flat, 1 = relaxed fist; scalar -> (45,),
        (B,) tensor -> (B,45). Linear in the local angles, inside the joint limits for
        amount in [0, 1]."""
        amt = torch.as_tensor(amount, dtype=self.fist_local.dtype, device=self.fist_local.device)
        return self.local_to_pose(amt[..., None, None] * self.fist_local)

    def random_pose(self, batch: int, generator: torch.Generator | None = None,
                    within_limits: bool = True) -> Tensor:
        """(batch,45) random hand poses: local angles uniform in ``local_ranges`` (so every
        component lies inside ``joint_limits``); ``within_limits=False`` widens each range by
        50 % on both sides (for testing robustness). Uses ``generator`` if given (CPU)."""
        lo, hi = self.local_ranges[..., 0], self.local_ranges[..., 1]
        if not within_limits:
            pad = 0.5 * (hi - lo)
            lo, hi = lo - pad, hi + pad
        u = torch.rand((batch, 15, 3), generator=generator, dtype=lo.dtype)
        return self.local_to_pose(lo + (hi - lo) * u.to(lo.device))

    # ----------------------------------------------------------------------------------------

    def _check(self, global_orient, hand_pose, transl, betas) -> int:
        src = "BuiltinHand.forward"
        if not isinstance(global_orient, Tensor) or global_orient.dim() != 2 \
                or global_orient.shape[1] != 3:
            raise InputError(src, "global_orient", "a (B,3) tensor",
                             got=tuple(getattr(global_orient, "shape", ())) or type(global_orient))
        batch = global_orient.shape[0]
        if not isinstance(hand_pose, Tensor) or hand_pose.shape[0] != batch or \
                tuple(hand_pose.shape[1:]) not in ((45,), (15, 3)):
            raise InputError(src, "hand_pose", f"a ({batch},45) or ({batch},15,3) tensor",
                             got=tuple(getattr(hand_pose, "shape", ())))
        if transl is not None and tuple(transl.shape) != (batch, 3):
            raise InputError(src, "transl", f"a ({batch},3) tensor", got=tuple(transl.shape))
        if betas is not None and (betas.dim() != 2 or betas.shape[0] != batch
                                  or betas.shape[1] < 2):
            raise InputError(src, "betas", f"a ({batch},k) tensor with k >= 2",
                             got=tuple(betas.shape))
        return batch
