"""hoflow.rotations against independent references: scipy's Rotation, numpy QR / inverse and
closed-form generators. Random inputs, edge cases (identity, exact pi, tiny and near-pi
angles), both float dtypes, arbitrary batch shapes, and gradients at zero."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoflow import rotations as rot

DTYPES = [torch.float32, torch.float64]
TOL = {torch.float32: 2e-6, torch.float64: 1e-12}
SQ2, SQ3 = math.sqrt(0.5), math.sqrt(1.0 / 3.0)
AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (SQ2, SQ2, 0), (0, -SQ2, SQ2), (SQ3, -SQ3, SQ3)]


def random_rotvecs(shape, seed=0):
    """Random axis-angles with angles spread over [0, pi) (numpy float64)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=tuple(shape) + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0, math.pi, size=tuple(shape) + (1,))


def edge_rotvecs():
    """Identity, exact pi, tiny angles and near-pi angles about several axes (float64)."""
    out = [np.zeros(3)]
    for ax in AXES:
        ax = np.asarray(ax, float)
        for angle in (math.pi, math.pi - 1e-6, math.pi - 1e-3, 1e-8, 1e-6, 1e-5, 1e-4, 1e-3, 0.5):
            out.append(ax * angle)
    return np.stack(out)


def same_rotation_vec(a, b):
    """Axis-angles equal as rotations (at exactly pi, v and -v are the same rotation)."""
    return np.allclose(Rotation.from_rotvec(a).as_matrix(), Rotation.from_rotvec(b).as_matrix(),
                       atol=1e-6)


# ---------------------------------------------------------------------- axis-angle <-> matrix

@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(7,), (2, 3, 4), ()])
def test_axis_angle_to_matrix_matches_scipy_random(dtype, shape):
    rv = random_rotvecs(shape, seed=1)
    R = rot.axis_angle_to_matrix(torch.tensor(rv, dtype=dtype))
    assert R.shape == tuple(shape) + (3, 3) and R.dtype == dtype
    ref = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(tuple(shape) + (3, 3))
    np.testing.assert_allclose(R.double().numpy(), ref, atol=TOL[dtype] * 4)


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_to_matrix_edge_cases(dtype):
    rv = edge_rotvecs()
    R = rot.axis_angle_to_matrix(torch.tensor(rv, dtype=dtype)).double().numpy()
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=TOL[dtype] * 4)
    assert np.array_equal(R[0], np.eye(3))


@pytest.mark.parametrize("dtype", DTYPES)
def test_matrix_to_axis_angle_matches_scipy_random(dtype):
    rv = random_rotvecs((3, 50), seed=2)
    Rm = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(3, 50, 3, 3)
    aa = rot.matrix_to_axis_angle(torch.tensor(Rm, dtype=dtype))
    assert aa.shape == (3, 50, 3) and aa.dtype == dtype
    # angles are in [0, pi) so the axis-angle is unique: compare the vectors directly.
    np.testing.assert_allclose(aa.double().numpy(), rv, atol=1e-5 if dtype == torch.float32 else 1e-11)


def test_matrix_to_axis_angle_edge_cases_float64():
    rv = edge_rotvecs()
    Rm = Rotation.from_rotvec(rv).as_matrix()
    aa = rot.matrix_to_axis_angle(torch.tensor(Rm)).numpy()
    for got, want in zip(aa, rv):
        angle = np.linalg.norm(want)
        if abs(angle - math.pi) < 1e-12:  # exact pi: axis sign is arbitrary
            assert abs(np.linalg.norm(got) - math.pi) < 1e-12
            assert same_rotation_vec(got, want)
        else:
            np.testing.assert_allclose(got, want, atol=1e-12, rtol=1e-7)


def test_tiny_angles_keep_relative_precision():
    # A 1e-8 rad rotation must not be flushed to zero or distorted by cancellation.
    for angle in (1e-8, 1e-6, 1e-4):
        v = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]) * angle
        back = rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(torch.tensor(v))).numpy()
        np.testing.assert_allclose(back, v, rtol=1e-6)


