"""Two hands through store -> HandItems (mirroring) -> Inter-VAE / pose tokens -> decoding with a
per-sample hand set (hoflow.models.codec, issue 15).

A fixture of four sequences on one asymmetric object: a right-hand motion ``r``, its mirror
image ``l`` (a LEFT hand on the mirrored object, :func:`hoflow.data.preprocess.mirror_sequence`),
a two-hand motion ``b`` and ``g``, the mirror image of b's left hand alone (a right hand on the
mirrored object). References are geometric: the built-in left hand is the exact x-mirror of
the right one, so a left hand decoded from its slot must be the reflection (x -> -x) of the
right hand decoded from the same code; the pose codec (no VAE) reproduces the data exactly, so
there the reference is the fixture's own hand vertices.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from _tiny_store import F, tiny_sequence

from hoflow.config import get_vae_config
from hoflow.data.preprocess import mirror_sequence
from hoflow.data.sequence import ObjectInfo
from hoflow.data.store import Store, StoreWriter, record_from_sequence
from hoflow.hands import load_hand
from hoflow.hands.mirror import mirror_object_pose, mirror_points
from hoflow.models import codec
from hoflow.models.vae import build_vae
from hoflow.training.hand_items import HandItems

NAMES = ("r", "l", "b", "g")
TRUE, FALSE = True, False


def _asymmetric_object() -> ObjectInfo:
    """A box turned about two axes and moved off-centre: not its own x-mirror image."""
    box = trimesh.creation.box(extents=(0.07, 0.05, 0.11))
    T = trimesh.transformations.euler_matrix(0.4, 0.3, 0.7)
    T[:3, 3] = [0.012, -0.004, 0.006]
    box.apply_transform(T)
    return ObjectInfo.from_mesh("tilted_box", box.vertices, box.faces, seed=0)


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    obj = _asymmetric_object()
    r = tiny_sequence(0, obj)
    b = tiny_sequence(3, obj, left=True)
    seqs = {"r": r, "l": mirror_sequence(r), "b": b,
            "g": mirror_sequence(replace(b, hands={"left": b.hands["left"]}))}
    assert list(seqs["l"].hands) == ["left"] and list(seqs["g"].hands) == ["right"]
    path = tmp_path_factory.mktemp("two_hands") / "store"
    w = StoreWriter(path, dataset="test", frames=F, shard_size=8)
    for name in NAMES:
        w.add("train", record_from_sequence(seqs[name]))
    w.close()
    torch.manual_seed(0)
    vae = build_vae(get_vae_config("tiny", frames=F), "builtin").eval()
    return {"seqs": seqs, "store": Store(path), "vae": vae,
            "hands": {s: load_hand("builtin", side=s) for s in ("right", "left")}}


def _item(items: HandItems, store_index: int, side: int) -> dict:
    k = int(np.nonzero((items.items[:, 0] == store_index) & (items.items[:, 1] == side))[0][0])
    return items.__getitems__([k])


def _verts(hands, side, d, row=0) -> np.ndarray:
    """(N, V, 3) vertices of ``side`` posed with decoded parameters ``d[side]`` of one row."""
    p = d[side]
    out = hands[side](p["global_orient"][row], p["hand_pose"][row], p["transl"][row])
    return out.vertices.detach().numpy().astype(np.float64)


def test_store_round_trip_keeps_both_hands(fixture):
    sp = fixture["store"].split("train")
    flags = sp.batch(np.arange(4), ["right_present", "left_present"])
    np.testing.assert_array_equal(flags["right_present"], [TRUE, FALSE, TRUE, TRUE])
    np.testing.assert_array_equal(flags["left_present"], [FALSE, TRUE, TRUE, FALSE])
    for i, name in enumerate(NAMES):
        back, orig = sp.sequence(i), fixture["seqs"][name]
        assert set(back.hands) == set(orig.hands)
        np.testing.assert_allclose(back.object_pose, orig.object_pose, atol=1e-6)
        for side, h in orig.hands.items():
            for k in ("global_orient", "hand_pose", "transl"):
                np.testing.assert_allclose(getattr(back.hands[side], k), getattr(h, k),
                                           atol=1e-6)


def test_left_items_are_the_mirrored_right_items(fixture):
    """HandItems mirrors a left hand into a right one: l's left item is r's right item and b's
    left item is g's right item, field for field (sign flips are exact in float32)."""
    items = HandItems(fixture["store"], "train")
    for (i, si), (j, sj) in (((1, 1), (0, 0)), ((2, 1), (3, 0))):
        a, e = _item(items, i, si), _item(items, j, sj)
        for k in ("object_rot", "object_transl", "object_points", "right_global_orient",
                  "right_hand_pose", "right_transl", "right_betas"):
            torch.testing.assert_close(a[k], e[k], rtol=0, atol=1e-7, msg=k)


