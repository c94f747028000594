"""Tests of the built-in procedural hand (hoflow.hands.builtin). References are independent:
trimesh (topology, volume, containment), scipy Rotation (kinematic chain, global orient), and
closed-form geometry (mirroring, rigid motion)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.hands.base import KEYPOINT_ORDER, MANO_PARENTS
from hoflow.hands.builtin import ASSET_PATH, BuiltinHand, dual_quaternion_skinning

DT = torch.float64
MANO_REST_J0 = np.array([0.09566994, 0.00638343, 0.0061863])
# MANO_RIGHT hands_mean (datasets.md section 2.7): a relaxed, slightly curled hand.
HANDS_MEAN = np.array([
    0.11167872, -0.04289217, 0.41644184, 0.10881133, 0.06598568, 0.75622001, -0.09639297,
    0.09091566, 0.18845929, -0.11809504, -0.05094385, 0.5295845, -0.14369841, -0.0552417,
    0.70485714, -0.01918292, 0.09233685, 0.33791352, -0.45703298, 0.19628395, 0.62545753,
    -0.21465238, 0.06599829, 0.50689421, -0.36972436, 0.06034463, 0.07949023, -0.14186969,
    0.08585263, 0.63552826, -0.30334159, 0.05788098, 0.63138921, -0.17612089, 0.13209308,
    0.37335458, 0.85096428, -0.27692274, 0.09154807, -0.49983944, -0.02655647, -0.05288088,
    0.53555915, -0.04596104, 0.27735802])
TIPS = {"thumb": 16, "index": 17, "middle": 18, "ring": 19, "pinky": 20}  # joints+tips slots


@pytest.fixture(scope="module")
def right():
    return BuiltinHand("right", dtype=DT)


@pytest.fixture(scope="module")
def left():
    return BuiltinHand("left", dtype=DT)


def _run(hand, pose, go=None, transl=None, betas=None):
    pose = torch.as_tensor(pose, dtype=DT).reshape(-1, 45)
    go = torch.zeros(len(pose), 3, dtype=DT) if go is None else torch.as_tensor(go, dtype=DT)
    return hand(go, pose, None if transl is None else torch.as_tensor(transl, dtype=DT), betas)


def _mesh(v, hand):
    return trimesh.Trimesh(np.asarray(v), hand.faces.numpy(), process=False)


def _edges_shared_by_two(faces: np.ndarray) -> bool:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool((counts == 2).all())


def _joints_and_tips(out):
    """(B,21,3) in 'joints 0..15 then tips 16..20' order, undoing the manopth reorder."""
    inv = np.argsort(KEYPOINT_ORDER)
    return out.keypoints[:, inv]


# --------------------------------------------------------------------------------------------
# Topology, size, conventions
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("side", ["right", "left"])
def test_rest_skin_is_closed_two_manifold_with_outward_normals(side, right, left):
    hand = right if side == "right" else left
    m = _mesh(hand.rest_vertices, hand)
    assert 700 <= hand.num_vertices <= 1500
    assert m.is_watertight and m.is_winding_consistent
    assert _edges_shared_by_two(hand.faces.numpy())
    assert m.euler_number == 2                      # one closed genus-0 surface
    assert m.volume > 2.5e-4                        # outward normals: positive volume (m^3)
    assert torch.equal(hand.sealed_faces(), hand.faces)


def test_dimensions_and_rest_wrist(right):
    out = _run(right, torch.zeros(1, 45))
    kp = out.keypoints[0].numpy()
    np.testing.assert_allclose(right.rest_joints[0].numpy(), MANO_REST_J0, atol=1e-9)
    length = np.linalg.norm(kp[12] - kp[0])          # wrist -> middle fingertip
    assert 0.17 <= length <= 0.20, length
    # Palm breadth across the knuckles (vertices within 1 cm of the MCP row along the
    # finger axis -x, excluding the thumb which lies on the +z side, beyond the index).
    v = out.vertices[0].numpy()
    mcp_x = right.rest_joints[[1, 4, 7, 10], 0].numpy()
    band = (v[:, 0] > mcp_x.min() - 0.01) & (v[:, 0] < mcp_x.max() + 0.01)
    thumb_side = v[:, 2] > right.rest_joints[1, 2].item() + 0.016
    width = np.ptp(v[band & ~thumb_side, 2])
    assert 0.075 <= width <= 0.095, width
    # MANO frame: fingers along -x, index on +z, pinky on -z, thumb CMC on the palm side -y.
    j = right.rest_joints.numpy()
    assert (kp[[4, 8, 12, 16, 20], 0] < j[0, 0] - 0.05).all()
    assert j[1, 2] > j[4, 2] > j[10, 2] > j[7, 2]
    assert j[13, 1] < j[0, 1] - 0.005
    # Thumb points 40-60 deg away from the index direction.
    idx = j[3] - j[1]
    th = kp[4] - j[13]
    ang = np.degrees(np.arccos(idx @ th / np.linalg.norm(idx) / np.linalg.norm(th)))
    assert 40 <= ang <= 60, ang


def test_joints_inside_skin_and_tips_at_ends(right):
    m = _mesh(right.rest_vertices, right)
    assert m.contains(right.rest_joints.numpy()).all()
    v = right.rest_vertices.numpy()
    j = right.rest_joints.numpy()
    # Middle finger is the longest: its tip vertex is the most distal vertex along -x.
    assert v[right.tip_vertex_ids[2], 0] <= v[:, 0].min() + 1e-3
    # Each tip is (within 3 mm) the vertex farthest from its distal joint among the vertices
    # nearest to that joint.
    nearest = np.argmin(np.linalg.norm(v[:, None] - j[None], axis=2), axis=1)
    for k, dist_joint in enumerate((15, 3, 6, 12, 9)):      # thumb, index, middle, ring, pinky
        cand = np.where(nearest == dist_joint)[0]
        far = cand[np.argmax(np.linalg.norm(v[cand] - j[dist_joint], axis=1))]
        assert np.linalg.norm(v[far] - v[right.tip_vertex_ids[k]]) < 3e-3


# --------------------------------------------------------------------------------------------
# Posing: kinematics against scipy, rigid motion, volume
# --------------------------------------------------------------------------------------------

def test_joint_transforms_match_scipy_chain(right):
    g = torch.Generator().manual_seed(3)
    pose = right.random_pose(4, g).to(DT)
    go = (torch.rand(4, 3, generator=g, dtype=DT) - 0.5) * 3
    tr = torch.rand(4, 3, generator=g, dtype=DT) - 0.5
    out = _run(right, pose, go, tr)
    rest = right.rest_joints.numpy()
    for b in range(4):
        aa = np.concatenate([go[b:b + 1].numpy(), pose[b].reshape(15, 3).numpy()])
        rots, pos = [], []
        for i, p in enumerate(MANO_PARENTS):
            r = Rotation.from_rotvec(aa[i]).as_matrix()
            if p < 0:
                rots.append(r)
                pos.append(rest[0])
            else:
                rots.append(rots[p] @ r)
                pos.append(pos[p] + rots[p] @ (rest[i] - rest[p]))
        T = out.joint_transforms[b].numpy()
        np.testing.assert_allclose(T[:, :3, :3], np.stack(rots), atol=1e-9)
        np.testing.assert_allclose(T[:, :3, 3], np.stack(pos) + tr[b].numpy(), atol=1e-9)
        np.testing.assert_allclose(out.joints[b].numpy(), T[:, :3, 3], atol=1e-12)
        np.testing.assert_allclose(T[:, 3], np.tile([0, 0, 0, 1.0], (16, 1)))
    kp = _joints_and_tips(out)
    np.testing.assert_allclose(kp[:, :16], out.joints)
    np.testing.assert_allclose(kp[:, 16:], out.vertices[:, right.tip_vertex_ids])


def test_global_orient_rotates_about_rest_wrist(right):
    go = np.array([[0.3, -1.2, 0.7]])
    tr = np.array([[0.1, -0.2, 0.05]])
    out = _run(right, torch.zeros(1, 45), go, tr)
    R = Rotation.from_rotvec(go[0]).as_matrix()
    v0 = right.rest_vertices.numpy()
    expect = (v0 - MANO_REST_J0) @ R.T + MANO_REST_J0 + tr[0]
    np.testing.assert_allclose(out.vertices[0].numpy(), expect, atol=1e-9)


def test_volume_stable_and_finite_across_in_limit_poses(right):
    vol0 = _mesh(right.rest_vertices, right).volume
    pose = torch.cat([right.random_pose(48, torch.Generator().manual_seed(0)),
                      right.flexion_pose(torch.tensor([0.5, 1.0])),
                      torch.tensor(HANDS_MEAN)[None]]).to(DT)
    out = _run(right, pose)
    assert torch.isfinite(out.vertices).all() and torch.isfinite(out.joint_transforms).all()
    ratios = [_mesh(v, right).volume / vol0 for v in out.vertices]
    assert 0.9 <= min(ratios) and max(ratios) <= 1.1, (min(ratios), max(ratios))
    m = _mesh(out.vertices[-2], right)              # full fist
    assert m.is_watertight and m.is_winding_consistent


def test_limits_and_pose_helpers(right):
    lim = right.joint_limits
    assert lim.shape == (15, 3, 2) and (lim[..., 0] < lim[..., 1]).all()
    # Flexion is (mostly) about +z for the right-hand fingers: the z upper bound dominates.
    pip = [1, 4, 7, 10]                                 # rows of index2, middle2, pinky2, ring2
    assert (lim[pip, 2, 1] > 1.4).all() and (lim[pip, 2, 0] < 0).all()
    for pose in (right.random_pose(64, torch.Generator().manual_seed(1)),
                 right.flexion_pose(torch.linspace(0, 1, 5))):
        p = pose.reshape(-1, 15, 3)
        assert ((p >= lim[..., 0] - 1e-9) & (p <= lim[..., 1] + 1e-9)).all()
    mean = torch.tensor(HANDS_MEAN).reshape(15, 3)        # real data's mean pose is plausible
    assert ((mean >= lim[..., 0]) & (mean <= lim[..., 1])).all()
    assert torch.count_nonzero(right.flexion_pose(0.0)) == 0
    assert right.flexion_pose(1.0).shape == (45,)
    wide = right.random_pose(256, torch.Generator().manual_seed(2), within_limits=False)
    p = wide.reshape(-1, 15, 3)
    assert ((p < lim[..., 0]) | (p > lim[..., 1])).any()


def test_flexion_curls_fingers_toward_palm(right):
    rest = _joints_and_tips(_run(right, torch.zeros(1, 45)))[0].numpy()
    palm_centre = rest[[0, 4, 10]].mean(0)
    for pose in (HANDS_MEAN, right.flexion_pose(1.0)):
        kp = _joints_and_tips(_run(right, pose))[0].numpy()
        for name in ("index", "middle", "ring", "pinky"):
            k = TIPS[name]
            assert kp[k, 1] < rest[k, 1] - 0.01, name          # toward the palm side (-y)
            assert np.linalg.norm(kp[k] - palm_centre) < np.linalg.norm(rest[k] - palm_centre)
    # Fist: fingertips end near the palm, and the thumb tip lies on the curled fingers.
    kp = _joints_and_tips(_run(right, right.flexion_pose(1.0)))[0].numpy()
    for name in ("index", "middle", "ring"):
        assert np.linalg.norm(kp[TIPS[name]] - palm_centre) < 0.06, name
    assert np.linalg.norm(kp[16] - kp[[2, 3, 5]].mean(0)) < 0.035
    # Thumb flexion alone (MCP + IP) brings the thumb pad toward the palm and the fingers.
    local = torch.zeros(15, 3, dtype=DT)
    local[13, 2], local[14, 2] = 0.8, 1.0
    kp_t = _joints_and_tips(_run(right, right.local_to_pose(local)))[0].numpy()
    assert kp_t[16, 1] < rest[16, 1] - 0.01
    assert np.linalg.norm(kp_t[16] - rest[5]) < np.linalg.norm(rest[16] - rest[5])


# --------------------------------------------------------------------------------------------
# Left hand, shape, skinning, errors, asset
# --------------------------------------------------------------------------------------------

def test_left_is_mirror_of_right_under_mirrored_pose(right, left):
    g = torch.Generator().manual_seed(5)
    pose = right.random_pose(3, g).to(DT)
    go = (torch.rand(3, 3, generator=g, dtype=DT) - 0.5) * 2
    tr = torch.rand(3, 3, generator=g, dtype=DT) - 0.5
    flip_aa = torch.tensor([1.0, -1.0, -1.0], dtype=DT)
    flip_x = torch.tensor([-1.0, 1.0, 1.0], dtype=DT)
    betas = torch.randn(3, 10, generator=g, dtype=DT)
    r = _run(right, pose, go, tr, betas)
    lo = _run(left, (pose.reshape(3, 15, 3) * flip_aa).reshape(3, 45), go * flip_aa, tr * flip_x,
              betas)
    torch.testing.assert_close(lo.vertices, r.vertices * flip_x, atol=1e-9, rtol=0)
    torch.testing.assert_close(lo.keypoints, r.keypoints * flip_x, atol=1e-9, rtol=0)
    S = torch.diag(flip_x)
    torch.testing.assert_close(lo.joint_transforms[..., :3, :3],
                               S @ r.joint_transforms[..., :3, :3] @ S, atol=1e-9, rtol=0)
    np.testing.assert_allclose(left.rest_joints[0].numpy(), MANO_REST_J0 * [-1, 1, 1])
    # Left limits contain the mirrored right poses.
    p = (pose.reshape(3, 15, 3) * flip_aa)
    assert ((p >= left.joint_limits[..., 0] - 1e-9) & (p <= left.joint_limits[..., 1] + 1e-9)).all()
    m = _mesh(lo.vertices[0], left)
    assert m.is_winding_consistent and m.volume > 0


def test_betas_scale_hand_and_fingers(right):
    zero = _run(right, torch.zeros(1, 45))
    same = _run(right, torch.zeros(1, 45), betas=torch.zeros(1, 10, dtype=DT))
    torch.testing.assert_close(same.vertices, zero.vertices)
    big = _run(right, torch.zeros(1, 45), betas=torch.tensor([[2.0] + [0] * 9], dtype=DT))
    v0 = zero.vertices[0] - zero.joints[0, 0]
    torch.testing.assert_close(big.vertices[0] - big.joints[0, 0], 1.1 * v0)   # 1 + 0.05*2
    long = _run(right, torch.zeros(1, 45), betas=torch.tensor([[0, 2.0] + [0] * 8], dtype=DT))
    kz, kl = zero.keypoints[0], long.keypoints[0]
    torch.testing.assert_close(kl[9], kz[9])                       # middle MCP (palm) fixed
    ratio = (kl[12] - kl[9]).norm() / (kz[12] - kz[9]).norm()      # MCP -> middle tip
    assert 1.07 < ratio < 1.13


def test_dual_quaternion_skinning_closed_forms():
    R = torch.tensor(Rotation.from_rotvec([0.4, -0.2, 0.9]).as_matrix())
    T = torch.eye(4, dtype=DT).repeat(1, 2, 1, 1)
    T[0, 0, :3, :3] = R
    T[0, 0, :3, 3] = torch.tensor([0.1, 0.2, 0.3])
    T[0, 1, :3, 3] = torch.tensor([0.0, 0.0, 1.0])
    v = torch.rand(1, 5, 3, dtype=DT)
    one_hot = torch.tensor([[1.0, 0.0]] * 5, dtype=DT)
    torch.testing.assert_close(dual_quaternion_skinning(v, one_hot, T)[0],
                               v[0] @ R.T + T[0, 0, :3, 3])
    # Two pure translations blended 50/50 give the mean translation.
    T[0, 0, :3, :3] = torch.eye(3, dtype=DT)
    half = torch.full((5, 2), 0.5, dtype=DT)
    torch.testing.assert_close(dual_quaternion_skinning(v, half, T)[0],
                               v[0] + torch.tensor([0.05, 0.1, 0.65], dtype=DT))


def test_lbs_option_and_load_hand_and_dtype():
    hand = load_hand("builtin", side="left")
    assert isinstance(hand, BuiltinHand) and hand.side == "left"
    assert hand.rest_vertices.dtype == torch.float32
    out = hand(torch.zeros(2, 3), torch.zeros(2, 15, 3), torch.zeros(2, 3))
    assert out.vertices.shape == (2, hand.num_vertices, 3) and out.keypoints.shape == (2, 21, 3)
    lbs = BuiltinHand("right", dtype=DT, skinning="lbs")
    o = _run(lbs, torch.zeros(1, 45), [[0.5, 0.1, -0.3]])
    R = Rotation.from_rotvec([0.5, 0.1, -0.3]).as_matrix()
    np.testing.assert_allclose(o.vertices[0].numpy(),
                               (lbs.rest_vertices.numpy() - MANO_REST_J0) @ R.T + MANO_REST_J0,
                               atol=1e-9)


def test_bad_inputs_raise_input_error(right):
    with pytest.raises(InputError, match="hand_pose"):
        right(torch.zeros(2, 3), torch.zeros(2, 44))
    with pytest.raises(InputError, match="global_orient"):
        right(torch.zeros(2, 4), torch.zeros(2, 45))
    with pytest.raises(InputError, match="transl"):
        right(torch.zeros(2, 3), torch.zeros(2, 45), torch.zeros(3, 3))
    with pytest.raises(InputError, match="side"):
        BuiltinHand("middle")


def test_asset_derived_data_regenerates():
    """Weights, tips and limits recompute exactly from the stored mesh; the stored vertices
    lie on the generator's signed-distance surface."""
    from hoflow.hands import builtin_mesh as bm
    from hoflow.hands.builtin_skeleton import design_skeleton, hand_sdf
    with np.load(ASSET_PATH) as z:
        a = {k: z[k] for k in z.files}
    sk = design_skeleton()
    np.testing.assert_allclose(a["rest_joints"], sk["joints"], atol=1e-12)
    np.testing.assert_allclose(a["weights"], bm.skinning_weights(a["vertices"], a["faces"], sk),
                               atol=1e-9)
    np.testing.assert_array_equal(a["tip_vertex_ids"], bm.fingertip_vertices(a["vertices"], sk))
    np.testing.assert_allclose(a["joint_limits"], bm.joint_limits(sk), atol=1e-12)
    assert np.abs(hand_sdf(a["vertices"], sk)).max() < 5e-4
    np.testing.assert_allclose(a["weights"].sum(1), 1.0, atol=1e-9)
    assert (a["weights"] >= 0).all()


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("HOFLOW_FULL_REGEN"),
                    reason="full mesh regeneration takes ~1 min; set HOFLOW_FULL_REGEN=1")