def test_near_pi_accuracy_float32():
    # acos((trace - 1) / 2) loses ~sqrt(eps) ~ 3e-4 rad here; the quaternion route stays ~1e-7.
    for ax in AXES:
        for delta in (1e-3, 1e-5):
            v = np.asarray(ax) * (math.pi - delta)
            Rm = torch.tensor(Rotation.from_rotvec(v).as_matrix(), dtype=torch.float32)
            got = rot.matrix_to_axis_angle(Rm).double().numpy()
            assert abs(np.linalg.norm(got) - (math.pi - delta)) < 2e-6
            assert same_rotation_vec(got, v)


def test_pi_about_axes_exact_rotation_recovered():
    for ax in AXES:
        Rm = Rotation.from_rotvec(np.asarray(ax) * math.pi).as_matrix()
        got = rot.matrix_to_axis_angle(torch.tensor(Rm)).numpy()
        np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(), Rm, atol=1e-12)


# ---------------------------------------------------------------------- 6D

@pytest.mark.parametrize("dtype", DTYPES)
def test_rot6d_is_first_two_columns(dtype):
    rv = random_rotvecs((10,), seed=3)
    Rm = Rotation.from_rotvec(rv).as_matrix()
    d6 = rot.matrix_to_rot6d(torch.tensor(Rm, dtype=dtype)).double().numpy()
    np.testing.assert_allclose(d6[:, :3], Rm[:, :, 0], atol=TOL[dtype])
    np.testing.assert_allclose(d6[:, 3:], Rm[:, :, 1], atol=TOL[dtype])


def test_rot6d_to_matrix_matches_qr_gram_schmidt():
    # Reference: QR of [a1 a2] with positive diagonal == Gram-Schmidt; third column = cross.
    rng = np.random.default_rng(4)
    d6 = rng.normal(size=(2, 20, 6))
    R = rot.rot6d_to_matrix(torch.tensor(d6)).numpy()
    assert R.shape == (2, 20, 3, 3)
    for idx in np.ndindex(2, 20):
        A = np.stack([d6[idx][:3], d6[idx][3:]], axis=1)
        Q, Rr = np.linalg.qr(A)
        Q = Q * np.sign(np.diag(Rr))
        ref = np.column_stack([Q[:, 0], Q[:, 1], np.cross(Q[:, 0], Q[:, 1])])
        np.testing.assert_allclose(R[idx], ref, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_rot6d_recovers_rotation_from_scaled_sheared_columns():
    rv = random_rotvecs((15,), seed=5)
    Rm = Rotation.from_rotvec(rv).as_matrix()
    d6 = np.concatenate([2.5 * Rm[:, :, 0], 0.7 * Rm[:, :, 1] + 0.3 * Rm[:, :, 0]], axis=-1)
    np.testing.assert_allclose(rot.rot6d_to_matrix(torch.tensor(d6)).numpy(), Rm, atol=1e-12)
    np.testing.assert_allclose(rot.rot6d_to_axis_angle(torch.tensor(d6)).numpy(), rv, atol=1e-10)
    np.testing.assert_allclose(rot.axis_angle_to_rot6d(torch.tensor(rv)).numpy(),
                               np.concatenate([Rm[:, :, 0], Rm[:, :, 1]], -1), atol=1e-12)


# ---------------------------------------------------------------------- quaternions

def xyzw_to_wxyz(q):
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def canonical(q_xyzw):
    return np.where(q_xyzw[..., 3:] < 0, -q_xyzw, q_xyzw)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_to_matrix_both_orders(dtype):
    rng = np.random.default_rng(6)
    q_xyzw = rng.normal(size=(4, 5, 4)) * 3.0  # non-unit on purpose: the function normalizes
    ref = Rotation.from_quat(q_xyzw.reshape(-1, 4)).as_matrix().reshape(4, 5, 3, 3)
    for order, q in (("xyzw", q_xyzw), ("wxyz", xyzw_to_wxyz(q_xyzw))):
        got = rot.quaternion_to_matrix(torch.tensor(q, dtype=dtype), order=order)
        np.testing.assert_allclose(got.double().numpy(), ref, atol=TOL[dtype] * 4)


@pytest.mark.parametrize("dtype", DTYPES)
def test_matrix_to_quaternion_both_orders(dtype):
    rv = np.concatenate([random_rotvecs((40,), seed=7), edge_rotvecs()])
    Rm = Rotation.from_rotvec(rv).as_matrix()
    ref = canonical(Rotation.from_matrix(Rm).as_quat())
    for order, want in (("xyzw", ref), ("wxyz", xyzw_to_wxyz(ref))):
        q = rot.matrix_to_quaternion(torch.tensor(Rm, dtype=dtype), order=order).double().numpy()
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=TOL[dtype] * 4)
        scalar = q[:, 0] if order == "wxyz" else q[:, 3]
        assert (scalar >= 0).all()
        # w == 0 exactly (pi rotations) leaves the overall sign free: compare up to sign.
        diff = np.minimum(np.abs(q - want).max(-1), np.abs(q + want).max(-1))
        assert diff.max() < TOL[dtype] * 4


