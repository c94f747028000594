"""The sharded store, the torch dataset and the DDP sampler (`hoflow data prepare`:
test_store_prepare.py).

References are independent of the store code: the source Sequences themselves, explicit
numpy padding, brute-force BPS distances, and torch's own DistributedSampler.
"""

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.store import Store, StoreWriter, describe_store, record_from_sequence
from hoflow.data.torch_dataset import DistributedShardSampler, StoreDataset, make_loader
from hoflow.errors import InputError, OutputExistsError

F = 16  # store length in these tests (the protocol's 160 is just a parameter)
SHARED = Path(os.environ.get("HOFLOW_SHARED_DATA", "/work/shared/data"))


def _objects():
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.12))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    return [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=1),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=2)]


def _sequence(k: int, n: int, obj: ObjectInfo, left=False, contact=False, rest_wrist=False):
    rng = np.random.default_rng(k)
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, :3, :3] = Rotation.random(n, random_state=k).as_matrix()
    pose[:, :3, 3] = rng.normal(size=(n, 3)) * 0.1

    def hand():
        return HandParams(rng.normal(size=(n, 3)) * 0.5, rng.normal(size=(n, 45)) * 0.3,
                          rng.normal(size=(n, 3)) * 0.1, rng.normal(size=10),
                          rest_wrist=np.array([0.0957, 0.0064, 0.0062]) if rest_wrist else None,
                          contact=rng.random(n) > 0.5 if contact else None)
    hands = {"right": hand(), **({"left": hand()} if left else {})}
    return Sequence(fps=20.0, text=f"lift the {obj.name}" if k % 2 else f"pass the {obj.name}",
                    object=obj, object_pose=pose, hands=hands,
                    metadata={"source": f"seq{k}.npz", "k": k})


def _sequences():
    box, ball = _objects()
    # lengths below, equal to and above F; a left hand, contacts, and two hand conventions
    spec = [(7, box, {}), (16, ball, {"left": True}), (23, box, {"contact": True}),
            (1, ball, {"rest_wrist": True}), (12, box, {}), (9, ball, {"left": True, "contact": True}),
            (16, box, {})]
    return [_sequence(k, n, o, **kw) for k, (n, o, kw) in enumerate(spec)]


def _write(path, seqs, split="train", **kw):
    w = StoreWriter(path, dataset="test", frames=F, shard_size=3, **kw)
    for s in seqs:
        w.add(split, record_from_sequence(s))
    w.close()
    return Store(path)


def _pad(a, n_frames):  # explicit reference padding: repeat the last frame
    a = a[:n_frames]
    return np.concatenate([a, np.repeat(a[-1:], n_frames - len(a), axis=0)])


def _brute_bps(points):
    from hoflow.geometry.bps import default_basis
    b = default_basis().astype(np.float64)
    d = np.sqrt(((b[:, None, :] - points[None].astype(np.float64)) ** 2).sum(-1))
    return d.min(axis=1)


