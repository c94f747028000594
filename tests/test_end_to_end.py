"""The whole chain on tiny presets: store -> train VAE -> evaluate -> encode -> train flow ->
Pipeline.generate -> motion files, and the CLI commands that wrap it."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.cli import main
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.store import Store, StoreWriter, record_from_sequence
from hoflow.config import TrainConfig

F = 16


def _seq(k, obj, left=False):
    rng = np.random.default_rng(k)
    n = F
    t = np.linspace(0, 1, n)[:, None]
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, :3, :3] = Rotation.from_rotvec(t * rng.normal(size=3) * 0.5).as_matrix()
    pose[:, :3, 3] = t * rng.normal(size=3) * 0.1 + np.array([0, 0, 0.05])

    def hand(sign):
        go = np.tile(rng.normal(size=3) * 0.3, (n, 1))
        hp = np.tile(np.abs(rng.normal(size=45)) * 0.2, (n, 1)) * t
        tr = pose[:, :3, 3] + np.array([sign * 0.08, 0.0, 0.02]) - np.array([0.0957, 0.0064,
                                                                             0.0062])
        return HandParams(go, hp, tr, hand_model="builtin")
    hands = {"right": hand(1.0)}
    if left:
        hands["left"] = hand(-1.0)
    return Sequence(fps=20.0, text=("lift the " if k % 2 else "pass the ") + obj.name,
                    object=obj, object_pose=pose, hands=hands)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    objs = [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]
    w = StoreWriter(root / "store", dataset="test", frames=F, shard_size=8)
    for k in range(8):
        w.add("train", record_from_sequence(_seq(k, objs[k % 2], left=(k == 3))))
    for k in range(8, 10):
        w.add("test", record_from_sequence(_seq(k, objs[k % 2])))
    w.close()
    box.export(root / "box.obj")
    return root


def _tc(steps):
    return TrainConfig(max_steps=steps, batch_size=4, lr=1e-3, min_lr=1e-4, warmup_steps=2,
                       ckpt_every=steps, log_every=1, device="cpu")


@pytest.mark.slow
def test_chain_tiny(store):
    from hoflow.pipeline import Pipeline
    from hoflow.training.flow import train_flow
    from hoflow.training.vae import encode_store, evaluate_vae, load_vae, train_vae

    data = store / "store"
    t = train_vae(data, store / "vae", "tiny", train=_tc(6), progress=False)
    hist = [h["loss"] for h in t.state.history]
    assert np.isfinite(hist).all()
    vae = load_vae(store / "vae" / "last.pt")
    res = evaluate_vae(vae, data, "test", progress=False)
    for k in ("E_v_mm", "E_j_mm", "E_o_mm", "CD_o_cm2"):
        assert np.isfinite(res[k]) and res[k] >= 0, k
    shapes = encode_store(vae, data, progress=False)
    assert shapes["train"] == (8, F // 4, 4 * vae.cfg.latent_dim)
    tok = Store(data).split("train").batch(np.arange(8), ["tokens"])["tokens"]
    # single-hand items duplicate right into left; the bimanual item (k=3) does not
    h = 2 * vae.cfg.latent_dim
    np.testing.assert_array_equal(tok[0, :, :h], tok[0, :, h:])
    assert not np.allclose(tok[3, :, :h], tok[3, :, h:])
    train_flow(data, store / "vae" / "last.pt", store / "flow", "tiny", train=_tc(6),
               progress=False)
    pipe = Pipeline.from_pretrained(store / "flow" / "last.pt", device="cpu")
    box = trimesh.load(store / "box.obj")
    seqs = pipe.generate("lift the box", (box.vertices, box.faces), num_samples=2, seed=3)
    assert len(seqs) == 2 and seqs[0].num_frames == F and "right" in seqs[0].hands
    again = pipe.generate("lift the box", (box.vertices, box.faces), num_samples=2, seed=3)
    np.testing.assert_array_equal(seqs[1].hands["right"].hand_pose,
                                  again[1].hands["right"].hand_pose)   # seeded
    assert not np.allclose(seqs[0].hands["right"].hand_pose, seqs[1].hands["right"].hand_pose)
    p = seqs[0].save(store / "s0.npz")
    back = Sequence.load(p)
    np.testing.assert_array_equal(back.object_pose, seqs[0].object_pose)
    R = back.object_pose[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.tile(np.eye(3), (F, 1, 1)),
                               atol=1e-4)

    # the CLI around it: generate, refuse to overwrite, evaluate-vae, sample
    out = store / "gen"
    args = ["generate", "--checkpoint", str(store / "flow" / "last.pt"), "--text",
            "lift the box", "--object", str(store / "box.obj"), "--out", str(out),
            "--num-samples", "2", "--no-view"]
    assert main(args) == 0
    assert sorted(f.name for f in out.glob("*.npz")) == ["lift_the_box_box_0.npz",
                                                          "lift_the_box_box_1.npz"]
    assert (out / "metrics.json").is_file()
    assert main(args) == 2                                   # exists, no --force
    assert main(args + ["--force"]) == 0
    assert main(["evaluate-vae", "--checkpoint", str(store / "vae" / "last.pt"),
                 "--data", str(data), "--out", str(store / "vae_eval.json")]) == 0
    assert main(["sample", "--checkpoint", str(store / "flow" / "last.pt"), "--data",
                 str(data), "--out", str(store / "samples"), "--num-samples", "1",
                 "--no-view", "--no-metrics"]) == 0
    assert len(list((store / "samples").glob("*.npz"))) == 2   # two distinct test pairs


def test_generate_rejects_bad_input(store, tmp_path, capsys):
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    assert main(["generate", "--text", "lift it", "--object", str(empty), "--checkpoint",
                 str(store / "missing.pt"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "missing.pt" in err and "Traceback" not in err
    assert main(["generate", "--text", "  ", "--object", str(store / "box.obj")]) == 2
    bad = tmp_path / "p.csv"
    bad.write_text("text,mesh\nlift the box,%s\n,%s\nlift it,nope.obj\n" % (
        store / "box.obj", store / "box.obj"))
    from hoflow.commands._prompts import read_prompt_file
    from hoflow.errors import InputError
    with pytest.raises(InputError, match="row 3"):
        read_prompt_file(str(bad), skip_bad=False)
    rows = read_prompt_file(str(bad), skip_bad=True)
    assert rows == [("lift the box", str(store / "box.obj"))]
    assert "row 4" in capsys.readouterr().err


@pytest.mark.slow
def test_ablation_variants_pose_and_parallel(store):
    """R1 (pose-space tokens, no VAE) and R3 (parallel) run through the same code paths."""
    from hoflow.pipeline import Pipeline
    from hoflow.training.flow import train_flow
    from hoflow.models.codec import FRAME_DIM, decode_pose_tokens, pose_targets
    from hoflow.training.pose_tokens import encode_pose_store

    data = store / "store"
    shapes = encode_pose_store(data, force=True, progress=False, frame="translation")
    assert shapes["train"] == (8, F // 4, 4 * 2 * FRAME_DIM)
    # decoding pose tokens gives back the (scene-frame) motion exactly (the 'translation'
    # frame here; the default 'full' frame: tests/training/test_pose_frame.py)
    from hoflow.training.hand_items import HandItems
    b = HandItems(Store(data), "train").__getitems__([0])
    tok = torch.from_numpy(Store(data).split("train").batch([0], ["pose_tokens"])["pose_tokens"])
    dec = decode_pose_tokens(tok)
    t0 = b["object_transl"][:, :1]
    torch.testing.assert_close(dec["object_pose"][..., :3, 3], b["object_transl"] - t0,
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(dec["right"]["transl"], b["right_transl"] - t0, atol=1e-5,
                               rtol=0)
    assert pose_targets(b).shape == (1, F, FRAME_DIM)
    train_flow(data, None, store / "r1", "tiny", train=_tc(4), overrides={"variant": "pose"},
               progress=False)
    seq = Pipeline.from_pretrained(store / "r1" / "last.pt").generate(
        "lift the box", str(store / "box.obj"))[0]
    assert seq.num_frames == F and seq.hands["right"].hand_pose.shape == (F, 45)
    # a pose run that was given a VAE anyway still decodes its tokens as poses
    train_flow(data, store / "vae" / "last.pt", store / "r1v", "tiny", train=_tc(4),
               overrides={"variant": "pose"}, progress=False)
    seq_v = Pipeline.from_pretrained(store / "r1v" / "last.pt").generate(
        "lift the box", str(store / "box.obj"))[0]
    assert seq_v.num_frames == F and seq_v.hands["right"].hand_pose.shape == (F, 45)
    train_flow(data, store / "vae" / "last.pt", store / "r3", "tiny", train=_tc(4),
               overrides={"variant": "parallel"}, progress=False)
    pipe = Pipeline.from_pretrained(store / "r3" / "last.pt")
    assert pipe.cfg.iterations == 1
    pipe.generate("lift the box", str(store / "box.obj"))
    assert pipe.last_stats.head_rows == F // 4 * 2 * 2 * pipe.cfg.ode_steps  # one iteration


@pytest.mark.slow
def test_bundle_is_small_and_generates_like_the_run(store):
    from hoflow.pipeline import Pipeline
    from hoflow.training.bundle import bundle

    src = store / "flow" / "last.pt"
    if not src.exists():
        pytest.skip("needs test_chain_tiny's flow run")
    out = bundle(src, store / "bundle.pt")
    assert out.stat().st_size < src.stat().st_size
    a = Pipeline.from_pretrained(src).generate("lift the box", str(store / "box.obj"), seed=1)
    b = Pipeline.from_pretrained(out).generate("lift the box", str(store / "box.obj"), seed=1)
    # float16 storage: same motion up to weight rounding. The rounding (~5e-4 relative) is
    # amplified by 18 sampling iterations differently by each tiny training run (thread count
    # changes the run): a few mm at a single frame, sub-mm on average.
    diff = np.abs(a[0].object_pose - b[0].object_pose)
    assert diff.mean() < 1e-3 and diff.max() < 1e-2, (diff.mean(), diff.max())
