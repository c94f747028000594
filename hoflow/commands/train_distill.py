"""``hoflow train distill``: the few-step flow head of a trained generator (options and
``run``; ``hoflow train`` dispatches here)."""

from __future__ import annotations

import argparse

from hoflow.commands._train_args import _HELP, add_training_args, parse_overrides

EXAMPLES = """examples:
  hoflow train distill --checkpoint small --data data/store --out runs/distill
  hoflow train distill --checkpoint runs/flow/last.pt --data data/store --out runs/distill \\
      --max-steps 4000 --set rows=32768 --set steps=2
  hoflow train distill --checkpoint small --data data/store --out runs/distill --resume
  hoflow generate --text "lift the mug" --object mug.obj --checkpoint runs/distill/generator.pt

Solves the generator's guided ODE (CFG --set cfg=, default 1.5; --set teacher_steps=, default
Heun 8) for context rows of its frozen MAR backbone on the store's 'train' split (the tokens of
the generator's own VAE: `hoflow encode` first), then trains a student head (initialised from
the generator's head) to jump along it in 1, 2 or 4 steps. Writes OUT/rows.pt (the teacher's
solutions), OUT/last.pt (resumable), OUT/log.csv (loss, err_1 / err_2 / err_4: endpoint error
per grid) and at the end OUT/generator.pt: the generator with the few-step head, which
`hoflow generate / sample / demo --checkpoint` use by default (--solver heun: the ODE head).
--set fields: cfg, grid_steps, steps (the sampling default), teacher_solver, teacher_steps,
rows, rows_per_sequence.
"""


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hoflow train distill`` (defaults: the distillation stage's)."""
    from hoflow.training.distill import TRAIN_DEFAULTS

    add_training_args(p, "flow")
    p.set_defaults(**TRAIN_DEFAULTS)   # replaces the flow stage's defaults (and their --help)
    p.add_argument("--checkpoint", required=True,
                   help="the teacher: 'small' (bundled) or a flow run / pipeline checkpoint")
    for a in p._actions:
        if a.dest == "preset":
            a.help = argparse.SUPPRESS      # the student has the teacher head's shape
        elif a.dest == "init":
            a.help = argparse.SUPPRESS
        elif a.dest == "set":
            a.help = ("override a few-step config field (JSON value), e.g. --set rows=32768, "
                      "--set grid_steps=[1,2], --set cfg=2.0")


def run(args: argparse.Namespace) -> int:
    """Distil (or resume) with the parsed options; 0 on success."""
    from hoflow.config.few_step import FewStepConfig
    from hoflow.config.strict import apply_overrides
    from hoflow.errors import InputError
    from hoflow.training.distill import default_train_config, train_distill

    if args.init is not None:
        raise InputError("--init", None, "no value: the student starts from the teacher's "
                         "head", got=args.init)
    fs = apply_overrides(FewStepConfig(), parse_overrides(args.set), "--set")
    train = default_train_config(**{k: getattr(args, k) for k in _HELP}).validate()
    from hoflow.commands.generate import BUNDLED_NAMES

    path = args.checkpoint
    if path in BUNDLED_NAMES:
        from hoflow.pipeline.core import bundled_checkpoint
        path = bundled_checkpoint(path)
    t = train_distill(path, args.data, args.out, train=train, few_step=fs, resume=args.resume,
                      force=args.force, progress=not args.no_progress)
    if t.dist.is_main:
        print(f"distill: {t.state.step} steps; checkpoint {t.ckpt_path}; generator with the "
              f"few-step head {t.out_dir / 'generator.pt'}")
    return 0
