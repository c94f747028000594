"""Parameter counts of the VAE and flow presets (``small``, ``paper``, ``paper-exact``; issue 18
item 5), pinned in closed form: each count is computed here from the layer shapes of the
architecture fed with the sizes written out below (for ``paper`` / ``paper-exact`` the paper's
own numbers, line-cited), never copied from a model. A preset whose sizes change, or a layer
added or reshaped, fails here: such a change must be deliberate."""

from __future__ import annotations

import pytest
import torch

from hoflow.config import get_flow_config, get_vae_config

POINT_DIM, OBJECT_DIM, HAND_DIM, HAND_TARGET_DIM = 57, 9, 246, 99


def linear(i: int, o: int, bias: bool = True) -> int:
    return i * o + (o if bias else 0)


def conv(i: int, o: int, k: int) -> int:
    return i * o * k + o


def mlp(widths) -> int:
    return sum(linear(a, b) for a, b in zip(widths[:-1], widths[1:]))


# ------------------------------------------------------------------------------ Inter-VAE
def pointnet(sa_mlps, global_mlp) -> int:
    """SA levels: point_in Linear(57 + C_prev, w0), centre_in Linear(57, w0, no bias), the
    rest of the shared MLP, a LayerNorm; global layer Linear(57 + C, g0) + MLP + LayerNorm."""
    n, c = 0, 0
    for w in sa_mlps:
        n += linear(POINT_DIM + c, w[0]) + linear(POINT_DIM, w[0], bias=False) + mlp(w)
        n += 2 * w[-1]
        c = w[-1]
    return n + linear(POINT_DIM + c, global_mlp[0]) + mlp(global_mlp) + 2 * global_mlp[-1]


def res_stack(H: int, depth: int) -> int:
    return depth * (conv(H, H, 3) + conv(H, H, 1))


def encoder(in_dim, b, H, Z, depth) -> int:
    """in MLP (2 Linear) -> Conv(b, H, 3) -> 2 x [Conv(H, H, 4) stride 2, residual stack] ->
    1x1 convs to mu and logvar."""
    return (linear(in_dim, b) + linear(b, b) + conv(b, H, 3)
            + 2 * (conv(H, H, 4) + res_stack(H, depth)) + 2 * conv(H, Z, 1))


def decoder(in_dim, out_dim, H, depth) -> int:
    """Conv(in, H, 3) -> 2 x [residual stack, upsample, Conv(H, H, 3)] -> Conv(H, H, 3) ->
    Conv(H, out, 3)."""
    return (conv(in_dim, H, 3) + 2 * (res_stack(H, depth) + conv(H, H, 3)) + conv(H, H, 3)
            + conv(H, out_dim, 3))


def vae_params(s: dict) -> int:
    D, b, H, Z, d = s["global_mlp"][-1], s["branch"], s["hidden"], s["latent"], s["res_depth"]
    return (pointnet(s["sa_mlps"], s["global_mlp"])
            + encoder(D + OBJECT_DIM, b, H, Z, d) + encoder(D + HAND_DIM, b, H, Z, d)
            + decoder(Z, OBJECT_DIM, H, d) + decoder(2 * Z, HAND_TARGET_DIM, H, d))


# The paper: 1024 points, 768-d frame feature, 256-d branches, latents N/4 x 32 (l. 162, 181),
# hidden 512, two stride-2 stages (l. 289, 512). SA widths: PointNet++ SSG (not in the paper).
PAPER_VAE = {"sa_mlps": ((64, 64, 128), (128, 128, 256), (256, 256, 512)),
             "global_mlp": (512, 768), "branch": 256, "hidden": 512, "latent": 32,
             "res_depth": 3}
VAE_SIZES = {
    "small": {"sa_mlps": ((32, 32), (64, 64), (128, 128)), "global_mlp": (128, 256),
              "branch": 128, "hidden": 128, "latent": 32, "res_depth": 2},
    "paper": PAPER_VAE,
    "paper-exact": PAPER_VAE,
}


@pytest.mark.parametrize("name", sorted(VAE_SIZES))
def test_vae_preset_parameter_count(name):
    from hoflow.models.vae import build_vae

    s, cfg = VAE_SIZES[name], get_vae_config(name)
    assert (cfg.pointnet.sa_mlps, cfg.pointnet.global_mlp, cfg.branch_dim, cfg.hidden_dim,
            cfg.latent_dim, cfg.res_depth) == (s["sa_mlps"], s["global_mlp"], s["branch"],
                                               s["hidden"], s["latent"], s["res_depth"])
    with torch.device("meta"):
        model = build_vae(cfg)
    assert model.num_params() == vae_params(s)


