"""Dataset loaders on fixtures written in the real formats, plus the real shared samples."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoflow.data import LOADERS, splits as S
from hoflow.errors import InputError
from fixtures import datasets as F
from fixtures.mano_fixture import RIGHT_HANDS_MEAN, fake_mano_arrays, write_fake_mano_dir
from _paths import SHARED_DATA

SHARED = SHARED_DATA
if not SHARED.is_dir():
    SHARED = Path("/work/shared/data")
shared = pytest.mark.skipif(not SHARED.is_dir(), reason="shared/data not present")


@pytest.fixture(scope="module")
def mano_dir(tmp_path_factory):
    return write_fake_mano_dir(tmp_path_factory.mktemp("mano"), seed=0, chumpy=True)


def quat_xyzw_to_matrix(q):
    """Closed-form rotation matrix of a unit quaternion stored (x, y, z, w)."""
    x, y, z, w = (q / np.linalg.norm(q, axis=-1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def test_registry_lists_the_four_datasets():
    assert set(LOADERS) == {"grab", "dexycb", "oakink", "graspxl"}


# --------------------------------------------------------------------------- GraspXL

def test_graspxl_fixture_converts_exactly(tmp_path):
    raw = F.write_graspxl(tmp_path)
    seqs = list(LOADERS["graspxl"](tmp_path, "all", num_test=1))
    kept = [k for k in raw if k != "root" and not raw[k]["skipped"]]
    assert [Path(s.metadata["source"]).parent.name + "/" + Path(s.metadata["source"]).stem
            for s in seqs] == kept  # sorted order; the non-zero-angle file skipped
    assert [s.metadata["split"] for s in seqs] == ["test", "train", "train"]
    for s, k in zip(seqs, kept):
        d, oid = raw[k]["data"], k.split("/")[0]
        h = s.hands["right"]
        assert s.fps == 100.0 and s.num_frames == 155 and s.metadata["up_axis"] == "z"
        np.testing.assert_array_equal(h.global_orient, d["right_hand"]["rot"])
        np.testing.assert_array_equal(h.transl, d["right_hand"]["trans"])
        np.testing.assert_allclose(h.hand_pose, raw[k]["abs_pose"], atol=1e-6)
        np.testing.assert_allclose(h.rest_wrist, [0.09566994, 0.00638343, 0.0061863], atol=1e-7)
        assert h.flat_hand_mean and np.all(h.betas == 0)
        R = Rotation.from_rotvec(d[oid]["rot"].astype(np.float64)).as_matrix()
        world = np.einsum("nij,vj->nvi", R, raw[k]["vertices"]) + d[oid]["trans"][:, None]
        np.testing.assert_allclose(s.object_world_points(s.object.vertices), world, atol=1e-5)
        assert abs(world[0, :, 2].min() - 0.5) < 1e-5  # support surface
        np.testing.assert_allclose(s.object.vertices, raw[k]["vertices"], atol=1e-6)
    assert len(list(LOADERS["graspxl"](tmp_path, "train", num_test=1))) == 2
    assert len(list(LOADERS["graspxl"](tmp_path, "all", max_files=1))) == 1
    sub = next(LOADERS["graspxl"](tmp_path, "all", fps=20, pad_to=40))  # LatentHOI: [::5]
    assert sub.fps == 20.0 and sub.num_frames == 40 and sub.metadata["num_valid_frames"] == 31
    d = raw[kept[0]]["data"]["right_hand"]
    np.testing.assert_array_equal(sub.hands["right"].transl[:31], d["trans"][::5])
    np.testing.assert_array_equal(sub.hands["right"].transl[31:], np.repeat(d["trans"][150:151], 9, 0))
    with pytest.raises(InputError, match="mano_dataset_1/<scale>/<object_id>/mano_1.npy"):
        list(LOADERS["graspxl"](tmp_path / "object_dataset", "all"))


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def test_graspxl_refuses_code_in_pickles(tmp_path, monkeypatch):
    raw = F.write_graspxl(tmp_path, ids=F.GRASPXL_IDS[:1], per_object=1)
    p = tmp_path / "mano_dataset_1" / "large" / F.GRASPXL_IDS[0] / "mano_1.npy"
    d = raw[f"{F.GRASPXL_IDS[0]}/mano_1"]["data"]
    d["right_hand"]["evil"] = _Evil()
    np.save(p, d, allow_pickle=True)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="posix.system|os.system|refusing"):
        list(LOADERS["graspxl"](tmp_path, "all"))
    assert not (tmp_path / "PWNED").exists()


@pytest.fixture(scope="module")
def real_graspxl():
    return list(LOADERS["graspxl"](SHARED / "graspxl_example", "all"))


@pytest.mark.shared_data
@shared
def test_real_graspxl_examples_load_with_sane_values(real_graspxl):
    seqs = real_graspxl
    assert len(seqs) == 132
    assert Counter(s.num_frames for s in seqs) == {155: 130, 130: 1, 180: 1}
    assert {s.fps for s in seqs} == {100.0} and len({s.object.name for s in seqs}) == 30
    for s in seqs:
        w = s.slice(np.array([0, s.num_frames - 1])).object_world_points(s.object.vertices)
        wrist = s.hands["right"].transl[[0, -1]] + s.hands["right"].rest_wrist
        assert 0.495 < w[0, :, 2].min() < 0.52            # resting on the z = 0.5 support
        assert s.object_pose[-1, 2, 3] - s.object_pose[0, 2, 3] > 0.09  # lifted (success: 0.1 m)
        ext = np.ptp(s.object.vertices, 0)
        assert 0.02 < ext.max() < 0.6 and np.allclose(s.object.vertices.min(0), -s.object.vertices.max(0), atol=1e-4)
        h = s.hands["right"]
        d0 = np.linalg.norm(w[0] - wrist[0], axis=1).min()    # wrist to nearest surface vertex
        d1 = np.linalg.norm(w[-1] - wrist[-1], axis=1).min()
        assert 0.1 < d0 < 0.6 and d1 < 0.12 and d1 < d0       # approach from afar, end holding it
        assert np.abs(h.hand_pose).max() < np.pi


# --------------------------------------------------------------------------- OakInk

def test_oakink_fixture_pairs_and_junk(tmp_path):
    raw = F.write_oakink(tmp_path)
    seqs = list(LOADERS["oakink"](tmp_path, "test"))
    assert [s.text for s in seqs] == [
        "drink the bowl", "pass the bowl", "clean the eyeglasses", "wear the eyeglasses",
        "drink the mug", "toast the mug", "open the waterbottle", "shake the waterbottle",
        "drink the waterbottle", "pour the waterbottle"]
    for s in seqs:
        v, f = raw[s.object.name]
        np.testing.assert_allclose(s.object.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(s.object.faces, f)
        assert s.num_frames == 1 and not s.hands and s.metadata["has_motion"] is False
        assert s.object.points.shape == (1024, 3)
    assert list(LOADERS["oakink"](tmp_path, "train")) == []
    with pytest.raises(InputError, match="oakink_aligned"):
        list(LOADERS["oakink"](tmp_path / "nowhere", "test"))


@pytest.mark.shared_data
@shared
def test_real_oakink_meshes_load():
    seqs = list(LOADERS["oakink"](SHARED / "oakink_novel", "test"))
    assert len(seqs) == 210                                  # LatentHOI's pair count
    cats = Counter(s.metadata["category"] for s in {s.object.name: s for s in seqs}.values())
    assert len(cats) == 20 and set(cats.values()) == {5} and set(cats) == set(S.OAKINK_CATEGORIES)
    for s in seqs[::7]:
        v = s.object.vertices
        assert 133 <= len(v) <= 7260 and np.allclose(v.min(0), -v.max(0), atol=1e-5)
        assert 0.02 < np.ptp(v, 0).max() < 0.6


# --------------------------------------------------------------------------- GRAB

def test_grab_fixture_test_split_without_mano(tmp_path, monkeypatch):
    monkeypatch.delenv("HOFLOW_MANO_DIR", raising=False)
    raw = F.write_grab(tmp_path)
    seqs = list(LOADERS["grab"](raw["root"], "test", fps=None))
    assert [s.text for s in seqs] == ["lift the apple", "pass the mug"]
    for s, stem in zip(seqs, ["apple_lift", "mug_pass_1"]):
        r = raw[stem]
        a, b = r["a"], r["b"]
        win = slice(a, b + 1)
        assert s.num_frames == b - a + 1 and s.fps == 120.0 and s.metadata["split"] == "test"
        # GRAB applies the object rotation transposed: world = v @ R(aa) + t
        world = np.stack([r["object_vertices"] @ Rotation.from_rotvec(aa).as_matrix() + t
                          for aa, t in zip(r["obj_aa"][win], r["obj_transl"][win])])
        np.testing.assert_allclose(s.object_world_points(s.object.vertices), world, atol=1e-5)
        for side in ("right", "left"):
            h = s.hands[side]
            np.testing.assert_allclose(h.hand_pose, r[side]["fullpose"][win], atol=1e-6)
            np.testing.assert_allclose(h.global_orient, r[side]["global_orient"][win], atol=1e-6)
            np.testing.assert_allclose(h.transl, r[side]["transl"][win], atol=1e-6)
            assert h.rest_wrist is None and "unknown" in s.metadata["rest_wrist"][side]
        c = r["contact"][win]
        np.testing.assert_array_equal(s.hands["right"].contact, np.isin(c, [22, *range(41, 56)]).any(1))
        left = np.zeros(len(c), bool); left[r["la"] - a:r["lb"] - a] = True
        np.testing.assert_array_equal(s.hands["left"].contact, left)
    with pytest.raises(InputError, match="HOFLOW_MANO_DIR"):  # s3 file is PCA-24 only
        list(LOADERS["grab"](raw["root"], "train"))
    with pytest.raises(InputError, match="grab/s1/<object>_<intent>.npz"):
        list(LOADERS["grab"](tmp_path, "train"))


def test_grab_fixture_with_mano_pca_wrist_and_phases(tmp_path, mano_dir):
    raw = F.write_grab(tmp_path)
    seqs = list(LOADERS["grab"](raw["root"], "train", mano_dir=str(mano_dir)))
    stems = ["cubesmall_inspect_1_Retake", "cubesmall_lift_2"]
    n_win = {st: raw[st]["b"] - raw[st]["a"] + 1 for st in stems}
    assert len(seqs) == 12 and {s.fps for s in seqs} == {20.0}   # 6 phases per file
    mano = {side: fake_mano_arrays(side, 0) for side in ("right", "left")}
    for j, st in enumerate(stems):
        r = raw[st]
        for i in range(6):
            s = seqs[6 * j + i]
            assert s.metadata["phase"] == i and s.num_frames == len(range(i, n_win[st], 6))
            frames = np.arange(r["a"], r["b"] + 1)[i::6]
            for side in ("right", "left"):
                h = s.hands[side]
                np.testing.assert_allclose(h.hand_pose, r[side]["fullpose_ref"][frames], atol=1e-5)
                j0 = mano[side]["J_regressor"].toarray()[0] @ (mano[side]["v_template"] + F.GRAB_VTEMP_OFFSET[side])
                np.testing.assert_allclose(h.rest_wrist, j0, atol=1e-6)
    padded = next(LOADERS["grab"](raw["root"], "train", mano_dir=str(mano_dir), pad_to=160))
    assert padded.num_frames == 160


# --------------------------------------------------------------------------- DexYCB

def test_dexycb_needs_mano_and_checks_root(tmp_path, monkeypatch):
    monkeypatch.delenv("HOFLOW_MANO_DIR", raising=False)
    raw = F.write_dexycb(tmp_path)
    with pytest.raises(InputError, match="MANO.*HOFLOW_MANO_DIR.*hands_components"):
        list(LOADERS["dexycb"](raw["root"], "test"))
    with pytest.raises(InputError, match="calibration/, models/"):
        list(LOADERS["dexycb"](tmp_path, "test"))


def test_dexycb_fixture_converts_exactly(tmp_path, mano_dir):
    raw = F.write_dexycb(tmp_path)
    mano = fake_mano_arrays("right", 0)
    s, = LOADERS["dexycb"](raw["root"], "test", mano_dir=str(mano_dir))
    r = raw["20200709_141754"]
    v = r["valid"]
    m, y = r["pose_m"][v, 0].astype(np.float64), r["pose_y"][v, r["grasp_ind"]].astype(np.float64)
    assert s.text == "pick up mug" and s.num_frames == v.sum() == 36 and list(s.hands) == ["right"]
    np.testing.assert_allclose(s.object_pose[:, :3, :3], quat_xyzw_to_matrix(y[:, :4]), atol=1e-5)
    np.testing.assert_allclose(s.object_pose[:, :3, 3], y[:, 4:], atol=1e-6)
    h = s.hands["right"]
    ref = RIGHT_HANDS_MEAN + m[:, 3:48] @ mano["hands_components"]  # manopth, flat_hand_mean=False
    np.testing.assert_allclose(h.hand_pose, ref, atol=1e-5)
    np.testing.assert_allclose(h.global_orient, m[:, :3], atol=1e-6)
    np.testing.assert_allclose(h.transl, m[:, 48:], atol=1e-6)
    np.testing.assert_allclose(h.betas, r["betas"], atol=1e-6)
    shaped = mano["v_template"] + mano["shapedirs"] @ h.betas.astype(np.float64)
    np.testing.assert_allclose(h.rest_wrist, mano["J_regressor"].toarray()[0] @ shaped, atol=1e-6)
    assert s.metadata["up_axis"] is None and s.metadata["valid_frames"][0] == 3

    # the left-hand training sequence is mirrored into a right hand (HO-Flow), or kept
    lm, = LOADERS["dexycb"](raw["root"], "train", mano_dir=str(mano_dir))
    kept, = LOADERS["dexycb"](raw["root"], "train", mano_dir=str(mano_dir), mirror_left=False)
    assert list(lm.hands) == ["right"] and list(kept.hands) == ["left"] and lm.metadata["is_right"] is False
    np.testing.assert_allclose(lm.hands["right"].global_orient, kept.hands["left"].global_orient * [1, -1, -1], atol=1e-6)
    np.testing.assert_allclose(lm.hands["right"].transl, kept.hands["left"].transl * [-1, 1, 1], atol=1e-6)
    Mx = np.diag([-1.0, 1, 1])
    np.testing.assert_allclose(lm.object_pose[:, :3, :3], Mx @ kept.object_pose[:, :3, :3] @ Mx, atol=1e-6)
    lmean = (RIGHT_HANDS_MEAN.reshape(15, 3) * [1, -1, -1]).ravel()
    rl = raw["20200709_142123"]
    ml = rl["pose_m"][rl["valid"], 0].astype(np.float64)
    ref_left = lmean + ml[:, 3:48] @ fake_mano_arrays("left", 0)["hands_components"]
    np.testing.assert_allclose(kept.hands["left"].hand_pose, ref_left, atol=1e-5)
    padded, = LOADERS["dexycb"](raw["root"], "test", mano_dir=str(mano_dir), pad_to=96)
    assert padded.num_frames == 96 and np.array_equal(padded.object_pose[-1], s.object_pose[-1])


def test_dexycb_table_frame_moves_object_and_hand_rigidly(tmp_path, mano_dir):
    from hoflow.hands.mano import MANO

    raw = F.write_dexycb(tmp_path)
    cam, = LOADERS["dexycb"](raw["root"], "test", mano_dir=str(mano_dir))
    tab, = LOADERS["dexycb"](raw["root"], "test", mano_dir=str(mano_dir), world="table")
    T = np.eye(4)
    T[:3] = raw["apriltag"]
    inv = np.linalg.inv(T)  # tag-from-world (world = master camera)
    to_tag = lambda p: p @ inv[:3, :3].T + inv[:3, 3]
    np.testing.assert_allclose(tab.object_world_points(), to_tag(cam.object_world_points()), atol=1e-5)
    hand = MANO.from_dir(mano_dir, side="right", flat_hand_mean=True)
    vc = cam.hand_vertices(hand).double().numpy()  # shaped hand (calibrated betas)
    vt = tab.hand_vertices(hand).double().numpy()
    np.testing.assert_allclose(vt, to_tag(vc), atol=3e-5)
    assert tab.metadata["up_axis"] == "z" and cam.metadata["up_axis"] is None
    with pytest.raises(InputError, match="'camera' or 'table'"):
        list(LOADERS["dexycb"](raw["root"], "test", mano_dir=str(mano_dir), world="floor"))


# --------------------------------------------------------------------------- splits

def test_split_tables_match_the_protocol():
    assert len(S.GRAB_OBJECTS) == 51 and len(S.grab_test_prompts()) == 17
    assert sum(S.grab_split(o) == "train" for o in S.GRAB_OBJECTS) == 47
    assert len(S.DEXYCB_TEST_OBJECTS) == 4 and S.dexycb_prompt("002_master_chef_can") == "pick up master chef can"
    assert len(S.OAKINK_CATEGORIES) == 20 and 5 * sum(len(S.oakink_prompts(c)) for c in S.OAKINK_CATEGORIES) == 210
    assert S.parse_grab_name("camera_takepicture_3_Retake") == ("camera", "takepicture")
    capped = list(S.cap_per_prompt(["a1", "a2", "b1", "a3", "b2"], 2, lambda x: x[0]))
    assert capped == ["a1", "a2", "b1", "b2"]
    assert S.graspxl_split(4999) == "test" and S.graspxl_split(5000) == "train"


# --------------------------------------------------------------------------- hands vs smplx

def test_graspxl_hands_match_the_official_viewer_recipe(tmp_path):
    """Sequence.hand_vertices(MANO flat) == smplx MANO(flat_hand_mean=False) fed the raw file
    (the GraspXL viewer's recipe), up to the rest-wrist shift between real and fake MANO."""
    smplx = pytest.importorskip("smplx")
    import torch
    from hoflow.hands.mano import MANO

    mdir = write_fake_mano_dir(tmp_path / "mano", seed=0, chumpy=False)
    raw = F.write_graspxl(tmp_path / "gx", ids=F.GRASPXL_IDS[:1], per_object=2)
    seq = next(LOADERS["graspxl"](tmp_path / "gx", "all"))
    ours = seq.hand_vertices(MANO.from_dir(mdir, side="right", flat_hand_mean=True)).double()
    with pytest.raises(InputError, match="flat_hand_mean"):
        seq.hand_vertices(MANO.from_dir(mdir, side="right", flat_hand_mean=False))
    d = raw[f"{F.GRASPXL_IDS[0]}/mano_1"]["data"]["right_hand"]
    ref_model = smplx.MANO(str(mdir), is_rhand=True, use_pca=False, flat_hand_mean=False)
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)
    ref = ref_model(global_orient=t(d["rot"]), hand_pose=t(d["pose"]), transl=t(d["trans"]),
                    betas=torch.zeros(len(d["rot"]), 10)).vertices.double()
    fake_j0 = fake_mano_arrays("right", 0)["J_regressor"].toarray()[0] @ fake_mano_arrays("right", 0)["v_template"]
    shift = torch.as_tensor(np.array([0.09566994, 0.00638343, 0.0061863]) - fake_j0)
    assert (ours - ref - shift).abs().max() < 2e-5


