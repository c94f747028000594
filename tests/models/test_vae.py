"""Inter-VAE (tiny preset): shapes, batch validation, KL vs torch.distributions, masking, the
stop-gradient on z_o, FLOPs vs FlopCounterMode, loss decrease and overfitting two sequences."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch.distributions import Normal, kl_divergence
from torch.utils.flop_counter import FlopCounterMode

from fixtures.mano_fixture import write_fake_mano
from hoflow.config import VAEConfig, get_vae_config, to_dict
from hoflow.errors import InputError
from hoflow.hands.mano import MANO
from hoflow.models import InterVAE, kl_to_standard_normal, vae_losses
from hoflow.models.features import params_from_targets
from hoflow.models.vae.losses import masked_l1
from hoflow.rotations import axis_angle_to_matrix, make_rigid


@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    path = write_fake_mano(tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl", "right", seed=2)
    return MANO.from_pickle(path, flat_hand_mean=True)


def smooth_batch(B: int, N: int, P: int, seed: int = 0) -> dict:
    """Smooth synthetic grasp-and-move sequences in the store's batch format."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s, scale=1.0: torch.randn(*s, generator=g) * scale  # noqa: E731
    t = torch.linspace(0, 1, N)[None, :, None]                          # (1,N,1)
    obj_aa = r(B, 1, 3, scale=0.5) + t * r(B, 1, 3, scale=0.8)
    obj_t = r(B, 1, 3, scale=0.3) + t * r(B, 1, 3, scale=0.15)
    phase = r(B, 1, 45, scale=3.0)
    return {
        "object_pose": make_rigid(axis_angle_to_matrix(obj_aa), obj_t),
        "object_points": r(B, P, 3, scale=0.04),
        "right_global_orient": r(B, 1, 3, scale=0.8) + t * r(B, 1, 3, scale=0.5),
        "right_hand_pose": 0.3 * torch.sin(2 * math.pi * t + phase) + r(B, 1, 45, scale=0.2),
        "right_transl": obj_t + r(B, 1, 3, scale=0.05) + t * r(B, 1, 3, scale=0.03),
        "right_betas": r(B, 10, scale=0.5),
        "object_id": torch.arange(B),
    }


def _model(hand, seed=0, **overrides) -> InterVAE:
    torch.manual_seed(seed)
    return InterVAE(get_vae_config("tiny", **overrides), hand)