def test_vae_paper_preset_count_by_hand():
    """The paper preset's count, one more time as plain arithmetic (36,948,588)."""
    assert vae_params(PAPER_VAE) == 36_948_588
    from hoflow.models.vae import build_vae
    shared = get_vae_config("paper", separate_latents=False)
    D, b, H, Z = 768, 256, 512, 32
    want = (pointnet(PAPER_VAE["sa_mlps"], (512, 768))
            + encoder(D + OBJECT_DIM + HAND_DIM, b, H, 2 * Z, 3)
            + decoder(2 * Z, OBJECT_DIM, H, 3) + decoder(2 * Z, HAND_TARGET_DIM, H, 3))
    assert build_vae(shared).num_params() == want          # the shared-latent ablation (R1-R3)


# ------------------------------------------------------------------------------ flow
def flow_params(s: dict) -> int:
    """Condition (two Linear + null text, optionally a LayerNorm per branch), MAR (token
    projection, [MASK], AdaLN blocks of attention 4h^2 + 4h, MLP, 6h modulation, final 2h
    modulation), SiT head (in, time MLP, cond, residual AdaLN blocks, final modulation, out),
    optionally the presence head (LayerNorm, Linear(h, h), Linear(h, 2))."""
    h, t, D, W = s["hidden"], s["text_dim"], s["token_dim"], s["head_width"]
    cond = linear(t, h) + linear(s["bps_dim"], h) + t + (4 * h if s["cond_norm"] else 0)
    block = (3 * h * h + 3 * h) + linear(h, h) + linear(h, s["mlp"]) + linear(s["mlp"], h) \
        + linear(h, 6 * h)
    mar = linear(D, h) + h + s["depth"] * block + linear(h, 2 * h)
    res = 2 * linear(W, W) + linear(W, 3 * W)
    head = (linear(D, W) + linear(s["time_embed"], W) + linear(W, W) + linear(h, W)
            + s["head_depth"] * res + linear(W, 2 * W) + linear(W, D))
    presence = (2 * h + linear(h, h) + linear(h, 2)) if s["presence"] else 0
    return cond + mar + head + presence


# The paper: CLIP 512-d text, 4096-d BPS (l. 222, 519), d = 1024 (l. 226, 516), one layer
# with 16 heads (l. 289), MLP 4096 (l. 516), head 16 blocks x 1792 (l. 521), tokens 128-d
# (l. 205), 40 tokens for 160 frames. 'paper' adds a LayerNorm per condition branch and the
# hand-presence head; 'paper-exact' has neither.
PAPER_FLOW = {"hidden": 1024, "text_dim": 512, "bps_dim": 4096, "token_dim": 128, "mlp": 4096,
              "depth": 1, "heads": 16, "head_width": 1792, "head_depth": 16, "time_embed": 256}
FLOW_SIZES = {
    "small": {"hidden": 256, "text_dim": 384, "bps_dim": 4096, "token_dim": 128, "mlp": 1024,
              "depth": 1, "heads": 4, "head_width": 512, "head_depth": 4, "time_embed": 256,
              "cond_norm": True, "presence": True},
    "paper": {**PAPER_FLOW, "cond_norm": True, "presence": True},
    "paper-exact": {**PAPER_FLOW, "cond_norm": False, "presence": False},
}


@pytest.mark.parametrize("name", sorted(FLOW_SIZES))
def test_flow_preset_parameter_count(name):
    from hoflow.models.flow.mar import FlowModel

    s, cfg = FLOW_SIZES[name], get_flow_config(name)
    assert (cfg.hidden, cfg.text_dim, cfg.bps_dim, cfg.token_dim, cfg.mlp, cfg.depth, cfg.heads,
            cfg.head_width, cfg.head_depth, cfg.time_embed) == tuple(
        s[k] for k in ("hidden", "text_dim", "bps_dim", "token_dim", "mlp", "depth", "heads",
                       "head_width", "head_depth", "time_embed"))
    assert (cfg.cond_norm == "layernorm", cfg.presence_head) == (s["cond_norm"], s["presence"])
    with torch.device("meta"):          # shapes only: no 300M-parameter allocation
        model = FlowModel(cfg)
    assert model.num_params() == flow_params(s)


def test_paper_exact_differs_from_paper_only_by_our_additions():
    vae, exact = get_vae_config("paper"), get_vae_config("paper-exact")
    assert (exact.loss.w_trans_l2, exact.object_relative) == (0.0, "translation")
    assert (vae.loss.w_trans_l2, vae.object_relative) == (1.0, "full")
    import dataclasses
    same = dataclasses.replace(exact, name="paper", object_relative="full",
                               loss=dataclasses.replace(exact.loss, w_trans_l2=1.0))
    assert same == vae
    f, fe = get_flow_config("paper"), get_flow_config("paper-exact")
    assert dataclasses.replace(fe, name="paper", cond_norm="layernorm", presence_head=True) == f
    h = 1024
    assert flow_params(FLOW_SIZES["paper"]) - flow_params(FLOW_SIZES["paper-exact"]) == \
        4 * h + (2 * h + h * h + h + 2 * h + 2)
