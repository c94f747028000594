"""The refinement against the geometry (issue 17): every check is a closed-form distance to a
sphere of known radius, or an exact inside test against the other hand's closed mesh, never
the refinement's own SDF lattice."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import trimesh
from _refine_scenes import FPS, FRAMES, RADIUS, grasp_scene, hand_vertices, make_scene, sphere, \
    sphere_distance

from hoflow.config import RefineConfig
from hoflow.data.sequence import HandParams, Sequence
from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF
from hoflow.hands import load_hand
from hoflow.refine import RefineResult, refine_sequences


def refine(seq, hand, **cfg) -> RefineResult:
    return refine_sequences([seq], {"right": hand}, RefineConfig(**cfg))[0]


def test_pushed_into_a_sphere_comes_out_to_its_surface(hand):
    seq = make_scene(hand, gap=-0.008, moving=False)
    assert sphere_distance(seq, hand).min() == pytest.approx(-0.008, abs=1e-5)
    d = sphere_distance(refine(seq, hand).sequence, hand)
    assert d.min() > -0.001                       # max penetration below 1 mm, every frame
    assert d.min(axis=1).max() < 0.003            # and it stays at the surface, not thrown off


def test_shallow_in_a_still_sphere_is_not_thrown_off(hand):
    # 3 mm inside a still sphere (shallower than keep_depth: no contact term holds the hand):
    # pushed out to the surface, not flung away by Adam's ~lr first steps and momentum
    seq = make_scene(hand, gap=-0.003, moving=False)
    d = sphere_distance(refine(seq, hand).sequence, hand)
    assert d.min() > 0.0
    assert d.min(axis=1).max() < 0.003
    flung = sphere_distance(refine(seq, hand, limit_free_steps=False, step_bound=False
                                   ).sequence, hand)
    assert flung.min(axis=1).min() > 0.01          # what it did before: 1.7 cm off


def test_pushed_into_a_held_sphere_comes_out_too(hand):
    # the object moves (held): contact pulls the hand in, penetration pushes it out
    d = sphere_distance(refine(make_scene(hand, gap=-0.008, moving=True), hand).sequence,
                        hand)
    assert d.min() > -0.001
    assert d.min(axis=1).max() < 0.003


def test_contact_rows_take_their_own_penetration_margin(hand):
    # contact_penetration_margin -0.5 mm: on a held sphere the hand, 8 mm in, is pushed out
    # only until its deepest vertex is about 0.5 mm inside (touching, as a real grip sinks),
    # where the 1 mm penetration_margin (None) leaves it outside on every frame; a frame that
    # is not a contact row (a still sphere, 3 mm in: shallower than keep_depth) keeps the
    # 1 mm margin
    seq = make_scene(hand, gap=-0.008, moving=True)
    outside = sphere_distance(refine(seq, hand, contact_penetration_margin=None).sequence,
                              hand).min(axis=1)
    sunk = sphere_distance(refine(seq, hand, contact_penetration_margin=-0.0005).sequence,
                           hand).min(axis=1)
    assert (outside > 0).all()
    assert (sunk < 0).all() and sunk.min() > -0.0015
    still = make_scene(hand, gap=-0.003, moving=False)
    d = sphere_distance(refine(still, hand, contact_penetration_margin=-0.0005).sequence, hand)
    assert d.min() > 0.0005
    with pytest.raises(InputError, match="contact_penetration_margin"):
        RefineConfig(contact_penetration_margin=0.01).validate()


@pytest.fixture(scope="module")
def resting_grasp(hand):
    """A synthesised grasp of the sphere, the sphere then shrunk by the grasp's deepest
    squeeze + 0.3 mm: the hand rests on it with ~20 pad / palm vertices within 3 mm."""
    from hoflow.synth.grasp import GraspSampler
    from hoflow.synth.grasp_hand import GraspHand

    s = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    g, _ = GraspSampler(GraspHand(hand), s.vertices, s.faces).sample(np.random.default_rng(0))
    assert g is not None
    radius = RADIUS + float((np.linalg.norm(g.vertices, axis=1) - RADIUS).min()) - 3e-4
    return grasp_scene(g, radius, moving=True), radius


def test_resting_in_contact_stays_put(hand, resting_grasp):
    seq, radius = resting_grasp
    d0 = sphere_distance(seq, hand, radius)
    assert d0.min() == pytest.approx(3e-4, abs=2e-5)       # touching, not penetrating
    out = refine(seq, hand).sequence
    move = np.linalg.norm(hand_vertices(out, hand) - hand_vertices(seq, hand), axis=-1)
    assert move.max() < 0.001


@pytest.mark.parametrize("depth", [0.0015, 0.0025])
def test_a_grip_sunk_into_a_held_sphere_is_pushed_out_not_thrown(hand, resting_grasp, depth):
    # the resting grasp with the sphere grown so its deepest vertex is `depth` inside: it has
    # depth + the 1 mm margin to travel. Adam's first step is about lr (10 mm) in every
    # parameter whatever the gradient's size, so without the step bound the hand was thrown
    # and brought back: vertices moved 10 cm (median 2-3 cm), the grip ending still inside
    import dataclasses

    seq, radius = resting_grasp
    r = radius + 3e-4 + depth
    seq = dataclasses.replace(seq, object=sphere(r))
    assert sphere_distance(seq, hand, r).min() == pytest.approx(-depth, abs=2e-5)
    out = refine(seq, hand).sequence
    d = sphere_distance(out, hand, r)
    move = np.linalg.norm(hand_vertices(out, hand) - hand_vertices(seq, hand), axis=-1)
    assert d.min() > 0.0                          # out, on every frame
    assert d.min(axis=1).max() < 0.001            # and still touching on every frame
    assert np.median(move) < depth + 0.001        # about the travel it needs
    assert move.max() < 0.02
    thrown = refine(seq, hand, step_bound=False).sequence
    assert np.linalg.norm(hand_vertices(thrown, hand) - hand_vertices(seq, hand),
                          axis=-1).max() > 0.05  # what it did before


def test_hovering_near_a_moving_object_is_pulled_into_contact(hand):
    seq = make_scene(hand, gap=0.01, moving=True)
    r = refine(seq, hand)
    assert r.sequence.metadata["refine"]["summary"]["held_frames"] == FRAMES
    d = sphere_distance(r.sequence, hand)
    assert d.min(axis=1).max() < 0.002            # in contact on every (moving) frame
    assert d.min() > -0.0015                      # without sinking in


def test_hovering_near_a_still_object_is_left_alone(hand):
    seq = make_scene(hand, gap=0.01, moving=False)
    r = refine(seq, hand)
    assert r.sequence.metadata["refine"]["summary"]["held_frames"] == 0
    move = np.linalg.norm(hand_vertices(r.sequence, hand) - hand_vertices(seq, hand), axis=-1)
    assert move.max() < 1e-4


def test_still_unheld_object_is_not_dragged(hand):
    # object corrections on, the hand penetrating a still object: nothing holds it
    seq = make_scene(hand, gap=-0.006, moving=False)
    r = refine(seq, hand, object_corrections=True)
    np.testing.assert_allclose(r.sequence.object_pose, seq.object_pose, atol=1e-7)
    assert sphere_distance(r.sequence, hand).min() > -0.001     # the hand moved instead


def test_held_object_may_be_corrected(hand):
    # object corrections on a held object: the pose changes, stays rigid, moves little
    seq = make_scene(hand, gap=-0.006, moving=True)
    r = refine(seq, hand, object_corrections=True)
    P0, P1 = seq.object_pose.astype(np.float64), r.sequence.object_pose.astype(np.float64)
    R = P1[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-5)
    assert np.abs(P1[:, :3, 3] - P0[:, :3, 3]).max() < 0.01
    assert sphere_distance(r.sequence, hand).min() > -0.001


def test_two_hands_pressed_together_are_separated():
    right, left = load_hand("builtin", "right"), load_hand("builtin", "left")
    T = 4
    obj = np.tile(np.eye(4), (T, 1, 1))
    obj[:, :3, 3] = [0.0, -0.3, 0.0]                          # the object far away
    z = np.zeros((T, 3))
    hands = {"right": HandParams(z, np.zeros((T, 45)), z, hand_model="builtin"),
             # palm up (turned about x), 2.5 cm under the right palm: the palms overlap
             "left": HandParams(np.tile([np.pi, 0, 0], (T, 1)), np.zeros((T, 45)),
                                np.tile([0.0, -0.025, 0.0], (T, 1)), hand_model="builtin")}
    seq = Sequence(FPS, "two hands", sphere(), obj.astype(np.float32), hands)

    def inside(s) -> int:   # left vertices inside the closed right-hand skin (exact)
        with torch.no_grad():
            vr = s.hand_vertices(right, "right")[0].double().numpy()
            vl = s.hand_vertices(left, "left")[0].double().numpy()
        return int((MeshSDF(vr, right.faces.numpy()).signed_distance(vl).distance < 0).sum())

    before = inside(seq)
    assert before > 100
    r = refine_sequences([seq], {"right": right, "left": left}, RefineConfig())[0]
    assert r.energies_after["hand_hand"] < 0.01 * r.energies_before["hand_hand"]
    assert inside(r.sequence) < 0.2 * before      # the capsule proxy is an inner one


def test_result_api_metadata_and_zero_iterations(hand, tmp_path):
    seq = make_scene(hand, gap=-0.004, moving=True)
    cfg = RefineConfig()
    (r,) = refine_sequences([seq], {"right": hand}, cfg, generator_seed=3)
    assert isinstance(r, RefineResult) and r.iterations > 0 and r.seconds > 0
    assert r.energies_after["total"] < r.energies_before["total"]
    assert r.energies_before["max_penetration_mm"] == pytest.approx(4.0, abs=0.1)
    meta = r.sequence.metadata["refine"]
    assert RefineConfig.from_metadata(meta) == cfg
    assert meta["summary"]["generator_seed"] == 3 and meta["summary"]["iterations"] == \
        r.iterations
    json.dumps(meta, allow_nan=False)
    assert r.sequence.metadata["source"] == "test scene"            # the rest is kept
    assert "refine" not in seq.metadata                              # input untouched
    back = Sequence.load(r.sequence.save(tmp_path / "refined.npz"))
    np.testing.assert_allclose(back.hands["right"].transl, r.sequence.hands["right"].transl)
    (z,) = refine_sequences([seq], {"right": hand}, RefineConfig(iterations=0))
    assert z.iterations == 0
    for k in ("global_orient", "hand_pose", "transl"):
        np.testing.assert_array_equal(getattr(z.sequence.hands["right"], k),
                                      getattr(seq.hands["right"], k))


def test_bad_inputs_are_one_line_errors(hand):
    seq = make_scene(hand, gap=0.01, moving=False)
    with pytest.raises(InputError, match="'right' hand"):
        refine_sequences([seq], {"left": load_hand("builtin", "left")})
    with pytest.raises(InputError, match="Sequence"):
        refine_sequences(["not a sequence"], {"right": hand})


def test_pushed_into_a_still_sphere_keeps_its_contact(hand):
    # keep_depth: the object is still (no held frame), the hand starts 4 mm inside it; pushed
    # out, its closest contact-region vertices end at the surface, not wherever the push left
    from hoflow.hands.regions import contact_regions

    seq = make_scene(hand, gap=-0.004, moving=False)
    cfg = RefineConfig(keep_depth=0.001, contact_vertices=12)   # a flat palm on a 4 cm ball
    r = refine_sequences([seq], {"right": hand}, cfg)[0]
    assert r.sequence.metadata["refine"]["summary"]["held_frames"] == 0
    d = sphere_distance(r.sequence, hand)
    assert d.min() > -0.001                                   # out, every frame
    region = np.sort(d[:, contact_regions(hand)["all"]], axis=1)
    assert region[:, cfg.contact_vertices - 1].max() < cfg.contact_margin + 0.0015  # (10 without)


def test_touching_a_still_sphere_keeps_its_contact(hand):
    # keep_depth < 0: a still object, the generated palm 2 mm from it (within -keep_depth =
    # 3 mm: touching), its 12th closest region vertex 7 mm away: the hand closes on the
    # sphere (its closest vertex from 2 mm to the 1 mm penetration margin, the 12th closer)
    # without sinking in; at -keep_depth 1 mm (< the 2 mm gap), or None, the hand is not
    # touching and stays where it is
    from hoflow.hands.regions import contact_regions

    seq = make_scene(hand, gap=0.002, moving=False)
    regions = contact_regions(hand)["all"]
    k = 12
    kth = lambda d: np.sort(d[:, regions], axis=1)[:, k - 1]     # noqa: E731
    before = kth(sphere_distance(seq, hand))
    assert before.min() > 0.0069
    # (the clip's last frame, when it was a knot of its own, ended 4.5 mm away)
    r = refine(seq, hand, keep_depth=-0.003, contact_vertices=k)
    assert r.sequence.metadata["refine"]["summary"]["held_frames"] == 0
    d = sphere_distance(r.sequence, hand)
    assert d.min() > -0.001 and d.min(axis=1).max() < 0.0015
    assert (kth(d) < before).all()
    for keep_depth in (-0.001, None):
        out = refine(seq, hand, keep_depth=keep_depth, contact_vertices=k).sequence
        move = np.linalg.norm(hand_vertices(out, hand) - hand_vertices(seq, hand), axis=-1)
        assert move.max() < 1e-4, keep_depth


def test_keep_depth_leaves_a_hand_that_does_not_touch(hand):
    # 1 cm from a still object: not touching, so keep_depth adds nothing; the hand stays
    seq = make_scene(hand, gap=0.01, moving=False)
    r = refine_sequences([seq], {"right": hand}, RefineConfig(keep_depth=0.001))[0]
    move = np.linalg.norm(hand_vertices(r.sequence, hand) - hand_vertices(seq, hand), axis=-1)
    assert move.max() < 1e-4


@pytest.mark.parametrize("k_max", [0, 60])
def test_each_contact_row_pulls_as_many_as_the_generated_hand_touches(hand, resting_grasp,
                                                                      k_max):
    # contact_vertices_max: a contact row's k is the count of region vertices that the
    # generated hand has within contact_margin of the object (here the closed-form sphere
    # distance; the batch reads its SDF lattice: +-2 at the threshold), clamped to
    # [contact_vertices, contact_vertices_max]; 0: contact_vertices on every row
    import dataclasses

    from hoflow.hands.regions import contact_regions
    from hoflow.refine.batch import Batch
    from hoflow.refine.core import _rig, object_lattice
    from hoflow.refine.sdf import SDFBank

    seq, radius = resting_grasp
    seq = dataclasses.replace(seq, object=sphere(radius + 0.002))    # the grasp 2 mm in
    cfg = RefineConfig(contact_vertices_max=k_max)
    b = Batch([seq], {"right": _rig(hand, cfg, "cpu")}, {"right": hand},
              SDFBank([object_lattice(seq.object, cfg)]), [0], cfg)
    d = sphere_distance(seq, hand, radius + 0.002)[:, contact_regions(hand)["all"]]
    count = (d < cfg.contact_margin).sum(1)
    assert 30 < count.min() and count.max() < 60                  # between the bounds
    want = np.clip(count, cfg.contact_vertices, max(k_max, cfg.contact_vertices))
    assert len(b.contact_rows) == len(count)                       # held: every frame
    got = b.row_contact_k[b.contact_rows].numpy()
    assert np.abs(got - want[b.row_frame[b.contact_rows].numpy()]).max() <= 2


def test_hands_that_meet_during_refinement_are_watched():
    # hand-hand pairs are chosen again at each re-selection: two hands 10 cm apart at the
    # start, then moved (by the corrections) until their palms overlap, are watched there
    from hoflow.refine.batch import Batch
    from hoflow.refine.core import _rig, object_lattice
    from hoflow.refine.energy import Variables, reselect
    from hoflow.refine.sdf import SDFBank

    right, left = load_hand("builtin", "right"), load_hand("builtin", "left")
    T = 2
    obj = np.tile(np.eye(4), (T, 1, 1))
    obj[:, :3, 3] = [0.0, -0.3, 0.0]
    z = np.zeros((T, 3))
    hands = {"right": HandParams(z, np.zeros((T, 45)), z, hand_model="builtin"),
             "left": HandParams(np.tile([np.pi, 0, 0], (T, 1)), np.zeros((T, 45)),
                                np.tile([0.0, -0.125, 0.0], (T, 1)), hand_model="builtin")}
    seq = Sequence(FPS, "two hands", sphere(), obj.astype(np.float32), hands)
    cfg = RefineConfig()
    models = {"right": right, "left": left}
    rigs = {s: _rig(models[s], cfg, "cpu") for s in models}
    b = Batch([seq], rigs, models, SDFBank([object_lattice(seq.object, cfg)]), [0], cfg)
    assert len(b.hh) == 0                                      # 10 cm apart: nothing close
    x = Variables(b, False)
    left_knots = torch.as_tensor([b.tracks[t][1] == "left" for t in b.row_track.tolist()])
    with torch.no_grad():
        x.tr[torch.unique(b.row_knots[0][left_knots])] = torch.tensor([0.0, 100.0, 0.0])
    reselect(b, x)                                            # now 2.5 cm apart: overlapping
    assert len(b.hh) > 0 and float(b.hh.mask.sum()) > 100


@pytest.mark.parametrize("every", [4, 8])
def test_reselection_schedule(hand, monkeypatch, every):
    """Adam re-selects every ``reselect_every`` steps and when its full-frame steps begin;
    then once before L-BFGS and once at the end, none within L-BFGS's few steps (a
    re-selection there would throw its memory away). Counted on a hand that never freezes
    (adam_until 0), 30 evaluations = 25 Adam + 5 L-BFGS."""
    import hoflow.refine.core as core

    calls = []
    real = core.reselect
    monkeypatch.setattr(core, "reselect", lambda b, x: (calls.append(1), real(b, x)))
    refine(make_scene(hand, gap=-0.008, moving=False), hand, reselect_every=every,
           adam_until=0.0, iterations=30, lbfgs_steps=5, final_full_steps=5,
           extra_iterations=0)
    adam = {k for k in range(1, 25) if k % every == 0} | {25 - 5}
    assert len(calls) == len(adam) + 2


def test_second_round_refines_only_the_sequences_still_deep(hand):
    # 4 iterations leave a hand pushed 2 cm into a held sphere still deep inside; the second
    # round takes it out, and leaves the batch's other sequence (1 cm away: never inside) as
    # the first round did (the second round's Adam from the full lr: from half of it, 20
    # steps end 1.5 mm inside at w_penetration 60, 30 steps 1.3 mm)
    deep = make_scene(hand, gap=-0.02, moving=True)
    away = make_scene(hand, gap=0.01, moving=False)
    first = refine_sequences([deep, away], {"right": hand},
                             RefineConfig(iterations=4, extra_iterations=0))
    both = refine_sequences([deep, away], {"right": hand},
                            RefineConfig(iterations=4, extra_iterations=20, extra_depth_sum=0.001,
                                         extra_lr_fraction=1.0))
    assert sphere_distance(first[0].sequence, hand).min() < -0.005
    assert sphere_distance(both[0].sequence, hand).min() > -0.001
    assert both[0].iterations == 24 and both[0].sequence.metadata["refine"]["summary"][
        "second_round"]
    assert both[1].iterations == 4 and not both[1].sequence.metadata["refine"]["summary"][
        "second_round"]
    np.testing.assert_array_equal(hand_vertices(both[1].sequence, hand),
                                  hand_vertices(first[1].sequence, hand))


def test_kept_contact_stays_near_the_surface(hand):
    # a flat hand 4 mm inside a held sphere: pushed out, the region vertices that the
    # generated hand had within contact_margin stay near the surface with keep_contact_vertices
    # (the farthest within 9 mm; 13 mm without: only the k closest are pulled then). The
    # step bound off: it alone keeps this hand within 8.3 mm (it is not thrown)
    from hoflow.hands.regions import contact_regions

    seq = make_scene(hand, gap=-0.004, moving=True)
    reg = contact_regions(hand)["all"]
    near = sphere_distance(seq, hand)[:, reg] < RefineConfig().contact_margin
    far = {}
    for n in (0, 60):
        d = sphere_distance(refine(seq, hand, keep_contact_vertices=n, step_bound=False
                                   ).sequence, hand)
        assert d.min() > -0.001
        far[n] = d[:, reg][near].max()
    assert far[60] < 0.009 < 0.012 < far[0]


@pytest.mark.parametrize("sink", [0.001, 0.003])
def test_contact_weight_follows_the_depth_of_each_row(hand, resting_grasp, sink):
    # w_contact_shallow applies on the contact rows at most shallow_depth (2 mm) inside the
    # object, w_contact on deeper ones; the depth is the closed-form one of the sphere
    from hoflow.refine.batch import Batch
    from hoflow.refine.core import _rig, object_lattice
    from hoflow.refine.energy import Variables, reselect
    from hoflow.refine.sdf import SDFBank

    seq, radius = resting_grasp
    big = radius + 3e-4 + sink                       # the deepest vertex `sink` inside
    seq = dataclasses.replace(seq, object=sphere(big))
    depth = -sphere_distance(seq, hand, big).min(1)
    assert depth == pytest.approx(sink, abs=1e-4)
    cfg = RefineConfig(w_contact=10.0, w_contact_shallow=30.0, shallow_depth=0.002)
    b = Batch([seq], {"right": _rig(hand, cfg, "cpu")}, {"right": hand},
              SDFBank([object_lattice(seq.object, cfg)]), [0], cfg)
    assert len(b.contact_rows) == FRAMES
    want = 30.0 if sink <= 0.002 else 10.0
    assert b.row_contact_w[b.contact_rows].tolist() == [want] * FRAMES
    # the weight is chosen again at each re-selection: the hand moved 3 mm toward the
    # sphere's centre is deeper than shallow_depth on every frame (closed form), and pulls
    # with w_contact
    x = Variables(b, False)
    c = seq.object_pose[:, :3, 3]
    v = hand_vertices(seq, hand)
    u = c[0] - v[0].mean(0)
    u = 3e-3 * u / np.linalg.norm(u)
    assert (big - np.linalg.norm(v + u - c[:, None], axis=-1)).max(1).min() > 0.002
    with torch.no_grad():        # (translation corrections in mm)
        x.tr += torch.as_tensor(u * 1e3, dtype=torch.float32)
    reselect(b, x)
    assert b.row_contact_w[b.contact_rows].tolist() == [10.0] * FRAMES
