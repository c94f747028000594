"""PointNet++ spatial encoder: FPS and ball query vs brute-force numpy, once-per-object
grouping == per-frame grouping, factored first layer == textbook evaluation on materialised
57-d descriptors, the LRU grouping cache, and the FLOP count vs torch's FlopCounterMode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.utils.flop_counter import FlopCounterMode

from hoflow.config import get_vae_config
from hoflow.models.features import point_affine, point_features
from hoflow.models.vae.pointnet2 import (GroupingCache, PointNet2Encoder, ball_query,
                                     compute_grouping, farthest_point_sample)


def _fps_numpy(points: np.ndarray, npoint: int) -> list[int]:
    """Textbook FPS from index 0: repeatedly take the point farthest from the chosen set."""
    chosen = [0]
    for _ in range(npoint - 1):
        d = np.min([((points - points[c]) ** 2).sum(-1) for c in chosen], axis=0)
        chosen.append(int(np.argmax(d)))
    return chosen


def _ball_numpy(centroids: np.ndarray, points: np.ndarray, radius: float, k: int) -> np.ndarray:
    out = np.zeros((len(centroids), k), np.int64)
    for s, c in enumerate(centroids):
        inside = [i for i in range(len(points)) if ((points[i] - c) ** 2).sum() < radius ** 2][:k]
        out[s] = inside + [inside[0]] * (k - len(inside))
    return out


def test_farthest_point_sample_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3, 200, 3))
    got = farthest_point_sample(torch.tensor(pts), 40).numpy()
    for b in range(3):
        assert got[b].tolist() == _fps_numpy(pts[b], 40)


def test_ball_query_matches_brute_force():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(2, 300, 3))
    cidx = farthest_point_sample(torch.tensor(pts), 25)
    cents = np.take_along_axis(pts, cidx.numpy()[..., None], axis=1)
    radii = np.array([0.3, 0.6])
    got = ball_query(torch.tensor(cents), torch.tensor(pts), torch.tensor(radii), 12).numpy()
    for b in range(2):
        np.testing.assert_array_equal(got[b], _ball_numpy(cents[b], pts[b], radii[b], 12))
    # short balls exist at r = 0.3 (so the padding rule is exercised)
    assert any(len(set(row)) < 12 for row in got[0])


def _inputs(seed=0, B=2, F=5, P=128):
    """Canonical points, per-frame object poses and joint transforms (random rigid)."""
    rng = np.random.default_rng(seed)

    def rigid(n, scale):
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
        T[:, :3, 3] = rng.normal(scale=scale, size=(n, 3))
        return torch.tensor(T, dtype=torch.float32)

    canonical = torch.tensor(rng.normal(scale=0.05, size=(B, P, 3)), dtype=torch.float32)
    To = rigid(B * F, 0.2).reshape(B, F, 4, 4)
    Tj = rigid(B * F * 16, 0.2).reshape(B, F, 16, 4, 4)
    return canonical, To, Tj


def _encoder(seed=0):
    torch.manual_seed(seed)
    return PointNet2Encoder(get_vae_config("tiny").pointnet).eval()


def test_grouping_once_equals_per_frame_grouping():
    canonical, To, Tj = _inputs()
    enc = _encoder()
    M, c = point_affine(To, Tj)
    once = enc(canonical, M, c, object_ids=torch.tensor([7, 8]))
    per_frame = enc(canonical, M, c, per_frame_grouping=True)
    assert once.shape == (2, 5, enc.out_dim)
    # Same neighbourhoods -> the same numbers, bit for bit (on CPU; only the batch layout of
    # the products differs, which could change the last bit on another BLAS).
    assert torch.equal(once, per_frame)
    # and the indices themselves are identical frame by frame
    g_once = compute_grouping(canonical, enc.cfg)
    g_frames = compute_grouping(canonical.repeat_interleave(5, dim=0), enc.cfg)
    for a, b in zip(g_once.neighbours + g_once.centroids, g_frames.neighbours + g_frames.centroids):
        assert torch.equal(a.repeat_interleave(5, dim=0), b)


def test_grouping_from_canonical_equals_grouping_from_world_points():
    """Rigid motion preserves distances, so world-frame grouping finds the same balls
    (checked on float64 points, where no distance sits within rounding of a radius)."""
    canonical, To, _ = _inputs(seed=3)
    canonical, To = canonical.double(), To.double()
    cfg = get_vae_config("tiny").pointnet
    g_can = compute_grouping(canonical, cfg)
    world = canonical @ To[:, 2, :3, :3].transpose(-1, -2) + To[:, 2, None, :3, 3]
    g_world = compute_grouping(world, cfg)
    for a, b in zip(g_can.neighbours + g_can.centroids, g_world.neighbours + g_world.centroids):
        assert torch.equal(a, b)


def test_factored_forward_equals_explicit_57d_forward():
    canonical, To, Tj = _inputs(seed=1)
    enc = _encoder(1)
    M, c = point_affine(To, Tj)
    fast = enc(canonical, M, c)
    ref = enc.forward_explicit(point_features(canonical, To, Tj), canonical)
    torch.testing.assert_close(fast, ref, atol=2e-5, rtol=1e-4)
    # descriptors matter: a different hand pose gives a different frame feature
    Tj2 = Tj.clone()
    Tj2[..., :3, 3] += 0.05
    M2, c2 = point_affine(To, Tj2)
    assert (enc(canonical, M2, c2) - fast).abs().max() > 1e-3


def test_grouping_cache_hits_and_lru_eviction():
    canonical, _, _ = _inputs(seed=2, B=3)
    cfg = get_vae_config("tiny").pointnet
    cache = GroupingCache(maxsize=2)
    g1 = cache.get(canonical, cfg, torch.tensor([0, 1, 2]))
    assert (cache.hits, cache.misses, len(cache._store)) == (0, 3, 2)
    g2 = cache.get(canonical[1:], cfg, torch.tensor([1, 2]))  # both still cached
    assert (cache.hits, cache.misses) == (2, 3)
    for a, b in zip(g1.neighbours, g2.neighbours):
        assert torch.equal(a[1:], b)
    cache.get(canonical[:1], cfg, torch.tensor([0]))           # 0 was evicted first
    assert cache.misses == 4
    # no ids: keyed by the points' hash
    cache.get(canonical[:1], cfg, None)
    cache.get(canonical[:1].clone(), cfg, None)
    assert cache.hits == 3


def test_flops_per_frame_matches_flop_counter():
    canonical, To, Tj = _inputs(seed=4, B=1, F=3)
    enc = _encoder()
    M, c = point_affine(To, Tj)
    with FlopCounterMode(display=False) as counter:
        enc(canonical, M, c)
    assert counter.get_total_flops() == 3 * enc.flops_per_frame(canonical.shape[1])
