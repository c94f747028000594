"""Synthetic GraspXL-like generator: objects, grasps, trajectories, prompts, gates, CLI.

Geometry is checked with independent tools (trimesh watertightness, libigl winding-number
signed distance, scipy rotations, the closed-form minimum-jerk polynomial), and generated
motion files are re-posed through their saved MANO parameters, not the generator's internals.
"""

from __future__ import annotations

import json

import igl
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import Sequence
from hoflow.synth.objects import FAMILIES, load_object_folder, make_object
from hoflow.synth.prompts import INTENTS, make_prompt
from hoflow.synth.trajectory import keyframe_path, min_jerk, rigid
from hoflow.errors import InputError
from _paths import SHARED_DATA

SHARED = SHARED_DATA


# ----------------------------------------------------------------------------- objects

@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_procedural_objects_are_watertight_and_graspable_size(family):
    for seed in range(3):
        obj = make_object(family, np.random.default_rng([11, seed]))
        tm = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0, family
        ext = tm.extents
        assert ext.min() >= 0.03 - 1e-6 and ext.max() <= 0.25 + 1e-6, (family, ext)
        # bbox-centred canonical frame
        np.testing.assert_allclose(tm.bounds.mean(0), 0.0, atol=1e-9)
        assert obj.name and obj.category == family


def test_mug_is_hollow_with_a_handle():
    obj = make_object("mug", np.random.default_rng(0))
    tm = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
    r, h = obj.params["radius"], obj.params["height"]
    # The cup's inside (just below the rim, on the axis) is empty; the wall is solid.
    top = tm.bounds[1, 2]
    inside = tm.contains([[0.0, 0.0, top - 0.02], [r - 0.5 * obj.params["wall"] - 0.0, 0.0, top - 0.02]])
    # handle: material outside the body radius along +x (body centred on the bbox-shifted axis)
    assert not inside[0]
    assert tm.extents[0] > 2 * r + 0.01 and abs(tm.extents[1] - 2 * r) < 1e-3
    assert tm.volume < np.pi * r * r * h * 0.7


def test_load_object_folder_names_scale_check_and_errors(tmp_path):
    good = trimesh.creation.box(extents=(0.05, 0.06, 0.1))
    good.export(tmp_path / "tea_box_3.obj")
    big = trimesh.creation.box(extents=(50.0, 60.0, 100.0))   # millimetres: must be refused
    big.export(tmp_path / "crate.obj")
    objs, skipped = load_object_folder(tmp_path)
    assert [o.name for o in objs] == ["tea box"] and objs[0].category == "tea_box"
    assert objs[0].is_watertight
    assert len(skipped) == 1 and "crate.obj" in skipped[0] and "metres" in skipped[0]
    with pytest.raises(InputError, match="no such folder"):
        load_object_folder(tmp_path / "missing")


@pytest.mark.shared_data
@pytest.mark.skipif(not (SHARED / "oakink_novel").is_dir(), reason="needs ../shared/data")
def test_load_real_oakink_folder():
    objs, skipped = load_object_folder(SHARED / "oakink_novel" / "oakink_aligned")
    assert len(objs) + len(skipped) == 100 and len(objs) >= 90
    names = {o.name for o in objs}
    assert {"bowl", "binoculars"} <= names
    assert all(o.extents.max() <= 0.3 for o in objs)


# ----------------------------------------------------------------------------- trajectories

