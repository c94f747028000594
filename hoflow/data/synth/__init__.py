"""Synthetic GraspXL-like manipulation data (our embedded default training data).

* :mod:`~hoflow.data.synth.objects`: procedural watertight object families and user mesh folders
* :mod:`~hoflow.data.synth.grasp`: palm placement + per-finger closing until contact, checked
* :mod:`~hoflow.data.synth.trajectory`: approach, close, intent-specific manipulation (min-jerk)
* :mod:`~hoflow.data.synth.prompts`: GRAB-style "<intent> the <object>" prompts
* :mod:`~hoflow.data.synth.generate`: :func:`synthesize` (motion files + manifest, workers, resume)
* :mod:`~hoflow.data.synth.cli`: ``hoflow data synth``
"""

__all__ = ["SynthConfig", "synthesize"]


def __getattr__(name: str):
    # Lazy: `hoflow data --help` imports the CLI module of this package; keep torch out of it.
    if name in __all__:
        from hoflow.data.synth import generate
        return getattr(generate, name)
    raise AttributeError(name)
