"""One synthetic sequence with one hand: grasp -> trajectory -> posed hand -> gates -> Sequence.

:func:`build_sequence` draws, for one object, a grasp (:mod:`hoflow.synth.grasp`), an intent,
a start pose on the support plane (random yaw, +-5 cm), a trajectory
(:mod:`hoflow.synth.trajectory`), poses the hand over it, checks the quality gates
(:mod:`hoflow.synth.gates`) and returns a :class:`hoflow.data.sequence.Sequence` whose motion
file metadata holds the intent, the phases, the quality stats and (``tag_hands``) the hands in
use. The right-hand path without ``tag_hands`` draws exactly the random numbers it always did,
so ``hoflow data synth --hands right`` writes the same files as before two-hand data existed.
The helpers (:func:`posed_hand`, :func:`hand_params_from_rigid`, :func:`start_pose`,
:func:`hand_params`, :func:`sequence_metadata`) are shared with :mod:`hoflow.synth.build_two`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GENERATOR", "hand_params_from_rigid", "posed_hand", "start_pose", "hand_params",
           "sequence_metadata", "build_sequence"]

# Provenance tag in every motion file's metadata and the manifest. It names the package as it
# was when the format was fixed (hoflow.data.synth, now hoflow.synth); kept so files stay
# bit-identical to those written before the move.
GENERATOR = "hoflow.data.synth"


def hand_params_from_rigid(H: np.ndarray, j0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,4,4) world-from-rest-hand -> MANO (global_orient (N,3), transl (N,3)).

    The hand model applies x -> R (x - J0) + J0 + transl, so transl = t - J0 + R J0.
    """
    from scipy.spatial.transform import Rotation
    R, t = H[:, :3, :3], H[:, :3, 3]
    go = Rotation.from_matrix(R).as_rotvec()
    return go, t - j0 + R @ j0


