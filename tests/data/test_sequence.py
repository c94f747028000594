"""Sequence dataclass + .npz motion file: exact round trip, pickle refusal, validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import (FORMAT_VERSION, HandParams, ObjectInfo, Sequence, load_motion,
                                  sample_surface_points, save_motion)
from hoflow.errors import InputError, OutputExistsError


def cube():
    v = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)], np.float32)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int64)
    return v * 0.1, f


def make_seq(n=7, seed=0, hands=("right", "left"), contact=True):
    rng = np.random.default_rng(seed)
    v, f = cube()
    pose = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    pose[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    pose[:, :3, 3] = rng.normal(size=(n, 3))
    hp = {}
    for s in hands:
        hp[s] = HandParams(rng.normal(size=(n, 3)), rng.normal(size=(n, 45)) * .2,
                           rng.normal(size=(n, 3)), rng.normal(size=10),
                           rest_wrist=rng.normal(size=3) if s == "right" else None,
                           contact=(rng.random(n) > .5) if contact else None)
    return Sequence(fps=20.0, text="lift the mug", object=ObjectInfo.from_mesh("mug", v, f),
                    object_pose=pose, hands=hp,
                    metadata={"dataset": "unit", "split": "test", "nested": {"a": [1, 2.5]}})


def assert_same(a: Sequence, b: Sequence):
    assert a.fps == b.fps and a.text == b.text and a.metadata == b.metadata
    for k in ("name",):
        assert getattr(a.object, k) == getattr(b.object, k)
    for k in ("vertices", "faces", "points"):
        x, y = getattr(a.object, k), getattr(b.object, k)
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert a.object_pose.dtype == b.object_pose.dtype and np.array_equal(a.object_pose, b.object_pose)
    assert list(a.hands) == list(b.hands)
    for s in a.hands:
        ha, hb = a.hands[s], b.hands[s]
        for k in ("global_orient", "hand_pose", "transl", "betas", "rest_wrist", "contact"):
            x, y = getattr(ha, k), getattr(hb, k)
            assert (x is None) == (y is None), k
            if x is not None:
                assert x.dtype == y.dtype and np.array_equal(x, y), k
        assert (ha.flat_hand_mean, ha.pca_expanded, ha.hand_model) == \
               (hb.flat_hand_mean, hb.pca_expanded, hb.hand_model)


@pytest.mark.parametrize("hands", [("right", "left"), ("right",), ()])
def test_motion_file_round_trip_is_exact(tmp_path, hands):
    seq = make_seq(hands=hands, contact=bool(hands))
    p = save_motion(seq, tmp_path / "m.npz")
    back = load_motion(p)
    assert_same(seq, back)
    with np.load(p, allow_pickle=False) as z:  # the documented keys, plain dtypes
        assert int(z["format_version"]) == FORMAT_VERSION
        assert z["text"].dtype.kind == "U" and z["metadata"].dtype.kind == "U"
        assert all(z[k].dtype != object for k in z.files)


def test_refuses_overwrite_and_pickled_objects(tmp_path):
    seq = make_seq()
    p = seq.save(tmp_path / "m.npz")
    with pytest.raises(OutputExistsError):
        seq.save(p)
    seq.save(p, force=True)
    arrays = seq.to_arrays()
    arrays["metadata"] = np.array({"evil": 1}, dtype=object)  # needs pickle to load
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError, match="pickled"):
        Sequence.load(tmp_path / "bad.npz")


def test_newer_format_version_and_missing_key(tmp_path):
    arrays = make_seq().to_arrays()
    arrays["format_version"] = np.array(FORMAT_VERSION + 1)
    np.savez(tmp_path / "new.npz", **arrays)
    with pytest.raises(InputError, match="newer hoflow"):
        Sequence.load(tmp_path / "new.npz")
    del arrays["object_pose"]
    arrays["format_version"] = np.array(1)
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(InputError, match="object_pose"):
        Sequence.load(tmp_path / "old.npz")
    with pytest.raises(InputError, match="no such file"):
        Sequence.load(tmp_path / "absent.npz")


def _broken(**change):
    seq = make_seq()
    kw = dict(fps=seq.fps, text=seq.text, object=seq.object, object_pose=seq.object_pose,
              hands=seq.hands, metadata={"source": "x.npz"})
    kw.update(change)
    return lambda: Sequence(**kw)


def test_validation_errors():
    good = make_seq()
    scaled = good.object_pose.copy(); scaled[2, :3, :3] *= 1.1
    mirrored = good.object_pose.copy(); mirrored[1, :3, 0] *= -1
    lastrow = good.object_pose.copy(); lastrow[0, 3, 0] = 0.5
    nan = good.object_pose.copy(); nan[3, 0, 3] = np.nan
    cases = [
        (_broken(object_pose=scaled), r"object_pose\[2\].*rigid"),
        (_broken(object_pose=mirrored), r"object_pose\[1\].*det"),
        (_broken(object_pose=lastrow), r"object_pose\[0\]"),
        (_broken(object_pose=nan), "NaN"),
        (_broken(object_pose=good.object_pose[:, :3]), r"object_pose: expected shape \(N,4,4\)"),
        (_broken(fps=0), "fps"),
        (_broken(hands={"right": good.hands["right"].take(slice(0, 5))}), "7 frames"),
        (_broken(hands={"middle": good.hands["right"]}), "sides"),
    ]
    for make, pattern in cases:
        with pytest.raises(InputError, match=pattern) as e:
            make()
        assert str(e.value).startswith("x.npz")
    h = good.hands["right"]
    bad_pose = HandParams(h.global_orient, h.hand_pose[:, :24], h.transl)
    with pytest.raises(InputError, match=r"right.hand_pose: expected shape \(7,45\)"):
        _broken(hands={"right": bad_pose})()
    with pytest.raises(InputError, match="JSON"):
        Sequence(fps=20, text="", object=good.object, object_pose=good.object_pose,
                 metadata={"x": object()}).to_arrays()


def test_object_world_points_and_slice():
    seq = make_seq(n=5)
    R = Rotation.from_matrix(seq.object_pose[:, :3, :3].astype(np.float64))
    for i in range(5):
        ref = R[i].apply(seq.object.points) + seq.object_pose[i, :3, 3]
        np.testing.assert_allclose(seq.object_world_points()[i], ref, atol=1e-5)
    sub = seq.slice(slice(1, 4))
    assert sub.num_frames == 3 and np.array_equal(sub.object_pose, seq.object_pose[1:4])
    assert np.array_equal(sub.hands["left"].hand_pose, seq.hands["left"].hand_pose[1:4])
    mask = np.array([True, False, True, False, False])
    assert np.array_equal(seq.slice(mask).hands["right"].transl, seq.hands["right"].transl[[0, 2]])


def test_surface_samples_lie_on_the_cube_and_are_seeded():
    v, f = cube()
    p = sample_surface_points(v, f, 2000, seed=3)
    assert p.shape == (2000, 3) and p.dtype == np.float32
    np.testing.assert_allclose(np.abs(p).max(axis=1), 0.05, atol=1e-6)  # on a face
    assert np.array_equal(p, sample_surface_points(v, f, 2000, seed=3))
    # uniform by area: each of the 6 faces gets about 1/6 of the points
    axis = np.argmax(np.abs(p), axis=1)
    face_of = axis * 2 + (p[np.arange(2000), axis] > 0)
    counts = np.bincount(face_of, minlength=6)
    assert counts.min() > 2000 / 6 * 0.75


class _WristOnlyHand(torch.nn.Module):
    """A stand-in HandModel: one vertex at the posed wrist (J0 + transl)."""

    def __init__(self, j0):
        super().__init__()
        self.register_buffer("rest_joints", torch.tensor([j0] * 16, dtype=torch.float32))

    def forward(self, global_orient, hand_pose, transl, betas=None):
        from hoflow.hands.base import HandOutput
        v = (self.rest_joints[0] + transl)[:, None]
        return HandOutput(v, v.expand(-1, 16, 3), v.expand(-1, 21, 3), None)


def test_hand_output_keeps_the_wrist_where_the_data_put_it():
    seq = make_seq(n=4)
    h = seq.hands["right"]
    verts = seq.hand_vertices(_WristOnlyHand([0.3, -0.2, 0.1]), "right")
    # wrist = rest_wrist (J0 the data was fitted for) + transl, whatever the model's own J0
    np.testing.assert_allclose(verts[:, 0].numpy(), h.rest_wrist + h.transl, atol=1e-6)
    left = seq.hand_vertices(_WristOnlyHand([0.3, -0.2, 0.1]), "left")  # no rest_wrist recorded
    np.testing.assert_allclose(left[:, 0].numpy(), np.array([0.3, -0.2, 0.1]) + seq.hands["left"].transl, atol=1e-6)


def test_inspect_describes_files_and_folders(tmp_path, capsys):
    from hoflow.data.inspect import describe, describe_motion

    seq = make_seq(n=7)
    seq.save(tmp_path / "a.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    text = describe_motion(tmp_path / "a.npz")
    assert "'lift the mug'" in text and "7 at 20 fps (0.35 s)" in text
    assert "mug (8 vertices, 12 faces, 1024 points, extent 10.0 x 10.0 x 10.0 cm)" in text
    assert "contact in %d/7 frames" % seq.hands["right"].contact.sum() in text
    lines = describe(tmp_path).splitlines()
    assert lines[0].endswith("7 frames @ 20 fps, mug, hands right+left, 'lift the mug'")
    assert "INVALID" in lines[1] and "not a zip archive" in lines[1]
    with pytest.raises(InputError, match="no such file or folder"):
        describe(tmp_path / "missing")
