"""Flow stage (tiny preset): schedule, corruption, head loss, ODE orders, CFG, the
finalised-only sampler, and an overfit test."""

import math

import pytest
import torch

from hoflow.models.flow.conditioning import ConditionEmbedding, HashTextEncoder, get_text_encoder
from hoflow.config import get_flow_config
from hoflow.models.flow.head import FlowHead
from hoflow.models.flow.mar import FlowModel
from hoflow.models.flow.masking import bert_corrupt, sample_train_mask
from hoflow.sampling import integrate, mask_counts, sample_tokens
from hoflow.sampling.schedule import guidance_weights


@pytest.mark.parametrize("L,T", [(40, 18), (40, 6), (40, 24), (8, 4), (5, 12), (1, 3), (40, 1)])
def test_schedule_properties(L, T):
    c = mask_counts(L, T)
    assert c[0] == L and c[-1] == 0
    assert all(a - b >= 1 for a, b in zip(c, c[1:]))       # >= 1 revealed per iteration
    assert len(c) - 1 == min(T, L)
    if T < L:  # cosine: floor(L cos(pi/2 (s+1)/T)) where the clamp does not bind
        s = T // 2 - 1
        assert c[s + 1] <= math.floor(L * math.cos(0.5 * math.pi * (s + 1) / T))


def test_guidance_schedules():
    c = mask_counts(40, 18)
    assert guidance_weights(c, 1.5) == [1.5] * 18
    lin = guidance_weights(c, 1.5, "linear")
    assert lin[0] == 1.0 and all(a <= b for a, b in zip(lin, lin[1:])) and lin[-1] < 1.5


def test_train_mask_and_bert_corruption_proportions():
    g = torch.Generator().manual_seed(0)
    m = sample_train_mask(4000, 40, generator=g)
    assert m.any(1).all()                                   # at least one masked each
    # E[cos(pi r/2)] over r~U(0,1) = 2/pi (ceil adds < 1/L)
    assert abs(m.float().mean().item() - 2 / math.pi) < 0.02
    tok = torch.randn(4000, 40, 3, generator=g)
    cor = bert_corrupt(tok, m, generator=g)
    n = m.sum().item()
    assert abs(cor.use_mask.sum().item() / n - 0.8) < 0.01
    assert abs(cor.noised.sum().item() / n - 0.1) < 0.01
    assert abs(cor.kept.sum().item() / n - 0.1) < 0.01
    assert torch.equal(cor.tokens[~m], tok[~m])             # unmasked untouched
    assert torch.equal(cor.tokens[cor.kept], tok[cor.kept])
    assert not (cor.use_mask & ~m).any()
    assert sample_train_mask(3, 7, parallel=True).all()


def test_head_loss_matches_formula():
    torch.manual_seed(0)
    head = FlowHead(4, 6, 16, 2, time_embed=8)
    for p in head.parameters():
        p.data.normal_(0, 0.3)
    x1, cond = torch.randn(5, 4), torch.randn(5, 6)
    mask = torch.tensor([1, 0, 1, 1, 0], dtype=torch.bool)
    got = head.loss(x1, cond, mask, generator=torch.Generator().manual_seed(7))
    g = torch.Generator().manual_seed(7)
    x0, tau = torch.randn(5, 4, generator=g), torch.rand(5, generator=g)
    xt = tau[:, None] * x1 + (1 - tau[:, None]) * x0
    err = ((head.velocity(xt, tau, cond) - (x1 - x0)) ** 2).mean(1)
    torch.testing.assert_close(got, err[mask].mean())


def _linear_field(x, t):  # dx/dt = cos(t) x  ->  x(1) = x0 exp(sin 1)
    return torch.cos(t)[:, None] * x


@pytest.mark.parametrize("solver,order", [("euler", 1), ("midpoint", 2), ("heun", 2)])
def test_ode_orders_on_analytic_field(solver, order):
    x0 = torch.randn(6, 3, dtype=torch.float64)
    exact = x0 * math.exp(math.sin(1.0))
    errs = [(integrate(_linear_field, x0, n, solver).x - exact).abs().max().item()
            for n in (8, 16, 32)]
    rates = [math.log2(a / b) for a, b in zip(errs, errs[1:])]
    assert all(abs(r - order) < 0.25 for r in rates), rates
    assert integrate(_linear_field, x0, 4, solver).nfe == (4 if solver == "euler" else 8)
    # a constant field 3 t^2 integrates to x0 + 1 (flow_matching's dummy model)
    r = integrate(lambda x, t: 3 * t[:, None] ** 2 * torch.ones_like(x), x0, 64, solver)
    torch.testing.assert_close(r.x, x0 + 1, atol=0.05 if order == 1 else 1e-3, rtol=0)


