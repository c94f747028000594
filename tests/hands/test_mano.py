"""Official-MANO loader and model vs independent references: smplx.MANO on the same data,
scipy rotations for the kinematic chain, trimesh for watertightness, closed-form mirroring."""

from __future__ import annotations

import os
import pickle
import sys

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from fixtures.mano_fixture import fake_mano_arrays, write_fake_mano, write_fake_mano_dir
from hoflow.errors import InputError, OutputExistsError
from hoflow.hands import load_hand
from hoflow.hands.mano import MANO
from hoflow.hands.mano_pickle import load_mano_data, save_mano_npz

smplx = pytest.importorskip("smplx")
from smplx.utils import Struct  # noqa: E402
from smplx.vertex_ids import vertex_ids as SMPLX_VERTEX_IDS  # noqa: E402

SEED = 3
MAX_ERR: dict[str, float] = {}   # config -> max |hoflow - smplx| (metres), printed at the end


@pytest.fixture(scope="module")
def mano_dir(tmp_path_factory):
    return write_fake_mano_dir(tmp_path_factory.mktemp("mano"), seed=SEED, chumpy=True)


@pytest.fixture(scope="module", autouse=True)
def _print_max_error():
    # `pytest -s tests/hands/test_mano.py` prints the measured hoflow-vs-smplx errors at the end.
    yield
    if MAX_ERR:
        print(f"\nmax |hoflow MANO - smplx.MANO| over {len(MAX_ERR)} configs: "
              f"{max(MAX_ERR.values()):.3e} m")
        for name, err in MAX_ERR.items():
            print(f"  {name}: {err:.3e}")


@pytest.fixture(autouse=True)
def _no_chumpy(monkeypatch):
    # Whatever is installed, the code under test must work with chumpy unimportable.
    monkeypatch.setitem(sys.modules, "chumpy", None)


def _random_inputs(batch, pose_dim, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return dict(global_orient=torch.randn(batch, 3, generator=g, dtype=dtype),
                hand_pose=0.6 * torch.randn(batch, pose_dim, generator=g, dtype=dtype),
                transl=0.1 * torch.randn(batch, 3, generator=g, dtype=dtype),
                betas=torch.randn(batch, 10, generator=g, dtype=dtype))


def _smplx_mano(side, use_pca, ncomps, flat, dtype, batch):
    arrays = fake_mano_arrays(side=side, seed=SEED)   # straight from the generator, no loader
    return smplx.MANO(model_path="unused", is_rhand=side == "right", data_struct=Struct(**arrays),
                      use_pca=use_pca, num_pca_comps=ncomps, flat_hand_mean=flat, dtype=dtype,
                      batch_size=batch)


# ----------------------------------------------------------------------------- loading
@pytest.mark.filterwarnings("ignore:Please import `csc_matrix`:DeprecationWarning")
def test_loads_chumpy_pickle_without_chumpy(mano_dir):
    with pytest.raises(ImportError):
        import chumpy  # noqa: F401
    path = mano_dir / "MANO_RIGHT.pkl"
    with open(path, "rb") as f, pytest.raises(ImportError):
        pickle.load(f, encoding="latin1")    # the fixture really needs chumpy classes
    data = load_mano_data(path)
    ref = fake_mano_arrays("right", seed=SEED)
    np.testing.assert_array_equal(data["shapedirs"], ref["shapedirs"])
    np.testing.assert_array_equal(data["J_regressor"], ref["J_regressor"].toarray())
    np.testing.assert_array_equal(data["f"], ref["f"].astype(np.int64))
    assert data["kintree_table"][0, 0] == -1 and data["bs_style"] == "lbs"
    assert data["hands_coeffs"].shape == (1554, 45)


def test_clean_pickle_and_npz_match_chumpy_pickle(mano_dir, tmp_path):
    clean = write_fake_mano(tmp_path / "MANO_RIGHT.pkl", "right", seed=SEED, chumpy=False)
    npz = save_mano_npz(mano_dir / "MANO_RIGHT.pkl", tmp_path / "MANO_RIGHT.npz")
    ref = load_mano_data(mano_dir / "MANO_RIGHT.pkl")
    for other in (load_mano_data(clean), load_mano_data(npz)):
        assert set(other) == set(ref)
        for key, value in ref.items():
            np.testing.assert_array_equal(np.asarray(other[key]), np.asarray(value), err_msg=key)
    with pytest.raises(OutputExistsError, match="already exists"):
        save_mano_npz(mano_dir / "MANO_RIGHT.pkl", npz)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_standard_python3_pickles_load(tmp_path, protocol):
    # Clean pickles users write themselves (bytes via _codecs.encode, protocol-5 _frombuffer).
    arrays = fake_mano_arrays("right", seed=SEED)
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps(arrays, protocol=protocol))
    data = load_mano_data(path)
    np.testing.assert_array_equal(data["posedirs"], arrays["posedirs"])
    np.testing.assert_array_equal(data["J_regressor"], arrays["J_regressor"].toarray())


