"""Checked numbers for command-line options and API arguments (torch-free, import-cheap).

One place for the ranges of the sampling options, used by ``add_sampling_args`` (as argparse
types, so ``--steps -3`` fails while the command line is parsed, before anything loads) and
by :meth:`hoflow.pipeline.Pipeline.generate_many` (for library callers). Each check raises
:class:`hoflow.errors.InputError` naming the option; :func:`arg_type` turns a check into an
argparse ``type=`` whose error argparse prints as ``argument --steps: expected ...``.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable

from hoflow.errors import InputError

__all__ = ["SEED_MAX", "MAX_SAMPLES", "MAX_STEPS", "MAX_ODE_STEPS", "MAX_FRAMES", "int_in",
           "float_in", "seed_value", "frames_value", "arg_type", "check_sampling"]

# numpy's legacy RandomState and most tools take 32-bit seeds; torch takes 64-bit ones. Per
# sample the generator seed is seed + 1000 * request + sample (see Pipeline.generate_many).
SEED_MAX = 2 ** 32 - 1
# Above 1000 samples per prompt, sample k would reuse the seed of sample k - 1000 of the next
# request; larger sets: several runs with different --seed values.
MAX_SAMPLES = 1000
MAX_STEPS = 1000      # unmasking iterations (more than the token count run as many as tokens)
MAX_ODE_STEPS = 1000  # flow-head ODE steps per iteration
MAX_FRAMES = 4096


def _int(value, name: str) -> int:
    if isinstance(value, bool):
        raise InputError(name, None, "an integer", got=repr(value))
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            raise InputError(name, None, "an integer", got=repr(value)) from None
    if isinstance(value, float) and not value.is_integer():
        raise InputError(name, None, "an integer", got=value)
    try:
        return int(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(name, None, "an integer", got=repr(value)) from None


def int_in(value, name: str, lo: int, hi: int | None = None, why: str = "") -> int:
    """``value`` as an int in ``[lo, hi]`` (``hi`` None: no upper bound)."""
    v = _int(value, name)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"between {lo} and {hi}"
        raise InputError(name, None, f"an integer {rng}{why}", got=v)
    return v


def float_in(value, name: str, lo: float | None = None, hi: float | None = None,
             lo_open: bool = False, why: str = "") -> float:
    """``value`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    try:
        v = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise InputError(name, None, "a number", got=repr(value)) from None
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    if not math.isfinite(v) or bad_lo or (hi is not None and v > hi):
        if lo is not None and hi is not None and not lo_open:
            rng = f" between {lo:g} and {hi:g}"
        else:
            rng = (f" {'>' if lo_open else '>='} {lo:g}" if lo is not None else "") + (
                f"{' and' if lo is not None else ''} <= {hi:g}" if hi is not None else "")
        raise InputError(name, None, f"a finite number{rng}{why}", got=value)
    return v


def seed_value(value, name: str = "--seed") -> int:
    """A seed in ``[0, SEED_MAX]``."""
    return int_in(value, name, 0, SEED_MAX)


def frames_value(value, name: str = "--frames") -> int:
    """A frame count: a positive multiple of 4 (4 frames per token); the checkpoint's own
    maximum is checked when the model is loaded."""
    v = int_in(value, name, 4, MAX_FRAMES)
    if v % 4:
        raise InputError(name, None, "a multiple of 4 (4 frames per token)", got=v)
    return v


def arg_type(check: Callable, *args, **kwargs) -> Callable[[str], object]:
    """An argparse ``type=`` running ``check(text, *args, **kwargs)``; an InputError becomes
    argparse's one-line ``argument --x: expected ...`` error."""

    def parse(text: str):
        try:
            return check(text, *args, **kwargs)
        except InputError as e:
            msg = f"expected {e.expected}" + ("" if e.got is None else f", got {e.got}")
            raise argparse.ArgumentTypeError(msg) from None

    parse.__name__ = getattr(check, "__name__", "value")
    return parse


def check_sampling(num_samples: int = 1, seed: int = 0, iterations: int | None = None,
                   steps: int | None = None, cfg: float | None = None,
                   frames: int | None = None) -> None:
    """Raise InputError for a sampling setting out of range (None = the checkpoint's default).

    ``iterations`` (CLI ``--steps``) and ``steps`` (CLI ``--ode-steps``) must be >= 1: 0 would
    silently mean "the default" in ``x or default`` code."""
    int_in(num_samples, "--num-samples", 1, MAX_SAMPLES,
           " (more: several runs with different --seed values)")
    seed_value(seed)
    if iterations is not None:
        int_in(iterations, "--steps", 1, MAX_STEPS, " (unmasking iterations)")
    if steps is not None:
        int_in(steps, "--ode-steps", 1, MAX_ODE_STEPS, " (flow ODE steps per iteration)")
    if cfg is not None:
        float_in(cfg, "--cfg", 0.0, None, why=" (guidance weight; 1 = no guidance)")
    if frames is not None:
        frames_value(frames)