def _tiny_model(seed=0):
    torch.manual_seed(seed)
    m = FlowModel(get_flow_config("tiny")).eval()
    for p in m.parameters():  # break the zero-init so the test is not trivial
        p.data.normal_(0, 0.1)
    return m


@pytest.mark.parametrize("variant,autoregressive,all_masked", [
    ("mar", True, False), ("parallel", None, True), ("pose", False, True),
    ("latenthoi", False, True), ("pose", True, False)])
def test_training_mask_follows_the_autoregressive_switch(variant, autoregressive, all_masked):
    # Table abl_fm's "Auto-reg." column: without it every token is in the masked set M (the
    # cosine schedule masks all 8 tokens of a sequence with probability ~ 1 - 7/8 only)
    over = {} if autoregressive is None else {"autoregressive": autoregressive}
    cfg = get_flow_config("tiny", variant=variant, **over)
    torch.manual_seed(0)
    m = FlowModel(cfg)
    batch = {"tokens": torch.randn(64, cfg.num_tokens, cfg.token_dim),
             "e_text": torch.randn(64, cfg.text_dim), "e_bps": torch.rand(64, cfg.bps_dim)}
    _, logs = m(batch)
    assert (logs["mask_ratio"].item() == 1.0) == all_masked
    assert (cfg.iterations == 1) == all_masked


def test_finalised_only_equals_all_masked_evaluation():
    m = _tiny_model()
    g = torch.Generator().manual_seed(0)
    et, eb = torch.randn(3, 64, generator=g), torch.rand(3, 4096, generator=g)
    noise = torch.randn(3, 8, 128, generator=g)
    orders = torch.stack([torch.randperm(8, generator=g) for _ in range(3)])
    a = sample_tokens(m, et, eb, noise=noise, orders=orders, iterations=4, steps=4)
    b = sample_tokens(m, et, eb, noise=noise, orders=orders, iterations=4, steps=4,
                      finalised_only=False)
    torch.testing.assert_close(a.tokens, b.tokens, atol=1e-6, rtol=1e-5)
    assert a.head_rows < b.head_rows
    assert a.head_rows == 8 * 3 * 2 * 2 * 4  # L*B rows, x2 CFG, heun 2 NFE x 4 steps


def test_cfg_weight_one_equals_conditional_model():
    m = _tiny_model(1)
    g = torch.Generator().manual_seed(1)
    et, eb = torch.randn(2, 64, generator=g), torch.rand(2, 4096, generator=g)
    kw = dict(noise=torch.randn(2, 8, 128, generator=g),
              orders=torch.stack([torch.randperm(8, generator=g) for _ in range(2)]))
    cond_only = sample_tokens(m, et, eb, cfg=1.0, **kw)               # no uncond rows at all
    batched = sample_tokens(m, et, eb, cfg=1.0, cfg_schedule="linear", **kw)  # w = 1 batched
    torch.testing.assert_close(cond_only.tokens, batched.tokens, atol=5e-5, rtol=1e-4)
    guided = sample_tokens(m, et, eb, cfg=3.0, **kw)
    assert (guided.tokens - cond_only.tokens).abs().max() > 1e-3


def test_sampler_is_seeded():
    m = _tiny_model(2)
    et, eb = torch.randn(2, 64), torch.rand(2, 4096)
    a = sample_tokens(m, et, eb, generator=torch.Generator().manual_seed(5)).tokens
    b = sample_tokens(m, et, eb, generator=torch.Generator().manual_seed(5)).tokens
    assert torch.equal(a, b)


def test_condition_embedding_drops_text_only():
    ce = ConditionEmbedding(4, 6, 8)
    et, eb = torch.randn(2, 4), torch.randn(2, 6)
    drop = torch.tensor([False, True])
    c = ce(et, eb, drop)
    torch.testing.assert_close(c[0], ce(et[:1], eb[:1])[0])
    torch.testing.assert_close(c[1], ce.text_proj(ce.null_text) + ce.bps_proj(eb[1]))


