"""The sharded store, `hoflow data prepare`, the torch dataset and the DDP sampler.

References are independent of the store code: the source Sequences themselves, explicit
numpy padding, brute-force BPS distances, and torch's own DistributedSampler.
"""

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.cli import main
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

def _folder(tmp_path, seqs):
    root = tmp_path / "motions"
    root.mkdir()
    entries = []
    for i, s in enumerate(seqs):
        s.save(root / f"m{i:03d}.npz")
        entries.append({"path": f"m{i:03d}.npz", "split": "test" if i in (1, 4) else "train"})
    (root / "manifest.json").write_text(json.dumps({"sequences": entries}))
    return root


def _prepare(root, out, *extra):
    return main(["data", "prepare", "--dataset", "synthetic", "--root", str(root), "--out",
                 str(out), "--frames", str(F), "--shard-size", "2", "--no-bps", *extra])


def _assert_same_store(a: Path, b: Path):
    sa, sb = Store(a), Store(b)
    ia, ib = sa.info, sb.info
    for k in ("splits", "shards", "num_objects", "num_prompts", "conventions", "fields"):
        assert ia[k] == ib[k], k
    assert sa.prompts == sb.prompts and sa.objects.names == sb.objects.names
    for split in sa.splits:
        for i in range(len(sa.split(split))):
            for k, v in sa.split(split)[i].items():
                np.testing.assert_array_equal(v, sb.split(split)[i][k])


def test_prepare_interrupted_then_resume_equals_uninterrupted(tmp_path, monkeypatch):
    import hoflow.data.prepare as prep
    import hoflow.data.store_writer as sw
    seqs = _sequences()
    root = _folder(tmp_path, seqs)
    assert _prepare(root, tmp_path / "full") == 0
    assert [len(Store(tmp_path / "full").split(s)) for s in ("train", "test")] == [5, 2]

    # crash 1: the source fails in the middle of the second train shard
    real_load, calls = prep._load_motion, []

    def failing_load(path):
        calls.append(path)
        if len(calls) == 4:
            raise RuntimeError("simulated crash")
        return real_load(path)
    monkeypatch.setattr(prep, "_load_motion", failing_load)
    # the CLI reports an unexpected error in one line (exit 1) instead of a traceback
    assert _prepare(root, tmp_path / "part") == 1
    info = json.loads((tmp_path / "part" / "store.json").read_text())
    assert [s["count"] for s in info["shards"]] == [2] and info["status"] == "writing"
    assert [p.name for p in (tmp_path / "part" / "splits" / "train").iterdir()] == ["shard-00000"]
    monkeypatch.setattr(prep, "_load_motion", real_load)

    # crash 2: a failure while a shard's files are being written leaves nothing visible
    real_json = sw._write_json

    def failing_json(path, obj):
        raise OSError("disk full (simulated)")
    monkeypatch.setattr(sw, "_write_json", failing_json)
    assert _prepare(root, tmp_path / "part", "--resume") == 1
    monkeypatch.setattr(sw, "_write_json", real_json)
    split_dir = tmp_path / "part" / "splits" / "train"
    assert sorted(p.name for p in split_dir.iterdir()) == ["shard-00000"]
    # a hard kill can leave a temp folder or an unregistered renamed shard: readers ignore them
    (split_dir / ".tmp-shard-00001-999").mkdir()
    (split_dir / "shard-00001").mkdir()
    assert len(Store(tmp_path / "part").split("train")) == 2

    assert _prepare(root, tmp_path / "part", "--resume") == 0
    _assert_same_store(tmp_path / "full", tmp_path / "part")
    assert not list(split_dir.glob(".tmp-*"))
    assert _prepare(root, tmp_path / "part", "--resume") == 0  # complete: nothing to do


@pytest.mark.parametrize("manifest", [True, False])
def test_folder_without_splits_holds_out_objects(tmp_path, manifest):
    seqs = _sequences()
    root = tmp_path / "motions"
    (root / "motions").mkdir(parents=True)
    for i, s in enumerate(seqs):  # the layout of `hoflow data synth`
        s.save(root / "motions" / f"{i}_{s.object.name}.npz")
    if manifest:
        (root / "manifest.json").write_text(json.dumps({"sequences": [
            {"file": f"motions/{i}_{s.object.name}.npz", "object": s.object.name}
            for i, s in enumerate(seqs)]}))
    assert _prepare(root, tmp_path / "s") == 0
    st = Store(tmp_path / "s")
    objs = {sp: {st.objects.names[int(st.split(sp)[i]["object_id"])] for i in range(len(st.split(sp)))}
            for sp in ("train", "test")}
    assert len(objs["test"]) == 1 and not objs["test"] & objs["train"]  # unseen test objects
    assert len(st.split("train")) + len(st.split("test")) == len(seqs)
    assert _prepare(root, tmp_path / "all", "--held-out-objects", "0") == 0
    assert len(Store(tmp_path / "all").split("train")) == len(seqs)
    assert _prepare(root, tmp_path / "s", "--resume", "--held-out-objects", "0") == 2  # mismatch


