"""Synthetic GraspXL-like manipulation data (our embedded default training data).

* :mod:`~hoflow.data.synth.objects`: procedural watertight object families and user mesh folders
* :mod:`~hoflow.data.synth.grasp`: palm placement + per-finger closing until contact, checked
* :mod:`~hoflow.data.synth.trajectory`: approach, close, intent-specific manipulation (min-jerk)
* :mod:`~hoflow.data.synth.prompts`: GRAB-style "<intent> the <object>" prompts
* :mod:`~hoflow.data.synth.generate`: :func:`synthesize` (motion files + manifest, workers, resume)
* :mod:`~hoflow.data.synth.cli`: ``hoflow data synth``
"""

from hoflow.data.synth.generate import SynthConfig, synthesize

__all__ = ["SynthConfig", "synthesize"]