def test_vae_left_hand_is_the_reflected_right_hand(fixture):
    """encode_store's tokens, decoded per sample: the left-only sequence l (presence (F, T)),
    its object trajectory from the LEFT slot mirrored back, equals the reflection of r decoded
    in the right slot; b's left hand (re-anchored on b's right-slot object) equals g's right
    hand reflected, relative to each one's object translation; a batch mixing hand sets
    decodes each row as it decodes alone."""
    from hoflow.training.vae import TOKEN_FIELD, encode_store

    vae, hands, store = fixture["vae"], fixture["hands"], fixture["store"]
    encode_store(vae, store.path, splits=["train"], force=True, progress=False)
    tok = torch.from_numpy(Store(store.path).split("train").batch(np.arange(4), [TOKEN_FIELD])
                           [TOKEN_FIELD])
    h = tok.shape[-1] // 2
    torch.testing.assert_close(tok[1, :, h:], tok[0, :, :h], rtol=0, atol=1e-6)  # l == r
    torch.testing.assert_close(tok[2, :, h:], tok[3, :, :h], rtol=0, atol=1e-6)  # b_l == g
    dec_r = codec.decode_tokens(vae, tok[0:1])
    dec_l = codec.decode_tokens(vae, tok[1:2], presence=torch.tensor([[FALSE, TRUE]]))
    assert "right" not in dec_l and dec_l["presence"].tolist() == [[False, True]]
    torch.testing.assert_close(dec_l["object_pose"], mirror_object_pose(dec_r["object_pose"]),
                               rtol=0, atol=1e-5)
    np.testing.assert_allclose(_verts(hands, "left", dec_l),
                               mirror_points(_verts(hands, "right", dec_r)), atol=2e-5)
    # the hands tuple ("left",) decodes the same way as presence (False, True)
    alone = codec.decode_motion(tok[1:2], vae, ("left",))
    torch.testing.assert_close(alone["object_pose"], dec_l["object_pose"], rtol=0, atol=0)

    dec_b = codec.decode_tokens(vae, tok[2:3], presence=torch.tensor([[TRUE, TRUE]]))
    dec_g = codec.decode_tokens(vae, tok[3:4])
    fixed_b = codec.decode_tokens(vae, tok[2:3], ("right", "left"))   # the tuple path
    for side in ("right", "left"):
        for k in codec.MOTION_KEYS:
            torch.testing.assert_close(dec_b[side][k], fixed_b[side][k], rtol=0, atol=0)
    t_b = dec_b["object_pose"][0, :, None, :3, 3].numpy()
    t_g = dec_g["object_pose"][0, :, None, :3, 3].numpy()
    np.testing.assert_allclose(_verts(hands, "left", dec_b) - t_b,
                               mirror_points(_verts(hands, "right", dec_g) - t_g), atol=2e-5)

    mixed = codec.decode_tokens(vae, tok[:3], presence=torch.tensor(
        [[TRUE, FALSE], [FALSE, TRUE], [TRUE, TRUE]]))
    for row, single in ((0, dec_r), (1, dec_l), (2, dec_b)):
        # (batched matmuls round differently from single rows: a few 1e-6)
        torch.testing.assert_close(mixed["object_pose"][row], single["object_pose"][0],
                                   rtol=0, atol=2e-5)
        for side in [s for s in ("right", "left") if s in single]:
            for k in codec.MOTION_KEYS:
                torch.testing.assert_close(mixed[side][k][row], single[side][k][0],
                                           rtol=0, atol=2e-5)


def test_pose_codec_reproduces_both_hands_and_the_left_only_object(fixture):
    """Pose tokens decode exactly (no VAE): l's object and left hand come from the left slot,
    mirrored back, and equal the fixture's motion; b's two hands equal its own (scene frame
    of the pose codec: the frame-0 object translation at the origin)."""
    from hoflow.training.pose_tokens import POSE_FIELD, encode_pose_store

    store, hands = fixture["store"], fixture["hands"]
    encode_pose_store(store.path, splits=["train"], force=True, progress=False)
    tok = torch.from_numpy(Store(store.path).split("train").batch(np.arange(4), [POSE_FIELD])
                           [POSE_FIELD])
    slots = codec.hand_slots(tok.shape[-1], pose=True)
    assert slots.sum(1).tolist() == [432, 432] and not (slots[0] & slots[1]).any()
    dec = codec.decode_pose_tokens(tok[1:3], presence=torch.tensor([[FALSE, TRUE],
                                                                     [TRUE, TRUE]]))
    for row, name in ((0, "l"), (1, "b")):
        seq = fixture["seqs"][name]
        t0 = seq.object_pose[0, :3, 3].astype(np.float64)
        want = seq.object_pose.astype(np.float64).copy()
        want[:, :3, 3] -= t0
        np.testing.assert_allclose(dec["object_pose"][row].numpy(), want, atol=1e-5)
        for side in seq.hands:
            ref = seq.hand_vertices(hands[side], side).detach().numpy() - t0
            np.testing.assert_allclose(_verts(hands, side, dec, row), ref, atol=1e-4)


def test_hand_slots_latent_layout():
    s = codec.hand_slots(8)
    assert s.tolist() == [[True] * 4 + [False] * 4, [False] * 4 + [True] * 4]
    with pytest.raises(ValueError):
        codec.hand_slots(7)
    with pytest.raises(ValueError):
        codec.hand_slots(100, pose=True)
