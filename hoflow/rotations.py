"""Batched, differentiable rotation conversions and 4x4 rigid transforms (torch).

Every function accepts arbitrary leading batch dimensions ``(...)``, keeps the input's dtype and
device, and is differentiable. Conventions:

* axis-angle ``(..., 3)``: direction = rotation axis, norm = angle in radians (right-handed).
* rotation matrices ``(..., 3, 3)`` act on column vectors: ``p' = R @ p``.
* 6D (Zhou et al. 2019, "On the Continuity of Rotation Representations"): the first two
  **columns** of R concatenated, ``[R[:, 0], R[:, 1]]``; mapped back by Gram-Schmidt.
* quaternions ``(..., 4)`` in ``order="wxyz"`` (scalar first, default) or ``"xyzw"`` (scalar
  last, scipy's order). Returned quaternions are unit and have a non-negative scalar part.
* rigid transforms ``(..., 4, 4)`` are ``[[R, t], [0, 1]]``; translations are in metres.

Numerics: Rodrigues uses Taylor series for angles below ~1e-3 rad so values *and* gradients are
finite at exactly zero; matrix -> axis-angle goes through a Shepperd-style quaternion (pick the
best-conditioned of four formulas) and ``atan2``, which stays accurate near pi where
``acos((trace - 1) / 2)`` loses all precision.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "axis_angle_to_matrix", "matrix_to_axis_angle",
    "matrix_to_rot6d", "rot6d_to_matrix", "axis_angle_to_rot6d", "rot6d_to_axis_angle",
    "quaternion_to_matrix", "matrix_to_quaternion",
    "axis_angle_to_quaternion", "quaternion_to_axis_angle", "standardize_quaternion",
    "rotation_angle_between",
    "make_rigid", "compose_rigid", "invert_rigid", "transform_points",
]

QUATERNION_ORDERS = ("wxyz", "xyzw")
# Below this squared angle (angle ~ 1e-3 rad) Taylor series replace sin/x-style ratios. The
# truncation error (theta^6 / 5040 ~ 2e-22) is far below float64 resolution.
_SMALL_ANGLE_SQ = 1e-6


def _check_last(x: Tensor, sizes: tuple[int, ...], name: str) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.dim() - len(sizes):]) != sizes or x.dim() < len(sizes):
        want = ", ".join(str(s) for s in sizes)
        raise ValueError(f"{name}: expected shape (..., {want}), got {tuple(x.shape)}")


def _check_order(order: str) -> None:
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"quaternion order: expected one of {QUATERNION_ORDERS}, got {order!r}")


def _skew(v: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix [v]_x with [v]_x @ p = v x p."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(v.shape + (3,))


# --------------------------------------------------------------------------------------------
# axis-angle <-> matrix
# --------------------------------------------------------------------------------------------

def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """Rodrigues' formula: axis-angle (..., 3) radians -> rotation matrix (..., 3, 3).

    ``R = I + a [w]_x + b [w]_x^2`` with ``a = sin(t)/t`` and ``b = (1 - cos t)/t^2``, written
    as ``2 sin^2(t/2)/t^2`` to avoid cancellation; both use Taylor series for tiny ``t`` so that
    the value and the gradient at ``aa = 0`` are finite (the gradient there is ``[.]_x``).
    """
    _check_last(aa, (3,), "axis_angle")
    theta_sq = (aa * aa).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    # Feed a harmless value into the non-Taylor branch where it is not selected, so neither
    # branch produces NaN/inf (torch.where back-propagates into both branches).
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(safe_sq)
    a = torch.where(small, 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0,
                    torch.sin(theta) / theta)
    half_sin = torch.sin(0.5 * theta)
    b = torch.where(small, 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0,
                    2.0 * half_sin * half_sin / safe_sq)
    k = _skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) -> axis-angle (..., 3) with angle in [0, pi].

    Goes through :func:`matrix_to_quaternion` (accurate for every angle, including pi) and
    ``angle = 2 atan2(|xyz|, w)``. At exactly pi the axis sign is arbitrary (both are correct).
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(R, order="wxyz"), order="wxyz")


# --------------------------------------------------------------------------------------------
# 6D (Zhou et al. 2019)
# --------------------------------------------------------------------------------------------

def matrix_to_rot6d(R: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) -> 6D (..., 6) = [first column, second column]."""
    _check_last(R, (3, 3), "rotation matrix")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(d6: Tensor, eps: float = 1e-8) -> Tensor:
    """6D (..., 6) -> rotation matrix (..., 3, 3) by Gram-Schmidt (Zhou et al. 2019).

    Column 0 = normalize(a1); column 1 = normalize(a2 - (c0 . a2) c0); column 2 = c0 x c1.
    Any 6D vector with non-parallel halves maps to a proper rotation (det = +1).
    """
    _check_last(d6, (6,), "rot6d")
    a1, a2 = d6[..., :3], d6[..., 3:]
    c0 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2_orth = a2 - (c0 * a2).sum(-1, keepdim=True) * c0
    c1 = a2_orth / a2_orth.norm(dim=-1, keepdim=True).clamp_min(eps)
    c2 = torch.linalg.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], dim=-1)


