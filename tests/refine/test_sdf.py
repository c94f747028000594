"""The object SDF lattice and its trilinear lookup: values against the closed-form distance
of a sphere, gradients against finite differences (torch.autograd.gradcheck, float64), and
the robust (winding-number) sign of an open mesh."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from hoflow.refine.sdf import Lattice, SDFBank, build_lattice, trilinear

R = 0.04


@pytest.fixture(scope="module")
def sphere_lattice():
    s = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return build_lattice(s.vertices, s.faces, pitch=0.002, padding=0.02, exact_within=0.01)


def test_values_match_the_sphere(sphere_lattice):
    bank = SDFBank([sphere_lattice], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    p = torch.randn(4000, 3, generator=g, dtype=torch.float64)
    p = p / p.norm(dim=1, keepdim=True) * (R + (torch.rand(4000, 1, generator=g,
                                                         dtype=torch.float64) - 0.5) * 0.016)
    exact = p.norm(dim=1) - R                                   # within 8 mm of the surface
    # trilinear error ~ pitch^2 / (8 R) = 0.0125 mm, + the icosphere's 0.02 mm sagitta
    assert (bank.sample(p) - exact).abs().max() < 1e-4
    assert not sphere_lattice.approximate


def test_far_points_keep_the_sign(sphere_lattice):
    bank = SDFBank([sphere_lattice], dtype=torch.float64)
    p = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.015, 0.0], [0.2, 0.1, -0.3], [0.06, 0, 0]],
                     dtype=torch.float64)
    d = bank.sample(p)
    assert d[0] < -0.03 and d[1] < -0.02                       # deep inside: negative
    # beyond exact_within (1 cm) a lower bound of the distance with the right sign
    assert 0.0 < d[3] <= 0.02 + 1e-4
    assert d[2] > 0.3                                          # outside the box: positive
    # outside the lattice box the extension grows 1:1 with the distance
    assert d[2] == pytest.approx(np.linalg.norm([0.2, 0.1, -0.3]) - R, abs=0.03)


@pytest.mark.parametrize("where", ["inside", "outside_box", "mixed"])
def test_gradient_agrees_with_finite_differences(where):
    g = torch.Generator().manual_seed(1)
    values = torch.rand(6, 5, 7, generator=g, dtype=torch.float64) - 0.5   # any lattice
    lat = Lattice(values.numpy(), np.array([0.1, -0.2, 0.3]), 0.01, approximate=False)
    bank = SDFBank([lat], dtype=torch.float64)
    lo, hi = torch.tensor(lat.lo), torch.tensor(lat.lo) + 0.01 * torch.tensor([5, 4, 6.0])
    u = torch.rand(12, 3, generator=g, dtype=torch.float64)
    span = {"inside": (0.05, 0.95), "outside_box": (1.2, 1.6), "mixed": (-0.3, 1.3)}[where]
    u = span[0] + (span[1] - span[0]) * u
    p = (lo + u * (hi - lo)).requires_grad_()
    assert torch.autograd.gradcheck(lambda q: bank.sample(q), (p,), eps=1e-7, atol=1e-6)
    # and through the module-level function too
    assert torch.autograd.gradcheck(
        lambda q: trilinear(bank.flats[0], bank.los[0], bank.pitches[0], bank.dims[0], q),
        (p,), eps=1e-7, atol=1e-6)


def test_value_grad_is_the_autograd_gradient(sphere_lattice):
    bank = SDFBank([sphere_lattice], dtype=torch.float64)
    p = (torch.rand(50, 3, dtype=torch.float64) - 0.5).mul(0.1).requires_grad_()
    bank.sample(p).sum().backward()
    d, grad = bank.value_grad(p)
    np.testing.assert_allclose(grad.numpy(), p.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(d.numpy(), bank.sample(p).detach().numpy())


def test_component_major_lookup_matches_the_sphere(sphere_lattice):
    # value_grad_cm takes (3, M) points: the same distances as the sphere's closed form, and
    # the gradient is the outward unit normal (both from the geometry, not from value_grad)
    bank = SDFBank([sphere_lattice, sphere_lattice], dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    p = torch.randn(3, 500, generator=g, dtype=torch.float64)
    p = p / p.norm(dim=0, keepdim=True) * (R + (torch.rand(500, generator=g,
                                                          dtype=torch.float64) - 0.5) * 0.01)
    for ids in (0, torch.arange(500) % 2):            # one lattice, and two interleaved
        d, grad = bank.value_grad_cm(p, ids)
        assert grad.shape == (3, 500)
        assert (d - (p.norm(dim=0) - R)).abs().max() < 1e-4
        cos = (grad * p).sum(0) / p.norm(dim=0) / grad.norm(dim=0)
        assert cos.min() > 0.99
        d2, g2 = bank.value_grad(p.t().contiguous(), ids)       # the (P, 3) entry point
        assert torch.equal(d, d2) and torch.equal(grad.t(), g2)


def test_lattice_table_is_built_once_per_device_and_dtype(sphere_lattice):
    a = sphere_lattice.table("cpu", torch.float32)
    assert sphere_lattice.table("cpu", torch.float32) is a
    assert sphere_lattice.table("cpu", torch.float64).dtype == torch.float64
    assert SDFBank([sphere_lattice]).flats[0] is a


def test_several_objects_in_one_bank(sphere_lattice):
    s = trimesh.creation.box(extents=[0.1, 0.06, 0.04])
    box = build_lattice(s.vertices, s.faces, pitch=0.002, padding=0.02)
    bank = SDFBank([sphere_lattice, box], dtype=torch.float64)
    p = torch.tensor([[0.0, 0.0, 0.035], [0.0, 0.0, 0.035]], dtype=torch.float64)
    d = bank.sample(p, torch.tensor([0, 1]))
    assert d[0] == pytest.approx(0.035 - R, abs=1e-4)          # sphere: 5 mm inside
    assert d[1] == pytest.approx(0.035 - 0.02, abs=1e-4)       # box: 15 mm outside the top


def test_open_mesh_sign_comes_from_the_winding_number():
    # a sphere with a cap cut off (a hole of ~2 cm): inside is still inside away from the
    # hole, as the metrics' winding-number sign says; the lattice is flagged approximate
    s = trimesh.creation.icosphere(subdivisions=4, radius=R)
    keep = s.triangles_center[:, 2] < 0.9 * R
    lat = build_lattice(s.vertices, s.faces[keep], pitch=0.002, padding=0.02)
    assert lat.approximate
    bank = SDFBank([lat], dtype=torch.float64)
    p = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -0.03], [0.03, 0.0, 0.0],
                      [0.0, 0.0, -0.06], [0.05, 0.0, 0.0]], dtype=torch.float64)
    d = bank.sample(p)
    assert (d[:3] < 0).all() and (d[3:] > 0).all()
    assert d[1] == pytest.approx(-0.01, abs=3e-4)              # the distance to the surface
