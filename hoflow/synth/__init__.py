"""Synthetic GraspXL-like manipulation data (our embedded default training data).

Sits above :mod:`hoflow.data` and :mod:`hoflow.metrics`: generated sequences are quality-gated
with :class:`hoflow.metrics.contact.ObjectEvaluator`, so this cannot live inside ``data``
(``metrics`` imports ``data``). It may import data, metrics, hands and geometry.

* :mod:`~hoflow.synth.objects`: procedural watertight object families and user mesh folders
* :mod:`~hoflow.synth.grasp`: palm placement + per-finger closing until contact, checked
* :mod:`~hoflow.synth.trajectory`: approach, close, intent-specific manipulation (min-jerk)
* :mod:`~hoflow.synth.prompts`: GRAB-style "<intent> the <object>" prompts (one hand, the
  left hand, both hands, the hand-over)
* :mod:`~hoflow.synth.objects_large`: large objects that need two hands (15-40 cm)
* :mod:`~hoflow.synth.bimanual`: opposed two-hand support grasps, clear receiving grasps
* :mod:`~hoflow.synth.twohand`: bimanual and hand-over trajectories
* :mod:`~hoflow.synth.gates`: quality gates, one hand and two (hand-hand, never unheld)
* :mod:`~hoflow.synth.build`, :mod:`~hoflow.synth.build_two`, :mod:`~hoflow.synth.slots`: one
  sequence of each kind, and which kind each slot of a run makes (``--hands``)
* :mod:`~hoflow.synth.generate`: :func:`synthesize` (motion files + manifest, workers, resume)
"""

__all__ = ["SynthConfig", "synthesize"]


def __getattr__(name: str):
    # Lazy: importing a light submodule (objects, prompts) must not pull in generate's torch.
    if name in __all__:
        from hoflow.synth import generate
        return getattr(generate, name)
    raise AttributeError(name)