def axis_angle_to_rot6d(aa: Tensor) -> Tensor:
    """Axis-angle (..., 3) -> 6D (..., 6)."""
    return matrix_to_rot6d(axis_angle_to_matrix(aa))


def rot6d_to_axis_angle(d6: Tensor) -> Tensor:
    """6D (..., 6) -> axis-angle (..., 3)."""
    return matrix_to_axis_angle(rot6d_to_matrix(d6))


# --------------------------------------------------------------------------------------------
# quaternions
# --------------------------------------------------------------------------------------------

def _to_wxyz(q: Tensor, order: str) -> Tensor:
    _check_order(order)
    _check_last(q, (4,), "quaternion")
    return q if order == "wxyz" else torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def _from_wxyz(q: Tensor, order: str) -> Tensor:
    _check_order(order)
    return q if order == "wxyz" else torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def standardize_quaternion(q: Tensor, order: str = "wxyz") -> Tensor:
    """Unit-normalize (..., 4) and flip the sign so the scalar part is >= 0 (q and -q are the
    same rotation)."""
    w = _to_wxyz(q, order)
    w = w / w.norm(dim=-1, keepdim=True)
    w = torch.where(w[..., :1] < 0, -w, w)
    return _from_wxyz(w, order)


def quaternion_to_matrix(q: Tensor, order: str = "wxyz") -> Tensor:
    """Quaternion (..., 4) in ``order`` ('wxyz' or 'xyzw') -> rotation matrix (..., 3, 3).

    The input is normalized first, so any non-zero quaternion is accepted.
    """
    w, x, y, z = _to_wxyz(q, order).unbind(-1)
    s = 2.0 / (w * w + x * x + y * y + z * z)
    R = torch.stack([
        1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
        s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
        s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
    ], dim=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: Tensor, order: str = "wxyz") -> Tensor:
    """Rotation matrix (..., 3, 3) -> unit quaternion (..., 4) in ``order``, scalar part >= 0.

    Shepperd's method: compute the quaternion from each of the four formulas (w, x, y or z as
    the pivot) and keep the one with the largest pivot, whose denominator is >= 1/2, so the
    result is accurate for every rotation (including 180 degrees).
    """
    _check_order(order)
    _check_last(R, (3, 3), "rotation matrix")
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z (clamped: rounding can make them slightly negative).
    four_sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                           1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1).clamp_min(0.0)
    # Candidate i scaled by 4 q_i: rows are (4 q_i) * (w, x, y, z).
    cands = torch.stack([
        torch.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
        torch.stack([m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20], dim=-1),
        torch.stack([m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21], dim=-1),
        torch.stack([m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]], dim=-1),
    ], dim=-2)
    # sqrt only where it is finite-gradient safe; the chosen pivot always has 4 q_i^2 >= 1.
    denom = 2.0 * torch.sqrt(four_sq.clamp_min(0.1))
    quats = cands / denom[..., None]
    best = four_sq.argmax(dim=-1)
    idx = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(quats, -2, idx).squeeze(-2)
    return _from_wxyz(standardize_quaternion(q, "wxyz"), order)


