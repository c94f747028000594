"""Evaluation rows say how far to trust them: ``IV_method``, ``approximate`` and
``mesh_repairs`` per sequence, also in the JSON report, with per-dataset counts; and a solid
described inside out gives the numbers of the clean solid (closed-form sphere caps)."""

import json
import math
import warnings

import numpy as np
import pytest
import torch
import trimesh

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.geometry.repair import MeshRepairWarning
from hoflow.metrics.evaluate import evaluate_files, format_table, to_json

R = 0.03          # sphere 'hand' radius, m
H = 0.0525        # object: the cube [-H, H]^3


# the 3 cm sphere 'hand' (pose ignored) of the evaluate-CLI tests
from _hands import R_HAND, SphereHand  # noqa: E402

assert R_HAND == R


def _cap_cm3(h, r=R):
    """Inscribed-icosphere cap volume ~ sphere cap volume, cm^3."""
    return math.pi * h ** 2 * (3 * r - h) / 3 * 1e6


def _save(path, name, faces, depth=0.01, n=8):
    box = trimesh.creation.box(extents=(2 * H,) * 3)
    obj = ObjectInfo.from_mesh(name, box.vertices, faces(box))
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, 2, 3] = np.arange(n) * 0.02
    centre = np.stack([np.zeros(n), np.zeros(n), pose[:, 2, 3] + H + R - depth], 1)
    hands = {"right": HandParams(np.zeros((n, 3)), np.zeros((n, 45)), centre)}
    Sequence(fps=20.0, text=f"lift the {name}", object=obj, object_pose=pose, hands=hands,
             metadata={"dataset": "toy"}).save(path / f"{name}.npz")


@pytest.fixture
def report(tmp_path):
    _save(tmp_path, "clean", lambda b: b.faces)
    _save(tmp_path, "inside_out", lambda b: b.faces[:, ::-1])
    _save(tmp_path, "open_box", lambda b: b.faces[:-2])               # -z side missing
    hands = {"right": SphereHand("right")}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rep = evaluate_files(sorted(tmp_path.glob("*.npz")), hands, "exact",
                             show_progress=False)
    rep["_warnings"] = [str(w.message) for w in caught if w.category is MeshRepairWarning]
    return rep


def test_rows_expose_method_approximate_and_repairs(report):
    rows = {r["path"].rsplit("/", 1)[-1]: r for r in report["sequences"]}
    clean, inv, open_ = rows["clean.npz"], rows["inside_out.npz"], rows["open_box.npz"]
    assert clean["IV_method"] == "boolean" and clean["approximate"] is False
    assert clean["mesh_repairs"] == []
    # inside out: repaired, then exact and equal to the clean solid (was IV 0, depth 0)
    assert inv["IV_method"] == "boolean" and inv["approximate"] is False
    assert inv["mesh_repairs"] == ["flipped 12 faces (winding made consistent and outward)"]
    for k in ("IV", "ID", "CR", "Phy"):
        assert inv[k] == pytest.approx(clean[k], rel=1e-9, abs=1e-12), k
    assert clean["IV"] == pytest.approx(_cap_cm3(0.01), rel=0.05)
    assert clean["ID"] == pytest.approx(1.0, abs=0.01)
    # open: the proxy, flagged, with a warning naming the object
    assert open_["IV_method"] == "proxy" and open_["approximate"] is True
    assert open_["IV"] == pytest.approx(clean["IV"], rel=0.05)
    assert any(w.startswith("open_box:") and "approximate" in w for w in report["_warnings"])


def test_json_report_and_table_carry_the_flags(report):
    doc = json.loads(to_json(report))
    seq = {r["path"].rsplit("/", 1)[-1]: r for r in doc["sequences"]}
    assert seq["open_box.npz"]["approximate"] is True
    assert seq["inside_out.npz"]["mesh_repairs"][0].startswith("flipped")
    toy = doc["datasets"]["toy"]
    assert toy["num_approximate"] == 1
    assert toy["IV_methods"] == {"boolean": 2, "proxy": 1}
    assert "approximate" not in toy                      # a flag is counted, not averaged
    text = format_table(report)
    assert "approximate: 1 of 3 sequences" in text


def test_latenthoi_rows_name_the_shell_method(tmp_path):
    _save(tmp_path, "clean", lambda b: b.faces, depth=0.01)
    rep = evaluate_files([tmp_path / "clean.npz"], {"right": SphereHand()}, "latenthoi",
                         show_progress=False)
    row = rep["sequences"][0]
    assert row["IV_method"] == "shell" and row["approximate"] is False
