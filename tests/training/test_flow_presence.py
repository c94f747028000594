"""Which hands a generated sample has (issue 15): the flow stage on mixed hand sets trains a
presence head and neutral absent slots ("predicted"); on one hand set it trains exactly as
before ("fixed"). A tiny model on a tiny store of right-only, left-only and two-hand
sequences (hash text encoder) then generates a left hand for "... with your left hand" and two
hands for "... with both hands".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from _tiny_store import F, tiny_sequence, tiny_train_config

from hoflow.data.sequence import ObjectInfo
from hoflow.data.store import Store, StoreWriter, record_from_sequence

PROMPTS = {"right": "lift the {} with your right hand", "left": "lift the {} with your left hand",
           "both": "lift the {} with both hands"}
SETS = {"right": {"right"}, "left": {"left"}, "both": {"right", "left"}}


def _objects():
    import trimesh
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    return [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]


def _write(path, kinds, test: int = 2):
    """A store with one train sequence per entry of ``kinds`` ('right' | 'left' | 'both')."""
    objs = _objects()
    w = StoreWriter(path, dataset="test", frames=F, shard_size=16)
    for k, kind in enumerate(kinds):
        obj = objs[k % 2]
        s = tiny_sequence(k, obj, left=kind != "right")
        if kind == "left":
            s = replace(s, hands={"left": s.hands["left"]})
        w.add("train", record_from_sequence(replace(s, text=PROMPTS[kind].format(obj.name))))
    for k in range(test):
        w.add("test", record_from_sequence(tiny_sequence(100 + k, objs[k % 2])))
    w.close()
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A mixed store (6 x right, left, both) and a right-only one, each with a 2-step VAE's
    tokens."""
    from hoflow.training.vae import encode_store, load_vae, train_vae

    root = tmp_path_factory.mktemp("presence")
    mixed = _write(root / "mixed", ["right", "left", "both"] * 6)
    right = _write(root / "right", ["right"] * 6)
    train_vae(mixed, root / "vae", "tiny", train=tiny_train_config(), progress=False)
    vae = load_vae(root / "vae" / "last.pt")
    for store in (mixed, right):
        encode_store(vae, store, progress=False)
    return root


def test_presence_rule_items_and_statistics(runs):
    """Per-slot token statistics over the sequences that have the hand (numpy reference) and
    absent slots at the neutral 0 in the batches, with the presence flags."""
    from hoflow.training.flow import FlowItems, mixed_hands, store_presence, token_stats
    from hoflow.training.vae import TOKEN_FIELD

    store = Store(runs / "mixed")
    pres = store_presence(store)
    assert pres.tolist() == [[True, False], [False, True], [True, True]] * 6
    assert mixed_hands(pres) and not mixed_hands(store_presence(Store(runs / "right")))
    assert not mixed_hands(np.ones((3, 2), bool))                       # all two-handed
    tok = store.split("train").batch(np.arange(18), [TOKEN_FIELD])[TOKEN_FIELD]
    tok = tok.astype(np.float64)
    h = tok.shape[-1] // 2
    mean, std = token_stats(store, presence=pres)
    right, left = tok[pres[:, 0]][..., :h], tok[pres[:, 1]][..., h:]
    np.testing.assert_allclose(mean, np.concatenate([right.mean((0, 1)), left.mean((0, 1))]),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, np.maximum(np.concatenate([right.std((0, 1)),
                                                               left.std((0, 1))]), 1e-4),
                               rtol=1e-5, atol=1e-6)
    items = FlowItems(store, "train", "hash", mean, std, presence=pres)
    b = items.__getitems__([0, 1, 2])
    assert b["presence"].tolist() == [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
    assert (b["tokens"][0, :, h:] == 0).all() and (b["tokens"][1, :, :h] == 0).all()
    want = (torch.from_numpy(tok[2]).float() - torch.from_numpy(mean)) / torch.from_numpy(std)
    torch.testing.assert_close(b["tokens"][2], want)
    assert "presence" not in FlowItems(store, "train", "hash", mean, std).__getitems__([0])


@pytest.mark.slow
def test_tiny_model_generates_the_prompted_hands(runs):
    from hoflow.checkpoints import GeneratorCheckpoint
    from hoflow.config import RefineConfig
    from hoflow.errors import InputError
    from hoflow.pipeline import Pipeline
    from hoflow.training.flow import train_flow

    t = train_flow(runs / "mixed", runs / "vae" / "last.pt", runs / "flow", "tiny",
                   train=tiny_train_config(150, lr=3e-3, min_lr=3e-4, batch_size=9,
                                           ema_decay=0.9), progress=False)
    bce = [h["presence_bce"] for h in t.state.history]
    assert bce[-1] < 0.1 * bce[0], bce[::15]          # the presence head learned the prompts
    ck = GeneratorCheckpoint.from_file(runs / "flow" / "last.pt")
    assert ck.hand_presence == "predicted" and ck.hands == ["right", "left"]
    assert ck.flow_config.presence_head

    pipe = Pipeline.from_pretrained(runs / "flow" / "last.pt", device="cpu")
    box = _objects()[0]
    kinds = ("left", "both", "right")
    rows = pipe.generate_many([(PROMPTS[k].format("box"), box) for k in kinds], num_samples=2,
                              seed=1, refine=False)
    for kind, row in zip(kinds, rows):
        for s in row:
            assert set(s.hands) == SETS[kind], (kind, s.metadata["hand_presence"])
            meta = s.metadata["hand_presence"]
            assert meta["source"] == "predicted"
            assert [meta[x] > 0.5 for x in ("right", "left")] == [x in SETS[kind]
                                                                  for x in ("right", "left")]
            R = s.object_pose[:, :3, :3]
            np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.tile(np.eye(3), (F, 1, 1)),
                                       atol=1e-4)
            for h in s.hands.values():
                assert np.isfinite(h.transl).all() and np.abs(h.transl).max() < 1.0
    # the left-only samples round-trip through a motion file as a left hand
    back = type(rows[0][0]).load(rows[0][0].save(runs / "left.npz"))
    assert list(back.hands) == ["left"] and back.metadata["hand_presence"]["left"] > 0.5

    # the user overrides; a side the checkpoint cannot make is refused
    both = pipe.generate("lift the box with your left hand", box, seed=1, refine=False,
                         hands="both")
    assert set(both[0].hands) == {"right", "left"}
    assert both[0].metadata["hand_presence"]["source"] == "user"
    with pytest.raises(InputError, match="--hands"):
        pipe.generate("lift the box", box, hands="three")

    # refinement of a batch mixing one- and two-hand sequences keeps each one's hands
    mixed = [rows[0][0], rows[1][0], rows[2][0]]
    out = pipe.refine(mixed, RefineConfig(iterations=3))
    for a, r in zip(mixed, out):
        assert set(r.sequence.hands) == set(a.hands)
        for side in a.hands:
            assert np.abs(r.sequence.hands[side].transl - a.hands[side].transl).max() < 0.03


