"""Training options shared by ``hoflow train vae`` and ``hoflow train flow``.

The optimisation options are built from :class:`hoflow.config.TrainConfig`: their names from
:data:`hoflow.config.OPTION_NAMES`, their defaults from ``TrainConfig.for_stage(stage)``, so a
default lives in one place and ``--help`` shows it."""

from __future__ import annotations

import argparse
import typing

from hoflow.config import OPTION_NAMES, TrainConfig
from hoflow.utils.options import parse_key_values

# help text of each TrainConfig option, in --help order (each line gets "(default ...)")
_HELP = {
    "max_steps": "optimisation steps",
    "batch_size": "global batch",
    "lr": "peak learning rate",
    "min_lr": "final lr",
    "warmup_steps": "linear warm-up steps",
    "ema_decay": "EMA decay, warmed up",
    "grad_clip": "gradient-norm clip, 0 disables",
    "bf16": "bfloat16 autocast (AMX / tensor cores)",
    "device": "auto | cpu | cuda (torchrun sets ranks)",
    "seed": "initial weights, batch order, augmentation",
    "ckpt_every": "steps between checkpoints",
    "keep_every": "also keep step_NNNNNNN.pt every N steps, for curves over training; 0: "
                  "last.pt only",
    "log_every": "steps between log rows",
}


def add_training_args(p: argparse.ArgumentParser, stage: str) -> None:
    """Add the options of ``hoflow train STAGE`` (defaults: ``TrainConfig.for_stage``)."""
    defaults = TrainConfig.for_stage(stage)
    types = typing.get_type_hints(TrainConfig)   # int / float / bool / str
    p.add_argument("--data", required=True, help="a data store (hoflow data prepare)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, logs)")
    p.add_argument("--preset", default="small",
                   help="tiny | small | paper | paper-exact (default small)")
    for name, text in _HELP.items():
        opt, default = OPTION_NAMES[name], getattr(defaults, name)
        if types[name] is bool:   # a switch: on when given
            p.add_argument(opt, dest=name, action="store_true", default=default,
                           help=text + (" (default on)" if default else ""))
            continue
        p.add_argument(opt, dest=name, type=types[name], default=default,
                       metavar=opt.lstrip("-").upper().replace("-", "_"),
                       help=f"{text} (default %(default)s)")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights "
                   "(pre-train -> fine-tune)")
    p.add_argument("--resume", action="store_true", help="continue OUT/last.pt exactly (with "
                   "the run's own model config; without OUT/last.pt a new run starts, said in "
                   "one line)")
    p.add_argument("--force", action="store_true", help="start over, replacing the run in OUT "
                   "(only files a hoflow run wrote: last.pt, config.json, log.csv)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a model config field (JSON value; dots reach nested fields), "
                   "e.g. --set loss.w_mesh=10 (vae), --set hidden=512 (flow)")
    p.add_argument("--no-progress", action="store_true")


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The :class:`~hoflow.config.TrainConfig` of the parsed options (unvalidated: call
    ``.validate()``); settings without an option keep the stage's defaults."""
    return TrainConfig.for_stage(args.stage, **{name: getattr(args, name) for name in _HELP})


def parse_overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items -> config overrides (JSON values)."""
    return parse_key_values(items, "--set", nested=True)