def test_old_sparse_state_layout_is_rebuilt(tmp_path):
    # A csc_matrix whose pickled state uses an attribute layout the installed SciPy does not
    # expect ('shape' instead of '_shape') is rebuilt from data/indices/indptr.
    import scipy.sparse as sp

    arrays = fake_mano_arrays("right", seed=SEED)
    dense = arrays["J_regressor"].toarray()
    good = arrays["J_regressor"]
    odd = object.__new__(sp.csc_matrix)
    odd.__dict__.update({"data": good.data, "indices": good.indices, "indptr": good.indptr,
                         "shape": good.shape, "maxprint": 50})
    arrays["J_regressor"] = odd
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps(arrays, protocol=2))
    np.testing.assert_array_equal(load_mano_data(path)["J_regressor"], dense)


# ----------------------------------------------------------------------------- vs smplx
CONFIGS = [  # (use_pca, num_pca_comps, flat_hand_mean)
    (False, 45, False), (False, 45, True), (True, 6, False), (True, 12, True),
]


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("use_pca,ncomps,flat", CONFIGS)
def test_matches_smplx(mano_dir, side, use_pca, ncomps, flat):
    batch = 4
    ours = MANO.from_dir(mano_dir, side=side, use_pca=use_pca, num_pca_comps=ncomps,
                         flat_hand_mean=flat, dtype=torch.float64)
    ref = _smplx_mano(side, use_pca, ncomps, flat, torch.float64, batch)
    seed = 2 * ncomps + 7 * flat + (side == "left")
    inputs = _random_inputs(batch, ncomps if use_pca else 45, seed=seed)
    out = ours(**inputs)
    with torch.no_grad():
        exp = ref(**inputs)
    err_v = (out.vertices - exp.vertices).abs().max().item()
    err_j = (out.joints - exp.joints).abs().max().item()
    MAX_ERR[f"{side} pca={use_pca} k={ncomps} flat={flat} f64"] = max(err_v, err_j)
    assert err_v < 1e-5 and err_j < 1e-5
    assert out.vertices.shape == (batch, 778, 3) and out.joints.shape == (batch, 16, 3)
    # The 45-D (B,15,3) form gives the same result in full mode.
    if not use_pca:
        out2 = ours(inputs["global_orient"], inputs["hand_pose"].view(batch, 15, 3),
                    inputs["transl"], inputs["betas"])
        torch.testing.assert_close(out2.vertices, out.vertices)


def test_pca_with_all_45_components(mano_dir):
    # smplx silently turns PCA off at 45 comps; we keep it on: coeffs @ components (rows).
    ours = MANO.from_dir(mano_dir, use_pca=True, num_pca_comps=45, dtype=torch.float64)
    ref = _smplx_mano("right", False, 45, False, torch.float64, 2)
    inp = _random_inputs(2, 45, seed=13)
    comps = torch.as_tensor(fake_mano_arrays("right", seed=SEED)["hands_components"])
    out = ours(**inp)
    with torch.no_grad():
        exp = ref(**{**inp, "hand_pose": inp["hand_pose"] @ comps})
    err = (out.vertices - exp.vertices).abs().max().item()
    MAX_ERR["right pca=True k=45 flat=False f64 (vs smplx full pose)"] = err
    assert err < 1e-5