def test_right_only_run_is_fixed_and_decodes_as_before(runs):
    """One hand set: no presence head is built, the checkpoint keeps the old layout (no
    hand_presence key), and the pipeline's samples are the sampler's tokens decoded with the
    checkpoint's hands, bit for bit (the decoding of earlier versions)."""
    from hoflow.checkpoints import GeneratorCheckpoint, RunCheckpoint
    from hoflow.models.codec import decode_motion
    from hoflow.pipeline import Pipeline
    from hoflow.training.flow import train_flow

    t = train_flow(runs / "right", runs / "vae" / "last.pt", runs / "flow_r", "tiny",
                   train=tiny_train_config(3), progress=False)
    assert t.model.presence is None and not t.model.cfg.presence_head
    assert not any(k.startswith("presence.") for k in t.model.state_dict())
    run = RunCheckpoint.from_file(runs / "flow_r" / "last.pt")
    assert "hand_presence" not in run.config and run.config["hands"] == ["right"]
    assert GeneratorCheckpoint.from_run(run).hand_presence == "fixed"

    pipe = Pipeline.from_pretrained(runs / "flow_r" / "last.pt", device="cpu")
    box = _objects()[0]
    seqs = pipe.generate("lift the box", box, num_samples=2, seed=5, refine=False)
    # the reference: Pipeline._sample_raw's sampler call and the decoding with hands=("right",)
    c = pipe.cfg
    noise, orders = [], []
    for k in range(2):
        g = torch.Generator().manual_seed(5 + k)
        noise.append(torch.randn(c.num_tokens, c.token_dim, generator=g))
        orders.append(torch.argsort(torch.rand(c.num_tokens, generator=g)))
    from hoflow.geometry.bps import bps_encode
    from hoflow.models.flow.conditioning import get_text_encoder
    obj = pipe.prepare_object(box)
    e_text = get_text_encoder(c.text_encoder).encode(["lift the box"] * 2)
    e_bps = torch.from_numpy(bps_encode(np.stack([obj.points] * 2)))
    out = pipe.sampler("fp32").sample(e_text, e_bps, iterations=c.iterations, cfg=c.cfg,
                                      solver=c.solver, steps=c.ode_steps,
                                      noise=torch.stack(noise), orders=torch.stack(orders),
                                      num_tokens=c.num_tokens)
    dec = decode_motion(out.tokens.float() * pipe.std + pipe.mean, pipe.vae, ("right",))
    for i, s in enumerate(seqs):
        assert list(s.hands) == ["right"]
        assert s.metadata["hand_presence"] == {"right": 1.0, "left": 0.0, "source": "fixed"}
        np.testing.assert_array_equal(s.object_pose, dec["object_pose"][i].numpy())
        for k in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_array_equal(getattr(s.hands["right"], k), dec["right"][k][i].numpy())
    from hoflow.errors import InputError
    with pytest.raises(InputError, match="sides this checkpoint generates"):
        pipe.generate("lift the box", box, hands="left", refine=False)
