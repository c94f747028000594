"""Synthetic GraspXL-like manipulation data (our embedded default training data).

Sits above :mod:`hoflow.data` and :mod:`hoflow.metrics`: generated sequences are quality-gated
with :class:`hoflow.metrics.contact.ObjectEvaluator`, so this cannot live inside ``data``
(``metrics`` imports ``data``). It may import data, metrics, hands and geometry.

* :mod:`~hoflow.synth.objects`: procedural watertight object families and user mesh folders
* :mod:`~hoflow.synth.grasp`: palm placement + per-finger closing until contact, checked
* :mod:`~hoflow.synth.trajectory`: approach, close, intent-specific manipulation (min-jerk)
* :mod:`~hoflow.synth.prompts`: GRAB-style "<intent> the <object>" prompts
* :mod:`~hoflow.synth.generate`: :func:`synthesize` (motion files + manifest, workers, resume)
"""

__all__ = ["SynthConfig", "synthesize"]


def __getattr__(name: str):
    # Lazy: importing a light submodule (objects, prompts) must not pull in generate's torch.
    if name in __all__:
        from hoflow.synth import generate
        return getattr(generate, name)
    raise AttributeError(name)
