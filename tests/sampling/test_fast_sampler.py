"""The production sampler (hoflow.sampling.FastSampler) against the plain sample_tokens: the
fused head is the same function, fp32 agrees to rounding, bf16 within a stated tolerance; the
benchmarks' lever switches (benchmarks/sampler_variants.py: two-pass CFG, host syncs) change
nothing but speed, and with every lever at its default they run exactly FastSampler."""

import pytest
import torch
from torch import nn

from hoflow.config import get_flow_config
from benchmarks.sampler_variants import LeverSampler
from hoflow.models.flow.mar import FlowModel
from hoflow.sampling import FastSampler, sample_tokens
from hoflow.sampling.fused_head import FusedHeadVelocity


def _model(**over):
    torch.manual_seed(0)
    m = FlowModel(get_flow_config("tiny", **over)).eval()
    # the zero-initialised modulation / output layers would make v = 0: perturb them
    g = torch.Generator().manual_seed(1)
    for mod in m.modules():
        if isinstance(mod, nn.Linear) and not mod.weight.any():
            with torch.no_grad():
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g)
                                 / mod.in_features ** 0.5)
                mod.bias.copy_(0.1 * torch.randn(mod.bias.shape, generator=g))
    return m


def _inputs(m, B=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = m.cfg
    return (torch.randn(B, c.text_dim, generator=g), torch.randn(B, c.bps_dim, generator=g),
            torch.randn(B, c.num_tokens, c.token_dim, generator=g),
            torch.argsort(torch.rand(B, c.num_tokens, generator=g), dim=1))


def _head_inputs(m, n, seed, tau):
    """x (n, token_dim), tau (n,) = ``tau``, cond (n, hidden) for one head evaluation."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, m.cfg.token_dim, generator=g)
    cond = torch.randn(n, m.cfg.hidden, generator=g)
    return x, torch.full((n,), tau), cond


def _rel_rms(a, b):
    return float((a - b).pow(2).mean().sqrt() / b.pow(2).mean().sqrt())


def test_fused_head_is_the_same_function():
    m = _model()
    x, tau, cond = _head_inputs(m, 7, seed=2, tau=0.3)
    ref = m.head.velocity(x, tau, cond)
    assert ref.abs().mean() > 0.1                          # non-trivial field
    fused = FusedHeadVelocity(m.head)
    got = fused(x, tau, cond)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
    # the cond / time caches do not serve stale values: same objects again, then an in-place
    # change of cond, then another tau
    torch.testing.assert_close(fused(x, tau, cond), ref, rtol=1e-5, atol=1e-5)
    cond.mul_(2.0)
    torch.testing.assert_close(fused(x, tau, cond), m.head.velocity(x, tau, cond),
                               rtol=1e-5, atol=1e-5)
    tau5 = torch.full((7,), 0.5)
    torch.testing.assert_close(fused(x, tau5, cond), m.head.velocity(x, tau5, cond),
                               rtol=1e-5, atol=1e-5)
    # non-uniform tau needs uniform_tau=False, and then matches too
    tau2 = torch.linspace(0, 1, 7)
    torch.testing.assert_close(FusedHeadVelocity(m.head, uniform_tau=False)(x, tau2, cond),
                               m.head.velocity(x, tau2, cond), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("solver,steps", [("euler", 4), ("heun", 3)])
def test_fast_fp32_matches_sample_tokens(solver, steps):
    m = _model()
    e_t, e_b, noise, orders = _inputs(m)
    kw = dict(iterations=4, cfg=1.5, solver=solver, steps=steps, noise=noise, orders=orders)
    ref = sample_tokens(m, e_t, e_b, **kw)
    out = FastSampler(m, precision="fp32").sample(e_t, e_b, **kw)
    assert out.head_rows == ref.head_rows
    assert _rel_rms(out.tokens, ref.tokens) < 1e-4
    # levers switched off give the same tokens (two-pass CFG, a host read per evaluation)
    slow = LeverSampler(m, precision="fp32", fused=False, cfg_batched=False,
                        host_sync=True).sample(e_t, e_b, **kw)
    assert _rel_rms(slow.tokens, ref.tokens) < 1e-4


def test_fast_bf16_close_to_fp32():
    m = _model()
    e_t, e_b, noise, orders = _inputs(m, B=4, seed=3)
    kw = dict(iterations=4, cfg=1.5, solver="heun", steps=4, noise=noise, orders=orders)
    ref = sample_tokens(m, e_t, e_b, **kw)
    out = FastSampler(m, precision="bf16").sample(e_t, e_b, **kw)
    assert out.tokens.dtype == torch.float32
    err = _rel_rms(out.tokens, ref.tokens)
    assert 0 < err < 0.05, err                 # bf16 has ~3 significant digits
    # and the bf16 path is deterministic
    again = FastSampler(m, precision="bf16").sample(e_t, e_b, **kw)
    torch.testing.assert_close(again.tokens, out.tokens, rtol=0, atol=0)


def test_prepacked_head_matches_plain_linears():
    m = _model()
    x, tau, cond = _head_inputs(m, 5, seed=4, tau=0.7)
    for dt in (None, torch.bfloat16):
        plain = FusedHeadVelocity(m.head, dt, prepack=False)(x, tau, cond)
        packed_head = FusedHeadVelocity(m.head, dt, prepack=True)
        if not packed_head.prepacked:
            if dt is None:
                pytest.skip("no oneDNN linear prepacking in this torch build")
            continue      # bf16 prepacking needs a CPU with bf16 support (not AVX2-only ones)
        torch.testing.assert_close(packed_head(x, tau, cond), plain, rtol=1e-4, atol=1e-4)


def test_bad_precision_is_input_error():
    from hoflow.errors import InputError
    with pytest.raises(InputError, match="precision"):
        FastSampler(_model(), precision="int8")
    with pytest.raises(InputError, match="backbone-precision"):
        LeverSampler(_model(), precision="bf16", backbone_precision="int8")


@pytest.mark.parametrize("prepack", [False, True])
def test_bf16_head_keeps_token_sized_layers_in_fp32(prepack):
    """Under bf16 the head's input / output projections run in fp32: the velocity is not
    rounded to bf16's 8-bit mantissa (it would be if the output layer ran in bf16), while the
    modulation and MLP weights are bf16. Checked inside the sampler's autocast region."""
    m = _model()
    x, tau, cond = _head_inputs(m, 6, seed=5, tau=0.3)
    head = FusedHeadVelocity(m.head, torch.bfloat16, prepack=prepack)
    assert head.w_out.dtype == head.w_in.dtype == torch.float32
    assert head.mod_w.dtype == head.w_m0a.dtype == torch.bfloat16
    with torch.autocast("cpu", dtype=torch.bfloat16):
        v = head(x, tau, cond)
    assert v.dtype == torch.float32
    assert (v != v.bfloat16().float()).float().mean() > 0.5
    ref = FusedHeadVelocity(m.head, None, prepack=False)(x, tau, cond)
    assert _rel_rms(v, ref) < 0.02


def test_backbone_precision_override():
    """backbone_precision='fp32' runs the MAR backbone outside the bf16 autocast; the result
    stays within bf16 tolerance of the fp32 sampler and differs from the all-bf16 one."""
    m = _model()
    e_t, e_b, noise, orders = _inputs(m, B=2, seed=6)
    kw = dict(iterations=4, cfg=1.5, solver="heun", steps=2, noise=noise, orders=orders)
    ref = FastSampler(m, precision="fp32").sample(e_t, e_b, **kw).tokens
    mixed = LeverSampler(m, precision="bf16", backbone_precision="fp32").sample(e_t, e_b, **kw)
    allbf = FastSampler(m, precision="bf16").sample(e_t, e_b, **kw).tokens
    assert _rel_rms(mixed.tokens, ref) < 0.05
    assert not torch.equal(mixed.tokens, allbf)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("cfg", [1.0, 1.5])
def test_lever_sampler_defaults_are_the_production_sampler(precision, cfg):
    """Every lever at its default runs exactly FastSampler (bit-identical tokens, same work),
    so the benchmarks' lever table is measured against the path the pipeline runs."""
    m = _model()
    e_t, e_b, noise, orders = _inputs(m, B=2, seed=7)
    kw = dict(iterations=4, cfg=cfg, solver="heun", steps=3, noise=noise, orders=orders)
    prod = FastSampler(m, precision=precision).sample(e_t, e_b, **kw)
    lever = LeverSampler(m, precision=precision).sample(e_t, e_b, **kw)
    assert torch.equal(prod.tokens, lever.tokens)
    assert (prod.head_rows, prod.backbone_passes, prod.iterations) == \
        (lever.head_rows, lever.backbone_passes, lever.iterations)


def test_sample_tokens_velocity_override_is_used():
    """``velocity=`` replaces the head's velocity (FastSampler passes its fused head this way);
    the model's own velocity passed explicitly gives the default result bit for bit."""
    m = _model()
    e_t, e_b, noise, orders = _inputs(m, B=2, seed=8)
    kw = dict(iterations=3, cfg=1.5, solver="euler", steps=2, noise=noise, orders=orders)
    ref = sample_tokens(m, e_t, e_b, **kw)
    same = sample_tokens(m, e_t, e_b, velocity=m.head.velocity, **kw)
    assert torch.equal(ref.tokens, same.tokens)
    calls = []

    def zero(x, tau, cond):
        calls.append(x.shape[0])
        return torch.zeros_like(x)
    out = sample_tokens(m, e_t, e_b, velocity=zero, **kw)
    assert calls and out.head_rows == ref.head_rows
    # zero velocity: every token is its starting noise
    torch.testing.assert_close(out.tokens, noise, rtol=0, atol=0)
