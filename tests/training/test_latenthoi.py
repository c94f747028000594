"""R2 of the paper's Table abl_fm: LatentHOI's representation (a per-frame hand-pose VAE for the
finger pose, the global hand and object motion explicit) as a flow variant (issue 18).

References come from the input frames, never from the code's output: the finger pose of the
stored sequences (a left hand mirrored in closed form, axis-angle (x, -y, -z)), and the
scene-frame global motion by closed-form geometry — the object trajectory ``T_0^{-1} T_t``
and the wrist frame of the input hand (posed by the hand model) moved by ``T_0^{-1}``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoflow.checkpoints import GeneratorCheckpoint, RunCheckpoint
from hoflow.config.pose_vae import PoseVAEConfig, get_pose_vae_config
from hoflow.data.sequence import Sequence
from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.models.codec import decode_motion
from hoflow.models.latenthoi import token_dim
from hoflow.training.latenthoi_tokens import (LATENTHOI_FIELD, encode_latenthoi_store,
                                              latenthoi_token_info)
from hoflow.training.pose_vae import load_pose_vae, train_pose_vae

from _tiny_store import F, tiny_sequence, tiny_train_config, write_tiny_store  # noqa: E402

FIT = dict(lr=3e-3, min_lr=3e-4, ema_decay=0.9, batch_size=8, warmup_steps=5)


def _turned_store(path):
    """The tiny store's sequences with each object trajectory turned and moved by a random
    rigid motion (the tiny store's frame-0 object rotation is the identity, which would make
    the 'full' scene frame indistinguishable from 'translation')."""
    import trimesh
    from scipy.spatial.transform import Rotation

    from hoflow.data.sequence import ObjectInfo
    from hoflow.data.store import StoreWriter, record_from_sequence

    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    objs = [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]
    w = StoreWriter(path, dataset="test", frames=F, shard_size=8)
    for k in range(8):
        seq = tiny_sequence(k, objs[k % 2], left=(k == 3))
        G = np.eye(4)
        G[:3, :3] = Rotation.from_rotvec(np.random.default_rng(100 + k).normal(size=3)).as_matrix()
        G[:3, 3] = [0.02 * k, -0.01, 0.03]
        seq.object_pose = (G @ seq.object_pose).astype(np.float32)
        w.add("train" if k < 6 else "test", record_from_sequence(seq))
    w.close()
    return path


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A tiny store (objects turned) and a tiny pose VAE fitted on it for 300 steps (~2 s)."""
    root = tmp_path_factory.mktemp("latenthoi")
    store = _turned_store(root / "store")
    train_pose_vae(store, root / "pv", "tiny", train=tiny_train_config(300, **FIT),
                   progress=False)
    return store, root / "pv" / "last.pt"


def _input_fingers(store, split="train") -> np.ndarray:
    """Every valid frame's finger pose of every hand, as a right hand: (frames, 45)."""
    sp = Store(store).split(split)
    rows = []
    for i in range(len(sp)):
        seq = sp.sequence(i)
        for side, h in seq.hands.items():
            hp = np.asarray(h.hand_pose, np.float64).reshape(-1, 15, 3)
            if side == "left":           # reflection across x = 0: (x, y, z) -> (x, -y, -z)
                hp = hp * np.array([1.0, -1.0, -1.0])
            rows.append(hp.reshape(-1, 45))
    return np.concatenate(rows)


def test_pose_vae_fit_reconstructs_finger_pose(fitted):
    store, ck = fitted
    model, rec = load_pose_vae(ck)
    assert rec["hand"] == "builtin" and rec["config"]["latent_dim"] == 8
    x = _input_fingers(store)
    with torch.no_grad():
        xr = model.decode(model.encode(torch.from_numpy(x).float())[0]).double().numpy()
    err = np.abs(xr - x).mean()
    spread = np.abs(x - x.mean(0)).mean()        # the error of predicting the mean pose
    # measured (shared 2-core machine): err 0.004 rad, spread 0.066 rad, max 0.03 rad
    assert err < 0.25 * spread and err < 0.015, (err, spread)
    assert np.abs(xr - x).max() < 0.1