def test_roundtrip_padding_tables_and_bps(tmp_path, monkeypatch):
    import hoflow.geometry.bps as bps
    calls = []
    real = bps.bps_encode
    monkeypatch.setattr(bps, "bps_encode", lambda p: calls.append(1) or real(p))
    seqs = _sequences()
    store = _write(tmp_path / "s", seqs)
    sp = store.split("train")
    assert len(sp) == len(seqs) and store.info["status"] == "complete"
    assert len(store.info["shards"]) == 3  # 3 + 3 + 1
    # objects deduplicated by name + geometry; points/BPS computed once per object
    assert store.objects.names == ["box", "ball"] and len(calls) == 2
    for o in _objects():
        i = store.objects.index(o.name)
        np.testing.assert_array_equal(store.objects.points[i], o.points)
        np.testing.assert_allclose(store.objects.bps[i], _brute_bps(o.points), atol=1e-6)
        v, f = store.objects.mesh(i)
        np.testing.assert_array_equal(v, o.vertices.astype(np.float32))
        np.testing.assert_array_equal(f, o.faces)
    assert len(store.prompts) == len({s.text for s in seqs})
    # conventions: right | right+left | right+contact | right+rest_wrist | both with contact
    assert len(store.info["conventions"]) == 5
    for i, s in enumerate(seqs):
        it, n = sp[i], s.num_frames
        assert isinstance(it["object_rot"], np.memmap)  # a zero-copy view of the shard file
        assert it["length"] == min(n, F) and it["num_frames"] == n
        np.testing.assert_array_equal(it["object_rot"], _pad(s.object_pose[:, :3, :3], F))
        np.testing.assert_array_equal(it["object_transl"], _pad(s.object_pose[:, :3, 3], F))
        for side in ("right", "left"):
            assert bool(it[f"{side}_present"]) == (side in s.hands)
            if side in s.hands:
                h = s.hands[side]
                np.testing.assert_array_equal(it[f"{side}_hand_pose"], _pad(h.hand_pose, F))
                np.testing.assert_array_equal(it[f"{side}_transl"], _pad(h.transl, F))
                np.testing.assert_array_equal(it[f"{side}_betas"], h.betas)
            else:
                assert not it[f"{side}_hand_pose"].any()
        assert sp.prompt(i) == s.text and sp.metadata(i) == s.metadata
        # full reconstruction of the (truncated) Sequence
        r, m = sp.sequence(i), min(n, F)
        np.testing.assert_array_equal(r.object_pose, s.object_pose[:m])
        assert r.text == s.text and r.object.name == s.object.name and set(r.hands) == set(s.hands)
        for side, h in s.hands.items():
            rh = r.hands[side]
            np.testing.assert_array_equal(rh.global_orient, h.global_orient[:m])
            np.testing.assert_array_equal(rh.hand_pose, h.hand_pose[:m])
            assert (rh.contact is None) == (h.contact is None)
            if h.contact is not None:
                np.testing.assert_array_equal(rh.contact, h.contact[:m])
            assert (rh.rest_wrist is None) == (h.rest_wrist is None)
    if Path("/proc/self/fd").is_dir():  # one memory map (file descriptor) per shard / part
        before = len(list(Path("/proc/self/fd").iterdir()))
        fresh = Store(tmp_path / "s")
        fresh.split("train"), fresh.objects
        assert len(list(Path("/proc/self/fd").iterdir())) - before <= 3 + 2
    text = describe_store(tmp_path / "s")
    assert "split train: 7 sequences" in text and "1/11.0/16, 1 truncated"  # (7+16+16+1+12+9+16)/7 in text
    # batched gather across shards keeps the requested order
    b = sp.batch([6, 0, 4, 2], ["length", "right_transl"])
    assert b["length"].tolist() == [16, 7, 12, 16]
    np.testing.assert_array_equal(b["right_transl"][1], _pad(seqs[0].hands["right"].transl, F))


def test_right_hand_only_store(tmp_path):
    seqs = [s for s in _sequences() if "left" not in s.hands]
    store = _write(tmp_path / "r", seqs, bps_fn=False, hands=("right",))
    sp = store.split("train")
    assert "left_present" in sp.fields and "left_hand_pose" not in sp.fields
    assert not sp[0]["left_present"] and set(sp.sequence(0).hands) == {"right"}
    np.testing.assert_array_equal(sp[1]["right_transl"], _pad(seqs[1].hands["right"].transl, F))
    with pytest.raises(InputError, match="left hand"):
        _write(tmp_path / "r2", _sequences()[:2], bps_fn=False, hands=("right",))


def test_flow_model_generates_only_the_hands_its_data_has(tmp_path):
    """Right-hand-only data in a store with both hands' columns (prepare's default) must not
    give the flow model a phantom left hand; one left-hand sequence brings it back."""
    from hoflow.training.flow import present_hands

    right_only = [s for s in _sequences() if "left" not in s.hands]
    store = _write(tmp_path / "a", right_only, bps_fn=False)
    assert store.info["hands"] == ["right", "left"]
    assert present_hands(store) == ["right"]
    assert present_hands(_write(tmp_path / "b", _sequences(), bps_fn=False)) == ["right", "left"]


