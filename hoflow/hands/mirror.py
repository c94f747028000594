"""Left <-> right mirroring across the x = 0 plane (the LatentHOI / HO-Flow convention).

Let ``M = diag(-1, 1, 1)`` (a reflection, det = -1). Mirroring a scene maps every point
``p -> M p``. A rigid motion ``p -> R p + t`` becomes ``p -> (M R M) p + M t``; ``M R M`` is again
a proper rotation, and in axis-angle it is ``(x, y, z) -> (x, -y, -z)``: for a reflection,
``M R(w) M = R(det(M) M w) = R(-M w)``. For a rotation matrix this negates row 0 and column 0.

Why MANO's ``transl`` mirrors as plain ``x -> -x``: MANO poses a hand as
``v = R_g (v_rest - J0) + J0 + transl`` (it rotates about the rest wrist ``J0``). The left
template is the mirror image of the right one (``v_rest_L = M v_rest_R``, hence
``J0_L = M J0_R``), so mirroring a right-hand result gives
``M v = (M R_g M)(v_rest_L - J0_L) + J0_L + M transl``: exactly the left model at the mirrored
pose with translation ``M transl``; no J0 correction is needed. The same holds joint by joint
down the kinematic chain, and for a pose stored relative to the hand mean, because MANO_LEFT's
``hands_mean`` is MANO_RIGHT's with y, z negated (the same linear map). Two caveats:

* with non-zero ``betas`` it is exact only if the left ``shapedirs`` are the mirrored right ones;
  the released MANO_LEFT ``shapedirs`` equal the right ones (vchoutas/smplx#48; the usual fix
  negates their x component), so loaders must apply that fix for exact mirroring.
* PCA pose coefficients cannot be mirrored coefficient-wise: convert to full axis-angle first.

All functions accept torch tensors (any dtype/device, differentiable) or numpy arrays, never
modify their input, and are involutions: applying one twice gives the input back.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "mirror_axis_angle", "mirror_rotation_matrix", "mirror_points", "mirror_transl",
    "mirror_object_pose", "mirror_hand_params", "MIRROR_MATRIX",
]

MIRROR_MATRIX = np.diag([-1.0, 1.0, 1.0])  # M: the reflection x -> -x


def _const(like, values):
    """``values`` as an array/tensor matching ``like`` (torch dtype/device or numpy)."""
    if hasattr(like, "detach"):  # torch tensor; avoids importing torch for numpy callers
        import torch
        return torch.as_tensor(values, dtype=like.dtype, device=like.device)
    return np.asarray(values, dtype=np.result_type(like, np.float32))


def _check_last(x, sizes: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[len(x.shape) - len(sizes):]) != sizes or len(x.shape) < len(sizes):
        want = ", ".join(str(s) for s in sizes)
        raise ValueError(f"{name}: expected shape (..., {want}), got {tuple(x.shape)}")


def mirror_axis_angle(aa):
    """Axis-angle (..., 3) radians -> mirrored axis-angle ``(x, -y, -z)``, same shape."""
    _check_last(aa, (3,), "axis_angle")
    return aa * _const(aa, [1.0, -1.0, -1.0])


def mirror_rotation_matrix(R):
    """Rotation matrices (..., 3, 3) -> ``M R M`` (row 0 and column 0 negated; R[0, 0] kept)."""
    _check_last(R, (3, 3), "rotation matrix")
    m = np.array([-1.0, 1.0, 1.0])
    return R * _const(R, np.outer(m, m))


def mirror_points(p):
    """Points (..., 3) metres -> ``x -> -x`` (vertices, joints, keypoints, point clouds)."""
    _check_last(p, (3,), "points")
    return p * _const(p, [-1.0, 1.0, 1.0])


def mirror_transl(t):
    """Translation (..., 3) metres -> ``x -> -x``. For MANO ``transl`` see the module docs."""
    return mirror_points(t)


def mirror_object_pose(T):
    """World-from-object rigid transforms (..., 4, 4) -> ``M4 T M4`` with ``M4 = diag(-1,1,1,1)``.

    Rotation becomes ``M R M`` and translation ``M t``. The mirrored pose maps *mirrored*
    canonical object points to *mirrored* world points: ``T' (M p) = M (T p)``; so the object
    mesh must be mirrored too (``mirror_points`` on its vertices, with face winding flipped).
    """
    _check_last(T, (4, 4), "rigid transform")
    m = np.array([-1.0, 1.0, 1.0, 1.0])
    return T * _const(T, np.outer(m, m))


def mirror_hand_params(global_orient, hand_pose, transl=None):
    """Mirror MANO parameters between hands (right <-> left); shapes are preserved.

    Args:
        global_orient: (..., 3) axis-angle radians.
        hand_pose: (..., 45) or (..., 15, 3) full axis-angle per joint (not PCA coefficients).
        transl: optional (..., 3) metres.

    Returns:
        ``(global_orient, hand_pose, transl)`` mirrored (``transl`` is None if not given).
        Feeding them to the other side's model gives the x-negated vertices and joints
        (exact for zero betas; see the module docs for the shapedirs caveat).
    """
    go = mirror_axis_angle(global_orient)
    shape = tuple(hand_pose.shape)
    if shape[-2:] == (15, 3):
        hp = mirror_axis_angle(hand_pose)
    elif shape[-1:] == (45,):
        hp = mirror_axis_angle(hand_pose.reshape(shape[:-1] + (15, 3))).reshape(shape)
    else:
        raise ValueError(f"hand_pose: expected shape (..., 45) or (..., 15, 3), got {shape}")
    tr = None if transl is None else mirror_transl(transl)
    return go, hp, tr
