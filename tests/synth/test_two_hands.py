"""Two hands in the synthetic world: large objects, mirrored left grasps, bimanual and hand-over
sequences, the default mix, ``--hands right`` unchanged, and the store keeping both hands.

Generated files are checked from their saved MANO parameters with independent tools (the hand
models' own forward pass, libigl winding-number signed distances against the object, scipy
rotations), not with the generator's gates; the right-only output is compared with digests of
files written by the generator before two-hand data existed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import igl
import numpy as np
import pytest
import trimesh

from hoflow.data.sequence import Sequence

HERE = Path(__file__).resolve().parent
CONTACT, MAX_PEN = 0.0045, 0.005


def _sd(points: np.ndarray, seq: Sequence) -> np.ndarray:
    """(N,V) signed distance (winding number sign) of world points (N,V,3) to the object."""
    O = seq.object_pose.astype(np.float64)
    local = np.einsum("nji,nvj->nvi", O[:, :3, :3], points - O[:, None, :3, 3])
    sd = igl.signed_distance(local.reshape(-1, 3), seq.object.vertices.astype(np.float64),
                             seq.object.faces,
                             igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
    return sd.reshape(points.shape[:2])


def _moves(seq: Sequence) -> np.ndarray:
    """(N-1,) bool: some object vertex moves > 0.01 mm from frame t to t+1."""
    O = seq.object_pose.astype(np.float64)
    w = np.einsum("nij,vj->nvi", O[:, :3, :3], seq.object.vertices) + O[:, None, :3, 3]
    return np.linalg.norm(np.diff(w, axis=0), axis=-1).max(1) > 1e-5


@pytest.fixture(scope="module")
def hands():
    from hoflow.hands import load_hand
    return {s: load_hand("builtin", side=s) for s in ("right", "left")}


@pytest.fixture(scope="module")
def mix_run(tmp_path_factory):
    """The default mix on 4 procedural objects (the 4th a large one), 3 sequences each, 40 frames."""
    from hoflow.cli import main
    out = tmp_path_factory.mktemp("mix") / "synth"
    assert main(["data", "synth", "--out", str(out), "--num-objects", "4", "--per-object", "3",
                 "--frames", "40", "--quiet"]) == 0
    return out, json.loads((out / "manifest.json").read_text())


def _measure(seq: Sequence, hands: dict) -> dict:
    """side -> (world vertices (N,V,3), signed distances (N,V), contact ratio (N,))."""
    out = {}
    for s in seq.hands:
        hv = seq.hand_vertices(hands[s], s).double().numpy()
        sd = _sd(hv, seq)
        out[s] = (hv, sd, (sd <= CONTACT).mean(1))
    return out


# ----------------------------------------------------------------------------- objects, grasps

def test_large_objects_are_watertight_and_need_two_hands():
    from hoflow.synth.objects import make_object
    from hoflow.synth.objects_large import LARGE_FAMILIES, make_large_object, needs_two_hands
    for fam in LARGE_FAMILIES:
        for seed in range(2):
            obj = make_large_object(fam, np.random.default_rng([5, seed]))
            tm = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
            assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0, fam
            ext = tm.extents
            assert ext[:2].min() >= 0.15 - 1e-6 and ext.max() <= 0.40 + 1e-6, (fam, ext)
            assert ext[2] >= 0.07 - 1e-6 and needs_two_hands(obj), (fam, ext)
            np.testing.assert_allclose(tm.bounds.mean(0), 0.0, atol=1e-9)
    # one-hand families: mugs, bottles and cans fit one hand
    for fam in ("mug", "bottle", "cylinder"):
        assert not needs_two_hands(make_object(fam, np.random.default_rng([5, 0])))


def test_left_grasp_hand_is_the_mirror_of_the_right(hands):
    """The left GraspHand's poses drive the left hand model onto the x-mirror of the right
    hand at the same closure (hoflow.hands.mirror is the reference)."""
    import torch

    from hoflow.synth.grasp_hand import FINGERS, GraspHand
    right = GraspHand(hands["right"])
    left = GraspHand.mirrored(right, hands["left"])
    assert left.side == "left" and left.hand is hands["left"]
    levels = np.array([0.3, 0.5, 0.7, 0.9, 0.4])
    with torch.no_grad():
        vr = hands["right"](torch.zeros(1, 3), torch.tensor(right.pose_at(levels, 2)[None],
                                                            dtype=torch.float32)).vertices[0]
        vl = hands["left"](torch.zeros(1, 3), torch.tensor(left.pose_at(levels, 2)[None],
                                                           dtype=torch.float32)).vertices[0]
    np.testing.assert_allclose(vl.numpy(), vr.numpy() * [-1, 1, 1], atol=1e-5)
    np.testing.assert_allclose(left.palm_center, right.palm_center * [-1, 1, 1])
    for f in FINGERS:
        np.testing.assert_allclose(left.tables[f], right.tables[f] * np.float32([-1, 1, 1]))


def test_two_hand_prompts_name_the_hands():
    from hoflow.synth.prompts import BIMANUAL_INTENTS, INTENTS, make_prompt
    for s in range(12):
        for intent in BIMANUAL_INTENTS:
            p = make_prompt(intent, "box", np.random.default_rng(s))
            assert "box" in p and ("both hands" in p or "two hands" in p), p
        p = make_prompt("handover", "mug", np.random.default_rng(s))
        assert "mug" in p and "left" in p, p
        for intent in INTENTS:
            p = make_prompt(intent, "mug", np.random.default_rng(s), "mug", hand="left")
            assert "mug" in p and "left hand" in p, p
            plain = make_prompt(intent, "mug", np.random.default_rng(s), "mug")
            assert "hand" not in plain.replace("hand over", "").replace("hand the", ""), plain
            named = make_prompt(intent, "mug", np.random.default_rng(s), "mug", mention_hand=True)
            assert named.startswith(plain) or named.startswith("use your right hand"), named
            assert "right hand" in named


# ----------------------------------------------------------------------------- end to end

def test_default_mix_share_and_metadata(mix_run):
    out, man = mix_run
    seqs = man["sequences"]
    files = sorted((out / "motions").glob("*.npz"))
    assert len(files) == len(seqs) >= 8
    two = [s for s in seqs if s["hands"] != ["right"]]
    assert len(two) / len(seqs) >= 0.3 and man["left_or_both_share"] >= 0.3
    assert man["config"]["hands"] == "mix"
    kinds = {s["intent"] for s in seqs if len(s["hands"]) == 2}
    assert "handover" in kinds and kinds & {"bimanual_lift", "bimanual_carry", "bimanual_place"}
    for f in files:
        seq = Sequence.load(f)
        m = seq.metadata
        assert m["hands"] == list(seq.hands) and m["intent"]
        if "left" in seq.hands and len(seq.hands) == 1:
            assert "left hand" in seq.text
    c = man["counts"]
    assert sum(v for k, v in c.items() if k.startswith("drawn:")) >= len(seqs)


@pytest.mark.slow
def test_bimanual_and_handover_sequences_hold_as_the_intent_says(mix_run, hands):
    out, man = mix_run
    done = set()
    for rec in man["sequences"]:
        if len(rec["hands"]) < 2:
            continue
        seq = Sequence.load(out / rec["file"])
        meas = _measure(seq, hands)
        for s, (hv, sd, cr) in meas.items():
            assert -sd.min() <= MAX_PEN + 2e-4, (rec["file"], s)      # each hand's penetration
            contact = seq.hands[s].contact
            np.testing.assert_array_equal(contact, (sd <= CONTACT).any(1))
        (vr, _, cr_r), (vl, _, cr_l) = meas["right"], meas["left"]
        # the hands never interpenetrate: no vertex of one inside the other (winding number)
        for a, b, fb in ((vr, vl, hands["left"].faces), (vl, vr, hands["right"].faces)):
            for t in range(0, seq.num_frames, 3):
                w = igl.fast_winding_number(b[t], fb.numpy(), a[t])
                assert (w < 0.5).all(), (rec["file"], t)
        moving = _moves(seq)
        held_r, held_l = cr_r > 0.01, cr_l > 0.01
        both = held_r[:-1] & held_r[1:] & held_l[:-1] & held_l[1:]
        one = (held_r[:-1] & held_r[1:]) | (held_l[:-1] & held_l[1:])
        if rec["intent"] == "handover":
            assert seq.metadata["hand_roles"] == {"right": "giver", "left": "receiver"}
            assert one[moving].all()                    # never moves without a holding hand
            assert held_l[-1] and not held_r[-1]        # the left hand ends holding it alone
            assert held_r[seq.metadata["phases"]["carry"][1]]   # the right hand carried it
            b0, b1 = seq.metadata["phases"]["both_holding"]
            assert held_r[b0:b1].all() and held_l[b0:b1].all()
            wz = (seq.object.vertices @ seq.object_pose[-1, :3, :3].T + seq.object_pose[-1, :3, 3])
            assert wz[:, 2].min() > seq.metadata["table_z"] + 0.05   # still in the air
            assert "left" in seq.text
        else:
            assert moving.any() and both[moving].all()   # both hands hold while it moves
            assert "both hands" in seq.text or "two hands" in seq.text
            # rigid attachment of both hands while it moves
            O = seq.object_pose.astype(np.float64)
            idx = np.flatnonzero(moving)
            for hv in (vr, vl):
                loc = np.einsum("nji,nvj->nvi", O[idx, :3, :3], hv[idx] - O[idx, None, :3, 3])
                np.testing.assert_allclose(loc - loc[:1], 0.0, atol=2e-4)
        done.add("handover" if rec["intent"] == "handover" else "bimanual")
    assert done == {"handover", "bimanual"}


def test_hands_right_is_bit_identical_to_before(tmp_path):
    """``--hands right`` writes exactly what the generator wrote before two-hand data (digests
    of every array of those files, tests/synth/right_baseline_digests.json)."""
    from hoflow.cli import main
    want = json.loads((HERE / "right_baseline_digests.json").read_text())["files"]
    out = tmp_path / "r"
    assert main(["data", "synth", "--out", str(out), "--num-objects", "2", "--per-object", "2",
                 "--frames", "40", "--hands", "right", "--quiet"]) == 0
    got = {}
    for f in sorted((out / "motions").glob("*.npz")):
        z = np.load(f, allow_pickle=False)
        got[f.name] = {k: hashlib.sha1(np.ascontiguousarray(z[k]).tobytes() + str(z[k].dtype).encode()
                                       + str(z[k].shape).encode()).hexdigest()[:16]
                       for k in sorted(z.files)}
    assert got == want


def test_hands_option_errors(tmp_path, capsys):
    from hoflow.cli import main
    with pytest.raises(SystemExit) as e:
        main(["data", "synth", "--out", str(tmp_path / "x"), "--hands", "three"])
    assert e.value.code == 2 and "--hands" in capsys.readouterr().err
    from hoflow.errors import InputError
    from hoflow.synth import synthesize
    with pytest.raises(InputError, match="custom hand"):
        synthesize(tmp_path / "y", 1, 1, hand="_hands:SphereHand", hands="mix", progress=False)


# ----------------------------------------------------------------------------- store

def test_two_hand_sequences_round_trip_through_the_store(mix_run, tmp_path):
    """Writer -> reader keeps both hand slots, their presence flags and the metadata (intent,
    hands); a left-only sequence is not given a copy of its hand in the right slot."""
    from hoflow.data.store import Store, StoreWriter, record_from_sequence
    out, man = mix_run
    recs = [r for r in man["sequences"] if len(r["hands"]) == 2][:2]
    recs += [r for r in man["sequences"] if r["hands"] == ["left"]][:1]
    assert len(recs) == 3
    seqs = [Sequence.load(out / r["file"]) for r in recs]
    w = StoreWriter(tmp_path / "store", dataset="synthetic", frames=40, shard_size=8)
    for s in seqs:
        w.add("train", record_from_sequence(s))
    w.close()
    sp = Store(tmp_path / "store").split("train")
    for i, s in enumerate(seqs):
        row = sp[i]
        for side in ("right", "left"):
            assert bool(row[f"{side}_present"]) == (side in s.hands)
            if side in s.hands:
                h = s.hands[side]
                np.testing.assert_array_equal(row[f"{side}_hand_pose"], h.hand_pose)
                np.testing.assert_array_equal(row[f"{side}_transl"], h.transl)
                np.testing.assert_array_equal(row[f"{side}_contact"], h.contact)
            else:
                assert not row[f"{side}_hand_pose"].any() and not row[f"{side}_transl"].any()
        m = sp.metadata(i)
        assert m["intent"] == s.metadata["intent"] and m["hands"] == list(s.hands)
        back = sp.sequence(i)
        assert sorted(back.hands) == sorted(s.hands)
    from hoflow.training.hand_items import HandItems
    items = HandItems(Store(tmp_path / "store"), "train")
    assert len(items) == 5                                     # 2 + 2 + 1: one per present hand


def test_large_bowl_of_the_smallest_radius_is_built():
    # regression: r = 8.5 cm made the depth range (max(7 cm, 0.55 r), 0.8 r = 6.8 cm) empty
    # and `hoflow data synth --num-objects 120` died on object 51 with "high - low < 0"
    import numpy as np
    from hoflow.synth import objects_large

    class LowRNG:   # every uniform draw at its lower bound: r = 8.5 cm, the smallest radius
        def uniform(self, lo, hi):
            assert lo <= hi
            return lo

        def choice(self, xs):
            return xs[0]
    v, f, params, name = objects_large._large_bowl(LowRNG())
    assert params["radius"] == 0.085 and name == "bowl"
    assert np.isclose(params["depth"], 0.15 * 0.085 + objects_large.MIN_LARGE_HEIGHT)
    assert len(f) > 0