def test_shapes_and_deterministic_eval(hand):
    m = _model(hand).eval()
    cfg = m.cfg
    batch = smooth_batch(3, cfg.frames, cfg.num_points)
    mu_o, lv_o, mu_h, lv_h = m.encode(batch)
    for x in (mu_o, lv_o, mu_h, lv_h):
        assert x.shape == (3, cfg.frames // 4, cfg.latent_dim)
    dec = m.decode(mu_o, mu_h)
    assert dec["object"].shape == (3, cfg.frames, 9) and dec["hand"].shape == (3, cfg.frames, 99)
    out1, out2 = m(batch), m(batch)              # eval: z = mu, no sampling
    assert torch.equal(out1.hand, out2.hand) and torch.equal(out1.z_o, mu_o)
    params = params_from_targets(out1.object, out1.hand)
    assert params["hand_pose"].shape == (3, cfg.frames, 45)
    assert params["object_pose"].shape == (3, cfg.frames, 4, 4)


def test_store_style_batch_and_bad_input(hand):
    m = _model(hand).eval()
    batch = smooth_batch(2, 16, 128)
    store = dict(batch)
    pose = store.pop("object_pose")
    store["object_rot"], store["object_transl"] = pose[..., :3, :3], pose[..., :3, 3]
    store["length"] = torch.tensor([16, 10])
    a, b = m(batch), m(store)
    assert torch.equal(a.object, b.object)
    assert b.valid[1, :10].all() and not b.valid[1, 10:].any()
    with pytest.raises(InputError, match="frames: expected a multiple of 4"):
        m(smooth_batch(2, 14, 128))
    bad = dict(batch)
    bad["right_hand_pose"] = bad["right_hand_pose"][..., :30]
    with pytest.raises(InputError, match="right_hand_pose"):
        m(bad)


def test_config_round_trip_and_validation():
    for name in ("tiny", "small", "paper"):
        cfg = get_vae_config(name)
        assert VAEConfig.from_dict(to_dict(cfg)) == cfg
    paper = get_vae_config("paper")
    assert (paper.frame_dim, paper.branch_dim, paper.hidden_dim, paper.latent_dim) == (768, 256, 512, 32)
    assert get_vae_config("small", loss={"w_mesh": 5.0}).loss.w_mesh == 5.0
    with pytest.raises(InputError, match="frames"):
        get_vae_config("tiny", frames=18)
    with pytest.raises(InputError, match="hidden"):
        VAEConfig.from_dict({**to_dict(paper), "hidden": 3})


def test_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu, logvar = torch.randn(2, 5, 8, generator=g), torch.randn(2, 5, 8, generator=g)
    ref = kl_divergence(Normal(mu, torch.exp(0.5 * logvar)), Normal(0.0, 1.0))
    torch.testing.assert_close(kl_to_standard_normal(mu, logvar), ref.mean())
    steps = torch.tensor([[1, 1, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    torch.testing.assert_close(kl_to_standard_normal(mu, logvar, steps),
                               ref.mean(-1)[steps].mean())


def test_masked_l1_ignores_padded_frames():
    g = torch.Generator().manual_seed(1)
    pred, target = torch.randn(2, 8, 9, generator=g), torch.randn(2, 8, 9, generator=g)
    valid = torch.arange(8)[None] < torch.tensor([[8], [5]])
    loss = masked_l1(pred, target, valid)
    pred2 = pred.clone()
    pred2[1, 5:] += 100.0
    assert torch.equal(masked_l1(pred2, target, valid), loss)
    torch.testing.assert_close(loss, (pred - target).abs()[valid].mean())


def test_translation_l2_term_is_the_squared_error_in_decimetres(hand):
    """trans_l2 = mean over valid frames of ((10 dt_hand)^2) + the same for the object
    translation, written out here from the definition; w_trans_l2=0 gives the paper's sum.
    (pad_loss 'mask': the valid frames only; 'hold' is tests/models/test_vae_ablation.py's.)"""
    m = _model(hand, loss={"pad_loss": "mask"}).eval()
    batch = smooth_batch(2, 16, 128, seed=3)
    batch["valid_mask"] = torch.arange(16)[None] < torch.tensor([[16], [9]])
    out = m(batch)
    valid = batch["valid_mask"]
    dh = 10.0 * (out.hand[..., 96:99] - out.features.hand_target[..., 96:99])
    do = 10.0 * (out.object[..., 6:9] - out.features.object[..., 6:9])
    want = dh.square()[valid].mean() + do.square()[valid].mean()
    losses = vae_losses(out, hand, m.cfg.loss)
    torch.testing.assert_close(losses.trans_l2, want)
    paper = vae_losses(out, hand, dataclasses.replace(m.cfg.loss, w_trans_l2=0.0))
    torch.testing.assert_close(losses.total - paper.total, m.cfg.loss.w_trans_l2 * want)


def test_kaiming_init_keeps_resblocks_identity_and_heads_default(hand):
    """init='kaiming': every residual block starts as the identity (zero projection), hidden
    layers have He variance 2 / fan_in, the output heads keep PyTorch's default bound."""
    m = _model(hand, init="kaiming")
    blk = m.hand_decoder.stages[0]["res"][0]
    x = torch.randn(2, blk.conv.in_channels, 8)
    assert torch.equal(blk(x), x)
    big = InterVAE(get_vae_config("small"), hand)
    w = big.hand_decoder.stages[0]["conv"].weight
    fan_in = w.shape[1] * w.shape[2]
    assert abs(w.var().item() * fan_in / 2.0 - 1.0) < 0.05
    head = big.hand_decoder.conv_out.weight
    bound = 1.0 / math.sqrt(head.shape[1] * head.shape[2])    # kaiming_uniform(a=sqrt 5)
    assert head.abs().max() <= bound and head.abs().max() > 0.9 * bound


def test_hand_loss_does_not_reach_object_branch(hand):
    m = _model(hand).train()
    out = m(smooth_batch(2, 16, 128), generator=torch.Generator().manual_seed(0))
    losses = vae_losses(out, hand, m.cfg.loss)
    (losses.pose + losses.trans + losses.mesh).backward()
    for mod in (m.object_encoder, m.object_decoder):
        assert all(p.grad is None or not p.grad.any() for p in mod.parameters())
    assert any(p.grad is not None and p.grad.any() for p in m.hand_decoder.parameters())


def test_params_flops_and_no_hand_buffers_in_state_dict(hand):
    m = _model(hand).eval()
    assert not any(k.startswith("hand") and "model" in k for k in m.state_dict())
    assert all(not k.startswith("hand_model") for k in m.state_dict())
    batch = smooth_batch(1, 16, 128)
    feats, _, _ = m.prepare(batch)
    with FlopCounterMode(display=False) as counter:
        mu_o, _, mu_h, _ = m._encode_features(feats, batch["object_points"], None)
        m.decode(mu_o, mu_h)
    assert counter.get_total_flops() == m.flops_per_sequence(16)
    small = InterVAE(get_vae_config("small"), hand)
    paper = InterVAE(get_vae_config("paper"), hand)
    assert m.num_params() < small.num_params() < paper.num_params()
    assert m.flops_per_sequence(160) < small.flops_per_sequence(160) < paper.flops_per_sequence(160)


def _train(m: InterVAE, batch: dict, steps: int, lr: float) -> list[float]:
    opt = torch.optim.Adam(m.parameters(), lr=lr)
    g = torch.Generator().manual_seed(0)
    history = []
    for _ in range(steps):
        losses = vae_losses(m(batch, generator=g), m.hand_model, m.cfg.loss)
        opt.zero_grad()
        losses.total.backward()
        opt.step()
        history.append(float(losses.total.detach()))
    return history


def test_loss_decreases_over_30_adam_steps(hand):
    m = _model(hand, seed=1).train()
    hist = _train(m, smooth_batch(4, 16, 128, seed=3), steps=30, lr=3e-3)
    # measured: 1.03 -> 0.63 (mean of the first vs last 5 steps)
    assert sum(hist[-5:]) / 5 < 0.75 * sum(hist[:5]) / 5, hist


def _reconstruction_errors_mm(m: InterVAE, batch: dict) -> tuple[float, float]:
    """Mean hand-vertex error (decoded object translation included) and object translation
    error, in mm, with z = mu (scene frame)."""
    m.eval()
    with torch.no_grad():
        out = m(batch)
        B, N = out.valid.shape
        betas = batch["right_betas"][:, None].expand(B, N, 10).reshape(B * N, 10)
        verts = []
        for obj, hand in ((out.object, out.hand), (out.features.object, out.features.hand_target)):
            p = params_from_targets(obj, hand)
            verts.append(m.hand_model(p["global_orient"].reshape(-1, 3), p["hand_pose"].reshape(-1, 45),
                                      p["transl"].reshape(-1, 3), betas).vertices)
        e_v = (verts[0] - verts[1]).norm(dim=-1).mean() * 1000
        e_o = (out.object[..., 6:] - out.features.object[..., 6:]).norm(dim=-1).mean() * 1000
    m.train()
    return float(e_v), float(e_o)


def test_overfits_two_sequences(hand):
    """200 Adam steps (lr 3e-3, cosine) on 2 sequences of 16 frames: measured on this CPU the
    hand-vertex error falls from ~126 mm to ~4.5 mm and the object error from ~100 to ~3 mm
    (PyTorch's default init and the paper's pure-L1 objective: 10.5 / 7.0 mm; default init
    with the L2 translation term: 5.1 / 3.4); the thresholds leave headroom for other BLAS /
    seeds (not a quality claim)."""
    m = _model(hand, seed=0).train()
    batch = smooth_batch(2, 16, 128, seed=5)
    e_v0, e_o0 = _reconstruction_errors_mm(m, batch)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 200)
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        losses = vae_losses(m(batch, generator=g), hand, m.cfg.loss)
        opt.zero_grad()
        losses.total.backward()
        opt.step()
        sched.step()
    e_v, e_o = _reconstruction_errors_mm(m, batch)
    assert e_v0 > 60 and e_o0 > 40, (e_v0, e_o0)
    assert e_v < 10.0 and e_o < 8.0, (e_v, e_o)


def test_bf16_autocast_forward_and_loss(hand):
    """Under CPU bf16 autocast the network runs in bf16 but features and losses stay float32."""
    m = _model(hand).train()
    batch = smooth_batch(2, 16, 128)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(batch, generator=torch.Generator().manual_seed(0))
        losses = vae_losses(out, hand, m.cfg.loss)
    assert out.features.point_maps.dtype == torch.float32
    assert losses.total.dtype == torch.float32 and torch.isfinite(losses.total)
    losses.total.backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)
