"""Issue 18 on Inter-VAE: supervised padding (``loss.pad_loss``) and the ablation switches of
the paper's Table abl_vae (``object_kinematics``, ``hand_kinematics``, ``separate_latents``).

References: the loss over a constructed output that is exact except on the padded frames is
``delta * 60 / 160`` per term (closed form); the ablated descriptor blocks are compared with
scipy's rotation vector and with zero; a both-off model's frame feature cannot depend on time
(the canonical points are all it sees)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.utils.flop_counter import FlopCounterMode

from hoflow.commands._train_args import parse_overrides
from hoflow.config import VAEConfig, get_vae_config, to_dict
from hoflow.errors import InputError
from hoflow.models.features import (POINT_DIM, POINT_JOINTS, POINT_ROOT_REL, POINT_WORLD,
                                    encoder_inputs)
from hoflow.models.vae import build_vae, kl_to_standard_normal, vae_losses
from hoflow.models.vae.model import VAEOutput
from hoflow.rotations import axis_angle_to_matrix, make_rigid


def padded_batch(N: int, n: int, B: int = 1, P: int = 128, seed: int = 0) -> dict:
    """B sequences moving for n frames, then padded to N by repeating frame n-1 (as the store
    pads), with ``valid_mask`` = the first n frames."""
    g = torch.Generator().manual_seed(seed)
    t = (torch.arange(N).clamp(max=n - 1) / (n - 1))[None, :, None]
    tr = t * torch.randn(B, 1, 3, generator=g) * 0.1
    rot = axis_angle_to_matrix(t * torch.randn(B, 1, 3, generator=g) * 0.5)
    return {"object_pose": make_rigid(rot, tr),
            "object_points": torch.randn(B, P, 3, generator=g) * 0.04,
            "right_global_orient": (0.3 + 0.4 * t).expand(B, N, 3).clone(),
            "right_hand_pose": (0.3 * t).expand(B, N, 45).clone(),
            "right_transl": tr + 0.05, "right_betas": torch.zeros(B, 10),
            "object_id": torch.arange(B), "valid_mask": (torch.arange(N) < n)[None].expand(B, N)}


# ------------------------------------------------------------------------------ padding
@pytest.mark.parametrize("pad_loss", ["hold", "mask"])
def test_loss_covers_the_padded_frames_100_to_159(pad_loss):
    """A 100-frame sequence padded to 160: an output exact on frames 0-99 and off by delta on
    100-159 costs delta * 60/160 per L1 term under 'hold', nothing under 'mask'."""
    cfg = get_vae_config("tiny", frames=160, loss={"pad_loss": pad_loss})
    m = build_vae(cfg).eval()
    out = m(padded_batch(160, 100))
    f, delta = out.features, 0.01
    hand, obj = f.hand_target.clone(), f.object.clone()
    hand[:, 100:] += delta
    obj[:, 100:] += delta
    exact = dataclasses.replace(out, hand=hand, object=obj)
    L = vae_losses(exact, m.hand_model, cfg.loss)
    want = delta * 60 / 160 if pad_loss == "hold" else 0.0
    for term in (L.pose, L.trans, L.obj_rot, L.obj_trans):
        assert math.isclose(float(term), want, rel_tol=1e-4, abs_tol=1e-7), (term, want)
    # the tail hands differ only there (float round trip 6D -> axis-angle -> mesh: ~1e-8 m)
    assert (float(L.mesh) > 1e-4) if pad_loss == "hold" else (float(L.mesh) < 1e-6), L.mesh
    # KL: every latent step under 'hold', the 25 steps holding a valid frame under 'mask'
    steps = slice(None) if pad_loss == "hold" else slice(0, 25)
    want_kl = kl_to_standard_normal(out.mu_o[:, steps], out.logvar_o[:, steps])
    torch.testing.assert_close(L.kl_o, want_kl)


def test_pad_loss_default_options_and_old_configs():
    assert get_vae_config("small").loss.pad_loss == "hold"
    assert get_vae_config("paper-exact").loss.pad_loss == "hold"
    old = to_dict(get_vae_config("small"))
    del old["loss"]["pad_loss"]
    for key in ("object_kinematics", "hand_kinematics", "separate_latents"):
        del old[key]
    cfg = VAEConfig.from_dict(old)    # a checkpoint written before these fields
    assert cfg.loss.pad_loss == "mask"                 # trained masked: keeps its objective
    assert cfg.object_kinematics and cfg.hand_kinematics and cfg.separate_latents
    assert VAEConfig.from_dict(to_dict(get_vae_config("small"))).loss.pad_loss == "hold"
    over = parse_overrides(['loss.pad_loss="mask"', "object_kinematics=false",
                            "hand_kinematics=false", "separate_latents=false"])
    cfg = get_vae_config("tiny", **over)               # reachable by --set
    assert (cfg.loss.pad_loss, cfg.object_kinematics, cfg.hand_kinematics,
            cfg.separate_latents) == ("mask", False, False, False)
    with pytest.raises(InputError, match="pad_loss"):
        get_vae_config("tiny", loss={"pad_loss": "zeros"})


def _train_tail(pad_loss: str, steps: int, N: int = 40, n: int = 24) -> tuple[float, float]:
    """Train a tiny VAE (features computed once; no mesh term, which only costs time here) on
    one n-frame sequence padded to N; return the decoded tail's net displacement over its
    N-n frames and the live part's over the same span (translations of object + hand, mm)."""
    cfg = get_vae_config("tiny", frames=N, loss={"w_mesh": 0.0, "pad_loss": pad_loss})
    torch.manual_seed(0)
    m = build_vae(cfg).train()
    b = padded_batch(N, n)
    feats, valid, betas = m.prepare(b)
    opt = torch.optim.Adam(m.parameters(), 5e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        mu_o, lv_o, mu_h, lv_h = m._encode_features(feats, b["object_points"], b["object_id"])
        z_o, z_h = m.reparameterize(mu_o, lv_o, gen), m.reparameterize(mu_h, lv_h, gen)
        d = m.decode(z_o, z_h)
        out = VAEOutput(d["object"], d["hand"], mu_o, lv_o, mu_h, lv_h, z_o, z_h, feats, valid,
                        betas)
        loss = vae_losses(out, m.hand_model, cfg.loss).total
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        mu_o, _, mu_h, _ = m._encode_features(feats, b["object_points"], b["object_id"])
        d = m.decode(mu_o, mu_h)
    x = torch.cat([d["object"][..., 6:9], d["hand"][..., 96:99]], dim=-1)[0]   # (N, 6) m
    span = N - n
    tail = float((x[N - 1] - x[n]).norm()) * 1000
    live = float((x[n - 1] - x[n - 1 - span]).norm()) * 1000
    return tail, live


@pytest.mark.slow
def test_trained_tail_is_a_still_hold_not_a_drift():
    """A 24-frame motion padded to 40 frames (the 100 -> 160 case at a quarter of the cost).
    Measured (200 steps 'hold', 30 'mask'): the 'hold' tail moves 4 mm net over its 16
    frames while the motion covers 178 mm over 16 frames; the 'mask' tail, unsupervised, keeps
    going (177 mm against 144 mm live: drift). Frame-to-frame jitter of a barely trained tiny model (a few mm)
    is not what is measured: the net displacement over the tail is."""
    tail, live = _train_tail("hold", 200)
    assert live > 100 and tail < 0.1 * live, (tail, live)
    tail_m, live_m = _train_tail("mask", 30)
    assert tail_m > 0.5 * live_m, (tail_m, live_m)


# ------------------------------------------------------------------------------ ablations
def _features(cfg_name="tiny", **over):
    cfg = get_vae_config(cfg_name, **over)
    m = build_vae(cfg).eval()
    b = padded_batch(cfg.frames, cfg.frames, B=2, P=cfg.num_points, seed=3)
    b["right_global_orient"] = b["right_global_orient"] + torch.linspace(
        0, 1, cfg.frames)[None, :, None]       # the hand moves relative to the object
    feats, _, _ = m.prepare(b)
    return m, b, feats


def test_switches_off_zero_exactly_their_blocks():
    _, _, f = _features()
    M, c, obj, hand = encoder_inputs(f)                      # defaults: untouched tensors
    assert M is f.point_maps and c is f.point_offsets and obj is f.object and hand is f.hand
    M, c, obj, hand = encoder_inputs(f, object_kinematics=False)
    assert not M[:, :, POINT_WORLD].any() and not c[:, :, POINT_WORLD].any()
    keep = [i for i in range(POINT_DIM) if not 3 <= i < 6]
    assert torch.equal(M[:, :, keep], f.point_maps[:, :, keep])
    rotvec = Rotation.from_matrix(f.object_pose[..., :3, :3].reshape(-1, 3, 3).double()
                                  .numpy()).as_rotvec().reshape(*obj.shape[:2], 3)
    np.testing.assert_allclose(obj[..., :3].numpy(), rotvec, atol=1e-5)
    assert not obj[..., 3:6].any() and torch.equal(obj[..., 6:], f.object[..., 6:])
    assert torch.equal(hand, f.hand)
    M, c, obj, hand = encoder_inputs(f, hand_kinematics=False)
    for sl in (POINT_ROOT_REL, POINT_JOINTS):
        assert not M[:, :, sl].any() and not c[:, :, sl].any()
    assert torch.equal(M[:, :, :6], f.point_maps[:, :, :6]) and torch.equal(obj, f.object)
    assert torch.equal(hand[..., :99], f.hand[..., :99]) and not hand[..., 99:].any()


def test_both_kinematics_off_sees_only_canonical_points():
    """R1: with both switches off the PointNet++ gets the canonical points only, so the frame
    feature is the same in every frame (the full model's is not)."""
    for off, constant in ((False, True), (True, False)):
        m, b, f = _features(object_kinematics=off, hand_kinematics=off)
        M, c, _, _ = encoder_inputs(f, off, off)
        with torch.no_grad():
            f_s = m.spatial(b["object_points"], M, c, b["object_id"])
        spread = float((f_s - f_s[:, :1]).abs().max())
        assert (spread < 1e-5) == constant, spread


def test_shared_latent_decoders_read_the_whole_code():
    torch.manual_seed(0)
    shared = build_vae(get_vae_config("tiny", separate_latents=False)).eval()
    assert not hasattr(shared, "object_encoder") and hasattr(shared, "shared_encoder")
    m, b, _ = _features()
    for model, obj_depends_on_zh in ((shared, True), (m, False)):
        mu_o, _, mu_h, _ = model.encode(b)
        assert mu_o.shape == mu_h.shape == (2, model.cfg.frames // 4, model.cfg.latent_dim)
        a = model.decode(mu_o, mu_h)["object"]
        z = model.decode(mu_o, mu_h + 1.0)["object"]
        assert (not torch.equal(a, z)) == obj_depends_on_zh
    # FLOPs from the layer shapes agree with torch's counter for the shared layout too
    feats, _, _ = shared.prepare(b)
    with FlopCounterMode(display=False) as counter:
        mu_o, _, mu_h, _ = shared._encode_features(feats, b["object_points"], None)
        shared.decode(mu_o, mu_h)
    B = b["object_points"].shape[0]                            # 2 sequences counted
    assert counter.get_total_flops() == B * shared.flops_per_sequence(shared.cfg.frames)


def test_every_row_trains_a_step():
    """R1-R4 configs build, run forward + backward and give finite losses."""
    rows = [dict(object_kinematics=False, hand_kinematics=False, separate_latents=False),
            dict(hand_kinematics=False, separate_latents=False),
            dict(separate_latents=False), dict()]
    for over in rows:
        cfg = get_vae_config("tiny", **over)
        torch.manual_seed(0)
        m = build_vae(cfg).train()
        L = vae_losses(m(padded_batch(cfg.frames, 12, B=2)), m.hand_model, cfg.loss)
        L.total.backward()
        assert math.isfinite(float(L.total.detach())), over
        grads = [p.grad for p in m.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads), over
