"""``hoflow train evaluator``: the text-motion evaluator behind ``hoflow evaluate --evaluator``
(options and ``run``; ``hoflow train`` dispatches here)."""

from __future__ import annotations

import argparse

from hoflow.commands._train_args import _HELP, add_training_args, parse_overrides

EXAMPLES = """examples:
  hoflow train evaluator --data data/store --out runs/evaluator
  hoflow train evaluator --data data/store --out runs/evaluator --max-steps 6000 --resume
  hoflow train evaluator --data data/store --out runs/ev_tiny --preset tiny --max-steps 50
  hoflow evaluate samples/ --evaluator runs/evaluator/evaluator.pt --reference data/store
  hoflow evaluate data/store --split test --evaluator runs/evaluator/last.pt --evaluator-only \\
      --reference data/store --reference-split train       # ground truth: ceiling and floor

Trains on the store's 'train' split (every sequence needs an intent: metadata["intent"], as
synthetic data and GRAB have, or a prompt of the synthetic templates). Writes OUT/last.pt
(resumable), OUT/log.csv (loss, nce, ce, acc, temperature), OUT/config.json and at the end
OUT/evaluator.pt (float16, inference only) and OUT/heldout.json (the 'test' split's
R-precision, FID vs train, MM-Dist, Diversity, action accuracy). Presets: small (default,
MiniLM text encoder, about 0.6 M trained parameters), tiny (hash text encoder, for tests).
"""


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hoflow train evaluator`` (defaults: the evaluator stage's)."""
    from hoflow.evaluator.config import EVALUATOR_PRESETS, TRAIN_DEFAULTS

    add_training_args(p, "vae")
    p.set_defaults(**TRAIN_DEFAULTS)   # replaces the VAE's defaults (and their --help)
    for a in p._actions:
        if a.dest == "preset":
            a.choices, a.help = sorted(EVALUATOR_PRESETS), "small | tiny (default small)"
        elif a.dest == "set":
            a.help = ("override an evaluator config field (JSON value), e.g. --set hidden=64, "
                      "--set w_action=0.5, --set augment_yaw=false")
    p.add_argument("--no-heldout", action="store_true",
                   help="skip the held-out report at the end")


def run(args: argparse.Namespace) -> int:
    """Train (or resume) the evaluator with the parsed options; 0 on success."""
    from hoflow.training.evaluator import default_train_config, train_evaluator

    over = parse_overrides(args.set)
    train = default_train_config(**{k: getattr(args, k) for k in _HELP}).validate()
    t = train_evaluator(args.data, args.out, args.preset, train=train, init=args.init,
                        resume=args.resume, force=args.force, overrides=over,
                        progress=not args.no_progress, heldout=not args.no_heldout)
    if t.dist.is_main:
        print(f"evaluator: {t.state.step} steps; checkpoint {t.ckpt_path}, inference copy "
              f"{t.out_dir / 'evaluator.pt'}")
    return 0
