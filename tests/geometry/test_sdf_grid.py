"""Grid SDF sampler vs the analytic sphere SDF; gradients point along the normal."""

import torch
import trimesh

from hoflow.geometry.sdf_grid import SDFGrid


def test_sphere_grid_matches_analytic_and_is_differentiable():
    r = 0.05
    m = trimesh.creation.icosphere(subdivisions=4, radius=r)
    grid = SDFGrid.from_mesh(m.vertices, m.faces, resolution=48, padding=0.02)
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(500, 3, generator=g) - 0.5) * 0.12
    pts.requires_grad_(True)
    s = grid.sample(pts)
    analytic = pts.detach().norm(dim=-1) - r
    err = (s.detach() - analytic).abs()
    # tessellation (~0.3 mm at subdiv 4) + trilinear error at 3.1 mm spacing
    assert err.median() < 5e-4 and err.max() < 3e-3
    assert ((s.detach() < 0) == (analytic < 0))[analytic.abs() > 3e-3].all()
    s.sum().backward()
    normal = pts.detach() / pts.detach().norm(dim=-1, keepdim=True)
    cos = torch.nn.functional.cosine_similarity(pts.grad, normal, dim=-1)
    assert cos.median() > 0.99


def test_outside_grid_extension_and_loss():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    grid = SDFGrid.from_mesh(m.vertices, m.faces, resolution=32, padding=0.01)
    far = torch.tensor([[0.5, 0.0, 0.0]])
    assert abs(float(grid.sample(far)) - 0.45) < 2e-3   # border value + box distance
    inside = torch.zeros(2, 5, 3)
    inside[..., 0] = 0.02  # away from the SDF's kink at the centre
    assert grid.sample(inside).shape == (2, 5)
    loss = grid.penetration_loss(inside)
    assert abs(float(loss) - 0.03) < 1e-3
    assert float(grid.penetration_loss(far)) == 0.0
