"""`hoflow evaluate` and hoflow.metrics.evaluate on motion files, with a primitive stand-in
hand (an icosphere moved by ``transl``), so no dependency on the hand models."""

import json

import numpy as np
import pytest
import trimesh

from hoflow.cli import main
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.metrics.evaluate import SequenceEvaluator, evaluate_files, find_motion_files

from _hands import R_HAND, SphereHand  # tests/ support module


def _box_object():
    b = trimesh.creation.box(extents=(0.105, 0.105, 0.105))   # Cube(0.0525)
    return ObjectInfo.from_mesh("box", b.vertices, b.faces)


def _sequence(text, depth, n=20, lift=True, left=False):
    """Object rises 2 cm/frame at 20 fps (40 cm/s, 'moving'); the right sphere enters the
    object's +z face ``depth`` metres deep in every frame."""
    z = np.arange(n) * 0.02 if lift else np.zeros(n)
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, 2, 3] = z
    hp = lambda t: HandParams(np.zeros((n, 3)), np.zeros((n, 45)), t)  # noqa: E731
    centre = np.stack([np.zeros(n), np.zeros(n), z + 0.0525 + R_HAND - depth], 1)
    hands = {"right": hp(centre)}
    if left:  # far away, never in contact
        hands["left"] = hp(centre + np.array([0.5, 0, 0]))
    return Sequence(fps=20.0, text=text, object=_box_object(), object_pose=pose, hands=hands,
                    metadata={"dataset": "toy"})


def _cap(h, r=R_HAND):
    return np.pi * h ** 2 * (3 * r - h) / 3 * 1e6


@pytest.fixture
def motion_dir(tmp_path):
    d = tmp_path / "motions"
    d.mkdir()
    for k, depth in enumerate((0.005, 0.01, 0.015)):
        _sequence("lift the box", depth, left=True).save(d / f"lift_{k}.npz")
    _sequence("hold the box", 0.01, lift=False).save(d / "hold_0.npz")
    return d


def test_evaluate_files_exact_and_latenthoi(motion_dir):
    files = find_motion_files([str(motion_dir)])
    assert len(files) == 4
    hands = {"right": SphereHand("right"), "left": SphereHand("left")}
    rep = evaluate_files(files, hands, "exact", show_progress=False)
    rows = {r["path"].split("/")[-1]: r for r in rep["sequences"]}
    for k, depth in enumerate((0.005, 0.01, 0.015)):
        r = rows[f"lift_{k}.npz"]
        assert r["IV_r"] == pytest.approx(_cap(depth), rel=0.05)  # inscribed tessellation
        assert r["ID_r"] == pytest.approx(depth * 100, abs=0.05)
        assert r["IV_l"] == 0 and r["CR_l"] == 0
        assert r["Phy"] == 1.0 and r["Phy_moving"] == 1.0      # right CR > 1 % throughout
    assert np.isnan(rows["hold_0.npz"]["Phy_moving"]) and rows["hold_0.npz"]["Phy"] == 1.0
    toy = rep["datasets"]["toy"]
    assert toy["num_sequences"] == 4 and toy["num_dropped_unmoving"] == 0
    # SD over the 'lift' prompt ('hold' has one sample): both hands of the samples differ by
    # constant z offsets of 5, 5 and 10 mm -> RMS = 6.667 mm, mean squared = 50 mm^2
    assert toy["SD_rms"] == pytest.approx((0.005 + 0.005 + 0.010) / 3, rel=1e-4)
    assert toy["SD_squared_per_vertex"] == pytest.approx(50e-6, rel=1e-4)
    assert rep["units"]["IV_r"] == "cm^3" and rep["units"]["SD_rms"] == "m"
    lh = evaluate_files(files, hands, "latenthoi", show_progress=False)
    assert lh["datasets"]["toy"]["num_dropped_unmoving"] == 1     # the unmoving 'hold' clip
    r = {x["path"].split("/")[-1]: x for x in lh["sequences"]}["lift_1.npz"]
    assert r["evaluated_frames"] == 20 and r["Phy"] == 1.0
    assert 0 < r["IV_r"] <= _cap(0.01) * 1.5 and r["CR_r"] > 0


def test_cli_writes_json_and_refuses_overwrite(motion_dir, tmp_path, monkeypatch, capsys):
    import hoflow.hands
    monkeypatch.setattr(hoflow.hands, "load_hand", lambda kind, side, mano_dir=None: SphereHand(side))
    out = tmp_path / "m.json"
    assert main(["evaluate", str(motion_dir), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| toy | 4 |" in text and "protocol: exact" in text
    rep = json.loads(out.read_text())        # strict JSON: NaN became null
    assert rep["protocol"] == "exact" and rep["contact_threshold_m"] == 0.0045
    assert rep["hand_model"] == "builtin" and len(rep["sequences"]) == 4
    assert main(["evaluate", str(motion_dir), "--out", str(out), "--no-progress"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["evaluate", str(motion_dir / "hold_0.npz"), "--out", str(out), "--force",
                 "--protocol", "latenthoi", "--no-progress"]) == 0
    assert json.loads(out.read_text())["protocol"] == "latenthoi"
    assert main(["evaluate", str(tmp_path / "missing.npz")]) == 2


def test_help_documents_both_protocols(capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    h = capsys.readouterr().out
    assert "exact" in h and "latenthoi" in h and "shell" in h and "4.5 mm" in h


def test_vae_evaluation_is_its_own_command(capsys, monkeypatch, tmp_path):
    import hoflow.commands.evaluate_vae as cmd

    # the old positional mode switch: one line naming the new command, exit 2, before parsing
    for argv in (["evaluate", "vae"], ["evaluate", "vae", "--checkpoint", "c.pt", "--data", "d"],
                 ["evaluate", "vae", "--help"]):
        assert main(argv) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "`hoflow evaluate-vae`" in lines[0], lines
    seen = {}
    monkeypatch.setattr(cmd, "run", lambda args: seen.setdefault("args", args) and 0)
    assert main(["evaluate-vae", "--checkpoint", "c.pt", "--data", "d", "--max-items", "3"]) == 0
    a = seen["args"]
    assert (a.checkpoint, a.data, a.split, a.max_items, a.batch_size) == (
        "c.pt", "d", "test", 3, 16)
    with pytest.raises(SystemExit) as e:         # both are required
        main(["evaluate-vae", "--data", "d"])
    assert e.value.code == 2 and "--checkpoint" in capsys.readouterr().err
    # a folder that happens to be called vae is still evaluated as motion files via ./vae
    (tmp_path / "vae").mkdir()
    assert main(["evaluate", str(tmp_path / "vae")]) == 2     # no motion files in it
    assert "evaluate-vae" not in capsys.readouterr().err


def test_missing_hand_model_is_an_input_error():
    from hoflow.errors import InputError
    seq = _sequence("x", 0.01, left=True)
    with pytest.raises(InputError, match="left"):
        SequenceEvaluator({"right": SphereHand()}).evaluate(seq)
