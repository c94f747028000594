"""Two hands in every output of hoflow.viz (issue 15): the scene, the glTF and OBJ exports (both
hand meshes, each equal to its side's hand model), the video (each hand in its own base
colour, each with its own contact highlight) and the viewer page (per-hand colours, legend).

The fixture: a box held between a right hand and its exact mirror image (a left hand), both
touching the box's x faces; references are the built-in hand models posed directly, pygltflib
and a plain-text OBJ parse reading the files back, and the colour constants.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.hands import load_hand
from hoflow.hands.mirror import mirror_hand_params
from hoflow.viz.scene import HAND_RGB, build_scene, hand_rgb, rgb_hex

N = 6
SIDES = ("right", "left")


@pytest.fixture(scope="module")
def hands():
    return {s: load_hand("builtin", side=s) for s in SIDES}


@pytest.fixture(scope="module")
def two_hands(hands) -> Sequence:
    return two_hand_sequence(hands)


def two_hand_sequence(hands) -> Sequence:
    """A box between a right hand and its mirror image (N frames, rising 1 cm)."""
    t = np.linspace(0, 1, N)[:, None]
    go = np.tile(np.array([0.0, 0.0, np.pi / 2], np.float32), (N, 1))
    hp = (0.2 * t * np.ones((1, 45))).astype(np.float32)
    with torch.no_grad():
        v = hands["right"](torch.as_tensor(go), torch.as_tensor(hp),
                           torch.zeros(N, 3)).vertices.numpy()
    c, lo = v[0].mean(0), v[0].min(0)
    tr = np.tile(-np.array([lo[0] - 0.03, c[1], c[2]], np.float32), (N, 1))  # palm at x = 3 cm
    lgo, lhp, ltr = mirror_hand_params(go, hp, tr)
    box = trimesh.creation.box(extents=(0.064, 0.08, 0.08))            # x faces at +-3.2 cm
    obj = ObjectInfo.from_mesh("box", box.vertices, box.faces, num_points=256)
    pose = np.tile(np.eye(4, dtype=np.float32), (N, 1, 1))
    pose[:, 2, 3] = 0.01 * t[:, 0]
    return Sequence(fps=10.0, text="lift the box with both hands", object=obj, object_pose=pose,
                    hands={"right": HandParams(go, hp, tr, hand_model="builtin"),
                           "left": HandParams(lgo, lhp, ltr, hand_model="builtin")},
                    metadata={"up_axis": "z"})


def _model_vertices(hands, seq, side) -> np.ndarray:
    h = seq.hands[side]
    with torch.no_grad():
        return hands[side](torch.as_tensor(h.global_orient), torch.as_tensor(h.hand_pose),
                           torch.as_tensor(h.transl)).vertices.numpy()


@pytest.fixture(scope="module")
def scene(two_hands, hands):
    return build_scene(two_hands, hand=hands)


def test_scene_has_both_hands_with_contact(scene, two_hands, hands):
    assert [h.side for h in scene.hands] == list(SIDES)
    for h in scene.hands:
        np.testing.assert_allclose(h.vertices, _model_vertices(hands, two_hands, h.side),
                                   atol=1e-6)
        np.testing.assert_array_equal(h.faces, hands[h.side].faces.numpy())
        assert h.contact.any(axis=1).all()          # every frame touches the box
    # the left hand is the right one reflected: x -> -x (the fixture's construction)
    np.testing.assert_allclose(scene.hands[1].vertices,
                               scene.hands[0].vertices * np.float32([-1, 1, 1]), atol=1e-5)
    assert rgb_hex(hand_rgb("right")) == "#e8b796" and hand_rgb("left").tolist() != \
        hand_rgb("right").tolist()


def test_obj_export_has_both_hand_meshes(tmp_path, scene, two_hands, hands):
    from hoflow.viz.export import export_obj_sequence

    out = export_obj_sequence(scene, tmp_path / "frames")
    k = 4
    parts, cur = {}, None
    for line in (out / f"frame_{k:05d}.obj").read_text().splitlines():
        if line.startswith("o "):
            cur = line[2:]
            parts[cur] = {"v": [], "f": []}
        elif line.startswith("v "):
            parts[cur]["v"].append([float(x) for x in line.split()[1:]])
        elif line.startswith("f "):
            parts[cur]["f"].append([int(x) for x in line.split()[1:]])
    assert list(parts) == ["object", "right_hand", "left_hand"]
    off = len(parts["object"]["v"]) + 1
    for side in SIDES:
        p = parts[f"{side}_hand"]
        np.testing.assert_allclose(p["v"], _model_vertices(hands, two_hands, side)[k],
                                   atol=1e-6)
        np.testing.assert_array_equal(np.array(p["f"]) - off, hands[side].faces.numpy())
        off += len(p["v"])


def test_glb_export_has_both_hand_meshes_in_their_colours(tmp_path, scene, two_hands, hands):
    import pygltflib

    from hoflow.viz.export import export_glb

    gl = pygltflib.GLTF2.load(export_glb(scene, tmp_path / "m.glb"))
    blob = gl.binary_blob()

    def read(i):
        acc = gl.accessors[i]
        view = gl.bufferViews[acc.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
        a = np.frombuffer(blob, np.float32, acc.count * width,
                          view.byteOffset + (acc.byteOffset or 0))
        return a.reshape(acc.count, width)
    nodes = {n.name: n for n in gl.nodes}
    k = 3
    for side in SIDES:
        mesh = gl.meshes[nodes[f"{side}_hand"].mesh]
        prim = mesh.primitives[0]
        want = _model_vertices(hands, two_hands, side)
        base = read(prim.attributes.POSITION)
        np.testing.assert_allclose(base, want[0], atol=1e-6)
        np.testing.assert_allclose(base + read(prim.targets[k - 1]["POSITION"]), want[k],
                                   atol=1e-6)
        rgba = gl.materials[prim.material].pbrMetallicRoughness.baseColorFactor
        np.testing.assert_allclose(rgba, [*HAND_RGB[side], 1.0])
    assert {m.name for m in gl.materials} == {"object", "skin", "skin_left"}


def _near(img, rgb, tol=60):
    """Pixels whose colour is within ``tol`` (sum of |channel| differences, 0..255) of ``rgb``:
    shaded surfaces stay near their base colour."""
    return np.abs(img[..., :3].astype(float) - np.asarray(rgb) * 255).sum(-1) < tol


def test_video_frame_shows_each_hand_in_its_colour_and_contact_on_each(scene):
    from dataclasses import replace

    from hoflow.viz.video import CONTACT_RGB, render_frame

    img = render_frame(scene, 3, size=(240, 180), camera="three-quarter", supersample=1,
                       contact=False, title=False)
    for side in SIDES:
        assert _near(img, HAND_RGB[side]).sum() > 30, side
    assert not _near(img, CONTACT_RGB).any()        # contact off: no red
    # each hand alone, contact on, seen from the box's side: its contact area is red, and the
    # rest of it keeps its own colour
    for i, side in enumerate(SIDES):
        cam = (180.0 if side == "right" else 0.0, 10.0, None)   # from the box: the palm
        alone = replace(scene, hands=[scene.hands[i]], object_faces=scene.object_faces[:0])
        img = render_frame(alone, 3, size=(160, 120), camera=cam, supersample=1,
                           title=False)
        assert _near(img, CONTACT_RGB, 90).sum() > 5, side
        assert _near(img, HAND_RGB[side]).sum() > 30, side


def test_viewer_payload_and_legend_name_both_hands(scene, tmp_path, two_hands, hands):
    import base64
    import gzip
    import json
    import re

    from hoflow.viz.html import viewer_html

    page = viewer_html([scene])
    data = json.loads(re.search(r'<script id="hoflow-data" type="application/json">(.*?)'
                                r"</script>", page, re.S).group(1))
    got = {h["side"]: h for h in data["samples"][0]["hands"]}
    assert set(got) == set(SIDES)
    assert got["right"]["color"] == "#e8b796" and got["left"]["color"] == rgb_hex(HAND_RGB["left"])
    for side in SIDES:   # contact bits of each hand are in the page
        bits = np.unpackbits(np.frombuffer(gzip.decompress(base64.b64decode(
            got[side]["contact"])), np.uint8))[: N * got[side]["nv"]]
        assert bits.reshape(N, -1).astype(bool).any(1).all()
    legend = re.search(r'<div id="legend">(.*?)</div>', page, re.S).group(1)
    assert "right hand" in legend and "left hand" in legend
    assert rgb_hex(HAND_RGB["left"]) in legend
    # a right-hand-only page keeps its one "hand" swatch
    from dataclasses import replace
    one = viewer_html([replace(scene, hands=scene.hands[:1])])
    legend1 = re.search(r'<div id="legend">(.*?)</div>', one, re.S).group(1)
    assert "left" not in legend1 and '#e8b796"></span>hand' in legend1


@pytest.mark.browser
def test_viewer_page_shows_both_hand_colours_in_chromium(tmp_path, two_hands, hands):
    """The page for real (headless Chromium, skipped without it): it loads without errors and
    the canvas has pixels of the left hand's green and of the right hand's skin."""
    import imageio.v3 as iio

    from test_viewer_browser import CHROMIUM, _console, _shoot

    from hoflow.viz import write_viewer

    if CHROMIUM is None:
        pytest.skip("headless chromium not installed")
    page = write_viewer([two_hands], tmp_path / "two.html", hand=hands)
    err = _shoot(page, "?t=0.3", tmp_path / "shot.png", tmp_path / "profile")
    console = _console(err)
    assert any("hoflow-status: ok samples=1" in ln for ln in console), console[-5:]
    assert not [ln for ln in console if "Uncaught" in ln or "hoflow-status: error" in ln]
    img = iio.imread(tmp_path / "shot.png")[80:620, :, :3].astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    green = (g - r > 25) & (g - b > 25)                  # the left hand (#8cc487, lit)
    skin = (r - g > 20) & (g - b > 10) & (r - b > 50)    # the right hand (#e8b796, lit)
    assert green.sum() > 200 and skin.sum() > 200, (green.sum(), skin.sum())
