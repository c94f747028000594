"""Text-motion metrics (hoflow.evaluator.metrics) against hand-computed values."""

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from hoflow.evaluator import metrics as M


def _unit(x):
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_frechet_distance_closed_forms():
    # commuting covariances Q diag(a) Q^T, Q diag(b) Q^T: Tr sqrt(S1 S2) = sum sqrt(a b)
    q = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    a, b = np.array([1.0, 4.0, 0.25]), np.array([9.0, 1.0, 1.0])
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 2.0])
    want = 1 + 4 + (a + b - 2 * np.sqrt(a * b)).sum()    # |mu1-mu2|^2 = 5
    got = M.frechet_distance(mu1, q @ np.diag(a) @ q.T, mu2, q @ np.diag(b) @ q.T)
    assert got == pytest.approx(want, rel=1e-9)
    # non-commuting PSD pair (one singular): scipy's sqrtm of the product
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=(5, 5))
    s1, s2 = x @ x.T, y @ y.T + np.eye(5)
    ref = np.trace(s1 + s2 - 2 * scipy.linalg.sqrtm(s1 @ s2).real)
    assert M.frechet_distance(np.zeros(5), s1, np.zeros(5), s2) == pytest.approx(ref, rel=1e-6)


def test_fid_of_samples():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(200, 4))
    assert M.fid(a, a) == pytest.approx(0.0, abs=1e-8)
    shift = np.array([0.5, 0.0, -1.0, 0.0])
    assert M.fid(a, a + shift) == pytest.approx(1.25, rel=1e-8)   # same covariance
    with pytest.raises(Exception, match="at least 2"):
        M.fid(a[:1], a)


def test_r_precision_aligned_and_shuffled():
    rng = np.random.default_rng(2)
    m = _unit(rng.normal(size=(320, 16)))
    rp = M.r_precision(m, m)            # every motion is its own text's nearest
    assert (rp["top1"], rp["top3"], rp["batch"], rp["batches"]) == (1.0, 1.0, 32, 10)
    n = 6400                             # texts unrelated to the motions: 200 batches
    rnd = M.r_precision(_unit(rng.normal(size=(n, 16))), _unit(rng.normal(size=(n, 16))))
    for k in (1, 2, 3):                  # chance: k / 32, within 3 standard errors
        p = k / 32
        assert abs(rnd[f"top{k}"] - p) < 3 * np.sqrt(p * (1 - p) / n)


def test_r_precision_by_hand_and_duplicate_texts():
    # 3 motions, 3 texts: motion 0 is nearest text 1, then its own text 0
    m = np.array([[0.0, 0.0], [1.2, 0.0], [0.0, 10.0]])
    t = np.array([[2.0, 0.0], [1.0, 0.0], [0.0, 10.0]])
    rp = M.r_precision(m, t, top_k=2)
    # motion 0: text 1 at 1 < own at 2 -> rank 2; motion 1: own 0.2 < 0.8 -> 1; motion 2: 1
    assert rp["top1"] == pytest.approx(2 / 3) and rp["top2"] == 1.0 and rp["batch"] == 3
    # text 1 is the same string as text 0: a duplicate of its own text is no competitor
    rp = M.r_precision(m, t, texts=["lift", "lift", "pour"], top_k=2)
    assert rp["top1"] == 1.0


def test_mm_dist_diversity_multimodality():
    m = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0], [0.0, 3.0]])
    t = np.array([[0.0, 1.0], [3.0, 0.0], [0.0, 1.0], [0.0, 3.0]])
    assert M.mm_dist(m, t) == pytest.approx((1 + 4 + 0 + 0) / 4)
    # n < 300: all 6 pairs: 5, 1, 3, sqrt(18), sqrt(10), 2
    div, pairs = M.diversity(m)
    assert pairs == 6 and div == pytest.approx((5 + 1 + 3 + 18 ** 0.5 + 10 ** 0.5 + 2) / 6)
    # n >= 300: T2M's two draws of 300 distinct indices, paired in order
    big = np.random.default_rng(3).normal(size=(400, 3))
    rng = np.random.default_rng(7)
    i, j = rng.choice(400, 300, replace=False), rng.choice(400, 300, replace=False)
    assert M.diversity(big, seed=7) == (pytest.approx(np.linalg.norm(big[i] - big[j], axis=1)
                                                      .mean()), 300)
    # two prompts with two samples each, one prompt with one (skipped)
    x = np.array([[0.0, 0.0], [0.0, 2.0], [1.0, 0.0], [4.0, 0.0], [9.0, 9.0]])
    mm, n = M.multimodality(x, ["a", "a", "b", "b", "c"])
    assert n == 2 and mm == pytest.approx((2 + 3) / 2)
    # > 10 pairs (6 samples: 15 pairs): 10 distinct ones drawn; on a line 0..5 the mean of
    # any 10 of the 15 distances lies between the 10 smallest and the 10 largest
    line = np.array([[float(k), 0.0] for k in range(6)])
    v, n = M.multimodality(line, ["p"] * 6)
    d = sorted(abs(a - b) for a in range(6) for b in range(a + 1, 6))
    assert n == 1 and np.mean(d[:10]) <= v <= np.mean(d[-10:])
    assert np.isnan(M.multimodality(x[:1], ["a"])[0])


def test_action_accuracy():
    acc = M.action_accuracy(["lift", "pour", "lift", "shake"], ["lift", "lift", "lift", None])
    assert acc["accuracy"] == pytest.approx(2 / 3) and acc["num_labelled"] == 3
    assert acc["per_intent"] == {"lift": {"accuracy": pytest.approx(2 / 3), "n": 3}}
    assert np.isnan(M.action_accuracy(["a"], [None])["accuracy"])
