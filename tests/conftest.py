"""Test-session settings.

The suite is many small tensor ops: with two intra-op threads per process on a 2-core machine
(and torchrun's subprocesses alongside) threads mostly wait on each other. One thread is
several times faster here and makes timings steady; subprocesses inherit it.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
# 'auto' precision resolves to fp32 in the suite: results must not depend on the CPU running
# it (an AMX CI machine would otherwise sample in bf16); tests of the choice unset it
os.environ.setdefault("HOFLOW_PRECISION", "fp32")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import torch  # noqa: E402

torch.set_num_threads(1)

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

# tests/ mirrors the package (tests/hands/, tests/data/, ...); its support modules (_paths,
# _hands, _tiny_store, _toy_training, fixtures/) sit at the top and import from any folder
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)
