"""`Pipeline.generate` / `generate_many` / `generate_to` refine by default (issue 17).

The bundled model on a short clip (32 frames, 2 unmasking iterations): the default output is
refined (its metadata records the settings; the hand parameters changed, nothing else did),
``refine=False`` is the decoder's raw output, and the refined motion penetrates the object less
than the raw one, measured by the metrics' own geometry (manifold3d booleans, not the
refinement's SDF lattice).
"""

from __future__ import annotations

import numpy as np
import pytest

from hoflow.pipeline import Pipeline, bundled_checkpoint

pytestmark = pytest.mark.skipif(not bundled_checkpoint().is_file(),
                                reason="bundled checkpoint not present")

KW = {"num_samples": 2, "seed": 7, "iterations": 2, "frames": 32}


@pytest.fixture(scope="module")
def pipe():
    return Pipeline.from_pretrained("small", device="cpu")


@pytest.fixture(scope="module")
def mug():
    from hoflow.commands.demo import builtin_object
    return builtin_object("mug")


@pytest.fixture(scope="module")
def raw_and_refined(pipe, mug):
    raw = pipe.generate_many([("pick up the mug", mug)], refine=False, **KW)[0]
    ref = pipe.generate_many([("pick up the mug", mug)], **KW)[0]
    return raw, ref


def test_refined_by_default_and_recorded(raw_and_refined):
    from hoflow.config import RefineConfig

    raw, ref = raw_and_refined
    for r, s in zip(raw, ref):
        assert r.metadata["refine"] is False
        meta = s.metadata["refine"]
        assert RefineConfig.from_metadata(meta) == RefineConfig() and "summary" in meta
        # everything but the refine record and the hand parameters is the raw sample's
        assert {k: v for k, v in s.metadata.items() if k != "refine"} == {
            k: v for k, v in r.metadata.items() if k != "refine"}
        assert s.text == r.text and s.fps == r.fps and s.num_frames == r.num_frames == 32
        np.testing.assert_array_equal(s.object.vertices, r.object.vertices)
        np.testing.assert_allclose(s.object_pose, r.object_pose, atol=1e-6)
        h, h0 = s.hands["right"], r.hands["right"]
        assert h.hand_model == h0.hand_model == "builtin"
        changed = [not np.array_equal(getattr(h, k), getattr(h0, k))
                   for k in ("global_orient", "hand_pose", "transl")]
        assert any(changed)
        # corrections, not a new motion: the wrist moves by millimetres to centimetres, not
        # decimetres (a hand whose back is in the mug is turned until its pads touch; 7.1 cm
        # at most, on frame 0, for this 2-iteration clip of the bundled model with the
        # watched vertices re-chosen every 4 steps; 4.5 cm every 8)
        assert np.abs(h.transl - h0.transl).max() < 0.08


def test_refined_output_penetrates_less(raw_and_refined):
    """The metrics' exact protocol on raw vs refined: deep penetration at least halved, never
    deeper on average; a sample
    that did not penetrate may touch a little now (a hand hovering over the moving object is
    pulled into contact), but the samples' total intersection volume drops."""
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator

    ev = SequenceEvaluator({"right": load_hand("builtin", "right")})
    raw, ref = raw_and_refined
    iv0 = iv1 = 0.0
    for r, s in zip(raw, ref):
        m0, m1 = ev.evaluate(r)[0], ev.evaluate(s)[0]
        # cm^3, cm: the intersection volume at least halved (or below 1 cm^3), never deeper.
        # (The demo target, IV < 1 cm^3 per sample, is a benchmark number:
        # benchmarks/results/demo_refine.md; the second bundled model's deepest demo sample
        # needs more than the default 30 steps, so it is not asserted here.)
        assert m1["IV"] < max(1.0, 0.5 * m0["IV"]), (m0, m1)
        assert m1["ID"] <= max(0.3, m0["ID"]), (m0, m1)
        if m0["ID"] > 0.3:
            assert m1["ID"] < m0["ID"], (m0["ID"], m1["ID"])
        iv0, iv1 = iv0 + m0["IV"], iv1 + m1["IV"]
    assert iv1 < iv0, (iv0, iv1)


def test_refine_false_and_settings(pipe, mug, raw_and_refined):
    from hoflow.config import RefineConfig
    from hoflow.errors import InputError

    raw, _ = raw_and_refined
    # generate() passes refine through; the raw output is reproducible bit for bit
    again = pipe.generate("pick up the mug", mug, refine=False, **KW)
    for a, b in zip(raw, again):
        for k in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_array_equal(getattr(a.hands["right"], k),
                                          getattr(b.hands["right"], k))
        np.testing.assert_array_equal(a.object_pose, b.object_pose)
    # settings as a RefineConfig or a dict; iterations 0 leaves the hands as generated
    zero = pipe.generate_many([("pick up the mug", mug)], refine=RefineConfig(iterations=0),
                              **KW)[0]
    for a, z in zip(raw, zero):
        np.testing.assert_allclose(z.hands["right"].transl, a.hands["right"].transl, atol=1e-6)
        assert z.metadata["refine"]["iterations"] == 0
    assert pipe.last_stats.refine_seconds > 0
    for bad in ({"iterations": -1}, {"steps": 3}, "yes"):
        with pytest.raises(InputError):
            pipe.generate_many([("pick up the mug", mug)], refine=bad, **KW)
    with pytest.raises(InputError, match="refine=False"):
        pipe.refine(raw, False)
    # the refinement's hand models are loaded once and kept
    assert pipe.refine_hands() is pipe.refine_hands()
    assert set(pipe.refine_hands()) == set(pipe.hands)


def test_refinement_is_deterministic_and_per_sample(pipe, raw_and_refined):
    """generate_many(refine=True) = the raw samples through pipe.refine, bit for bit (the
    refinement draws no random numbers), and a sample refined alone = the same sample refined
    beside others (as sampling is seeded per sample, the refinement is per sample too)."""
    raw, ref = raw_and_refined
    again = pipe.refine(raw)
    alone = pipe.refine([raw[1]])[0]
    for a, b in zip(again + [alone], ref + [ref[1]]):
        for key in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_allclose(getattr(a.sequence.hands["right"], key),
                                       getattr(b.hands["right"], key), atol=1e-6, rtol=0)
