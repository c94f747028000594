"""Hand-hand interpenetration (hoflow.metrics.hand_hand) against closed forms: two sphere
'hands' (tests/_hands.py SphereHand, an icosphere of radius 3 cm) overlapping by a known depth.

The icosphere is a convex polyhedron with its vertices on the sphere of radius r and its faces
tangent to nothing smaller than its inscribed sphere (radius r_in = the least face-plane
distance), so the overlap of two of them is bracketed by the lens of two balls of radius r_in and
the lens of two balls of radius r (closed form ``pi (4R + d)(2R - d)^2 / 12`` at centre distance
d), and the deepest vertex by ``[r_in + r - d, 2r - d]`` when one hand is offset along a vertex
direction (that vertex is the one nearest the other centre, at distance d - r).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from _hands import R_HAND, SphereHand
from hoflow.metrics.hand_hand import MISSING, hand_hand_frames, reduce_hand_hand


def _lens(R: float, d: float) -> float:
    """Volume (m^3) of the intersection of two balls of radius R at centre distance d."""
    return 0.0 if d >= 2 * R else math.pi * (4 * R + d) * (2 * R - d) ** 2 / 12.0


@pytest.fixture(scope="module")
def sphere():
    h = SphereHand()
    v = h.rest_vertices.double().numpy()
    f = h.faces.numpy()
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    r_in = float(np.abs(np.einsum("ij,ij->i", nrm, tri[:, 0])).min())
    return v, f, r_in


@pytest.mark.parametrize("overlap", [0.003, 0.01, 0.02])
def test_two_spheres_overlap_volume_and_depth_bracketed_by_closed_form(sphere, overlap):
    v, f, r_in = sphere
    r = R_HAND
    d = 2 * r - overlap
    axis = v[0] / np.linalg.norm(v[0])                 # a vertex direction of the icosphere
    centres = np.array([[0.1, -0.2, 0.6], [0.1, -0.2, 0.6] + d * axis])
    a, b = v + centres[0], v + centres[1]
    hh = hand_hand_frames(a, f, b, f)
    assert hh.method == ["boolean"] and hh.penetrating.all()
    lo, hi = _lens(r_in, d) * 1e6, _lens(r, d) * 1e6          # cm^3
    assert lo - 1e-6 <= hh.volume_cm3[0] <= hi + 1e-6, (lo, hh.volume_cm3[0], hi)
    assert (r_in + r - d) * 100 - 1e-6 <= hh.depth_cm[0] <= (2 * r - d) * 100 + 1e-6
    red = reduce_hand_hand(hh)
    assert red["IV_hh"] == pytest.approx(hh.volume_cm3[0]) and red["penetrating_frames_hh"] == 1.0


def test_separated_and_touching_frames_are_zero_and_sequence_mean_over_penetrating(sphere):
    v, f, _ = sphere
    r = R_HAND
    n = 4
    a = np.repeat(v[None], n, 0)
    offs = np.array([0.5, 2 * r + 1e-3, 2 * r - 0.01, 2 * r - 0.01])   # apart, 1 mm gap, overlap
    b = v[None] + offs[:, None, None] * np.array([1.0, 0.0, 0.0])
    hh = hand_hand_frames(a, f, b, f)
    assert hh.method[:2] == ["separated", "separated"]
    assert not hh.penetrating[:2].any() and (hh.volume_cm3[:2] == 0).all()
    assert hh.penetrating[2:].all() and hh.volume_cm3[2] == pytest.approx(hh.volume_cm3[3])
    red = reduce_hand_hand(hh)
    assert red["IV_hh"] == pytest.approx(hh.volume_cm3[2]) and red["penetrating_frames_hh"] == 0.5
    depth_only = hand_hand_frames(a, f, b, f, volume=False)
    np.testing.assert_allclose(depth_only.depth_cm, hh.depth_cm)
    assert np.isnan(depth_only.volume_cm3).all()


def _seq(left_offset: float | None, n: int = 3):
    from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
    import trimesh
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    hands = {"right": HandParams(np.zeros((n, 3)), np.zeros((n, 45)),
                                 np.tile([0.0, 0.0, 0.2], (n, 1)))}
    if left_offset is not None:
        hands["left"] = HandParams(np.zeros((n, 3)), np.zeros((n, 45)),
                                   np.tile([left_offset, 0.0, 0.2], (n, 1)))
    pose = np.tile(np.eye(4), (n, 1, 1))
    return Sequence(20.0, "lift the box", ObjectInfo.from_mesh("box", box.vertices, box.faces),
                    pose, hands, {"dataset": "toy"})


def test_evaluate_reports_hand_hand_only_with_two_hands(tmp_path, sphere):
    """`hoflow evaluate`'s rows: IV_hh / ID_hh with both hands (here the two spheres overlap by
    1 cm along x, away from the box); NaN (null in JSON) with one hand."""
    from hoflow.metrics.evaluate import evaluate_files, format_table, to_json
    _, _, r_in = sphere
    d = 2 * R_HAND - 0.01
    _seq(d).save(tmp_path / "two.npz")
    _seq(None).save(tmp_path / "one.npz")
    hands = {"right": SphereHand("right"), "left": SphereHand("left")}
    rep = evaluate_files([tmp_path / "two.npz", tmp_path / "one.npz"], hands, "exact",
                         show_progress=False)
    rows = {r["path"].split("/")[-1]: r for r in rep["sequences"]}
    assert _lens(r_in, d) * 1e6 <= rows["two.npz"]["IV_hh"] <= _lens(R_HAND, d) * 1e6
    assert 0 < rows["two.npz"]["ID_hh"] <= 1.0 + 1e-6
    assert all(math.isnan(rows["one.npz"][k]) for k in MISSING)
    toy = rep["datasets"]["toy"]
    assert toy["IV_hh"] == pytest.approx(rows["two.npz"]["IV_hh"])   # NaN rows skipped
    assert rep["units"]["IV_hh"] == "cm^3" and rep["units"]["ID_hh"] == "cm"
    assert "IV_hh (cm^3)" in format_table(rep) and "ID_hh (cm)" in format_table(rep)
    back = json.loads(to_json(rep))
    assert [r["IV_hh"] for r in back["sequences"] if r["path"].endswith("one.npz")] == [None]


def test_bad_inputs_are_one_line_errors(sphere):
    from hoflow.errors import InputError
    v, f, _ = sphere
    with pytest.raises(InputError, match="frames"):
        hand_hand_frames(np.stack([v, v]), f, v[None], f)
    with pytest.raises(InputError, match="finite"):
        hand_hand_frames(v * np.nan, f, v, f)
