"""`hoflow demo` and the bundled checkpoint, end to end (the user's first command)."""

import json

import numpy as np
import pytest

from hoflow.cli import main
from hoflow.data.sequence import Sequence
from hoflow.pipeline import Pipeline, bundled_checkpoint

pytestmark = pytest.mark.skipif(not bundled_checkpoint().is_file(),
                                reason="bundled checkpoint not present")


@pytest.mark.slow
def test_demo_writes_motion_files_viewer_and_metrics(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--num-samples", "1"]) == 0
    text = capsys.readouterr().out
    assert "viewer page" in text
    seq = Sequence.load(out / "demo_mug_0.npz")
    assert seq.num_frames == 160 and seq.text == "pick up the mug" and "right" in seq.hands
    assert (out / "index.html").stat().st_size > 100_000
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["sequences"] == 1 and "CR" in summary["metrics"][0]
    # refined by default: the file records it, metrics.json has the raw numbers beside
    assert seq.metadata["refine"]["iterations"] >= 1 and summary["refined"] is True
    row = summary["metrics"][0]
    assert set(row["raw"]) >= {"CR", "ID", "IV", "Phy"} and row["refine_seconds"] > 0
    assert "raw -> refined" in text
    assert main(["demo", "--out", str(out), "--num-samples", "1"]) == 2   # no --force


def test_bundled_pipeline_is_seeded_and_batched(tmp_path):
    from hoflow.commands.demo import builtin_object

    pipe = Pipeline.from_pretrained("small", device="cpu")
    obj = builtin_object("bottle")
    # the sampler's seeding and batching, on its raw output (refinement: tests/pipeline/)
    a = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6, refine=False)
    b = pipe.generate_many([("lift the bottle", obj)], num_samples=2, seed=7, iterations=6,
                           refine=False)
    assert [len(r) for r in a] == [2, 2]
    # sample k of a request does not depend on the rest of the batch (seed + 1000 r + k)
    c = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6, refine=False)
    np.testing.assert_allclose(a[1][1].hands["right"].hand_pose,
                               c[1][1].hands["right"].hand_pose, atol=1e-5)
    assert not np.allclose(a[1][0].object_pose, b[0][0].object_pose)  # request index differs
    # batched internally (max_batch rows per sampler run): same samples, one progress count
    ticks = []
    d = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6, max_batch=3, refine=False,
                           progress=lambda done, total: ticks.append((done, total)))
    for ra, rd in zip(a, d):
        for sa, sd in zip(ra, rd):
            np.testing.assert_allclose(sa.hands["right"].hand_pose, sd.hands["right"].hand_pose,
                                       atol=1e-4)
    assert ticks[-1][0] == ticks[-1][1] == 2 * 6 and [t for t, _ in ticks] == sorted(
        t for t, _ in ticks)
    R = a[0][0].object_pose[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (160, 1, 1)),
                               atol=1e-4)


def test_generate_to_writes_what_generate_many_returns(tmp_path):
    """`Pipeline.generate_to`: the library call behind generate / demo / sample."""
    from hoflow.commands.demo import builtin_object

    pipe = Pipeline.from_pretrained("small", device="cpu")
    obj = builtin_object("box")
    run = pipe.generate_to([("lift the box", obj)], tmp_path / "o", num_samples=2, seed=3,
                           steps=2, frames=32, metrics=False, view=False, progress=False)
    assert [f.name for f in run.files] == [f"lift_the_box_{obj.name}_{k}.npz" for k in (0, 1)]
    assert run.metrics is None and run.viewer is None
    # both refined (the default): the refinement is deterministic
    ref = pipe.generate_many([("lift the box", obj)], num_samples=2, seed=3, iterations=2,
                             frames=32)[0]
    assert run.refined and run.refine == {k: v for k, v in ref[0].metadata["refine"].items()
                                          if k != "summary"}
    for f, s in zip(run.files, ref):
        got = Sequence.load(f)
        np.testing.assert_array_equal(got.object_pose, s.object_pose)
        np.testing.assert_array_equal(got.hands["right"].hand_pose, s.hands["right"].hand_pose)


def test_no_refine_demo_writes_the_raw_generation(tmp_path, capsys):
    """`hoflow demo --no-refine` = `generate_many(refine=False)`, bit for bit; the default demo
    writes refined files (different hands, same object motion, metadata saying so)."""
    from hoflow.commands.demo import builtin_object

    opts = ["--num-samples", "2", "--seed", "7", "--frames", "32", "--steps", "2",
            "--no-view", "--no-metrics"]
    assert main(["demo", "--out", str(tmp_path / "raw"), "--no-refine", *opts]) == 0
    assert main(["demo", "--out", str(tmp_path / "ref"), *opts]) == 0
    assert "raw output, not refined" in capsys.readouterr().out
    pipe = Pipeline.from_pretrained("small", device="cpu")
    ref = pipe.generate_many([("pick up the mug", builtin_object("mug", 7))], num_samples=2,
                             seed=7, frames=32, iterations=2, refine=False)[0]
    for k, s in enumerate(ref):
        raw = Sequence.load(tmp_path / "raw" / f"demo_mug_{k}.npz")
        fine = Sequence.load(tmp_path / "ref" / f"demo_mug_{k}.npz")
        assert raw.metadata["refine"] is False and fine.metadata["refine"]["summary"]
        np.testing.assert_array_equal(raw.object_pose, s.object_pose)
        for key in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_array_equal(getattr(raw.hands["right"], key),
                                          getattr(s.hands["right"], key))
        assert not np.array_equal(fine.hands["right"].transl, raw.hands["right"].transl)
