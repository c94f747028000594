"""Trajectories that use both hands: bimanual manipulation of a large object, and the hand-over.

Same world, conventions and minimum-jerk timing as :mod:`hoflow.synth.trajectory` (metres,
z up, support plane at ``table_z``, the object rigidly attached to every hand that holds it).
Each hand gets a :class:`HandTrack` (its rest-hand transform, finger closure and holding flags
per frame); a hand's approach is the one-hand approach: open hand 15-30 cm back from the grasp
along the palm normal (never from below), a pre-grasp 3-5 cm behind it, then the grasp, the
fingers pre-shaping (closure 0.35 / 0.45) and closing (1.0). A release opens the fingers to
0.2, backs off 3 cm along the palm normal and 2 cm up, then lifts away 10-15 cm.

**Bimanual** (``bimanual_lift`` / ``bimanual_carry`` / ``bimanual_place``, :func:`plan_bimanual`):
both hands approach together (the left up to ``N/40`` frames later) and are closed before the
object moves; then the object follows the one-hand ``lift`` (up 12-25 cm), ``move`` (lift
6-12 cm, carry 15-30 cm across with up to 34 deg of yaw, set down, keep holding) or ``place``
(the same, then both hands release and retreat) keyframes, held by both hands throughout.

**Hand-over** (``handover``, :func:`plan_handover`): the right hand grasps the object on the
table and carries it (yaw up to 46 deg) to a hand-over pose 5-15 cm across and lifted high
enough that both hands and the object stay clear of the plane; the left hand, waiting open
15-30 cm away along its palm normal (from below too: it grasps in the air; its pose is redrawn
until the hand keeps 3 cm from the plane, from the object and from the right hand on their
way, 5 mm while it comes in), approaches and closes on it there; both hold it for ``0.03 N`` frames; the right
hand releases and retreats; the left hand carries the object 10-20 cm further (away from the
right hand) and ends holding it. Timings are fractions of N, at least 2 frames per segment (40
frames suffice).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hoflow.synth.prompts import BIMANUAL_INTENTS
from hoflow.synth.trajectory import _horizontal, _manipulation_keys, _rot, keyframe_path, rigid, \
    scalar_path

__all__ = ["HandTrack", "TwoHandTrajectory", "plan_bimanual", "plan_handover", "approach_path",
           "release_path"]

_START_TRIES = 8          # receiver waiting poses drawn at most (hand-over)
_WAIT_CLEARANCE = 0.03    # m: the waiting receiver keeps this from the object and the giver
_COME_CLEARANCE = 0.005   # m: and this while it comes in to its pre-grasp pose
_ONE_HAND_KEYS = {"bimanual_lift": "lift", "bimanual_carry": "move", "bimanual_place": "place"}
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class HandTrack:
    """One hand over N frames: ``hand_pose_rigid`` (N,4,4) world-from-rest-hand, ``closure``
    (N,) finger closure (0 open, 1 the grasp), ``holding`` (N,) bool, and the sequence's
    ``object_pose`` (N,4,4) (so :func:`hoflow.synth.build.posed_hand` takes a track)."""

    hand_pose_rigid: np.ndarray
    closure: np.ndarray
    holding: np.ndarray
    object_pose: np.ndarray


@dataclass
class TwoHandTrajectory:
    """Per-frame world poses of a two-hand sequence: ``object_pose`` (N,4,4), ``hands`` side ->
    :class:`HandTrack`, the ``intent`` and ``phases`` name -> (first, last) frame."""

    object_pose: np.ndarray
    hands: dict
    intent: str
    phases: dict = field(default_factory=dict)


def approach_path(G: np.ndarray, n_world: np.ndarray, f_start: int, f_pre: int, f_touch: int,
                  rng: np.random.Generator, num_frames: int, floor: float | None = None
                  ) -> np.ndarray:
    """(N,4,4) rest-hand poses: still at a start pose until ``f_start``, the pre-grasp at
    ``f_pre``, the grasp ``G`` (4,4, world) at ``f_touch`` and after (module docstring);
    ``n_world`` (3,) the palm normal direction from the object towards the palm. The start
    lies back along ``n_world`` (with noise), never below it by more than a slight upward
    bias (on the table: a hand does not come from under it); ``floor`` (m, a hand in the air)
    instead lets it come from below, down to that height."""
    pre = G.copy()
    pre[:3, 3] += n_world * rng.uniform(0.03, 0.05)
    back = n_world + rng.normal(0, 0.25, 3)
    if floor is None:
        back[2] = max(back[2], 0.15)
    back /= np.linalg.norm(back)
    start_R = Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix() @ G[:3, :3]
    start = rigid(start_R, G[:3, 3] + back * rng.uniform(0.15, 0.30))
    if floor is not None:
        start[2, 3] = max(start[2, 3], floor)
    return keyframe_path([(f_start, start), (f_pre, pre), (f_touch, G)], num_frames)


def release_path(G_rel: np.ndarray, n_world: np.ndarray, f_rel: int, f_open: int,
                 rng: np.random.Generator, num_frames: int) -> np.ndarray:
    """(N,4,4) rest-hand poses from the release pose ``G_rel`` at ``f_rel``: 3 cm back along
    ``n_world`` and 2 cm up at ``f_open``, then 10-15 cm higher at the last frame."""
    away = G_rel.copy()
    away[:3, 3] += n_world * 0.03 + np.array([0, 0, 0.02])
    gone = away.copy()
    gone[:3, 3] += np.array([0, 0, rng.uniform(0.1, 0.15)])
    return keyframe_path([(f_rel, G_rel), (f_open, away), (num_frames - 1, gone)], num_frames)


def _frames(n: int, frac: float, least: int = 2) -> int:
    return max(least, int(round(n * frac)))


def plan_bimanual(intent: str, object_start: np.ndarray, grasps: dict, rng: np.random.Generator,
                  table_z: float = 0.5, num_frames: int = 160, fps: float = 20.0
                  ) -> TwoHandTrajectory:
    """Plan a bimanual sequence (module docstring).

    Args:
        intent: one of :data:`hoflow.synth.prompts.BIMANUAL_INTENTS`.
        object_start: (4,4) world-from-object at frame 0 (resting on the plane).
        grasps: side -> :class:`hoflow.synth.grasp.Grasp` (object frame) for 'right', 'left'.
        rng: seeded generator; table_z: plane height (m); num_frames: N; fps: frame rate.
    """
    if intent not in BIMANUAL_INTENTS:
        raise ValueError(f"unknown bimanual intent {intent!r}; expected one of {BIMANUAL_INTENTS}")
    n = num_frames
    f_rest = int(rng.integers(2, max(3, n // 25)))
    timing = {}
    for side in ("right", "left"):
        f0 = f_rest + (int(rng.integers(0, max(1, n // 40))) if side == "left" else 0)
        f_pre = f0 + int(round(n * rng.uniform(0.18, 0.24)))
        f_touch = f_pre + max(3, int(round(n * 0.05)))
        timing[side] = (f0, f_pre, f_touch, f_touch + max(3, int(round(n * rng.uniform(0.06, 0.09)))))
    f_closed = max(t[3] for t in timing.values())
    keys, release = _manipulation_keys(_ONE_HAND_KEYS[intent], object_start, f_closed, n - 1,
                                       0.0, rng)
    obj = keyframe_path(keys, n)
    R0 = object_start[:3, :3]
    tracks = {}
    for side, (f0, f_pre, f_touch, f_cl) in timing.items():
        g = grasps[side]
        n_world = R0 @ g.approach_dir
        hand = np.einsum("nij,jk->nik", obj, g.hand_in_object)
        app = approach_path(object_start @ g.hand_in_object, n_world, f0, f_pre, f_touch, rng, n)
        hand[:f_touch + 1] = app[:f_touch + 1]
        holding = np.zeros(n, dtype=bool)
        holding[f_cl:] = True
        ck = [(f0, 0.0), (f_pre, 0.35), (f_touch, 0.45), (f_cl, 1.0)]
        if release is not None and release < n - 4:
            f_rel = min(release + (int(rng.integers(0, 3)) if side == "left" else 0), n - 5)
            f_open = min(n - 3, f_rel + max(3, n // 20))
            holding[f_rel:] = False
            ck += [(f_rel, 1.0), (f_open, 0.2)]
            hand[f_rel:] = release_path(hand[f_rel], obj[f_rel, :3, :3] @ g.approach_dir, f_rel,
                                        f_open, rng, n)[f_rel:]
        tracks[side] = HandTrack(hand, scalar_path(ck, n), holding, obj)
    phases = {"rest": (0, f_rest), "approach": (f_rest, max(t[2] for t in timing.values())),
              "close": (min(t[2] for t in timing.values()), f_closed)}
    if release is not None and release < n - 4:
        phases.update(manipulate=(f_closed, release), release=(release, n - 1))
    else:
        phases["manipulate"] = (f_closed, n - 1)
    return TwoHandTrajectory(obj, tracks, intent, phases)


def plan_handover(object_start: np.ndarray, giver, receiver, rng: np.random.Generator,
                  table_z: float = 0.5, num_frames: int = 160, fps: float = 20.0,
                  sides: tuple[str, str] = ("right", "left"),
                  object_points: np.ndarray | None = None,
                  receiver_points: np.ndarray | None = None) -> TwoHandTrajectory:
    """Plan a hand-over (module docstring) from ``sides[0]`` (grasp ``giver``) to ``sides[1]``
    (grasp ``receiver``); both grasps are :class:`hoflow.synth.grasp.Grasp` in the object
    frame, ``object_start`` (4,4) the resting pose at frame 0. ``object_points`` (P,3, object
    frame): the receiver's waiting pose is redrawn (up to 8 times) until its hand keeps 3 cm
    from them and from the giver's hand while it waits, 5 mm on its way to the pre-grasp pose,
    and 3 cm from the plane (else the best draw is kept and the gates judge it); the
    receiving hand is its grasp's
    vertices plus ``receiver_points`` (P,3, rest-hand frame: e.g. the open hand)."""
    n = num_frames
    R0, p0 = object_start[:3, :3], object_start[:3, 3]
    bottom = min(giver.vertices[:, 2].min(), receiver.vertices[:, 2].min())
    f_rest = int(rng.integers(2, max(3, n // 25)))
    f_pre = f_rest + _frames(n, rng.uniform(0.12, 0.16), 4)
    f_touch = f_pre + _frames(n, 0.04)
    f_closed = f_touch + _frames(n, 0.05)
    f_ho = f_closed + _frames(n, 0.17, 4)
    f_pre_l = f_ho + _frames(n, rng.uniform(0.10, 0.13), 4)
    f_touch_l = f_pre_l + _frames(n, 0.04)
    f_closed_l = f_touch_l + _frames(n, 0.05)
    f_rel = f_closed_l + _frames(n, 0.03)
    f_open = f_rel + _frames(n, 0.05, 3)
    f_end = n - 1 - _frames(n, 0.05)
    # Hand-over pose: lifted so the lower of the two hands stays >= 3 cm above the plane
    # (the start pose is a yaw, so the plane is at object-frame height table_z - t_z; yaw
    # keeps heights).
    plane = table_z - object_start[2, 3]
    lift = max(rng.uniform(0.12, 0.2), 0.03 + plane - bottom)
    yaw = _rot(UP, rng.uniform(-0.8, 0.8))
    O_ho = rigid(yaw @ R0, p0 + UP * lift + _horizontal(rng) * rng.uniform(0.05, 0.15))
    keys = [(f_closed, object_start), (f_ho, O_ho)]
    n_give = O_ho[:3, :3] @ giver.approach_dir
    if f_end > f_open + 2:
        away = -n_give.copy()
        away[2] = 0.0
        away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-6 else _horizontal(rng)
        O_end = rigid(_rot(UP, rng.uniform(-0.4, 0.4)) @ O_ho[:3, :3],
                      O_ho[:3, 3] + away * rng.uniform(0.1, 0.2) + UP * rng.uniform(0.0, 0.03))
        keys += [(f_open, O_ho), (f_end, O_end)]
    obj = keyframe_path(keys, n)
    # giver: approach on the table, hold until f_rel, release and retreat
    hand_g = np.einsum("nij,jk->nik", obj, giver.hand_in_object)
    app = approach_path(object_start @ giver.hand_in_object, R0 @ giver.approach_dir, f_rest,
                        f_pre, f_touch, rng, n)
    hand_g[:f_touch + 1] = app[:f_touch + 1]
    hand_g[f_rel:] = release_path(hand_g[f_rel], n_give, f_rel, f_open, rng, n)[f_rel:]
    hold_g = np.zeros(n, dtype=bool)
    hold_g[f_closed:f_rel] = True
    ck_g = [(f_rest, 0.0), (f_pre, 0.35), (f_touch, 0.45), (f_closed, 1.0), (f_rel, 1.0),
            (f_open, 0.2)]
    # receiver: waits open, approaches the held object at the hand-over pose, keeps it
    hand_r = np.einsum("nij,jk->nik", obj, receiver.hand_in_object)
    G_r = O_ho @ receiver.hand_in_object
    # its hand (the grasp's vertices as a proxy) in its rest frame, and what it must avoid
    # while it waits and comes in: the object and the giver's hand along their path
    rest_r = (receiver.vertices - receiver.hand_in_object[:3, 3]) @ receiver.hand_in_object[:3, :3]
    if receiver_points is not None:
        rest_r = np.concatenate([rest_r, np.asarray(receiver_points, float)])
    avoid = giver.vertices if object_points is None else \
        np.concatenate([np.asarray(object_points, float), giver.vertices])
    # waiting (frames <= f_ho): the hand is still, the object and giver move past it;
    # coming in (f_ho..f_pre_l): the object and giver are still at the hand-over pose
    wait_f = np.arange(0, f_ho + 1, 2)
    moving = (np.matmul(avoid[None], np.swapaxes(obj[wait_f, :3, :3], 1, 2))
              + obj[wait_f, None, :3, 3]).reshape(-1, 3)
    still = cKDTree(avoid @ O_ho[:3, :3].T + O_ho[:3, 3])
    come_f = np.arange(f_ho + 1, f_pre_l + 1)
    best = None
    for _ in range(_START_TRIES):
        app = approach_path(G_r, O_ho[:3, :3] @ receiver.approach_dir, f_ho, f_pre_l, f_touch_l,
                            rng, n, floor=table_z + 0.05)
        start = rest_r @ app[0, :3, :3].T + app[0, :3, 3]
        come = np.matmul(rest_r[None], np.swapaxes(app[come_f, :3, :3], 1, 2)) + \
            app[come_f, None, :3, 3]
        # distances beyond the clearance do not matter (inf): a bounded query is much faster
        gap_wait = cKDTree(start).query(moving, k=1, distance_upper_bound=_WAIT_CLEARANCE)[0].min()
        gap_come = still.query(come.reshape(-1, 3), k=1, distance_upper_bound=_COME_CLEARANCE
                               )[0].min() if len(come_f) else np.inf
        above = min(start[:, 2].min(), come[..., 2].min() if len(come_f) else np.inf) - table_z
        score = min(gap_wait / _WAIT_CLEARANCE, gap_come / _COME_CLEARANCE,
                    above / _WAIT_CLEARANCE)
        if best is None or score > best[0]:
            best = (score, app)
        if score >= 1.0:
            break
    hand_r[:f_touch_l + 1] = best[1][:f_touch_l + 1]
    hold_r = np.zeros(n, dtype=bool)
    hold_r[f_closed_l:] = True
    ck_r = [(f_ho, 0.0), (f_pre_l, 0.35), (f_touch_l, 0.45), (f_closed_l, 1.0)]
    giver_side, receiver_side = sides
    tracks = {giver_side: HandTrack(hand_g, scalar_path(ck_g, n), hold_g, obj),
              receiver_side: HandTrack(hand_r, scalar_path(ck_r, n), hold_r, obj)}
    phases = {"rest": (0, f_rest), "approach": (f_rest, f_touch), "close": (f_touch, f_closed),
              "carry": (f_closed, f_ho), "receive": (f_ho, f_closed_l),
              "both_holding": (f_closed_l, f_rel), "release": (f_rel, n - 1),
              "manipulate": (f_closed, n - 1), "receiver_holds": (f_closed_l, n - 1)}
    return TwoHandTrajectory(obj, tracks, "handover", phases)

