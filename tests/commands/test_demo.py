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
    assert main(["demo", "--out", str(out), "--num-samples", "1"]) == 2   # no --force


def test_bundled_pipeline_is_seeded_and_batched(tmp_path):
    from hoflow.commands.demo import builtin_object

    pipe = Pipeline.from_pretrained("small", device="cpu")
    obj = builtin_object("bottle")
    a = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6)
    b = pipe.generate_many([("lift the bottle", obj)], num_samples=2, seed=7, iterations=6)
    assert [len(r) for r in a] == [2, 2]
    # sample k of a request does not depend on the rest of the batch (seed + 1000 r + k)
    c = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6)
    np.testing.assert_allclose(a[1][1].hands["right"].hand_pose,
                               c[1][1].hands["right"].hand_pose, atol=1e-5)
    assert not np.allclose(a[1][0].object_pose, b[0][0].object_pose)  # request index differs
    # batched internally (max_batch rows per sampler run): same samples, one progress count
    ticks = []
    d = pipe.generate_many([("pour from the bottle", obj), ("lift the bottle", obj)],
                           num_samples=2, seed=7, iterations=6, max_batch=3,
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
                           steps=2, metrics=False, view=False, progress=False)
    assert [f.name for f in run.files] == [f"lift_the_box_{obj.name}_{k}.npz" for k in (0, 1)]
    assert run.metrics is None and run.viewer is None
    ref = pipe.generate_many([("lift the box", obj)], num_samples=2, seed=3, iterations=2)[0]
    for f, s in zip(run.files, ref):
        got = Sequence.load(f)
        np.testing.assert_array_equal(got.object_pose, s.object_pose)
        np.testing.assert_array_equal(got.hands["right"].hand_pose, s.hands["right"].hand_pose)