def test_full_asset_regeneration_reproduces_file():
    from hoflow.hands import builtin_mesh as bm
    new = bm.build_asset()
    with np.load(ASSET_PATH) as z:
        for k in z.files:
            np.testing.assert_allclose(new[k], z[k], atol=1e-9, err_msg=k)


GRASPXL = "/work/shared/data/graspxl_example"


@pytest.mark.shared_data
@pytest.mark.skipif(not os.path.isdir(GRASPXL), reason="needs ../shared/data/graspxl_example")
def test_graspxl_mano_params_put_the_hand_on_the_object(right):
    """Real MANO-format data (GraspXL, pose stored minus hands_mean) drives the built-in hand
    onto the grasped object: at the last (lifted) frame the skin touches the object and the
    fingertips are close to its surface."""
    import glob
    files = sorted(glob.glob(f"{GRASPXL}/mano_dataset_1/large/*/mano_1.npy"))[:4]
    assert files
    for f in files:
        d = np.load(f, allow_pickle=True).item()
        oid = next(k for k in d if k != "right_hand")
        hand, obj = d["right_hand"], d[oid]
        mesh = trimesh.load(f"{GRASPXL}/object_dataset/large/{oid}/{oid}.obj", process=False)
        R = Rotation.from_rotvec(obj["rot"][-1]).as_matrix()
        om = trimesh.Trimesh(mesh.vertices @ R.T + obj["trans"][-1], mesh.faces, process=False)
        out = _run(right, hand["pose"][-1:] + HANDS_MEAN, hand["rot"][-1:], hand["trans"][-1:])
        _, d_all, _ = trimesh.proximity.closest_point(om, out.vertices[0].numpy())
        _, d_tip, _ = trimesh.proximity.closest_point(
            om, out.vertices[0, right.tip_vertex_ids].numpy())
        assert d_all.min() < 0.003, (oid, d_all.min())
        assert np.median(d_tip) < 0.02, (oid, d_tip)