def test_r2_tokens_decode_the_input_global_motion_exactly(fitted):
    store, ck = fitted
    shapes = encode_latenthoi_store(store, ck, progress=False, force=True)
    assert shapes["train"] == (6, F // 4, token_dim(8)) == (6, 4, 208)
    info = latenthoi_token_info(store)
    assert info["frame"] == "full" and info["latent_dim"] == 8 and info["hand"] == "builtin"
    model, _ = load_pose_vae(ck)
    sp = Store(store).split("train")
    tok = torch.from_numpy(sp.batch(np.arange(len(sp)), [LATENTHOI_FIELD])[LATENTHOI_FIELD])
    dec = decode_motion(tok, model, ("right", "left"))      # the pipeline's dispatch
    hands = {s: load_hand("builtin", side=s) for s in ("right", "left")}
    checked = {"right": 0, "left": 0}
    for i in range(len(sp)):
        seq: Sequence = sp.sequence(i)
        T = seq.object_pose.astype(np.float64)                              # (F, 4, 4)
        A = np.linalg.inv(T[0])
        assert np.abs(A[:3, :3] - np.eye(3)).max() > 0.1        # a real turn of the scene
        np.testing.assert_allclose(dec["object_pose"][i].double().numpy(), A @ T, atol=1e-5)
        for side, h in seq.hands.items():
            _, jt = hands[side].kinematics(torch.from_numpy(h.global_orient).float(),
                                           torch.from_numpy(h.hand_pose).float(),
                                           torch.from_numpy(h.transl).float())
            want = A @ jt[:, 0].double().numpy()                 # the input wrist frame, moved
            d = dec[side]
            _, jd = hands[side].kinematics(d["global_orient"][i], d["hand_pose"][i],
                                           d["transl"][i])
            np.testing.assert_allclose(jd[:, 0].double().numpy(), want, atol=1e-5)
            fingers = np.asarray(h.hand_pose, np.float64)
            assert np.abs(d["hand_pose"][i].double().numpy() - fingers).mean() < 0.015
            checked[side] += 1
    assert checked == {"right": 6, "left": 1}      # the store's one two-hand sequence


def test_r2_flow_run_needs_its_pose_vae(fitted, tmp_path):
    from hoflow.training.flow import train_flow

    store, ck = fitted
    encode_latenthoi_store(store, ck, progress=False, force=True)
    with pytest.raises(InputError, match="--vae"):
        train_flow(store, None, tmp_path / "nv", "tiny", train=tiny_train_config(1),
                   overrides={"variant": "latenthoi"}, progress=False)
    train_pose_vae(store, tmp_path / "other", "tiny", train=tiny_train_config(1, seed=5),
                   progress=False)
    with pytest.raises(InputError, match="fingerprint"):
        train_flow(store, tmp_path / "other" / "last.pt", tmp_path / "bad", "tiny",
                   train=tiny_train_config(1), overrides={"variant": "latenthoi"},
                   progress=False)
    assert not (tmp_path / "bad" / "last.pt").exists()


def test_pose_vae_run_resumes_exactly(fitted, tmp_path):
    """A run resumed from its step-2 snapshot ends with the uninterrupted run's weights."""
    import shutil

    store, _ = fitted
    train_pose_vae(store, tmp_path / "full", "tiny", progress=False,
                   train=tiny_train_config(4, keep_every=2))
    (tmp_path / "res").mkdir()
    shutil.copy(tmp_path / "full" / "step_0000002.pt", tmp_path / "res" / "last.pt")
    t = train_pose_vae(store, tmp_path / "res", "tiny", progress=False, resume=True,
                       train=tiny_train_config(4, keep_every=2))
    assert t.state.step == 4
    a = RunCheckpoint.from_file(tmp_path / "full" / "last.pt")
    b = RunCheckpoint.from_file(tmp_path / "res" / "last.pt")
    assert a.kind == b.kind == "pose-vae" and a.model.keys() == b.model.keys()
    assert all(torch.equal(a.model[k], b.model[k]) for k in a.model)
    lines = (tmp_path / "res" / "log.csv").read_text().strip().splitlines()
    assert [ln.split(",")[0] for ln in lines[1:]] == ["3", "4"]


def test_pose_vae_config_is_strict():
    assert get_pose_vae_config("tiny").latent_dim == 8
    assert get_pose_vae_config("small", {"latent_dim": 12}).latent_dim == 12
    with pytest.raises(InputError, match="latent_dim"):
        get_pose_vae_config("small", {"latent_dim": 0})
    with pytest.raises(InputError, match="'hiden'"):
        PoseVAEConfig.from_dict({"hiden": 3})
    with pytest.raises(InputError, match="--preset"):
        get_pose_vae_config("paper")


@pytest.mark.slow
def test_r2_end_to_end_through_the_cli(tmp_path):
    """train pose-vae -> encode -> train flow --variant latenthoi -> sample -> evaluate, and
    the inference-only bundle of the run generates the same motion (< 30 s)."""
    from hoflow.cli import main
    from hoflow.pipeline import Pipeline
    from hoflow.training.bundle import bundle

    store = write_tiny_store(tmp_path / "store")
    fast = ["--device", "cpu", "--no-progress", "--batch-size", "4", "--preset", "tiny"]
    assert main(["train", "pose-vae", "--data", str(store), "--out", str(tmp_path / "pv"),
                 "--max-steps", "20", *fast]) == 0
    assert main(["encode", "--checkpoint", str(tmp_path / "pv" / "last.pt"), "--data",
                 str(store), "--no-progress"]) == 0
    assert main(["train", "flow", "--variant", "latenthoi", "--vae",
                 str(tmp_path / "pv" / "last.pt"), "--data", str(store), "--out",
                 str(tmp_path / "r2"), "--max-steps", "3", *fast]) == 0
    run = RunCheckpoint.from_file(tmp_path / "r2" / "last.pt")
    assert run.extra["latenthoi_tokens"]["latent_dim"] == 8
    gen = GeneratorCheckpoint.from_run(run)
    assert gen.vae is None and gen.pose_vae["config"]["latent_dim"] == 8
    assert gen.flow_config.variant == "latenthoi" and gen.flow_config.token_dim == 208
    out = tmp_path / "samples"
    assert main(["sample", "--checkpoint", str(tmp_path / "r2" / "last.pt"), "--data",
                 str(store), "--split", "test", "--num-samples", "2", "--max-pairs", "1",
                 "--no-view", "--no-metrics", "--no-refine", "--device", "cpu", "--out",
                 str(out)]) == 0
    files = sorted(out.glob("*.npz"))
    assert len(files) == 2
    seq = Sequence.load(files[0])
    assert seq.num_frames == F and "right" in seq.hands
    R = seq.object_pose[:, :3, :3].astype(np.float64)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-5)
    for h in seq.hands.values():
        assert h.hand_pose.shape == (F, 45) and np.isfinite(h.hand_pose).all()
        assert np.isfinite(h.transl).all() and np.isfinite(h.global_orient).all()
    assert main(["evaluate", str(out), "--out", str(tmp_path / "eval.json"),
                 "--no-progress"]) == 0
    packed = bundle(tmp_path / "r2" / "last.pt", tmp_path / "bundle.pt")
    a = Pipeline.from_pretrained(tmp_path / "r2" / "last.pt", device="cpu").generate(
        "lift the box", (seq.object.vertices, seq.object.faces), seed=3, refine=False)[0]
    b = Pipeline.from_pretrained(packed, device="cpu").generate(
        "lift the box", (seq.object.vertices, seq.object.faces), seed=3, refine=False)[0]
    # float16 bundle weights: the same motion up to weight rounding
    assert np.abs(a.object_pose - b.object_pose).max() < 1e-2
