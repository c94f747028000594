"""Diversity (SD-1) and reconstruction (REC-1..4) closed-form cases of metrics.md §4."""

import numpy as np
import pytest

from hoflow.errors import InputError
from hoflow.metrics.diversity import diversity_by_prompt, reference_frames, sd_rms, sd_squared
from hoflow.metrics.recon import (joint_error_mm, object_chamfer_cm2,
                                  object_translation_error_mm, posed_points, vertex_error_mm)


def _sd1(T=10, V=1556):
    base = np.random.default_rng(0).normal(size=(T, V, 3))
    offs = np.array([(0, 0, 0), (0.03, 0, 0), (0, 0.04, 0)])
    return np.stack([base + o for o in offs])


def test_sd1_both_forms():
    x = _sd1()
    assert sd_rms(x) == pytest.approx(0.04)
    assert sd_squared(x, per_vertex=True) == pytest.approx(0.0016667, rel=1e-4)
    assert sd_squared(x) == pytest.approx(25.933, rel=1e-4)
    assert np.isnan(sd_rms(x[:1]))
    with pytest.raises(InputError):
        sd_rms(np.zeros((3, 4, 3)))


def test_diversity_by_prompt_groups_and_subsamples():
    x = _sd1(T=25, V=20)
    groups = {"a": list(x), "b": [x[0], x[0]], "single": [x[0]]}
    out = diversity_by_prompt(groups)
    assert out["num_prompts"] == 2
    assert out["per_prompt"]["a"]["SD_rms"] == pytest.approx(0.04)
    assert out["per_prompt"]["b"]["SD_rms"] == 0.0
    assert out["SD_rms"] == pytest.approx(0.02)
    assert reference_frames([x[0], x[1][:11]]).shape == (2, 2, 20, 3)   # [::10], cut to shortest
    assert out["OD_rms"] > 0


def test_reconstruction_cases():
    rng = np.random.default_rng(1)
    gt_j = rng.normal(size=(5, 21, 3))
    assert joint_error_mm(gt_j + np.array([1, 2, 2]) / 1000, gt_j) == pytest.approx(3.0)
    gt_v = rng.normal(size=(5, 778, 3))
    assert vertex_error_mm(gt_v + np.array([0, 3, 4]) / 1000, gt_v) == pytest.approx(5.0)
    t = rng.normal(size=(7, 3))
    assert object_translation_error_mm(t + np.array([3, 4, 0]) / 1000, t) == pytest.approx(5.0)
    P = np.array([[[0, 0, 0], [0.10, 0, 0]]])
    Q = P + np.array([0.003, 0.004, 0])
    assert object_chamfer_cm2(P, Q) == pytest.approx(0.5)          # REC-4
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [0, 0, 0.05]
    world = posed_points(P[0], poses)
    assert world.shape == (2, 2, 3) and world[1, 0, 2] == pytest.approx(0.05)
    with pytest.raises(InputError):
        joint_error_mm(gt_j, gt_j[:3])
    with pytest.raises(InputError):
        vertex_error_mm(gt_v * np.nan, gt_v)