def test_axis_angle_quaternion_round_trip_and_scipy():
    rv = np.concatenate([random_rotvecs((30,), seed=8), edge_rotvecs()])
    keep = np.linalg.norm(rv, axis=-1) < math.pi - 1e-9  # exclude exact pi (sign-ambiguous)
    q = rot.axis_angle_to_quaternion(torch.tensor(rv), order="xyzw").numpy()
    np.testing.assert_allclose(q, canonical(Rotation.from_rotvec(rv).as_quat()), atol=1e-12)
    back = rot.quaternion_to_axis_angle(torch.tensor(q), order="xyzw").numpy()
    np.testing.assert_allclose(back[keep], rv[keep], atol=1e-12, rtol=1e-9)


def test_bad_order_and_shape_rejected():
    with pytest.raises(ValueError, match="order"):
        rot.quaternion_to_matrix(torch.zeros(4), order="wxzy")
    with pytest.raises(ValueError, match="order"):
        rot.matrix_to_quaternion(torch.eye(3), order="XYZW")
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        rot.axis_angle_to_matrix(torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        rot.matrix_to_axis_angle(torch.zeros(3, 4))


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotation_angle_between_matches_scipy_magnitude(dtype):
    a = Rotation.from_rotvec(random_rotvecs((30,), seed=14))
    b = Rotation.from_rotvec(np.concatenate([random_rotvecs((24,), seed=15), edge_rotvecs()[:6]]))
    want = (a.inv() * b).magnitude()
    got = rot.rotation_angle_between(torch.tensor(a.as_matrix(), dtype=dtype),
                                     torch.tensor(b.as_matrix(), dtype=dtype))
    np.testing.assert_allclose(got.double().numpy(), want, atol=2e-6 if dtype == torch.float32 else 1e-11)
    # Tiny differences stay resolved (acos of the trace would return 0 or ~3e-4 here).
    R = torch.tensor(a.as_matrix()[:1])
    dR = rot.axis_angle_to_matrix(torch.tensor([[0.0, 3e-9, 0.0]], dtype=torch.float64))
    assert abs(rot.rotation_angle_between(R, R @ dR).item() - 3e-9) < 1e-15


# ---------------------------------------------------------------------- gradients

def test_gradient_at_zero_is_finite_and_equals_generators():
    aa = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    J = torch.autograd.functional.jacobian(rot.axis_angle_to_matrix, aa)  # (3,3,3)
    # dR/dw_i at the identity is the cross-product generator [e_i]_x.
    # Column j of [e_i]_x is e_i x e_j; J[:, :, i] = dR/dw_i.
    eye = np.eye(3)
    gens = np.zeros((3, 3, 3))
    for i in range(3):
        for j in range(3):
            gens[:, j, i] = np.cross(eye[i], eye[j])
    np.testing.assert_allclose(J.numpy(), gens, atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_finite_at_zero_for_every_function(dtype):
    zero = torch.zeros(2, 3, dtype=dtype, requires_grad=True)
    ident = torch.eye(3, dtype=dtype).repeat(2, 1, 1).requires_grad_(True)
    q_id = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=dtype, requires_grad=True)
    for fn, x in ((rot.axis_angle_to_matrix, zero), (rot.axis_angle_to_quaternion, zero),
                  (rot.matrix_to_axis_angle, ident), (rot.matrix_to_quaternion, ident),
                  (rot.quaternion_to_axis_angle, q_id), (rot.axis_angle_to_rot6d, zero)):
        (g,) = torch.autograd.grad(fn(x).square().sum() + fn(x).sum(), x)
        assert torch.isfinite(g).all(), fn.__name__


def test_gradcheck_random_and_small_angles():
    rv = np.concatenate([random_rotvecs((4,), seed=9), np.array([[1e-7, -2e-7, 3e-8]])])
    aa = torch.tensor(rv, requires_grad=True)
    assert torch.autograd.gradcheck(rot.axis_angle_to_matrix, (aa,))
    assert torch.autograd.gradcheck(rot.axis_angle_to_quaternion, (aa,))
    Rm = torch.tensor(Rotation.from_rotvec(rv[:4]).as_matrix(), requires_grad=True)
    assert torch.autograd.gradcheck(rot.matrix_to_quaternion, (Rm,))
    d6 = torch.randn(3, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0),
                     requires_grad=True)
    assert torch.autograd.gradcheck(rot.rot6d_to_matrix, (d6,))