def posed_hand(gh, traj, grasp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finger poses (N,45) and hand vertices (N,V,3) in the world and object frames.

    ``traj``: anything with ``closure`` (N,), ``hand_pose_rigid`` (N,4,4) and ``object_pose``
    (N,4,4) (a :class:`~hoflow.synth.trajectory.Trajectory` or a
    :class:`~hoflow.synth.twohand.HandTrack`). One forward pass per distinct closure value (the
    hand is rigid otherwise), then each frame's world-from-rest-hand transform; equal to
    running the model on the MANO params.
    """
    delta = grasp.hand_pose - grasp.open_pose
    poses = grasp.open_pose[None] + traj.closure[:, None] * delta[None]
    uniq, inv = np.unique(traj.closure, return_inverse=True)
    rest = gh.forward(grasp.open_pose[None] + uniq[:, None] * delta[None])[inv.ravel()]
    H = traj.hand_pose_rigid
    world = np.einsum("nij,nvj->nvi", H[:, :3, :3], rest) + H[:, None, :3, 3]
    O = traj.object_pose
    local = np.einsum("nji,nvj->nvi", O[:, :3, :3], world - O[:, None, :3, 3])
    return poses, world, local


def start_pose(obj, rng: np.random.Generator, table_z: float) -> np.ndarray:
    """(4,4) world-from-object at frame 0: random yaw, +-5 cm in x and y, the lowest vertex on
    the plane ``z = table_z`` (a yaw keeps heights)."""
    from scipy.spatial.transform import Rotation

    from hoflow.synth.trajectory import rigid
    yaw = Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix()
    xy = rng.uniform(-0.05, 0.05, 2)
    z = table_z - obj.vertices[:, 2].min()
    return rigid(yaw, np.array([xy[0], xy[1], z]))


def hand_params(gh, poses: np.ndarray, track, contact: np.ndarray, cfg):
    """The :class:`hoflow.data.sequence.HandParams` of one posed hand (N frames)."""
    from hoflow.data.sequence import HandParams
    go, transl = hand_params_from_rigid(track.hand_pose_rigid, gh.j0)
    return HandParams(global_orient=go, hand_pose=poses, transl=transl, betas=np.zeros(10),
                      flat_hand_mean=True, pca_expanded=True,
                      hand_model="mano" if cfg.hand == "mano" else "builtin",
                      rest_wrist=gh.j0, contact=contact)


def sequence_metadata(obj, intent: str, phases: dict, stats: dict, cfg,
                      hands: tuple[str, ...] | None = None, **extra) -> dict:
    """Motion-file metadata of a synthetic sequence; ``hands`` (the sides in use) is added
    when given (every sequence except those of ``--hands right``), then ``extra``."""
    meta = {"dataset": "synthetic", "up_axis": "z", "table_z": cfg.table_z, "intent": intent,
            "object_category": obj.category, "object_source": obj.source,
            "object_params": obj.params, "phases": {k: list(v) for k, v in phases.items()},
            "quality": stats, "generator": GENERATOR}
    if hands is not None:
        meta["hands"] = list(hands)
    meta.update(extra)
    return meta


def build_sequence(obj, sampler, gh, evaluator, rng: np.random.Generator, cfg, counts: dict,
                   side: str = "right", mention_hand: bool = False, tag_hands: bool = False):
    """Draw one one-hand sequence of ``obj`` with the hand ``gh`` (side ``side``).

    Returns (Sequence, stats, intent) or (None, reason, intent or None). ``counts``
    accumulates grasp-attempt and gate rejection reasons. ``mention_hand``: a right-hand prompt
    names the hand; ``tag_hands``: the metadata lists the hand (both draw nothing extra
    before the prompt).
    """
    from hoflow.data.sequence import ObjectInfo, Sequence
    from hoflow.synth.gates import quality_gates
    from hoflow.synth.prompts import make_prompt
    from hoflow.synth.trajectory import plan_trajectory

    grasp, reasons = sampler.sample(rng, cfg.max_grasp_attempts)
    for k, v in reasons.items():
        counts["grasp_" + k] = counts.get("grasp_" + k, 0) + v
    if grasp is None:
        return None, "no_grasp", None
    intent = cfg.intents[int(rng.integers(len(cfg.intents)))]
    O0 = start_pose(obj, rng, cfg.table_z)
    reach = float(np.linalg.norm(np.concatenate([obj.vertices, grasp.vertices]), axis=1).max())
    traj = plan_trajectory(intent, O0, grasp.hand_in_object, grasp.approach_dir, rng, reach,
                           table_z=cfg.table_z, num_frames=cfg.num_frames, fps=cfg.fps)
    poses, hv_world, hv_local = posed_hand(gh, traj, grasp)
    ok, why, stats, contact = quality_gates(hv_local, hv_world, traj.object_pose, traj.holding,
                                            evaluator, gh.hand.faces.cpu().numpy(),
                                            obj.vertices, cfg.table_z)
    if not ok:
        counts["gate_" + why] = counts.get("gate_" + why, 0) + 1
        return None, why, intent
    prompt = make_prompt(intent, obj.name, rng, obj.category, hand=side,
                         mention_hand=mention_hand)
    hp = hand_params(gh, poses, traj, contact, cfg)
    stats.update(grasp_attempts=int(grasp.attempts), fingers_in_contact=int(grasp.finger_contact.sum()),
                 grasp_penetration_mm=round(grasp.max_penetration * 1000, 3),
                 lift_mm=round(float(traj.object_pose[:, 2, 3].max() - O0[2, 3]) * 1000, 1))
    meta = sequence_metadata(obj, intent, traj.phases, stats, cfg,
                             hands=(side,) if tag_hands else None)
    seq = Sequence(fps=cfg.fps, text=prompt,
                   object=ObjectInfo.from_mesh(obj.name, obj.vertices, obj.faces, seed=0),
                   object_pose=traj.object_pose, hands={side: hp}, metadata=meta)
    return seq, stats, intent