def test_float32_and_npz_route_match_smplx(mano_dir, tmp_path):
    # smplx reading our chumpy-free .npz (its own loader) vs our float32 model from the pickle.
    npz = save_mano_npz(mano_dir / "MANO_LEFT.pkl", tmp_path / "MANO_LEFT.npz")
    ref = smplx.MANO(model_path=str(npz), ext="npz", use_pca=True, num_pca_comps=9,
                     flat_hand_mean=False, batch_size=3)
    assert not ref.is_rhand
    ours = MANO.from_pickle(mano_dir / "MANO_LEFT.pkl", use_pca=True, num_pca_comps=9)
    assert ours.side == "left" and ours.v_template.dtype == torch.float32
    inputs = _random_inputs(3, 9, seed=11, dtype=torch.float32)
    out = ours(**inputs)
    with torch.no_grad():
        exp = ref(**inputs)
    err = max((out.vertices - exp.vertices).abs().max().item(),
              (out.joints - exp.joints).abs().max().item())
    MAX_ERR["left pca=True k=9 flat=False f32 (smplx via npz)"] = err
    assert err < 1e-5


def test_betas_optional_and_fewer_betas(mano_dir):
    ours = MANO.from_dir(mano_dir, dtype=torch.float64)
    ref = _smplx_mano("right", False, 45, False, torch.float64, 2)
    inp = _random_inputs(2, 45, seed=5)
    zero = torch.zeros(2, 10, dtype=torch.float64)
    a = ours(inp["global_orient"], inp["hand_pose"], inp["transl"])
    b = ref(global_orient=inp["global_orient"], hand_pose=inp["hand_pose"],
            transl=inp["transl"], betas=zero)
    # smplx rounds its model arrays through float32 (utils.to_np) even with dtype=float64,
    # hence ~1e-8 m differences.
    torch.testing.assert_close(a.vertices, b.vertices.detach(), atol=1e-7, rtol=0)
    four = inp["betas"][:, :4]
    c = ours(inp["global_orient"], inp["hand_pose"], inp["transl"], four)
    padded = torch.cat([four, zero[:, :6]], 1)
    d = ours(inp["global_orient"], inp["hand_pose"], inp["transl"], padded)
    torch.testing.assert_close(c.vertices, d.vertices)


def test_lbs_helpers_match_smplx_on_random_tree():
    # hoflow.hands.lbs (shared with the built-in hand) vs smplx's own kinematic chain + LBS.
    from smplx.lbs import batch_rigid_transform

    from hoflow.hands.lbs import forward_kinematics, lbs, skin_vertices
    from hoflow.rotations import axis_angle_to_matrix

    g = torch.Generator().manual_seed(0)
    parents = torch.tensor([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])
    joints = torch.randn(3, 16, 3, generator=g, dtype=torch.float64)
    rots = axis_angle_to_matrix(torch.randn(3, 16, 3, generator=g, dtype=torch.float64))
    posed, rel = batch_rigid_transform(rots, joints, parents, dtype=torch.float64)
    world, skin = forward_kinematics(rots, joints, parents)
    torch.testing.assert_close(world[..., :3, 3], posed)
    torch.testing.assert_close(skin, rel)
    weights = torch.rand(50, 16, generator=g, dtype=torch.float64)
    weights = weights / weights.sum(1, keepdim=True)
    verts = torch.randn(3, 50, 3, generator=g, dtype=torch.float64)
    homog = torch.cat([verts, torch.ones(3, 50, 1, dtype=torch.float64)], -1)
    expected = torch.einsum("vj,bjrc,bvc->bvr", weights, rel, homog)[..., :3]
    torch.testing.assert_close(skin_vertices(verts, weights, skin), expected)
    torch.testing.assert_close(lbs(verts, joints, rots, parents, weights)[0], expected)
    with pytest.raises(ValueError, match="topologically sorted"):
        forward_kinematics(rots[:, :3], joints[:, :3], [-1, 2, 0])