def test_add_array_roundtrip_and_torch_dataset(tmp_path):
    seqs = _sequences()
    store = _write(tmp_path / "s", seqs, bps_fn=False)
    n = len(seqs)
    lat = np.random.default_rng(0).normal(size=(n, F // 4, 8)).astype(np.float32)
    store.add_array("train", "latents", lat)
    with pytest.raises(OutputExistsError):
        store.add_array("train", "latents", lat)
    with pytest.raises(InputError, match="leading dimension"):
        store.add_array("train", "other", lat[:3])
    stale = tmp_path / "s" / "splits" / "train" / "extra" / ".tmp-latents-999.npy"
    stale.write_bytes(b"half")  # a killed `hoflow encode`: invisible, then cleaned up
    assert "latents" in Store(tmp_path / "s").split("train").fields
    store.add_array("train", "latents", lat * 2, force=True)
    assert not stale.exists()
    again = Store(tmp_path / "s")
    for i in range(n):
        np.testing.assert_array_equal(again.split("train")[i]["latents"], lat[i] * 2)

    ds = StoreDataset(again, "train", fields=["latents", "valid_mask", "object_points",
                                               "object_pose", "right_hand_pose", "length"])
    assert len(pickle.dumps(ds)) < 4096  # workers reopen the memmaps instead of copying data
    clone = pickle.loads(pickle.dumps(ds))
    for k, v in clone[5].items():
        torch.testing.assert_close(v, ds[5][k], rtol=0, atol=0)
    item = ds[2]
    assert item["valid_mask"].tolist() == [True] * F
    np.testing.assert_array_equal(item["object_pose"].numpy(), _pad(seqs[2].object_pose, F))
    seen = []
    for b in make_loader(ds, batch_size=3):
        assert b["latents"].dtype == torch.float32 and b["object_points"].shape[1:] == (1024, 3)
        seen += b["length"].tolist()
        for j, L in enumerate(b["length"].tolist()):
            assert b["valid_mask"][j].sum().item() == L and bool(b["valid_mask"][j, L - 1])
    assert seen == [min(s.num_frames, F) for s in seqs]
    obj = ds.batch([3])["object_points"][0].numpy()
    np.testing.assert_array_equal(obj, seqs[3].object.points)
    with pytest.raises(InputError, match="object_bps"):
        StoreDataset(again, "train", fields=["object_bps"])
    shifted = StoreDataset(again, "train", fields=["right_transl"],
                           augment=lambda b: {"right_transl": b["right_transl"] + 1.0})
    np.testing.assert_allclose(shifted.batch([0, 1])["right_transl"][1].numpy(),
                               _pad(seqs[1].hands["right"].transl, F) + 1.0)


@pytest.mark.parametrize("n,world,drop_last", [(10, 3, False), (10, 3, True), (2, 4, False)])
def test_sampler_matches_torch_distributed_sampler(n, world, drop_last):
    from torch.utils.data import DistributedSampler
    for epoch in (0, 3):
        for r in range(world):
            ours = DistributedShardSampler(n, world, r, seed=7, drop_last=drop_last)
            ref = DistributedSampler(range(n), world, r, seed=7, drop_last=drop_last)
            ours.set_epoch(epoch)
            ref.set_epoch(epoch)
            assert list(ours) == list(ref) and len(ours) == len(ref)


def test_block_sampler_partitions_deterministically():
    n, world, k = 103, 4, 8
    per_rank = [list(DistributedShardSampler(n, world, r, seed=1, drop_last=True, block_size=k))
                for r in range(world)]
    flat = sum(per_rank, [])
    assert len(flat) == len(set(flat)) == (n // world) * world  # disjoint, equal counts
    assert all(len(p) == n // world for p in per_rank)
    s = DistributedShardSampler(n, world, 0, seed=1, block_size=k)
    order = s.order()
    assert sorted(order) == list(range(n))
    blocks = [i // k for i in order]  # blocks stay contiguous: one change per block boundary
    assert sum(a != b for a, b in zip(blocks, blocks[1:])) == -(-n // k) - 1
    assert order == DistributedShardSampler(n, world, 0, seed=1, block_size=k).order()
    s.set_epoch(1)
    assert s.order() != order