def axis_angle_to_quaternion(aa: Tensor, order: str = "wxyz") -> Tensor:
    """Axis-angle (..., 3) -> unit quaternion (..., 4); stable (Taylor) near zero angle."""
    _check_order(order)
    _check_last(aa, (3,), "axis_angle")
    theta_sq = (aa * aa).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(safe_sq)
    # sin(t/2)/t and cos(t/2), Taylor series for tiny t.
    k = torch.where(small, 0.5 - theta_sq / 48.0 + theta_sq * theta_sq / 3840.0,
                    torch.sin(0.5 * theta) / theta)
    w = torch.where(small, 1.0 - theta_sq / 8.0 + theta_sq * theta_sq / 384.0,
                    torch.cos(0.5 * theta))
    q = torch.cat([w[..., None], aa * k[..., None]], dim=-1)
    return _from_wxyz(q, order)


def quaternion_to_axis_angle(q: Tensor, order: str = "wxyz") -> Tensor:
    """Quaternion (..., 4) -> axis-angle (..., 3), angle in [0, pi] (the input is first made
    unit with w >= 0). ``angle = 2 atan2(|xyz|, w)``; Taylor series for tiny ``|xyz|``."""
    q = standardize_quaternion(_to_wxyz(q, order), "wxyz")
    w, xyz = q[..., 0], q[..., 1:]
    s_sq = (xyz * xyz).sum(-1)
    small = s_sq < _SMALL_ANGLE_SQ
    safe_sq = torch.where(small, torch.ones_like(s_sq), s_sq)
    s = torch.sqrt(safe_sq)
    # angle / s; for small s (w ~ 1): 2 atan(s/w)/s ~ 2/w - (2/3) s^2 / w^3.
    safe_w = torch.where(small, w, torch.ones_like(w))
    ratio = torch.where(small, 2.0 / safe_w - (2.0 / 3.0) * s_sq / safe_w ** 3,
                        2.0 * torch.atan2(s, w) / s)
    return xyz * ratio[..., None]


def rotation_angle_between(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic distance (..., ) in radians, in [0, pi], between rotations (..., 3, 3).

    The angle of ``R1^T R2``, computed via its quaternion (``2 atan2(|xyz|, w)``) rather than
    ``acos((trace - 1) / 2)``, so it is accurate for tiny and near-pi differences alike.
    """
    _check_last(R1, (3, 3), "rotation matrix")
    _check_last(R2, (3, 3), "rotation matrix")
    q = matrix_to_quaternion(R1.transpose(-1, -2) @ R2, order="wxyz")
    return 2.0 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0])


# --------------------------------------------------------------------------------------------
# 4x4 rigid transforms
# --------------------------------------------------------------------------------------------

def make_rigid(R: Tensor, t: Tensor) -> Tensor:
    """Rotation (..., 3, 3) and translation (..., 3) metres -> rigid transform (..., 4, 4).

    Leading dimensions broadcast against each other.
    """
    _check_last(R, (3, 3), "rotation matrix")
    _check_last(t, (3,), "translation")
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(batch + (3, 3)), t.expand(batch + (3,))[..., None]], dim=-1)
    bottom = torch.zeros(batch + (1, 4), dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def compose_rigid(A: Tensor, B: Tensor) -> Tensor:
    """(..., 4, 4) @ (..., 4, 4): apply ``B`` first, then ``A`` (``A @ B``)."""
    _check_last(A, (4, 4), "rigid transform")
    _check_last(B, (4, 4), "rigid transform")
    return A @ B


def invert_rigid(T: Tensor) -> Tensor:
    """Closed-form inverse of a rigid transform (..., 4, 4): ``[[R^T, -R^T t], [0, 1]]``.

    Exact for proper rigid transforms (no general matrix inverse, so no conditioning issues).
    """
    _check_last(T, (4, 4), "rigid transform")
    Rt = T[..., :3, :3].transpose(-1, -2)
    t = T[..., :3, 3]
    return make_rigid(Rt, -(Rt @ t[..., None])[..., 0])


def transform_points(T: Tensor, p: Tensor) -> Tensor:
    """Apply rigid transforms (..., 4, 4) to points (..., N, 3) metres -> (..., N, 3).

    ``p' = R p + t`` per point; leading dimensions of ``T`` and ``p`` broadcast.
    """
    _check_last(T, (4, 4), "rigid transform")
    _check_last(p, (3,), "points")
    if p.dim() < 2:
        raise ValueError(f"points: expected shape (..., N, 3), got {tuple(p.shape)}")
    R = T[..., :3, :3]
    t = T[..., None, :3, 3]
    return p @ R.transpose(-1, -2) + t