# ---------------------------------------------------------------------- rigid transforms

def random_rigid_np(n, seed):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(random_rotvecs((n,), seed)).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


@pytest.mark.parametrize("dtype", DTYPES)
def test_make_invert_compose_rigid_against_numpy(dtype):
    T = random_rigid_np(6, 10)
    S = random_rigid_np(6, 11)
    Tt = rot.make_rigid(torch.tensor(T[:, :3, :3], dtype=dtype), torch.tensor(T[:, :3, 3], dtype=dtype))
    np.testing.assert_allclose(Tt.double().numpy(), T, atol=TOL[dtype])
    inv = rot.invert_rigid(Tt).double().numpy()
    np.testing.assert_allclose(inv, np.linalg.inv(T), atol=TOL[dtype] * 20)
    comp = rot.compose_rigid(Tt, torch.tensor(S, dtype=dtype)).double().numpy()
    np.testing.assert_allclose(comp, T @ S, atol=TOL[dtype] * 20)


def test_make_rigid_broadcasts():
    R = torch.eye(3, dtype=torch.float64)
    t = torch.arange(12, dtype=torch.float64).reshape(2, 2, 3)
    T = rot.make_rigid(R, t)
    assert T.shape == (2, 2, 4, 4)
    assert torch.equal(T[1, 0, :3, 3], t[1, 0]) and torch.equal(T[..., 3, :], torch.tensor([0., 0, 0, 1]).expand(2, 2, 4))


@pytest.mark.parametrize("dtype", DTYPES)
def test_transform_points_matches_scipy_apply(dtype):
    T = random_rigid_np(3, 12)
    p = np.random.default_rng(13).normal(size=(3, 50, 3))
    got = rot.transform_points(torch.tensor(T, dtype=dtype), torch.tensor(p, dtype=dtype))
    assert got.shape == (3, 50, 3)
    for b in range(3):
        want = Rotation.from_matrix(T[b, :3, :3]).apply(p[b]) + T[b, :3, 3]
        np.testing.assert_allclose(got[b].double().numpy(), want, atol=TOL[dtype] * 20)
    # One transform broadcast over a batch of point sets; inverse undoes it.
    one = torch.tensor(T[0])
    pts = torch.tensor(p)
    moved = rot.transform_points(one, pts)
    np.testing.assert_allclose(rot.transform_points(rot.invert_rigid(one), moved).numpy(), p, atol=1e-12)
