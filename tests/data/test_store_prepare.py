"""`hoflow data prepare` into a store: resume after a crash or a SIGKILL, parallel workers,
held-out objects, overwrite refusal, and every dataset's fixtures through the store.

References are independent of the store code: the source Sequences and loaders themselves
(helpers shared with :mod:`test_store`).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from hoflow.cli import main
from hoflow.data.sequence import Sequence
from hoflow.data.store import Store, StoreWriter
from hoflow.errors import InputError, OutputExistsError
from test_store import F, SHARED, _pad, _sequences
from _paths import REPO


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
    import hoflow.data.store.writer as sw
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
    real_json = sw.write_json

    def failing_json(path, obj):
        raise OSError("disk full (simulated)")
    monkeypatch.setattr(sw, "write_json", failing_json)
    assert _prepare(root, tmp_path / "part", "--resume") == 1
    monkeypatch.setattr(sw, "write_json", real_json)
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
    from fixtures import datasets as FX
    from fixtures.mano_fixture import write_fake_mano_dir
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
import hoflow.data.store.writer as w
real, calls = w.write_json, []
def dying(path, obj):
    calls.append(path)
    if len(calls) == 5:  # shard 0 took 3 (prompts, meta, objects); shard 1: meta.json
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, obj)
w.write_json = dying
from hoflow.cli import main
main({args!r})
"""
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO,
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
