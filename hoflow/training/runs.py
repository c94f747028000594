"""Checks on a run folder before any data or model is loaded, and seeding of a fresh run.

    ck = check_run_folder("runs/vae", "vae", cfg, resume=True, force=False)  # or None
    seed_everything(cfg.seed)        # then build the model: its initial weights follow the seed

Everything here is cheap (a ``stat`` and, on resume, one ``torch.load``), so a wrong folder,
a checkpoint of the other stage or an inconsistent ``--max-steps`` fails in well under a second
instead of after the data store and the model are loaded.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import numpy as np
import torch

from hoflow.checkpoints import RunCheckpoint, is_checkpoint_file, load_checkpoint
from hoflow.errors import InputError, OutputExistsError
from hoflow.utils.io import check_output_dir

CHECKPOINT_NAME = "last.pt"
RUN_FILES = ("config.json", "log.csv")   # written next to last.pt by every run
# Settings that change what a resumed run computes (the others only change what it logs or
# where it runs): resuming with a different value is no longer the uninterrupted run.
_RESULT_FIELDS = ("max_steps", "batch_size", "lr", "min_lr", "warmup_steps", "weight_decay",
                  "grad_clip", "ema_decay", "ema_warmup", "bf16", "seed")


def seed_everything(seed: int) -> None:
    """Seed torch (CPU and CUDA), numpy's global RNG and Python's ``random``.

    Call it before building a model: parameters are initialised from the global torch RNG, so
    two runs with the same seed start from the same weights (and, the batch order being a pure
    function of the seed, train to the same weights)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def note(message: str) -> None:
    """One line on stderr (rank 0 only under torchrun) that does not stop the run."""
    import os

    if int(os.environ.get("RANK", "0")) == 0:
        print(f"hoflow train: note: {message}", file=sys.stderr)


def check_run_folder(out: str | Path, kind: str, train_cfg, resume: bool = False,
                     force: bool = False) -> RunCheckpoint | None:
    """Validate ``out`` for a ``kind`` run; returns the checkpoint to resume from, or None.

    * ``out`` naming a file or an unwritable place, or ``--resume`` with ``--force``: refused.
    * ``out/last.pt`` (or a run's config.json / log.csv) present without ``--resume`` /
      ``--force``: :class:`OutputExistsError`; such a file that no hoflow run wrote is
      refused even with ``--force`` (it is the user's).
    * ``--resume`` without ``out/last.pt``: one note line, then a new run starts.
    * ``--resume``: the checkpoint must be a ``kind`` checkpoint whose step is at most
      ``--max-steps``; settings that differ from the run's (a changed ``--max-steps`` changes
      the learning-rate schedule) are listed in one note line.
    """
    out = check_output_dir(out, "--out")   # a folder (or a new path) that can be written
    if resume and force:
        raise InputError("--resume/--force", None, "one of them: --resume continues the run "
                         "in --out, --force starts it over", got="both")
    ckpt_path = out / CHECKPOINT_NAME
    if not (resume and ckpt_path.exists()):   # a new run: it writes RUN_FILES afresh
        for name in (CHECKPOINT_NAME, *RUN_FILES):
            f = out / name
            if f.exists() and not _written_by_a_run(f):
                raise InputError(f, None, "a file of a hoflow run (the new run writes this "
                                 "name)", got="another file; move it or choose another --out")
        if not force and not resume:
            for f in (ckpt_path, *(out / n for n in RUN_FILES)):
                if f.exists():
                    raise OutputExistsError(f)
        if resume:
            note(f"--resume: {ckpt_path} does not exist; starting a new run")
        return None
    ck = RunCheckpoint.from_file(ckpt_path, map_location="cpu", kind=kind)
    step = int(ck.step or 0)
    if step > train_cfg.max_steps:
        raise InputError("--max-steps", None, f"at least the step {step} of {ckpt_path} "
                         "to resume it", got=train_cfg.max_steps)
    _note_changed_settings(ck.train_config or {}, train_cfg.to_dict(), ckpt_path, step)
    return ck


def _written_by_a_run(path: Path) -> bool:
    """True for a ``last.pt`` / ``config.json`` / ``log.csv`` as
    :class:`~hoflow.training.loop.Trainer` writes them (so ``--force`` may replace them;
    anything else is the user's)."""
    import json

    if path.name == CHECKPOINT_NAME:
        return is_checkpoint_file(path)
    try:
        text = path.read_text(encoding="utf-8")
        if path.name == "log.csv":
            return text == "" or text.startswith("step,")
        data = json.loads(text)
        return isinstance(data, dict) and {"kind", "model", "train"} <= set(data)
    except (OSError, UnicodeDecodeError, ValueError):
        return False


def _note_changed_settings(was: dict, now: dict, path: Path, step: int) -> None:
    changed = [k for k in _RESULT_FIELDS if k in was and was[k] != now.get(k)]
    if not changed:
        return
    parts = [f"{k} {was[k]} -> {now[k]}" for k in changed]
    why = ""
    if "max_steps" in changed:
        why = (f"; the learning rate from step {step} on follows the cosine schedule over "
               f"{now['max_steps']} steps")
    note(f"resuming {path} at step {step} with changed settings ({', '.join(parts)}){why}; "
         "the result differs from the uninterrupted run")


def check_init(init: str | Path | None, kinds: tuple[str, ...]) -> None:
    """``--init`` names a readable checkpoint of one of ``kinds`` (checked before any data or
    model is loaded; the trainer then reads its weights)."""
    if init is None:
        return
    ck = load_checkpoint(init, map_location="cpu")
    if ck.get("kind") not in kinds:
        raise InputError(init, "kind", " or ".join(f"a {k!r}" for k in kinds) + " checkpoint "
                         "(--init)", got=repr(ck.get("kind")))

