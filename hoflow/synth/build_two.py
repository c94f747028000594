"""One synthetic sequence with both hands: bimanual manipulation or a hand-over.

:func:`build_bimanual` (large objects, :mod:`hoflow.synth.objects_large`): an intent of
:data:`hoflow.synth.prompts.BIMANUAL_INTENTS`, opposed support grasps
(:func:`hoflow.synth.bimanual.sample_bimanual`), a start pose, the bimanual trajectory
(:func:`hoflow.synth.twohand.plan_bimanual`) and the two-hand gates with both hands required
on every moving frame. :func:`build_handover` (one-hand objects): a right-hand grasp, a left
receiving grasp clear of it (:func:`hoflow.synth.bimanual.sample_clear_grasp`), the hand-over
trajectory and the two-hand gates with at least one hand holding on every moving frame.

Both return (Sequence, stats, intent) or (None, reason, intent) like
:func:`hoflow.synth.build.build_sequence`; the Sequence holds both hands, each with its own
per-frame contact labels, and the metadata lists ``hands: ['right', 'left']`` (and, for the
hand-over, ``hand_roles``).
"""

from __future__ import annotations

import numpy as np

from hoflow.synth.build import hand_params, posed_hand, sequence_metadata, start_pose

__all__ = ["build_bimanual", "build_handover", "SIDES"]

SIDES = ("right", "left")


def _count(counts: dict, reasons: dict, prefix: str = "grasp_") -> None:
    for k, v in reasons.items():
        counts[prefix + k] = counts.get(prefix + k, 0) + v


def _finish(obj, traj, grasps: dict, ghs: dict, evaluator, rng, cfg, counts: dict,
            min_holders: int, extra_meta: dict):
    """Pose both hands, gate, and build the Sequence (shared by both builders)."""
    from hoflow.data.sequence import ObjectInfo, Sequence
    from hoflow.synth.gates import two_hand_gates
    from hoflow.synth.prompts import make_prompt
    posed, gate_in = {}, {}
    for side in SIDES:
        gh, track = ghs[side], traj.hands[side]
        poses, world, local = posed_hand(gh, track, grasps[side])
        posed[side] = poses
        gate_in[side] = (local, world, track.holding, gh.hand.sealed_faces().cpu().numpy())
    ok, why, stats, contact = two_hand_gates(gate_in, traj.object_pose, evaluator, obj.vertices,
                                             cfg.table_z, min_holders=min_holders)
    if not ok:
        counts["gate_" + why] = counts.get("gate_" + why, 0) + 1
        return None, why, traj.intent
    prompt = make_prompt(traj.intent, obj.name, rng, obj.category)
    hands = {s: hand_params(ghs[s], posed[s], traj.hands[s], contact[s], cfg) for s in SIDES}
    for s in SIDES:
        g = grasps[s]
        stats[s].update(grasp_attempts=int(g.attempts),
                        fingers_in_contact=int(g.finger_contact.sum()),
                        grasp_penetration_mm=round(g.max_penetration * 1000, 3))
    stats.update(grasp_attempts=sum(int(grasps[s].attempts) for s in SIDES),
                 fingers_in_contact=min(int(grasps[s].finger_contact.sum()) for s in SIDES),
                 grasp_penetration_mm=max(round(grasps[s].max_penetration * 1000, 3) for s in SIDES),
                 lift_mm=round(float(traj.object_pose[:, 2, 3].max() - traj.object_pose[0, 2, 3])
                               * 1000, 1))
    meta = sequence_metadata(obj, traj.intent, traj.phases, stats, cfg, hands=SIDES, **extra_meta)
    seq = Sequence(fps=cfg.fps, text=prompt,
                   object=ObjectInfo.from_mesh(obj.name, obj.vertices, obj.faces, seed=0),
                   object_pose=traj.object_pose, hands=hands, metadata=meta)
    return seq, stats, traj.intent


def build_bimanual(obj, samplers: dict, ghs: dict, evaluator, rng: np.random.Generator, cfg,
                   counts: dict):
    """Draw one bimanual sequence of the large object ``obj`` (module docstring).

    Args: samplers / ghs: side -> GraspSampler / GraspHand for 'right' and 'left';
    evaluator: the object's ObjectEvaluator (gate protocol); cfg: SynthConfig; counts
    accumulates grasp and gate rejection reasons.
    """
    from hoflow.synth.bimanual import sample_bimanual
    from hoflow.synth.prompts import BIMANUAL_INTENTS
    from hoflow.synth.twohand import plan_bimanual
    intent = BIMANUAL_INTENTS[int(rng.integers(len(BIMANUAL_INTENTS)))]
    pair, reasons = sample_bimanual(samplers, rng, cfg.max_grasp_attempts)
    _count(counts, reasons)
    if pair is None:
        return None, "no_grasp", intent
    O0 = start_pose(obj, rng, cfg.table_z)
    traj = plan_bimanual(intent, O0, pair.grasps, rng, table_z=cfg.table_z,
                         num_frames=cfg.num_frames, fps=cfg.fps)
    return _finish(obj, traj, pair.grasps, ghs, evaluator, rng, cfg, counts, 2,
                   {"grasp_height_m": round(pair.height, 4)})


def build_handover(obj, samplers: dict, ghs: dict, evaluator, rng: np.random.Generator, cfg,
                   counts: dict):
    """Draw one hand-over (right hand -> left hand) of the one-hand object ``obj``; arguments
    as :func:`build_bimanual`. Reasons: 'no_grasp' (no right grasp), 'no_second_grasp' (no
    clear left grasp), or a gate's."""
    from hoflow.synth.bimanual import sample_clear_grasp
    from hoflow.synth.twohand import plan_handover
    giver, reasons = samplers["right"].sample(rng, cfg.max_grasp_attempts)
    _count(counts, reasons)
    if giver is None:
        return None, "no_grasp", "handover"
    receiver, reasons = sample_clear_grasp(samplers["left"], rng, giver, cfg.max_grasp_attempts)
    _count(counts, reasons)
    if receiver is None:
        return None, "no_second_grasp", "handover"
    O0 = start_pose(obj, rng, cfg.table_z)
    traj = plan_handover(O0, giver, receiver, rng, table_z=cfg.table_z,
                         num_frames=cfg.num_frames, fps=cfg.fps, object_points=obj.vertices,
                         receiver_points=ghs["left"].open_vertices)
    return _finish(obj, traj, {"right": giver, "left": receiver}, ghs, evaluator, rng, cfg,
                   counts, 1, {"hand_roles": {"right": "giver", "left": "receiver"}})
