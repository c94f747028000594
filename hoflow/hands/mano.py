"""The official MANO hand model (Romero et al. 2017) behind the :class:`HandModel` interface.

Reads ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` **without chumpy** (see
:mod:`hoflow.hands.mano_pickle`) and reproduces ``smplx.MANO`` exactly: shape blend shapes,
pose-corrective blend shapes driven by ``R - I`` of joints 1..15, joints regressed from the
shaped template and then posed, linear blend skinning, the hand rotating about its rest wrist
joint and then ``transl`` added.

>>> hand = MANO.from_dir("~/mano/models", side="right", flat_hand_mean=True)
>>> out = hand(global_orient, hand_pose, transl, betas)   # (B,3), (B,45), (B,3), (B,10)
>>> out.vertices.shape, out.joints.shape, out.keypoints.shape
(torch.Size([B, 778, 3]), torch.Size([B, 16, 3]), torch.Size([B, 21, 3]))

Pose semantics (as smplx): with ``flat_hand_mean=False`` (default, like smplx) the
``hands_mean`` pose is *added* to ``hand_pose`` (zero input = the mean, slightly curled hand);
with ``True`` the pose is absolute w.r.t. the flat hand, which is the convention of
:mod:`hoflow.hands.base` and of manopth/manotorch defaults. :meth:`MANO.absolute_hand_pose`
converts any input to the absolute (B,15,3) pose. PCA mode: ``hand_pose`` holds
``num_pca_comps`` coefficients and the pose is ``coeffs @ hands_components[:k]`` (rows are
components); unlike smplx, ``num_pca_comps=45`` keeps PCA on (smplx silently switches to full
axis-angle there).

Left-hand quirk (vchoutas/smplx#48): MANO_LEFT's ``shapedirs`` equal MANO_RIGHT's although the
templates are mirrored, so the same betas do not give mirrored shapes. ``fix_left_shapedirs``
(default False, to stay identical to smplx/manopth) negates the x component of the left
``shapedirs`` so that betas act symmetrically.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from hoflow.errors import InputError
from hoflow.hands.base import MANO_PARENTS, HandModel, HandOutput
from hoflow.hands.lbs import forward_kinematics, lbs, pose_feature, translate_transforms
from hoflow.hands.mano_files import find_mano_file
from hoflow.hands.mano_pickle import load_mano_data
from hoflow.rotations import axis_angle_to_matrix

__all__ = ["MANO", "TIP_IDS", "mano_joint_limits", "boundary_loops", "seal_faces"]

# Fingertip vertex ids in thumb, index, middle, ring, pinky order (datasets.md §2.6).
TIP_IDS: dict[str, dict[str, tuple[int, ...]]] = {
    "manopth": {"right": (745, 317, 444, 556, 673), "left": (745, 317, 445, 556, 673)},
    "smplx": {"right": (744, 320, 443, 554, 671), "left": (744, 320, 443, 554, 671)},
}


# ----------------------------------------------------------------------------- joint limits
def mano_joint_limits(side: str = "right") -> np.ndarray:
    """(15,3,2) lower/upper bounds (radians) on each component of the *absolute* axis-angle
    of joints 1..15 (flat_hand_mean=True semantics), in MANO's world-aligned rest frames.

    Choice (heuristic, documented rather than sourced from one paper): in the right MANO rest
    hand the four fingers flex mainly about +z, spread about y and twist about x (the signs of
    MANO's own ``hands_mean``, a curled hand with large +z finger components, agree). Bounds
    follow typical active ranges of motion: MCP flexion -29..100 deg, PIP -9..112 deg, DIP
    -11..83 deg, MCP abduction +-23 deg, PIP/DIP +-14 deg, twist +-34 deg (wider than anatomy,
    because the finger axes are not exactly aligned with x, so flexion leaks into it). The thumb
    gets a generous box on all axes. MANO's right ``hands_mean`` lies inside. The left hand is
    the mirror image: (x, y, z) -> (x, -y, -z), i.e. the y and z bounds are negated and swapped.
    """
    mcp = [(-0.6, 0.6), (-0.4, 0.4), (-0.5, 1.75)]
    pip = [(-0.6, 0.6), (-0.25, 0.25), (-0.15, 1.95)]
    dip = [(-0.6, 0.6), (-0.25, 0.25), (-0.2, 1.45)]
    thumb = [
        [(-0.6, 1.4), (-1.0, 0.6), (-0.6, 1.0)],    # thumb1 (CMC)
        [(-1.0, 0.6), (-0.6, 0.6), (-0.6, 0.8)],    # thumb2 (MCP)
        [(-0.4, 1.2), (-0.4, 0.4), (-0.4, 1.0)],    # thumb3 (IP)
    ]
    limits = np.array([mcp, pip, dip] * 4 + thumb, dtype=np.float64)  # index, middle, pinky, ring
    if side == "left":
        mirrored = limits.copy()
        mirrored[:, 1:, 0] = -limits[:, 1:, 1]
        mirrored[:, 1:, 1] = -limits[:, 1:, 0]
        limits = mirrored
    return limits


# ----------------------------------------------------------------------------- wrist sealing
def boundary_loops(faces: np.ndarray) -> list[list[int]]:
    """Boundary loops of a consistently oriented triangle mesh, each a vertex list ordered
    along the faces' half-edges (so ``loop[i] -> loop[i+1]`` is an edge of some face).

    Raises:
        ValueError: a non-manifold boundary (a vertex starting two boundary half-edges).
    """
    faces = np.asarray(faces, dtype=np.int64)
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edge_count: dict[tuple[int, int], int] = defaultdict(int)
    for a, b in half.tolist():
        edge_count[(min(a, b), max(a, b))] += 1
    nxt: dict[int, int] = {}
    for a, b in half.tolist():
        if edge_count[(min(a, b), max(a, b))] == 1:
            if a in nxt:
                raise ValueError(f"non-manifold boundary at vertex {a}")
            nxt[a] = b
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                raise ValueError(f"open boundary chain at vertex {v}")
            v = nxt[v]
        loops.append(loop)
    return loops


def seal_faces(faces: np.ndarray) -> np.ndarray:
    """Close every boundary loop with a triangle fan from its first vertex, oriented
    consistently with the mesh (each cap face runs the boundary edge backwards). A loop of
    n vertices adds n-2 faces and no vertices; MANO's single wrist loop has 16 -> 14 faces."""
    faces = np.asarray(faces, dtype=np.int64)
    caps = [[loop[0], loop[i + 1], loop[i]]
            for loop in boundary_loops(faces) for i in range(1, len(loop) - 1)]
    if not caps:
        return faces
    return np.concatenate([faces, np.asarray(caps, dtype=np.int64)])


# ----------------------------------------------------------------------------- the model
class MANO(HandModel):
    """Official MANO as a :class:`HandModel` (metres; B = batch).

    Buffers: ``v_template``/``rest_vertices`` (778,3), ``shapedirs`` (778,3,10), ``posedirs``
    (135, 778*3), ``J_regressor`` (16,778), ``lbs_weights`` (778,16), ``faces`` (1538,3) int64,
    ``parents`` (16,), ``rest_joints`` (16,3) (zero betas), ``hands_components`` (45,45) (rows
    are components), ``hands_mean`` (45,) (zeros when ``flat_hand_mean``), ``joint_limits``
    (15,3,2), ``tip_vertex_ids`` (5,). Attributes ``side``, ``use_pca``, ``num_pca_comps``,
    ``flat_hand_mean``. Use ``.to(torch.float64)`` / ``.to(device)`` (or the ``dtype``/``device``
    arguments of the constructors) to change precision or device; index buffers stay int64.
    """

    def __init__(self, data: dict, side: str, use_pca: bool = False, num_pca_comps: int = 45,
                 flat_hand_mean: bool = False, tip_ids: str = "manopth",
                 fix_left_shapedirs: bool = False, dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None, source: str = "MANO"):
        super().__init__()
        if side not in ("right", "left"):
            raise InputError(source, "side", "'right' or 'left'", got=repr(side))
        if tip_ids not in TIP_IDS:
            raise InputError(source, "tip_ids", "'manopth' or 'smplx'", got=repr(tip_ids))
        if not 1 <= int(num_pca_comps) <= 45:
            raise InputError(source, "num_pca_comps", "an integer in 1..45", got=num_pca_comps)
        parents = tuple(int(p) for p in data["kintree_table"][0])
        if parents != MANO_PARENTS:
            raise InputError(source, "kintree_table", f"MANO parents {MANO_PARENTS}", got=parents)
        self.side = side
        self.use_pca = bool(use_pca)
        self.num_pca_comps = int(num_pca_comps)
        self.flat_hand_mean = bool(flat_hand_mean)

        def t(x) -> Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype, device=device)

        shapedirs = np.array(data["shapedirs"], dtype=np.float64)
        if fix_left_shapedirs and side == "left":
            shapedirs[:, 0, :] *= -1.0
        v_template = t(data["v_template"])
        j_regressor = t(data["J_regressor"])
        self.register_buffer("v_template", v_template)
        self.register_buffer("rest_vertices", v_template.clone())
        self.register_buffer("shapedirs", t(shapedirs))
        # smplx layout: (V,3,135) -> (135, V*3) so that pose_feature @ posedirs is (B, V*3).
        num_pose_basis = data["posedirs"].shape[-1]
        self.register_buffer("posedirs", t(np.reshape(data["posedirs"], (-1, num_pose_basis)).T))
        self.register_buffer("J_regressor", j_regressor)
        self.register_buffer("lbs_weights", t(data["weights"]))
        self.register_buffer("faces", torch.as_tensor(data["f"], dtype=torch.long, device=device))
        self.register_buffer("parents", torch.tensor(MANO_PARENTS, dtype=torch.long,
                                                     device=device))
        self.register_buffer("rest_joints", j_regressor @ v_template)
        self.register_buffer("hands_components", t(data["hands_components"]))
        mean = np.zeros(45) if self.flat_hand_mean else data["hands_mean"]
        self.register_buffer("hands_mean", t(mean))
        self.register_buffer("joint_limits", t(mano_joint_limits(side)))
        self.register_buffer("tip_vertex_ids", torch.tensor(TIP_IDS[tip_ids][side],
                                                            dtype=torch.long, device=device))
        self._sealed_faces: Tensor | None = None

    # -------------------------------------------------------------------------- constructors
    @classmethod
    def from_pickle(cls, path: str | os.PathLike, side: str | None = None, use_pca: bool = False,
                    num_pca_comps: int = 45, flat_hand_mean: bool = False,
                    tip_ids: str = "manopth", fix_left_shapedirs: bool = False,
                    dtype: torch.dtype = torch.float32,
                    device: torch.device | str | None = None) -> "MANO":
        """Load ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (official chumpy pickle, a clean pickle
        or an ``.npz`` of the same keys). ``side`` defaults to 'right'/'left' from a file name
        containing RIGHT/LEFT; pass it when the name says neither."""
        path = Path(path).expanduser()
        if side is None:
            name = path.name.upper()
            if "RIGHT" in name and "LEFT" not in name:
                side = "right"
            elif "LEFT" in name and "RIGHT" not in name:
                side = "left"
            else:
                raise InputError(path, "side", "'right' or 'left' (the file name contains "
                                 "neither RIGHT nor LEFT, so pass side=...)")
        data = load_mano_data(path)
        return cls(data, side=side, use_pca=use_pca, num_pca_comps=num_pca_comps,
                   flat_hand_mean=flat_hand_mean, tip_ids=tip_ids,
                   fix_left_shapedirs=fix_left_shapedirs, dtype=dtype, device=device,
                   source=str(path))

    @classmethod
    def from_dir(cls, directory: str | os.PathLike, side: str = "right", **kwargs) -> "MANO":
        """Load ``<directory>/MANO_RIGHT.pkl`` (or ``MANO_LEFT.pkl``; ``.npz`` also accepted).
        Also looks in ``<directory>/models`` and ``<directory>/mano`` (the layouts of the
        official zip and of ``smplx.create``)."""
        if side not in ("right", "left"):
            raise InputError("MANO.from_dir", "side", "'right' or 'left'", got=repr(side))
        return cls.from_pickle(find_mano_file(directory, side), side=side, **kwargs)

    # -------------------------------------------------------------------------- forward
    def absolute_hand_pose(self, hand_pose: Tensor) -> Tensor:
        """(B,45) / (B,15,3) full pose or (B,num_pca_comps) PCA coefficients -> (B,15,3)
        absolute axis-angle of joints 1..15 (PCA applied, ``hands_mean`` added unless flat)."""
        batch = hand_pose.shape[0]
        if self.use_pca:
            k = self.num_pca_comps
            if hand_pose.dim() != 2 or hand_pose.shape[1] != k:
                raise InputError("MANO.forward", "hand_pose", f"(B,{k}) PCA coefficients",
                                 got=tuple(hand_pose.shape))
            # Rows of hands_components are the components: coeffs @ comps[:k].
            pose = hand_pose @ self.hands_components[:k]
        else:
            if tuple(hand_pose.shape[1:]) not in ((45,), (15, 3)):
                raise InputError("MANO.forward", "hand_pose", "(B,45) or (B,15,3) axis-angle",
                                 got=tuple(hand_pose.shape))
            pose = hand_pose.reshape(batch, 45)
        return (pose + self.hands_mean).view(batch, 15, 3)

    def forward(self, global_orient: Tensor, hand_pose: Tensor, transl: Tensor | None = None,
                betas: Tensor | None = None) -> HandOutput:
        """Pose the hand.

        Args:
            global_orient: (B,3) axis-angle (radians) about the rest wrist joint.
            hand_pose: (B,45) or (B,15,3) axis-angle, or (B,num_pca_comps) in PCA mode.
            transl: (B,3) metres, added after rotation; default zeros.
            betas: (B,n) shape coefficients, n <= 10; default zeros.

        Returns:
            :class:`HandOutput` with vertices (B,778,3), joints (B,16,3), keypoints (B,21,3),
            joint_transforms (B,16,4,4) world-from-joint (incl. ``transl``).
        """
        if global_orient.dim() != 2 or global_orient.shape[1] != 3:
            raise InputError("MANO.forward", "global_orient", "(B,3) axis-angle",
                             got=tuple(global_orient.shape))
        batch = global_orient.shape[0]
        dtype, device = self.v_template.dtype, self.v_template.device
        if hand_pose.shape[0] != batch:
            raise InputError("MANO.forward", "hand_pose", f"batch size {batch}",
                             got=hand_pose.shape[0])
        if transl is None:
            transl = torch.zeros(batch, 3, dtype=dtype, device=device)
        elif tuple(transl.shape) != (batch, 3):
            raise InputError("MANO.forward", "transl", f"({batch},3) metres",
                             got=tuple(transl.shape))
        if betas is None:
            betas = torch.zeros(batch, self.shapedirs.shape[-1], dtype=dtype, device=device)
        elif (betas.dim() != 2 or betas.shape[0] != batch
              or betas.shape[1] > self.shapedirs.shape[-1]):
            raise InputError("MANO.forward", "betas",
                             f"({batch},n) with n <= {self.shapedirs.shape[-1]}",
                             got=tuple(betas.shape))

        pose = torch.cat([global_orient.to(dtype)[:, None], self.absolute_hand_pose(
            hand_pose.to(dtype))], dim=1)                                  # (B,16,3)
        rot_mats = axis_angle_to_matrix(pose)                              # (B,16,3,3)

        num_betas = betas.shape[1]
        v_shaped = self.v_template + torch.einsum(
            "bl,vcl->bvc", betas.to(dtype), self.shapedirs[..., :num_betas])
        rest_joints = torch.einsum("jv,bvc->bjc", self.J_regressor, v_shaped)
        pose_offsets = (pose_feature(rot_mats) @ self.posedirs).view(batch, -1, 3)
        vertices, world_from_joint = lbs(v_shaped, rest_joints, rot_mats, MANO_PARENTS,
                                         self.lbs_weights, vertex_offsets=pose_offsets)

        transl = transl.to(dtype)
        vertices = vertices + transl[:, None]
        joint_transforms = translate_transforms(world_from_joint, transl)
        joints = joint_transforms[..., :3, 3]
        keypoints = self.keypoints_from(joints, vertices, self.tip_vertex_ids)
        return HandOutput(vertices=vertices, joints=joints, keypoints=keypoints,
                          joint_transforms=joint_transforms)

    def kinematics(self, global_orient: Tensor, hand_pose: Tensor, transl: Tensor | None = None,
                   betas: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(joints (B,16,3), joint_transforms (B,16,4,4)) without skinning the 778 vertices.

        The shaped rest joints are regressed linearly: ``J = R v_template + (R S) betas``
        (R the joint regressor, S the shape blend shapes), identical to :meth:`forward`."""
        batch = global_orient.shape[0]
        dtype = self.v_template.dtype
        pose = torch.cat([global_orient.to(dtype)[:, None], self.absolute_hand_pose(
            hand_pose.to(dtype))], dim=1)
        rot_mats = axis_angle_to_matrix(pose)
        rest = (self.J_regressor @ self.v_template).expand(batch, -1, -1)
        if betas is not None:
            k = betas.shape[1]
            rest = rest + torch.einsum("jv,vcl,bl->bjc", self.J_regressor,
                                       self.shapedirs[..., :k], betas.to(dtype))
        world_from_joint, _ = forward_kinematics(rot_mats, rest, MANO_PARENTS)
        if transl is not None:
            world_from_joint = translate_transforms(world_from_joint, transl.to(dtype))
        return world_from_joint[..., :3, 3], world_from_joint

    # -------------------------------------------------------------------------- surfaces
    def sealed_faces(self) -> Tensor:
        """(F+14, 3) int64 faces over the same 778 vertices with the wrist opening closed by a
        triangle fan from one boundary vertex, oriented like the rest of the mesh, so the
        surface is watertight (for volume / inside tests). The fan spans a non-planar loop,
        which is fine for volume; it is not meant for rendering."""
        if self._sealed_faces is None or self._sealed_faces.device != self.faces.device:
            sealed = seal_faces(self.faces.cpu().numpy())
            self._sealed_faces = torch.as_tensor(sealed, dtype=torch.long,
                                                 device=self.faces.device)
        return self._sealed_faces

    def extra_repr(self) -> str:
        """The settings shown by ``repr(model)``."""
        return (f"side={self.side}, use_pca={self.use_pca}, num_pca_comps={self.num_pca_comps}, "
                f"flat_hand_mean={self.flat_hand_mean}, vertices={self.num_vertices}")