def test_overwrite_and_bad_root(tmp_path, capsys):
    root = _folder(tmp_path, _sequences()[:2])
    out = tmp_path / "store"
    assert _prepare(root, out) == 0
    assert _prepare(root, out) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert _prepare(root, out, "--force") == 0
    other = tmp_path / "not_a_store"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    assert _prepare(root, other, "--force") == 2 and (other / "precious.txt").exists()
    assert "refusing to delete" in capsys.readouterr().err
    assert _prepare(tmp_path / "nowhere", tmp_path / "s2") == 2
    err = capsys.readouterr().err
    assert "--root" in err and "no such folder" in err and len(err.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _prepare(empty, tmp_path / "s3") == 2
    assert "no .npz files" in capsys.readouterr().err
    argv = ["data", "prepare", "--dataset", "graspxl", "--root", str(empty), "--out",
            str(tmp_path / "s4")]
    assert main(argv) == 2 and not (tmp_path / "s4").exists()  # no store skeleton left
    assert "mano_dataset_1" in capsys.readouterr().err
    with pytest.raises(OutputExistsError):
        StoreWriter(out, dataset="test", frames=F)
    (out / ".lock").write_text(str(os.getppid()))  # a live process "is writing" this store
    with pytest.raises(InputError, match="holds"):
        StoreWriter(out, dataset="synthetic", frames=F, shard_size=2, resume=True)
    (out / ".lock").unlink()
    with pytest.raises(InputError, match="frames"):  # resume with a different layout
        StoreWriter(out, dataset="synthetic", frames=F + 1, shard_size=2, resume=True)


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


def test_parallel_prepare_equals_sequential(tmp_path):
    """Workers ship each mesh once (+ its BPS); the store equals the sequential one."""
    root = _folder(tmp_path, _sequences())
    argv = ["data", "prepare", "--dataset", "synthetic", "--root", str(root), "--frames",
            str(F), "--shard-size", "2"]
    assert main(argv + ["--out", str(tmp_path / "seq")]) == 0
    assert main(argv + ["--out", str(tmp_path / "par"), "--workers", "2"]) == 0
    _assert_same_store(tmp_path / "seq", tmp_path / "par")
    a, b = Store(tmp_path / "seq").objects, Store(tmp_path / "par").objects
    np.testing.assert_array_equal(a.bps.take([0, 1]), b.bps.take([0, 1]))
    for i in range(2):
        for x, y in zip(a.mesh(i), b.mesh(i)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.shared_data
@pytest.mark.skipif(not (SHARED / "graspxl_example").is_dir(), reason="shared/data not present")
def test_real_graspxl_examples_through_the_store(tmp_path):
    """The GraspXL adapter (listable, parallel-capable) equals iterating the real loader."""
    from hoflow.data import LOADERS
    root = SHARED / "graspxl_example"
    base = ["data", "prepare", "--dataset", "graspxl", "--root", str(root), "--shard-size", "64",
            "--no-bps", "--opt", "num_test=32"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--opt", "progress=false"]) == 0  # loader
    _assert_same_store(tmp_path / "a", tmp_path / "b")
    store = Store(tmp_path / "a")
    assert store.frames == 160 and len(store.objects) == 30
    test = store.split("test")
    ref = list(LOADERS["graspxl"](root, "test", num_test=32))
    assert len(test) == len(ref) == 32
    for i in (0, 13, 31):
        it, s = test[i], ref[i]
        n = s.num_frames
        assert it["length"] == min(n, 160) and it["num_frames"] == n
        np.testing.assert_array_equal(it["right_hand_pose"], _pad(s.hands["right"].hand_pose, 160))
        np.testing.assert_array_equal(it["object_transl"], _pad(s.object_pose[:, :3, 3], 160))
        assert not it["left_present"] and test.metadata(i) == s.metadata


def _assert_sequence_equal(a: Sequence, b: Sequence, frames: int):
    """``a`` (from the store) equals ``b`` (from the loader) over the kept frames."""
    m = min(b.num_frames, frames)
    assert a.num_frames == m and a.text == b.text and a.fps == pytest.approx(b.fps)
    np.testing.assert_array_equal(a.object_pose, b.object_pose[:m])
    assert a.object.name == b.object.name
    np.testing.assert_array_equal(a.object.vertices, b.object.vertices)
    np.testing.assert_array_equal(a.object.faces, b.object.faces)
    np.testing.assert_array_equal(a.object.points, b.object.points)
    assert set(a.hands) == set(b.hands)
    for side, h in b.hands.items():
        g = a.hands[side]
        for k in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_array_equal(getattr(g, k), getattr(h, k)[:m])
        np.testing.assert_array_equal(g.betas, h.betas)
        assert (g.flat_hand_mean, g.hand_model) == (h.flat_hand_mean, h.hand_model)
        for k in ("rest_wrist", "contact"):
            x, y = getattr(g, k), getattr(h, k)
            assert (x is None) == (y is None)
            if y is not None:
                np.testing.assert_array_equal(x, y if k == "rest_wrist" else y[:m])
    assert a.metadata == json.loads(json.dumps(b.metadata))


@pytest.mark.parametrize("dataset", ["grab", "dexycb", "oakink", "graspxl"])
def test_dataset_fixtures_round_trip_through_the_store(dataset, tmp_path, monkeypatch):
    """Fixtures in each real format -> loader -> `hoflow data prepare` -> store == loader."""
    from hoflow.data import LOADERS
    from hoflow.data.splits import PROTOCOLS
    from tests.fixtures import datasets as FX
    from tests.fixtures.mano_fixture import write_fake_mano_dir
    monkeypatch.delenv("HOFLOW_MANO_DIR", raising=False)
    opts: dict = {}
    if dataset == "grab":  # the test split's files carry full poses: no MANO needed
        root, splits, opts = FX.write_grab(tmp_path / "raw")["root"], ["test"], {"fps": None}
    elif dataset == "dexycb":
        root, splits = FX.write_dexycb(tmp_path / "raw")["root"], ["train", "test"]
        opts = {"mano_dir": str(write_fake_mano_dir(tmp_path / "mano"))}
    elif dataset == "oakink":
        FX.write_oakink(tmp_path / "raw")
        root, splits = tmp_path / "raw", ["test"]
    else:
        root, splits, opts = FX.write_graspxl(tmp_path / "raw")["root"], ["train", "test"], {"num_test": 1}
    argv = ["data", "prepare", "--dataset", dataset, "--root", str(root), "--out",
            str(tmp_path / "store"), "--splits", ",".join(splits), "--shard-size", "1", "--no-bps"]
    for k, v in opts.items():
        argv += ["--opt", f"{k}={v if isinstance(v, str) else json.dumps(v)}"]  # None -> null
    assert main(argv) == 0
    store = Store(tmp_path / "store")
    frames = PROTOCOLS[dataset].max_frames
    assert store.frames == frames
    for split in splits:
        ref = list(LOADERS[dataset](root, split, **opts))
        sp = store.split(split)
        assert len(sp) == len(ref) > 0
        for i, s in enumerate(ref):
            _assert_sequence_equal(sp.sequence(i), s, frames)
    if dataset == "graspxl":  # a skipped file (non-zero angle) advances the resume position
        ends = [s["source_end"] for s in store.info["shards"] if s["split"] == "train"]
        assert ends == [2, 3]  # train item 0 (2nd file of object 0) is the skipped one


def test_hard_kill_mid_shard_leaves_only_complete_shards(tmp_path):
    """SIGKILL (no cleanup code runs) while the 2nd shard is half written, then --resume."""
    import subprocess
    import sys
    seqs = _sequences()
    root = _folder(tmp_path, seqs)
    assert _prepare(root, tmp_path / "full") == 0
    args = ["data", "prepare", "--dataset", "synthetic", "--root", str(root), "--out",
            str(tmp_path / "killed"), "--frames", str(F), "--shard-size", "2", "--no-bps"]
    script = f"""
import os, signal
import hoflow.data.store_writer as w
real, calls = w._write_json, []
def dying(path, obj):
    calls.append(path)
    if len(calls) == 5:  # shard 0 took 3 (prompts, meta, objects); shard 1: meta.json
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, obj)
w._write_json = dying
from hoflow.cli import main
main({args!r})
"""
    r = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == -9, r.stderr
    split_dir = tmp_path / "killed" / "splits" / "train"
    assert any(p.name.startswith(".tmp-shard-00001") for p in split_dir.iterdir())
    st = Store(tmp_path / "killed")  # readers see the committed shard only
    assert len(st.split("train")) == 2 and [s["count"] for s in st.info["shards"]] == [2]
    assert (tmp_path / "killed" / ".lock").is_file()  # stale: its writer is dead
    assert _prepare(root, tmp_path / "killed", "--resume") == 0
    assert not any(p.name.startswith(".tmp-") for p in split_dir.iterdir())
    assert not (tmp_path / "killed" / ".lock").exists()
    _assert_same_store(tmp_path / "full", tmp_path / "killed")
