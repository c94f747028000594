"""Sampling-time guidance (hoflow.sampling.guidance + the ``guide=`` hook of sample_tokens):
no guide changes nothing, bit for bit; a guide's correction lands on exactly the final tokens;
the penetration energy matches the closed form of a sphere; its gradient through the decoder
is finite and one guided step lowers it."""

import numpy as np
import pytest
import torch
import trimesh

from hoflow.config import get_vae_config
from hoflow.geometry.sdf_grid import SDFGrid
from hoflow.hands import load_hand
from hoflow.models.vae import build_vae
from hoflow.sampling import FastSampler, sample_tokens
from hoflow.sampling.guidance import PenetrationGuide, decode_with_grad, penetration_energy
from hoflow.sampling.schedule import mask_counts
from tests._hands import SphereHand
from tests.sampling.test_fast_sampler import _inputs, _model

R_OBJ = 0.04


def _sample(m, guide=None, T=5, fast=False):
    e_t, e_b, noise, orders = _inputs(m, B=2, seed=3)
    kw = dict(iterations=T, cfg=1.5, steps=2, solver="heun", noise=noise, orders=orders)
    if fast:
        return FastSampler(m, precision="fp32").sample(e_t, e_b, guide=guide, **kw).tokens
    return sample_tokens(m, e_t, e_b, guide=guide, **kw).tokens


def test_no_guide_and_identity_guide_are_bit_identical():
    m = _model()
    calls = []

    def identity(it, total, tokens, final):
        calls.append((it, total, final.sum(1).tolist()))
        return tokens.clone()
    base = _sample(m)
    assert torch.equal(_sample(m, identity), base)
    assert torch.equal(_sample(m, identity, fast=True), _sample(m, fast=True))
    L = m.cfg.num_tokens
    counts = mask_counts(L, 5)
    # called once per iteration with the finalised count of the schedule, all final at the end
    assert [c[0] for c in calls[:5]] == list(range(5)) and all(c[1] == 5 for c in calls)
    assert [c[2] for c in calls[:5]] == [[L - n, L - n] for n in counts[1:]]


@pytest.mark.parametrize("at", [4, 3])
def test_a_constant_correction_moves_exactly_the_final_tokens(at):
    m = _model()
    T, delta = 5, 0.25
    seen = {}

    def shift(it, total, tokens, final):
        if it != at:
            return tokens
        seen["final"] = final.clone()
        return tokens + delta          # the sampler keeps it on final tokens only
    base = _sample(m, T=T)
    got = _sample(m, shift, T=T)
    fin = seen["final"][..., None].expand_as(base)
    # tokens final at iteration ``at`` were generated in the same context: moved by delta
    torch.testing.assert_close(got[fin], base[fin] + delta, rtol=0, atol=1e-6)
    if at == T - 1:
        assert fin.all()
    else:                              # later tokens see the moved context: they change
        assert not fin.all() and not torch.allclose(got[~fin], base[~fin])


def _sphere_grid():
    s = trimesh.creation.icosphere(subdivisions=4, radius=R_OBJ)
    return SDFGrid.from_mesh(s.vertices, s.faces, resolution=48, padding=0.04)


def test_penetration_energy_matches_the_closed_form_sphere():
    grid = _sphere_grid()
    hand = SphereHand()                # 3 cm ball of vertices around transl
    B, N = 2, 3
    tr = torch.tensor([[[0.05, 0, 0], [0.06, 0.01, 0], [0.09, 0, 0]],
                       [[0, 0.055, 0.01], [0.0, 0, 0.065], [0.02, 0.02, 0.05]]])
    ang = torch.tensor([0.3, -0.7])    # object rotated about z and moved: frame handled
    pose = torch.eye(4).repeat(B, N, 1, 1)
    c, s = ang.cos()[:, None], ang.sin()[:, None]
    pose[..., 0, 0], pose[..., 0, 1], pose[..., 1, 0], pose[..., 1, 1] = c, -s, s, c
    pose[..., :3, 3] = torch.tensor([0.01, -0.02, 0.005])
    world = torch.einsum("bnij,bnj->bni", pose[..., :3, :3], tr) + pose[..., :3, 3]
    motion = {"object_pose": pose, "right": {"global_orient": torch.zeros(B, N, 3),
              "hand_pose": torch.zeros(B, N, 45), "transl": world}}
    margin = 0.002
    e = penetration_energy(motion, {"right": hand}, [grid], torch.tensor([0, 0]), margin)
    v = hand.rest_vertices.double()[None, None] + tr.double()[:, :, None]
    d = v.norm(dim=-1) - R_OBJ                                 # exact sphere SDF
    ref = ((torch.relu(margin - d) * 1e3) ** 2).sum(-1).mean(-1)
    assert ref.min() > 100                                     # every sequence penetrates
    torch.testing.assert_close(e.double(), ref, rtol=0.03, atol=1.0)


def test_guide_gradient_through_the_decoder_is_finite_and_a_step_helps():
    torch.manual_seed(0)
    frames = 16
    vae = build_vae(get_vae_config("tiny", frames=frames), "builtin").eval()
    hand = load_hand("builtin", side="right")
    grid = _sphere_grid()
    Z = vae.cfg.latent_dim
    L = frames // 4
    mean, std = torch.zeros(4 * Z), torch.ones(4 * Z)
    g = torch.Generator().manual_seed(2)
    tokens = 0.5 * torch.randn(2, L, 4 * Z, generator=g)
    # put the decoded hands inside the sphere: the energy must be positive to test anything
    with torch.no_grad():
        m = decode_with_grad(vae, tokens)
    guide = PenetrationGuide(vae, {"right": hand}, [grid], [0, 0], mean, std, last=1,
                             steps=3, lr=0.2, margin=0.05)   # 5 cm clearance: all inside
    x = tokens.clone().requires_grad_(True)
    e = guide.energy(x)
    (grad,) = torch.autograd.grad(e.sum(), x)
    assert torch.isfinite(m["right"]["transl"]).all()
    assert (e > 0).all() and torch.isfinite(grad).all() and grad.abs().sum() > 0
    final = torch.ones(2, L, dtype=torch.bool)
    out = guide(0, 1, tokens, final)
    assert len(guide.history) == 1
    with torch.no_grad():
        e_out = guide.energy(out)
    assert (e_out < e.detach()).all()
    assert guide(0, 5, tokens, final) is tokens                # not one of the last: untouched
    assert np.isfinite(out.numpy()).all()