def test_grab_wrist_matches_smplx_with_the_personal_template(tmp_path, mano_dir):
    """GRAB's own recipe (smplx MANO, personal v_template, PCA-24, flat_hand_mean=True) and our
    zero-beta Sequence put the wrist joint at the same place."""
    smplx = pytest.importorskip("smplx")
    import torch
    from hoflow.hands.mano import MANO

    clean = write_fake_mano_dir(tmp_path / "clean", seed=0, chumpy=False)
    raw = F.write_grab(tmp_path, files=F.GRAB_FILES[:1])
    seq = next(LOADERS["grab"](raw["root"], "test", fps=None, trim=False, mano_dir=str(mano_dir)))
    r = raw["apple_lift"]
    for side in ("right", "left"):
        hand = MANO.from_dir(mano_dir, side=side, flat_hand_mean=True)
        ours = seq.hand_output(hand, side).joints[:, 0].double()
        vt = fake_mano_arrays(side, 0)["v_template"] + F.GRAB_VTEMP_OFFSET[side]
        ref_model = smplx.MANO(str(clean), is_rhand=side == "right", use_pca=True, num_pca_comps=24,
                               flat_hand_mean=True, v_template=torch.as_tensor(vt, dtype=torch.float32))
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)
        out = ref_model(global_orient=t(r[side]["global_orient"]), hand_pose=t(r[side]["hand_pose"]),
                        transl=t(r[side]["transl"]), betas=torch.zeros(len(r[side]["transl"]), 10))
        assert (ours - out.joints[:, 0].double()).abs().max() < 2e-5


@pytest.mark.shared_data
@shared
def test_real_graspxl_hand_holds_the_object_with_the_builtin_hand(real_graspxl):
    """The conventions (hands_mean added, transl vs rest wrist, object R v + t) put the hand
    on the object at the end of every lift and well away from it at the start."""
    try:
        from hoflow.hands import load_hand
        hand = load_hand("builtin", "right")
    except (ImportError, InputError) as e:
        pytest.skip(f"built-in hand unavailable: {e}")
    for s in real_graspxl[::22]:  # the built-in hand's forward pass is slow-ish
        ends = s.slice(np.array([0, s.num_frames - 1]))
        v = ends.hand_vertices(hand).detach().double().numpy()
        o = ends.object_world_points(ends.object.vertices).astype(np.float64)
        d = [np.linalg.norm(v[i][:, None] - o[i][None], axis=-1).min() for i in (0, 1)]
        assert d[0] > 0.05 and d[1] < 0.01, (s.metadata["source"], d)