# ------------------------------------------------------------------------ keypoints, transforms
@pytest.mark.parametrize("side,tip_ids,expected", [
    ("right", "manopth", [745, 317, 444, 556, 673]),
    ("left", "manopth", [745, 317, 445, 556, 673]),
    ("right", "smplx", [SMPLX_VERTEX_IDS["mano"][k] for k in ("thumb", "index", "middle",
                                                              "ring", "pinky")]),
])
def test_keypoints_order_and_tips(mano_dir, side, tip_ids, expected):
    hand = MANO.from_dir(mano_dir, side=side, tip_ids=tip_ids)
    out = hand(**_random_inputs(2, 45, seed=1, dtype=torch.float32))
    kp, j, v = out.keypoints, out.joints, out.vertices
    assert kp.shape == (2, 21, 3)
    # wrist; thumb = MANO 13-15; index 1-3; middle 4-6; ring 10-12; little 7-9; then the tip.
    chains = {1: [13, 14, 15], 5: [1, 2, 3], 9: [4, 5, 6], 13: [10, 11, 12], 17: [7, 8, 9]}
    torch.testing.assert_close(kp[:, 0], j[:, 0])
    for (start, mano_ids), tip in zip(chains.items(), expected):
        torch.testing.assert_close(kp[:, start:start + 3], j[:, mano_ids])
        torch.testing.assert_close(kp[:, start + 3], v[:, tip])


def test_joint_transforms_compose_parent_chain(mano_dir):
    hand = MANO.from_dir(mano_dir, flat_hand_mean=True, dtype=torch.float64)
    inp = _random_inputs(3, 45, seed=7)
    out = hand(**inp)
    T = out.joint_transforms
    assert T.shape == (3, 16, 4, 4)
    torch.testing.assert_close(T[..., :3, 3], out.joints)
    torch.testing.assert_close(T[..., 3, :], torch.tensor([0.0, 0, 0, 1],
                                                         dtype=torch.float64).expand(3, 16, 4))
    parents = hand.parents.tolist()
    pose = torch.cat([inp["global_orient"][:, None], inp["hand_pose"].view(3, 15, 3)], 1).numpy()
    for b in range(3):
        world = [None] * 16
        for j in range(16):
            local = Rotation.from_rotvec(pose[b, j])
            world[j] = local if parents[j] < 0 else world[parents[j]] * local
            np.testing.assert_allclose(T[b, j, :3, :3].numpy(), world[j].as_matrix(), atol=1e-10)


def test_wrist_pivot_and_differentiable(mano_dir):
    hand = MANO.from_dir(mano_dir, flat_hand_mean=True, dtype=torch.float64)
    inp = _random_inputs(2, 45, seed=9)
    inp["global_orient"].requires_grad_(True)
    inp["hand_pose"].requires_grad_(True)
    out = hand(inp["global_orient"], inp["hand_pose"], inp["transl"])      # zero betas
    torch.testing.assert_close(out.joints[:, 0].detach(), hand.rest_joints[0] + inp["transl"])
    out.vertices.square().sum().backward()
    assert torch.isfinite(inp["hand_pose"].grad).all() and inp["hand_pose"].grad.abs().sum() > 0


