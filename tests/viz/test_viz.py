"""hoflow.viz: scene building (contact flags), the HTML payload, video files, glTF/OBJ export
and the view / render / export commands.

References are independent of the code under test: a sphere's closed-form distance for the
contact flags, scipy rotations for object poses, a hand-written decoder for the page payload,
pygltflib / trimesh / imageio reading the written files back, and a two-square depth setup
with a known answer for the rasteriser's occlusion.
"""

from __future__ import annotations

import base64
import gzip
import json
import re

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from fixtures.mano_fixture import write_fake_mano_dir
from hoflow.cli import main
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError, OutputExistsError
from hoflow.hands import load_hand
from hoflow.viz.scene import build_scene
from _paths import REPO

N_FRAMES, FPS, RADIUS = 12, 10.0, 0.04
THRESH = 0.0045


# --------------------------------------------------------------------------- fixtures

def make_sequence(hand_model, n: int = N_FRAMES, seed: int = 0) -> Sequence:
    """A right hand closing and moving while an icosphere (r = 4 cm) rotates about z and rises
    through the hand: some vertices are inside, some near, most far from the sphere."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    go = np.stack([0.3 * t, 0.1 * np.ones(n), -0.2 * t], 1).astype(np.float32)
    hp = (0.3 * t[:, None] * rng.uniform(0, 1, (1, 45))).astype(np.float32)
    transl = np.stack([0.02 * t, 0.01 * t, 0.03 * t], 1).astype(np.float32)
    with torch.no_grad():
        hv = hand_model(torch.as_tensor(go), torch.as_tensor(hp), torch.as_tensor(transl)).vertices
    centre = hv.mean(1).numpy() + np.array([0.0, 0.035, 0.0]) * (1 - t)[:, None]
    rot = Rotation.from_rotvec(np.stack([np.zeros(n), 0.2 * t, 1.5 * t], 1))
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, :3, :3] = rot.as_matrix()
    pose[:, :3, 3] = centre
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    obj = ObjectInfo.from_mesh("sphere", sphere.vertices, sphere.faces, num_points=256)
    return Sequence(fps=FPS, text="grasp the ball", object=obj, object_pose=pose,
                    hands={"right": HandParams(go, hp, transl)},
                    metadata={"up_axis": "z", "dataset": "test"})


@pytest.fixture(scope="module")
def mano_dir(tmp_path_factory):
    return write_fake_mano_dir(tmp_path_factory.mktemp("mano"), seed=3)


@pytest.fixture(scope="module")
def hand(mano_dir):
    return load_hand("mano", side="right", mano_dir=str(mano_dir))


@pytest.fixture(scope="module")
def seq(hand):
    return make_sequence(hand)


@pytest.fixture(scope="module")
def scene(seq, hand):
    return build_scene(seq, hand=hand, contact_threshold=THRESH)


@pytest.fixture(scope="module")
def motion_file(seq, tmp_path_factory):
    return seq.save(tmp_path_factory.mktemp("motion") / "ball.npz")


# --------------------------------------------------------------------------- scene

def test_contact_flags_match_closed_form_sphere_distance(scene, seq):
    h = scene.hands[0]
    centre = seq.object_pose[:, None, :3, 3].astype(np.float64)
    d = np.linalg.norm(h.vertices - centre, axis=-1) - RADIUS  # signed, negative inside
    clear = np.abs(d - THRESH) > 3e-4  # icosphere chords are < 0.05 mm inside the sphere
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(h.contact[clear], (d < THRESH)[clear])
    assert 0 < h.contact.sum() < h.contact.size  # both cases occur
    assert (d < -0.005).any()  # penetrating vertices count as contact too


def test_object_world_vertices_and_bounds_match_scipy(scene, seq):
    rot = Rotation.from_matrix(seq.object_pose[:, :3, :3].astype(np.float64))
    k = 7
    ref = rot[k].apply(seq.object.vertices) + seq.object_pose[k, :3, 3]
    np.testing.assert_allclose(scene.object_world_vertices()[k], ref, atol=1e-5)
    np.testing.assert_allclose(scene.object_world_vertices_at(k), ref, atol=1e-5)
    allp = np.concatenate([scene.object_world_vertices().reshape(-1, 3),
                           scene.hands[0].vertices.reshape(-1, 3)])
    np.testing.assert_allclose(scene.bounds(), [allp.min(0), allp.max(0)], atol=1e-6)
    assert scene.up_axis == "z" and scene.title == "grasp the ball"


def test_bad_inputs_raise_input_error(seq, hand):
    with pytest.raises(InputError, match="up_axis"):
        build_scene(seq, hand=hand, up_axis="w")
    with pytest.raises(InputError, match="kind"):
        build_scene(seq, hand=42)


# --------------------------------------------------------------------------- HTML page

def _payload(page: str) -> dict:
    m = re.search(r'<script id="hoflow-data" type="application/json">(.*?)</script>', page, re.S)
    return json.loads(m.group(1))


def _gunzip(b64: str, dtype) -> np.ndarray:
    return np.frombuffer(gzip.decompress(base64.b64decode(b64)), dtype=dtype)


def test_viewer_page_is_self_contained_and_decodes_to_the_scene(tmp_path, seq, scene, hand):
    from hoflow.viz import write_viewer

    out = write_viewer([seq, seq], tmp_path / "page.html", hand=hand, titles=["a", "b"])
    page = out.read_text()
    assert "<script src" not in page and "<link" not in page  # nothing fetched
    assert page.count("<script") == 3 and "OrbitControls" in page
    p = _payload(page)
    assert [s["title"] for s in p["samples"]] == ["a", "b"]
    s, h = p["samples"][0], p["samples"][0]["hands"][0]
    # independent decoder: byte planes -> zigzag codes -> signed deltas, prefix sum over
    # frames mod 2^16, then lo + q * scale
    planes = _gunzip(h["verts"], np.uint8).astype(np.int64)
    u = planes[: len(planes) // 2] + 256 * planes[len(planes) // 2:]
    delta = np.where(u % 2 == 1, -(u + 1) // 2, u // 2)
    q = np.cumsum(delta.reshape(s["n"], h["nv"], 3), axis=0) % 65536
    pos = np.array(s["lo"]) + q * np.array(s["scale"])
    step = np.array(s["scale"])
    assert (np.abs(pos - scene.hands[0].vertices) <= step / 2 + 1e-6).all()
    bits = np.unpackbits(_gunzip(h["contact"], np.uint8))[: s["n"] * h["nv"]]
    np.testing.assert_array_equal(bits.reshape(s["n"], -1).astype(bool), scene.hands[0].contact)
    pose = _gunzip(s["object"]["pose"], "<f4").reshape(s["n"], 4, 4)  # column-major
    np.testing.assert_allclose(pose.transpose(0, 2, 1), seq.object_pose, atol=0)
    faces = _gunzip(s["object"]["faces"], "<u4").reshape(-1, 3)
    np.testing.assert_array_equal(faces, seq.object.faces)
    with pytest.raises(OutputExistsError):
        write_viewer(seq, out, hand=hand)
    write_viewer(seq, out, hand=hand, force=True)
    assert len(_payload(out.read_text())["samples"]) == 1


def test_view_command_end_to_end_and_errors(tmp_path, motion_file, mano_dir, capsys):
    out = tmp_path / "v.html"
    args = ["view", str(motion_file), str(motion_file), "--out", str(out), "--hand", "mano",
            "--mano-dir", str(mano_dir)]
    assert main(args) == 0 and out.stat().st_size > 500_000  # three.js is inlined
    assert "wrote" in capsys.readouterr().out
    assert main(args) == 2 and "--force" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "m.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert "missing.npz" in err and len(err.splitlines()) == 1
    assert main(["view", str(motion_file), "--out", str(tmp_path / "x.png")]) == 2


# --------------------------------------------------------------------------- video

def test_rasteriser_resolves_occlusion_by_depth_not_draw_order():
    from hoflow.viz.video import _rasterise

    # two overlapping screen-space squares: red at depth 1 (near), blue at depth 2 (far)
    sq = np.array([[2, 2], [14, 2], [14, 14], [2, 14]], float)
    scr = np.concatenate([sq, sq + 4])
    invz = np.array([1.0] * 4 + [0.5] * 4)
    col = np.array([[1, 0, 0]] * 4 + [[0, 0, 1]] * 4, float)
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    for tris in (np.concatenate([quad, quad + 4]), np.concatenate([quad + 4, quad])):
        img, zbuf = np.zeros((20, 20, 3)), np.zeros((20, 20))
        _rasterise(scr, invz, col, tris, img, zbuf)
        np.testing.assert_allclose(img[10, 10], [1, 0, 0], atol=1e-12)  # overlap: near square
        np.testing.assert_allclose(img[17, 17], [0, 0, 1], atol=1e-12)  # far square alone
        np.testing.assert_array_equal(img[0, 0], [0, 0, 0])    # nothing
        assert np.isclose(zbuf[10, 10], 1.0) and np.isclose(zbuf[17, 17], 0.5)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_render_video_files_read_back(tmp_path, scene, suffix):
    import imageio.v3 as iio

    from hoflow.viz.video import SKIN, render_video

    out = render_video(scene, tmp_path / f"clip{suffix}", size=(96, 64), supersample=1,
                       frames=range(0, N_FRAMES, 2), camera="front", progress=False)
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (N_FRAMES // 2, 64, 96)
    first = frames[0][..., :3].astype(float)
    skin = np.abs(first - SKIN * 255).sum(-1) < 60  # shaded skin stays near its base colour
    assert skin.sum() > 20 and first.std() > 5
    with pytest.raises(OutputExistsError):
        render_video(scene, out, progress=False)


def test_render_command_and_camera_errors(tmp_path, motion_file, mano_dir, capsys):
    out = tmp_path / "c.gif"
    base = ["render", str(motion_file), "--hand", "mano", "--mano-dir", str(mano_dir)]
    assert main(base + ["--out", str(out), "--size", "48x32", "--every", "4",
                        "--supersample", "1", "--camera", "30,20,0.5"]) == 0
    assert out.is_file()
    assert main(base + ["--out", str(tmp_path / "d.gif"), "--camera", "up"]) == 2
    assert "--camera" in capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "d.avi")]) == 2


# --------------------------------------------------------------------------- export

def test_export_glb_animation_matches_motion(tmp_path, scene, seq):
    import pygltflib

    from hoflow.viz.export import export_glb

    out = export_glb(scene, tmp_path / "m.glb")
    gl = pygltflib.GLTF2().load(str(out))
    blob = gl.binary_blob()

    def data(acc_id, width):
        acc = gl.accessors[acc_id]
        view = gl.bufferViews[acc.bufferView]
        dt = {pygltflib.FLOAT: "<f4", pygltflib.UNSIGNED_INT: "<u4"}[acc.componentType]
        a = np.frombuffer(blob, dt, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        return a.reshape(acc.count, width) if width > 1 else a

    names = [nd.name for nd in gl.nodes]
    obj, hnd = names.index("object"), names.index("right_hand")
    anim = gl.animations[0]
    by = {(c.target.node, c.target.path): anim.samplers[c.sampler] for c in anim.channels}
    t = data(by[(obj, "translation")].input, 1)
    np.testing.assert_allclose(t, np.arange(N_FRAMES) / FPS, atol=1e-6)
    np.testing.assert_array_equal(data(by[(obj, "translation")].output, 3),
                                  seq.object_pose[:, :3, 3])
    quat = data(by[(obj, "rotation")].output, 4)
    np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), seq.object_pose[:, :3, :3],
                               atol=1e-5)
    prim = gl.meshes[gl.nodes[hnd].mesh].primitives[0]
    assert len(prim.targets) == N_FRAMES - 1
    w = data(by[(hnd, "weights")].output, 1).reshape(N_FRAMES, N_FRAMES - 1)
    k = 5  # weights one-hot on target k-1: base + that target = hand at frame k
    assert w[k].sum() == 1 and w[k, k - 1] == 1 and w[0].sum() == 0
    hv = data(prim.attributes.POSITION, 3) + data(prim.targets[k - 1]["POSITION"], 3)
    np.testing.assert_allclose(hv, scene.hands[0].vertices[k], atol=1e-6)
    root = gl.nodes[gl.scenes[0].nodes[0]]
    np.testing.assert_allclose(Rotation.from_quat(root.rotation).apply([0, 0, 1]), [0, 1, 0],
                               atol=1e-7)  # z-up motion -> glTF y-up
    tm = trimesh.load(out, force="scene")  # an independent glTF reader accepts it
    sizes = sorted(len(g.vertices) for g in tm.geometry.values())
    assert sizes == sorted([len(seq.object.vertices), scene.hands[0].vertices.shape[1]])


def test_export_obj_sequence_and_command(tmp_path, scene, motion_file, mano_dir, capsys):
    from hoflow.viz.export import export_obj_sequence

    out = export_obj_sequence(scene, tmp_path / "objs")
    files = sorted(out.glob("frame_*.obj"))
    assert len(files) == N_FRAMES
    nv_obj, nv_hand = len(scene.object_vertices), scene.hands[0].vertices.shape[1]
    m = trimesh.load(files[3], force="mesh", process=False)
    assert len(m.vertices) == nv_obj + nv_hand
    np.testing.assert_allclose(m.vertices[:nv_obj], scene.object_world_vertices()[3], atol=2e-6)
    np.testing.assert_allclose(m.vertices[nv_obj:], scene.hands[0].vertices[3], atol=2e-6)
    with pytest.raises(OutputExistsError):
        export_obj_sequence(scene, out)
    base = ["export", str(motion_file), "--hand", "mano", "--mano-dir", str(mano_dir)]
    assert main(base + ["--format", "glb", "--out", str(tmp_path / "c.glb")]) == 0
    assert main(base + ["--format", "glb", "--out", str(tmp_path / "c.glb")]) == 2
    assert main(base + ["--format", "obj", "--out", str(out), "--force"]) == 0
    assert len(list(out.glob("frame_*.obj"))) == N_FRAMES
    assert main(base + ["--format", "glb", "--out", str(tmp_path / "c.obj")]) == 2
    assert "glb" in capsys.readouterr().err


@pytest.mark.skipif(not REPO.joinpath(
    "hoflow/assets/builtin_hand_right.npz").is_file(), reason="built-in hand asset not built")
def test_builtin_hand_default_path(tmp_path, hand):
    from hoflow.viz import sequence_to_html

    s = make_sequence(load_hand("builtin"), n=4)
    out = sequence_to_html(s, tmp_path / "b.html")
    h = _payload(out.read_text())["samples"][0]["hands"][0]
    assert h["nv"] == load_hand("builtin").num_vertices


def test_two_hands_and_no_hands(tmp_path, seq, hand, mano_dir):
    from hoflow.data.sequence import HandParams
    from hoflow.viz import write_viewer

    left = load_hand("mano", side="left", mano_dir=str(mano_dir))
    r = seq.hands["right"]
    both = Sequence(fps=seq.fps, text="", object=seq.object, object_pose=seq.object_pose,
                    hands={"right": r, "left": HandParams(r.global_orient, r.hand_pose,
                                                          r.transl - np.float32([0.1, 0, 0]))},
                    metadata={"up_axis": "z"})
    with pytest.raises(InputError, match="left"):  # a right model cannot pose the left hand
        build_scene(both, hand=hand)
    sc = build_scene(both, hand={"right": hand, "left": left})
    assert [h.side for h in sc.hands] == ["right", "left"] and sc.title == "sphere"
    with torch.no_grad():
        ref = left(torch.as_tensor(both.hands["left"].global_orient),
                   torch.as_tensor(both.hands["left"].hand_pose),
                   torch.as_tensor(both.hands["left"].transl)).vertices.numpy()
    np.testing.assert_allclose(sc.hands[1].vertices, ref, atol=1e-6)
    none = Sequence(fps=seq.fps, text="a bowl", object=seq.object, object_pose=seq.object_pose,
                    metadata={"up_axis": "z"})
    page = write_viewer([none], tmp_path / "none.html", hand=hand).read_text()
    assert _payload(page)["samples"][0]["hands"] == []