def test_condition_embedding_layernorm_balances_branches():
    # c = LN(W_t e_t) + LN(W_b e_b): each branch has zero mean and unit variance over channels
    # however large its input, so a 4096-d BPS code cannot drown the text (issue 16).
    torch.manual_seed(0)
    ce = ConditionEmbedding(4, 4096, 16, norm="layernorm")
    et = torch.nn.functional.normalize(torch.randn(3, 4), dim=-1)
    eb = 0.07 * torch.rand(3, 4096) * 40          # large raw BPS magnitudes
    c = ce(et, eb)

    def ln(x):   # LayerNorm by its formula (default affine: weight 1, bias 0)
        return (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, unbiased=False,
                                                                 keepdim=True) + 1e-5)
    torch.testing.assert_close(c, ln(ce.text_proj(et)) + ln(ce.bps_proj(eb)))
    t = ce.text_norm(ce.text_proj(et))
    b = ce.bps_norm(ce.bps_proj(eb))
    torch.testing.assert_close(t.norm(dim=-1), b.norm(dim=-1), rtol=1e-3, atol=1e-3)


def test_condition_norm_default_keeps_old_checkpoints():
    # configs written before cond_norm existed have no such key: they load as the paper's sum
    from hoflow.config import FlowConfig, get_flow_config
    d = get_flow_config("small").to_dict()
    d.pop("cond_norm")
    assert FlowConfig.from_dict(d).cond_norm == "none"
    assert get_flow_config("small").cond_norm == "layernorm"


def test_hash_encoder_deterministic_and_cached():
    enc = HashTextEncoder()
    a = enc.encode(["pick up the mug", "pour from the bottle"])
    assert a.shape == (2, 64)
    torch.testing.assert_close(a[0], HashTextEncoder().encode("pick up the mug")[0])
    torch.testing.assert_close(a.norm(dim=1), torch.ones(2))


def test_clip_without_weights_is_a_clear_error(tmp_path):
    from hoflow.errors import InputError

    with pytest.raises(InputError, match="clip-vit-base-patch32"):
        get_text_encoder("clip", clip_dir=str(tmp_path))


@pytest.mark.slow
def test_minilm_semantics():
    enc = get_text_encoder("minilm")
    e = enc.encode(["pass the mug", "hand over the cup", "open the laptop"])
    assert e.shape == (3, 384)
    sim = e @ e.T
    assert sim[0, 1] > sim[0, 2] + 0.2


@pytest.mark.slow
def test_overfit_one_latent_sequence_reproduces_it():
    torch.manual_seed(0)
    cfg = get_flow_config("tiny", cond_drop=0.0, dropout=0.0, token_dim=16, head_width=128)
    m = FlowModel(cfg)
    target = torch.randn(1, 8, 16)
    et, eb = torch.randn(1, 64), torch.rand(1, 4096)
    opt = torch.optim.AdamW(m.parameters(), lr=2e-3)
    batch = {"tokens": target.expand(64, -1, -1), "e_text": et.expand(64, -1),
             "e_bps": eb.expand(64, -1)}
    for _ in range(300):
        loss, _ = m(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    out = sample_tokens(m, et, eb, cfg=1.0, iterations=4, steps=8,
                        generator=torch.Generator().manual_seed(0)).tokens
    rms = (out - target).pow(2).mean().sqrt().item()
    assert rms < 0.25, rms   # the target has unit RMS; an untrained model gives ~1.4


def test_reference_mardm_sampler_equals_fast_sampler_on_its_schedule():
    from benchmarks.sampler_variants import mardm_counts, reference_sample_tokens

    m = _tiny_model(3)
    g = torch.Generator().manual_seed(4)
    et, eb = torch.randn(2, 64, generator=g), torch.rand(2, 4096, generator=g)
    noise = torch.randn(2, 8, 128, generator=g)
    orders = torch.stack([torch.randperm(8, generator=g) for _ in range(2)])
    ref = reference_sample_tokens(m, et, eb, iterations=4, solver="euler", steps=5,
                                  noise=noise, orders=orders)
    fast = sample_tokens(m, et, eb, iterations=4, solver="euler", steps=5, noise=noise,
                         orders=orders, counts=mardm_counts(8, 4))
    torch.testing.assert_close(ref.tokens, fast.tokens, atol=5e-5, rtol=1e-4)
    assert mardm_counts(40, 18)[:3] == [40, 40, 39] and sum(mardm_counts(40, 18)) == 453
    assert ref.head_rows > 2 * fast.head_rows and ref.backbone_passes == 8
