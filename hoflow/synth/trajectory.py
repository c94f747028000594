"""Approach-grasp-manipulate trajectories for the synthetic generator (numpy, float64).

World frame (like GraspXL): metres, **z up**, a horizontal support plane (table top) at
``z = table_z`` (default 0.5 m, GraspXL's value). At frame 0 the object stands in its canonical
orientation (object z up, random yaw) with its lowest vertex on the plane.

Timeline of one sequence (``num_frames`` at ``fps``, 160 at 20 fps by default):

1. rest: a few still frames with the open hand 15-30 cm from its grasp pose;
2. approach: wrist moves to a pre-grasp pose a few cm behind the grasp (along the palm normal),
   orientation slerps from a perturbed start, fingers pre-shape (partly closed);
3. close: wrist moves onto the grasp, then the fingers close to the grasp pose;
4. manipulation (intent-specific, the object rigidly attached to the hand): lift, pass, move,
   place (put down elsewhere, release and retreat), inspect (rotate), pour (tilt), shake.

Every segment is timed with the minimum-jerk profile s(u) = 10u^3 - 15u^4 + 6u^5 (zero velocity
and acceleration at both ends); positions are interpolated linearly in s, rotations by slerp
in s. Poses are 4x4 rigid transforms; the hand's transform maps rest-hand coordinates (the
posed hand with zero global orientation and translation) to the world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hoflow.synth.prompts import INTENTS

DEFAULT_FRAMES = 160
DEFAULT_FPS = 20.0
TABLE_Z = 0.5


# ----------------------------------------------------------------------------- primitives

def min_jerk(u: np.ndarray | float) -> np.ndarray:
    """Minimum-jerk position profile s(u) = 10u^3 - 15u^4 + 6u^5, u clipped to [0, 1]."""
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3,3) rotation + (3,) translation -> (4,4)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def interpolate_rigid(A: np.ndarray, B: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses between (4,4) A and B at fractions s (K,) -> (K,4,4): lerp translation, slerp R."""
    s = np.asarray(s, dtype=np.float64)
    rel = Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).as_rotvec()   # A^-1 B rotation
    R = A[:3, :3] @ Rotation.from_rotvec(s[:, None] * rel[None]).as_matrix()
    out = np.tile(np.eye(4), (len(s), 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = (1 - s)[:, None] * A[:3, 3] + s[:, None] * B[:3, 3]
    return out


def keyframe_path(keys: list[tuple[int, np.ndarray]], num_frames: int) -> np.ndarray:
    """Piecewise minimum-jerk path through (frame, (4,4) pose) keyframes -> (num_frames,4,4).

    Frames before the first / after the last keyframe hold that pose. Keyframe frames must be
    strictly increasing.
    """
    out = np.empty((num_frames, 4, 4))
    f0, P0 = keys[0]
    out[: f0 + 1] = P0
    for (fa, A), (fb, B) in zip(keys[:-1], keys[1:]):
        idx = np.arange(fa, min(fb, num_frames - 1) + 1)
        out[idx] = interpolate_rigid(A, B, min_jerk((idx - fa) / (fb - fa)))
    fl, Pl = keys[-1]
    out[fl:] = Pl
    return out


def scalar_path(keys: list[tuple[int, float]], num_frames: int) -> np.ndarray:
    """Piecewise minimum-jerk scalar (e.g. finger closure 0..1) through keyframes -> (N,)."""
    out = np.empty(num_frames)
    f0, v0 = keys[0]
    out[: f0 + 1] = v0
    for (fa, a), (fb, b) in zip(keys[:-1], keys[1:]):
        idx = np.arange(fa, min(fb, num_frames - 1) + 1)
        out[idx] = a + (b - a) * min_jerk((idx - fa) / (fb - fa))
    out[keys[-1][0]:] = keys[-1][1]
    return out


def _rot(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def _horizontal(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a), 0.0])


# ----------------------------------------------------------------------------- plan

@dataclass
class Trajectory:
    """Per-frame world poses and finger closure of one synthetic sequence.

    object_pose: (N,4,4) world-from-object.  hand_pose_rigid: (N,4,4) world-from-rest-hand.
    closure: (N,) finger closure, 0 = open hand, 1 = the grasp's finger pose.
    holding: (N,) bool, the object is rigidly attached to the hand on these frames.
    phases: name -> (first, last) frame of each segment.
    """

    object_pose: np.ndarray
    hand_pose_rigid: np.ndarray
    closure: np.ndarray
    holding: np.ndarray
    intent: str
    phases: dict = field(default_factory=dict)


def _manipulation_keys(intent: str, O0: np.ndarray, f: int, end: int, lift_min: float,
                       rng: np.random.Generator) -> tuple[list, int | None]:
    """Object keyframes after the grasp closes at frame ``f`` (object pose O0, world).

    Returns (keys, release_frame): ``release_frame`` is the frame the hand lets go (``place``),
    else None. ``lift_min``: lift height that keeps the hand and object clear of the table
    under any rotation (from their bounding sphere).
    """
    R0, p0 = O0[:3, :3], O0[:3, 3]
    up = np.array([0.0, 0.0, 1.0])
    span = end - f
    k = lambda frac: f + max(1, int(round(frac * span)))   # noqa: E731  frame at a fraction
    keys = [(f, O0)]
    release = None
    if intent == "lift":
        h = rng.uniform(0.12, 0.25)
        keys += [(k(0.45), rigid(R0, p0 + up * h))]
    elif intent == "pass":
        d = _horizontal(rng)
        keys += [(k(0.3), rigid(R0, p0 + up * rng.uniform(0.08, 0.12))),
                 (k(0.75), rigid(_rot(up, rng.uniform(-0.5, 0.5)) @ R0,
                                 p0 + d * rng.uniform(0.25, 0.4) + up * rng.uniform(0.15, 0.3)))]
    elif intent in ("move", "place"):
        d = _horizontal(rng)
        yaw = _rot(up, rng.uniform(-0.6, 0.6))
        dest = p0 + d * rng.uniform(0.15, 0.3)
        h = rng.uniform(0.06, 0.12)
        fr = (0.2, 0.5, 0.7) if intent == "place" else (0.25, 0.6, 0.85)
        keys += [(k(fr[0]), rigid(R0, p0 + up * h)),
                 (k(fr[1]), rigid(yaw @ R0, dest + up * h)),
                 (k(fr[2]), rigid(yaw @ R0, dest))]        # back on the table (same height)
        if intent == "place":
            release = k(fr[2]) + 2
    elif intent == "inspect":
        h = max(lift_min, rng.uniform(0.15, 0.22))
        top = p0 + up * h + _horizontal(rng) * rng.uniform(0.0, 0.1)
        a1 = _rot(_horizontal(rng) + rng.uniform(-0.3, 0.3) * up, rng.uniform(0.6, 1.2))
        a2 = _rot(up, rng.choice([-1, 1]) * rng.uniform(0.8, 1.6))
        keys += [(k(0.25), rigid(R0, top)), (k(0.5), rigid(a1 @ R0, top)),
                 (k(0.8), rigid(a2 @ a1 @ R0, top))]
    elif intent == "pour":
        h = max(lift_min, rng.uniform(0.15, 0.22))
        top = p0 + up * h
        tilt = _rot(_horizontal(rng), rng.uniform(1.3, 2.0))   # 75-115 degrees
        keys += [(k(0.3), rigid(R0, top)), (k(0.55), rigid(tilt @ R0, top)),
                 (k(0.75), rigid(tilt @ R0, top)), (k(0.95), rigid(R0, top))]
    elif intent == "shake":
        h = rng.uniform(0.15, 0.22)
        keys += [(k(0.3), rigid(R0, p0 + up * h))]
    else:
        raise ValueError(f"unknown intent {intent!r}; expected one of {INTENTS}")
    return keys, release


def plan_trajectory(intent: str, object_start: np.ndarray, hand_in_object: np.ndarray,
                    approach_dir: np.ndarray, rng: np.random.Generator, reach: float,
                    table_z: float = TABLE_Z, num_frames: int = DEFAULT_FRAMES,
                    fps: float = DEFAULT_FPS) -> Trajectory:
    """Plan one sequence.

    Args:
        intent: one of :data:`hoflow.synth.prompts.INTENTS`.
        object_start: (4,4) world-from-object at frame 0 (object resting on the plane).
        hand_in_object: (4,4) object-from-rest-hand transform of the grasp (from grasp.py).
        approach_dir: (3,) unit vector in the object frame from the object towards the palm
            (the hand arrives moving along ``-approach_dir``).
        reach: radius (m) of a sphere about the object origin holding the object and the
            grasping hand; rotations are only done once lifted by more than that.
        rng: seeded generator; table_z: plane height; num_frames: N; fps: frame rate (the
            segment timing is in frames; fps sets the shake frequency, 1.5-2.5 Hz).
    """
    n = num_frames
    # Segment boundaries as fractions of N (160 frames: rest 0-~6, approach to ~45, close ~60).
    f_rest = int(rng.integers(2, max(3, n // 25)))
    f_pre = f_rest + int(round(n * rng.uniform(0.2, 0.26)))
    f_touch = f_pre + max(3, int(round(n * 0.05)))
    f_closed = f_touch + max(3, int(round(n * rng.uniform(0.06, 0.09))))
    G = object_start @ hand_in_object                           # grasp pose, world
    n_world = object_start[:3, :3] @ approach_dir
    pre = G.copy()
    pre[:3, 3] += n_world * rng.uniform(0.03, 0.05)
    # Start: 15-30 cm back along a direction near the approach normal, never below the plane.
    back = n_world + rng.normal(0, 0.25, 3)
    back[2] = max(back[2], 0.15)
    back /= np.linalg.norm(back)
    start_R = Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix() @ G[:3, :3]
    start = rigid(start_R, G[:3, 3] + back * rng.uniform(0.15, 0.30))

    lift_min = reach + 0.03
    keys, release = _manipulation_keys(intent, object_start, f_closed, n - 1, lift_min, rng)
    obj = keyframe_path(keys, n)
    if intent == "shake":
        t0 = keys[-1][0]
        t = np.arange(n) - t0
        env = np.clip(t / 6.0, 0, 1) * np.clip((n - 1 - np.arange(n)) / 6.0, 0, 1)
        env[t < 0] = 0.0
        axis = np.array([0.0, 0.0, 1.0]) if rng.random() < 0.5 else _horizontal(rng)
        freq = rng.uniform(1.5, 2.5) / fps                        # cycles per frame
        obj[:, :3, 3] += (rng.uniform(0.03, 0.05) * env * np.sin(2 * np.pi * freq * t))[:, None] * axis

    holding = np.zeros(n, dtype=bool)
    holding[f_closed:] = True
    hand = np.einsum("nij,jk->nik", obj, hand_in_object)       # attached: hand = O(t) G_obj
    approach = keyframe_path([(f_rest, start), (f_pre, pre), (f_touch, G)], n)
    hand[:f_touch + 1] = approach[:f_touch + 1]
    closure_keys = [(f_rest, 0.0), (f_pre, 0.35), (f_touch, 0.45), (f_closed, 1.0)]
    phases = {"rest": (0, f_rest), "approach": (f_rest, f_touch), "close": (f_touch, f_closed)}
    if release is not None and release < n - 4:
        f_open = min(n - 3, release + max(3, n // 20))
        holding[release:] = False
        closure_keys += [(release, 1.0), (f_open, 0.2)]
        G_rel = hand[release]
        away = G_rel.copy()
        away[:3, 3] += object_start[:3, :3] @ approach_dir * 0.03 + np.array([0, 0, 0.02])
        gone = away.copy()
        gone[:3, 3] += np.array([0, 0, rng.uniform(0.1, 0.15)])
        retreat = keyframe_path([(release, G_rel), (f_open, away), (n - 1, gone)], n)
        hand[release:] = retreat[release:]
        phases["release"] = (release, n - 1)
        phases["manipulate"] = (f_closed, release)
    else:
        phases["manipulate"] = (f_closed, n - 1)
    closure = scalar_path(closure_keys, n)
    return Trajectory(obj, hand, closure, holding, intent, phases)
