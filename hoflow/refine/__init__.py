"""Contact-aware refinement after decoding (issue 17): a differentiable optimisation of each
sequence's hand parameters (per-frame wrist rotation, finger pose, translation; optionally
small object-pose corrections on held frames), batched over frames and sequences.

>>> from hoflow.refine import refine_sequences, RefineResult
>>> from hoflow.config import RefineConfig
>>> results = refine_sequences(seqs, {"right": load_hand("builtin")}, RefineConfig())
>>> results[0].sequence, results[0].energies_after["max_penetration_mm"]

The energy (:mod:`.energy`): penetration of hand vertices into the object (its signed
distance from a precomputed lattice, :mod:`.sdf`, trilinear and differentiable), contact of
the hand's pads and palm on frames where the object is held (it moves, so something holds it),
hand-hand penetration (one hand's vertices against the other's bone capsules), smoothness of
the correction (velocity and acceleration of joints and vertices), and a prior that keeps the
result near the generated parameters and inside the model's joint limits. Adam (default) or
L-BFGS; the hand is skinned only at the vertices each term needs (:mod:`.rig`), which is what
keeps a one-hand 160-frame sequence at ~0.8 s on one core of the 2-core CPUs here
(two VMs of the same name; ``benchmarks/refine.py``; the ops on a fixed workload:
``benchmarks/refine_ops.py``). Held-out samples
(``benchmarks/refine_heldout.py``) take longer: more of the hand is inside the object, and
about one in five is still deep inside after the first round and gets a second one
(:func:`~hoflow.refine.core.refine_sequences`). On a CPU each sequence is refined on its own
(the result never depends on the others) and ``RefineConfig.cpu_workers`` threads (default:
the usable cores, at most 4) refine several side by side.

* :mod:`.core`   — :func:`refine_sequences`, :class:`RefineResult`, the loop
* :mod:`.schedule` — which sequences share a batch, how many threads refine side by side
* :mod:`.batch`  — rows, pairs and held frames of one batch
* :mod:`.energy` — the terms
* :mod:`.select`, :mod:`.handhand` — which vertices each term watches
* :mod:`.rig`    — kinematic chain and per-pair skinning (exact DQS for the built-in hand)
* :mod:`.sdf`    — object SDF lattices (the metrics' robust path) and the trilinear lookup
"""

from hoflow.refine.core import RefineResult, object_lattice, refine_sequences

__all__ = ["RefineResult", "refine_sequences", "object_lattice"]
