"""BPS: shipped basis = its generator; encoding vs brute-force nearest distances."""

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from hoflow.errors import InputError
from hoflow.geometry.bps import (BPS_RADIUS, bps_encode, default_basis, generate_basis,
                                 load_basis)


def test_shipped_basis_is_the_documented_sampling():
    b = default_basis()
    assert b.shape == (4096, 3) and b.dtype == np.float32
    np.testing.assert_array_equal(b, generate_basis())      # asset == generator output
    r = np.linalg.norm(b, axis=1)
    assert r.max() <= BPS_RADIUS
    # uniform in a ball: P(r < R/2) = 1/8; mean radius = 3R/4
    assert abs((r < BPS_RADIUS / 2).mean() - 0.125) < 0.02
    assert abs(r.mean() - 0.75 * BPS_RADIUS) < 0.005


def test_encode_matches_brute_force():
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(1024, 3)) * 0.05
    e = bps_encode(cloud)
    ref = cdist(default_basis().astype(np.float64), cloud).min(axis=1)
    assert e.shape == (4096,)
    np.testing.assert_allclose(e, ref, rtol=1e-6, atol=1e-7)
    batch = np.stack([cloud, cloud + 0.01])
    eb = bps_encode(batch)
    assert eb.shape == (2, 4096)
    np.testing.assert_allclose(eb[1], cdist(default_basis(), cloud + 0.01).min(1), atol=1e-6)


def test_external_basis(tmp_path):
    basis = np.array([[0, 0, 0], [1, 0, 0]], dtype=np.float64)
    np.savez(tmp_path / "b.npz", basis=basis)
    np.save(tmp_path / "b.npy", basis)
    np.savez(tmp_path / "other.npz", pts=basis)
    for p, key in ((tmp_path / "b.npz", "basis"), (tmp_path / "b.npy", "basis"),
                   (tmp_path / "other.npz", "pts")):
        b = load_basis(p, key=key)
        np.testing.assert_allclose(bps_encode(np.array([[0.5, 0, 0]]), b), [0.5, 0.5])
    with pytest.raises(InputError, match="key"):
        load_basis(tmp_path / "other.npz")
    with pytest.raises(InputError):
        load_basis(tmp_path / "missing.npz")
    with pytest.raises(InputError):
        bps_encode(np.zeros((0, 3)))