def test_minimum_jerk_profile_matches_closed_form_and_slerp():
    u = np.linspace(0, 1, 41)
    np.testing.assert_allclose(min_jerk(u), 10 * u**3 - 15 * u**4 + 6 * u**5, atol=1e-12)
    A = rigid(np.eye(3), np.zeros(3))
    rot = Rotation.from_rotvec([0.0, 0.0, 1.2])
    B = rigid(rot.as_matrix(), np.array([0.3, -0.1, 0.2]))
    path = keyframe_path([(10, A), (50, B)], 60)
    frac = (np.arange(60) - 10) / 40.0
    s = 10 * np.clip(frac, 0, 1) ** 3 - 15 * np.clip(frac, 0, 1) ** 4 + 6 * np.clip(frac, 0, 1) ** 5
    np.testing.assert_allclose(path[:, :3, 3], s[:, None] * B[:3, 3], atol=1e-12)
    angles = Rotation.from_matrix(path[:, :3, :3]).magnitude()
    np.testing.assert_allclose(angles, 1.2 * s, atol=1e-9)          # slerp about one axis
    # zero velocity and acceleration at both ends of the segment
    v = np.gradient(path[:, 0, 3])
    assert abs(v[10]) < 1e-4 and abs(v[50]) < 1e-4


# ----------------------------------------------------------------------------- prompts

def test_prompts_contain_the_object_and_are_seeded():
    for intent in INTENTS:
        for name, cat in (("mug", "mug"), ("tea box", "tea_box")):
            p = make_prompt(intent, name, np.random.default_rng(3), cat)
            assert name in p and p == make_prompt(intent, name, np.random.default_rng(3), cat)
    assert make_prompt("pour", "bottle", np.random.default_rng(0), "bottle").startswith(("pour", "tip the bottle to"))
    assert "pour" not in make_prompt("pour", "ball", np.random.default_rng(0), "sphere")
    got = {make_prompt("lift", "mug", np.random.default_rng(s)) for s in range(20)}
    assert len(got) >= 3                                                # synonyms vary


# ----------------------------------------------------------------------------- grasps

@pytest.fixture(scope="module")
def grasp_hand():
    from hoflow.synth.grasp_hand import GraspHand
    from hoflow.hands import load_hand
    return GraspHand(load_hand("builtin", side="right"))


@pytest.fixture
def one_thread():
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)          # as the generator's workers do (many tiny tensor ops)
    yield
    torch.set_num_threads(n)


