"""The text-motion evaluator (issue 16): does generated motion follow its prompt?

A T2M-style evaluator (Guo et al. 2022) for hand-object motion: a motion encoder over object
trajectory and both hands' keypoints in the scene frame (:mod:`~hoflow.evaluator.features`),
the frozen sentence encoder plus a projection for the text, trained contrastively with an
action (intent) head (:mod:`~hoflow.evaluator.model`, :mod:`~hoflow.evaluator.config`, trained
by :mod:`hoflow.training.evaluator`); R-precision, FID, MM-Dist, Diversity, MultiModality and
action accuracy on its embeddings (:mod:`~hoflow.evaluator.metrics`), run by
:mod:`~hoflow.evaluator.evaluate` and ``hoflow evaluate --evaluator``. Its checkpoint format:
:mod:`~hoflow.evaluator.checkpoint`.

The submodules are imported on use (``import hoflow.evaluator.config`` needs no torch).
"""