# ------------------------------------------------------------------- sealing, limits, mirroring
@pytest.mark.parametrize("side", ["right", "left"])
def test_sealed_faces_watertight(mano_dir, side):
    hand = MANO.from_dir(mano_dir, side=side, flat_hand_mean=True)
    sealed = hand.sealed_faces()
    assert sealed.shape == (1538 + 14, 3) and torch.equal(sealed[:1538], hand.faces)
    open_mesh = trimesh.Trimesh(hand.v_template.numpy(), hand.faces.numpy(), process=False)
    assert not open_mesh.is_watertight
    posed = hand(**_random_inputs(1, 45, seed=2, dtype=torch.float32)).vertices[0]
    for verts in (hand.v_template, posed):
        mesh = trimesh.Trimesh(verts.numpy(), sealed.numpy(), process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
    rest = trimesh.Trimesh(hand.v_template.numpy(), sealed.numpy(), process=False)
    assert rest.volume > 0   # outward-oriented, like the rest of the mesh


def test_joint_limits_contain_hands_mean(mano_dir):
    for side in ("right", "left"):
        hand = MANO.from_dir(mano_dir, side=side, flat_hand_mean=False)
        lim = hand.joint_limits
        assert lim.shape == (15, 3, 2) and (lim[..., 0] < lim[..., 1]).all()
        mean = hand.hands_mean.view(15, 3)
        assert ((mean > lim[..., 0]) & (mean < lim[..., 1])).all(), side


def test_dtype_conversion_keeps_index_buffers(mano_dir):
    hand = MANO.from_dir(mano_dir).to(torch.float64)
    assert hand.faces.dtype == torch.long and hand.tip_vertex_ids.dtype == torch.long
    out = hand(**_random_inputs(1, 45, seed=3))
    assert out.vertices.dtype == torch.float64 and out.joint_transforms.dtype == torch.float64


def test_fix_left_shapedirs_mirrors_shape(mano_dir):
    right = MANO.from_dir(mano_dir, side="right", dtype=torch.float64)
    left = MANO.from_dir(mano_dir, side="left", dtype=torch.float64, fix_left_shapedirs=True)
    left_quirk = MANO.from_dir(mano_dir, side="left", dtype=torch.float64)
    zeros = torch.zeros(2, 3, dtype=torch.float64)
    betas = torch.randn(2, 10, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    mirror = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)

    def at_rest(hand):  # zero absolute pose: cancel the model's hands_mean
        return hand(zeros, -hand.hands_mean.expand(2, 45), zeros, betas)

    r, lf, lq = at_rest(right), at_rest(left), at_rest(left_quirk)
    torch.testing.assert_close(lf.vertices, r.vertices * mirror)
    torch.testing.assert_close(lf.joints, r.joints * mirror)
    assert (lq.vertices - r.vertices * mirror).abs().max() > 1e-3   # the quirk is real


# ----------------------------------------------------------------------------- errors
class _Evil:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_malicious_pickle_refused(tmp_path):
    target = tmp_path / "pwned"
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps({"v_template": _Evil(target)}, protocol=2))
    with pytest.raises(InputError, match=r"reference to '(posix|os)\.system' \(refused"):
        MANO.from_pickle(path)
    assert not target.exists()
    path.write_bytes(pickle.dumps(eval, protocol=2))
    with pytest.raises(InputError, match="__builtin__.eval"):
        load_mano_data(path)


def test_clear_errors(tmp_path, mano_dir, monkeypatch):
    with pytest.raises(InputError, match="MANO_RIGHT.pkl.*missing folder"):
        MANO.from_dir(tmp_path / "nope")
    with pytest.raises(InputError, match="MANO_LEFT.pkl.*none of these exist"):
        MANO.from_dir(tmp_path, side="left")
    monkeypatch.delenv("HOFLOW_MANO_DIR", raising=False)
    with pytest.raises(InputError, match="mano_dir"):
        load_hand("mano", side="right")
    odd = tmp_path / "model.pkl"
    odd.write_bytes((mano_dir / "MANO_RIGHT.pkl").read_bytes())
    with pytest.raises(InputError, match="side"):
        MANO.from_pickle(odd)
    assert MANO.from_pickle(odd, side="left").side == "left"
    pkl = tmp_path / "MANO_RIGHT.pkl"
    pkl.write_bytes(pickle.dumps({"v_template": np.zeros((778, 3))}, protocol=2))
    with pytest.raises(InputError, match="J_regressor"):
        MANO.from_pickle(pkl)
    hand = load_hand("mano", mano_dir=str(mano_dir), side="right", use_pca=True, num_pca_comps=6)
    with pytest.raises(InputError, match=r"hand_pose: expected \(B,6\)"):
        hand(torch.zeros(1, 3), torch.zeros(1, 45))