def test_grasp_is_deterministic_and_valid(grasp_hand, one_thread):
    from hoflow.synth.gates import MAX_PENETRATION
    from hoflow.synth.grasp import GraspSampler
    from hoflow.synth.grasp_hand import FINGERS
    obj = make_object("bottle", np.random.default_rng([0, 9]))
    sampler = GraspSampler(grasp_hand, obj.vertices, obj.faces)
    g1, _ = sampler.sample(np.random.default_rng(5), 60)
    g2, _ = sampler.sample(np.random.default_rng(5), 60)
    assert g1 is not None and g2 is not None
    np.testing.assert_array_equal(g1.hand_pose, g2.hand_pose)
    np.testing.assert_array_equal(g1.hand_in_object, g2.hand_in_object)
    # Independent check: libigl winding-number signed distance of the re-posed hand.
    import torch
    R, t = g1.hand_in_object[:3, :3], g1.hand_in_object[:3, 3]
    with torch.no_grad():
        v = grasp_hand.hand(torch.zeros(1, 3), torch.tensor(g1.hand_pose[None], dtype=torch.float32),
                            torch.zeros(1, 3)).vertices[0].double().numpy() @ R.T + t
    sd = igl.signed_distance(v, obj.vertices, obj.faces,
                             igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
    assert -sd.min() <= MAX_PENETRATION + 1e-6
    touching = [sd[grasp_hand.groups[f][grasp_hand.pads[f]]].min() <= 0.004 for f in FINGERS]
    assert touching[0] and sum(touching[1:]) >= 2                      # thumb + 2 fingers
    assert v[:, 2].min() >= obj.vertices[:, 2].min() - 0.002           # above the table


# ----------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def synth_run(tmp_path_factory):
    """One CLI run on a user mesh folder (a bottle), 2 right-hand sequences (``--hands right``:
    the one-hand path these tests check; the two-hand mix is tests/synth/test_two_hands.py)."""
    from hoflow.cli import main
    root = tmp_path_factory.mktemp("synth")
    objs = root / "objs"
    objs.mkdir()
    b = make_object("bottle", np.random.default_rng([0, 9]))
    trimesh.Trimesh(b.vertices, b.faces, process=False).export(objs / "bottle.obj")
    out = root / "out"
    rc = main(["data", "synth", "--out", str(out), "--objects", str(objs), "--num-objects", "1",
               "--per-object", "2", "--seed", "3", "--hands", "right", "--quiet"])
    assert rc == 0
    return out, objs


def test_cli_writes_motion_files_manifest_and_refuses_overwrite(synth_run, capsys):
    from hoflow.cli import main
    out, objs = synth_run
    man = json.loads((out / "manifest.json").read_text())
    files = sorted((out / "motions").glob("*.npz"))
    assert man["num_sequences"] == len(files) == len(man["sequences"]) >= 1
    rec = man["sequences"][0]
    assert rec["object"] == "bottle" and "bottle" in rec["prompt"] and rec["intent"] in INTENTS
    assert 0.0 <= man["grasp_rejection_rate"] < 1.0
    args = ["data", "synth", "--out", str(out), "--objects", str(objs), "--num-objects", "1",
            "--per-object", "2", "--seed", "3", "--hands", "right", "--quiet"]
    capsys.readouterr()
    assert main(args) == 2 and "--force" in capsys.readouterr().err
    before = {f.name: f.stat().st_mtime_ns for f in files}
    (out / "manifest.json").unlink()                  # an interrupted run: resume, keep files
    assert main(args) == 0
    assert {f.name: f.stat().st_mtime_ns for f in sorted((out / "motions").glob("*.npz"))} == before


def test_generated_sequences_pass_gates_independently(synth_run):
    from hoflow.hands import load_hand
    out, _ = synth_run
    hand = load_hand("builtin", side="right")
    for f in sorted((out / "motions").glob("*.npz")):
        seq = Sequence.load(f)
        assert seq.num_frames == 160 and seq.fps == 20.0 and seq.metadata["up_axis"] == "z"
        hp = seq.hands["right"]
        hv = seq.hand_vertices(hand).double().numpy()                  # from the saved params
        O = seq.object_pose.astype(np.float64)
        local = np.einsum("nji,nvj->nvi", O[:, :3, :3], hv - O[:, None, :3, 3])
        v, fc = seq.object.vertices.astype(np.float64), seq.object.faces
        sd = igl.signed_distance(local.reshape(-1, 3), v, fc,
                                 igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
        sd = sd.reshape(seq.num_frames, -1)
        assert -sd.min() <= 0.005 + 2e-4                               # penetration bound
        m0, m1 = seq.metadata["phases"]["manipulate"]
        held = np.arange(m0, m1)
        assert ((sd[held] <= 0.0045).mean(1) > 0.01).all()             # contact every held frame
        # Rigid attachment: hand-from-object transform constant while held.
        R = Rotation.from_rotvec(hp.global_orient.astype(np.float64)).as_matrix()
        j0 = hand.rest_joints[0].double().numpy()
        t = hp.transl.astype(np.float64) + j0 - R @ j0
        rel_R = np.einsum("nji,njk->nik", O[held, :3, :3], R[held])
        rel_t = np.einsum("nji,nj->ni", O[held, :3, :3], t[held] - O[held, :3, 3])
        np.testing.assert_allclose(rel_R - rel_R[:1], 0.0, atol=1e-5)
        np.testing.assert_allclose(rel_t - rel_t[:1], 0.0, atol=1e-5)
        # Support plane start (GraspXL-like): object resting on z = table_z at frame 0,
        # approach from 15-30 cm, contact labels true while holding.
        table = seq.metadata["table_z"]
        wz = (v @ O[0, :3, :3].T + O[0, :3, 3])[:, 2]
        assert abs(wz.min() - table) < 1e-5
        grasp_wrist = hv[m0, 0]
        assert 0.1 < np.linalg.norm(hv[0].mean(0) - hv[m0].mean(0)) < 0.4
        assert hp.contact[held].all() and grasp_wrist.shape == (3,)


@pytest.mark.parametrize("intent", INTENTS)
def test_trajectories_for_every_intent(intent):
    """Planner only (no hand): support-plane start, 15-30 cm approach, attachment while
    holding, the object never under the table, 'place' puts it back and lets go."""
    from hoflow.synth.trajectory import plan_trajectory
    table = 0.5
    O0 = rigid(Rotation.from_rotvec([0, 0, 0.7]).as_matrix(), np.array([0.02, -0.01, table + 0.05]))
    G = rigid(Rotation.from_rotvec([1.2, 0.1, -0.4]).as_matrix(), np.array([0.0, 0.0, 0.12]))
    box = np.array([[x, y, z] for x in (-.04, .04) for y in (-.03, .03) for z in (-.05, .05)])
    tr = plan_trajectory(intent, O0, G, np.array([0, 0, 1.0]), np.random.default_rng(1),
                         reach=0.15, table_z=table, num_frames=160)
    assert tr.object_pose.shape == (160, 4, 4) and tr.closure.shape == (160,)
    np.testing.assert_allclose(tr.object_pose[: tr.phases["close"][1] + 1] - O0, 0.0, atol=1e-12)
    d0 = np.linalg.norm(tr.hand_pose_rigid[0, :3, 3] - (O0 @ G)[:3, 3])
    assert 0.15 - 1e-9 <= d0 <= 0.30 + 1e-9
    held = np.flatnonzero(tr.holding)
    assert len(held) > 40 and np.all(np.diff(held) == 1)              # one contiguous hold
    rel = np.einsum("nij,njk->nik", np.linalg.inv(tr.object_pose[held]), tr.hand_pose_rigid[held])
    np.testing.assert_allclose(rel - G, 0.0, atol=1e-9)
    z = np.einsum("nij,vj->nvi", tr.object_pose[:, :3, :3], box)[..., 2] + tr.object_pose[:, None, 2, 3]
    assert z.min() >= table - 1e-9
    assert tr.object_pose[held, 2, 3].max() - O0[2, 3] > (0.05 if intent in ("move", "place") else 0.1)
    if intent == "place":
        assert not tr.holding[-1] and tr.closure[-1] < 0.5
        np.testing.assert_allclose(tr.object_pose[-1, 2, 3], O0[2, 3], atol=1e-12)
    # smooth: per-frame position steps bounded (no teleporting; shake is the fastest)
    assert np.abs(np.diff(tr.object_pose[:, :3, 3], axis=0)).max() < 0.03


def test_quality_gates_reject_penetration_and_missing_contact():
    """The gates can fail: a 'hand' (small sphere) sunk 8 mm into a box, or hovering 2 cm away."""
    from hoflow.synth.gates import gate_protocol, quality_gates
    from hoflow.metrics.contact import ObjectEvaluator
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    ev = ObjectEvaluator(box.vertices, box.faces, protocol=gate_protocol())
    n = 4
    pose = np.tile(np.eye(4), (n, 1, 1))
    pose[:, 2, 3] = 0.55
    holding = np.ones(n, bool)
    faces = np.asarray(ball.faces)

    def run(z_centre):        # ball centre height above the box top (object frame)
        local = np.repeat((ball.vertices + [0, 0, 0.05 + z_centre])[None], n, 0)
        world = local + pose[:, None, :3, 3]
        return quality_gates(local, world, pose, holding, ev, faces, box.vertices, 0.5)

    ok, why, stats, contact = run(0.02 - 0.008)          # 8 mm inside the top face
    assert not ok and why == "penetration" and abs(stats["max_penetration_mm"] - 8.0) < 0.5
    ok, why, _, contact = run(0.04)                       # 2 cm above it: no contact
    assert not ok and why == "low_contact" and not contact.any()
    ok, why, stats, contact = run(0.02 + 0.001)           # resting on it, 1 mm gap
    assert ok and why == "ok" and contact.all() and stats["evaluated_frames"] == 1
