"""Training options shared by ``hoflow train vae`` and ``hoflow train flow``."""

from __future__ import annotations

import argparse
from hoflow.utils.options import parse_key_values


def add_training_args(p: argparse.ArgumentParser, lr: float, min_lr: float) -> None:
    p.add_argument("--data", required=True, help="a data store (hoflow data prepare)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, logs)")
    p.add_argument("--preset", default="small", help="tiny | small | paper (default small)")
    p.add_argument("--max-steps", type=int, default=10000)
    p.add_argument("--batch-size", type=int, default=32, help="global batch (default 32)")
    p.add_argument("--lr", type=float, default=lr, help=f"peak learning rate (default {lr})")
    p.add_argument("--min-lr", type=float, default=min_lr, help=f"final lr (default {min_lr})")
    p.add_argument("--warmup", type=int, default=500, help="linear warm-up steps")
    p.add_argument("--ema", type=float, default=0.9999, help="EMA decay (warmed up)")
    p.add_argument("--grad-clip", type=float, default=1.0)
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast (AMX / tensor cores)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (torchrun sets ranks)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt-every", type=int, default=500)
    p.add_argument("--log-every", type=int, default=10)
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


def train_config(args: argparse.Namespace):
    """The :class:`~hoflow.training.loop.TrainConfig` of the parsed options (unvalidated:
    call ``.validate()``)."""
    from hoflow.training.loop import TrainConfig

    return TrainConfig(max_steps=args.max_steps, batch_size=args.batch_size, lr=args.lr,
                       min_lr=args.min_lr, warmup_steps=args.warmup, ema_decay=args.ema,
                       grad_clip=args.grad_clip, bf16=args.bf16, device=args.device,
                       seed=args.seed, ckpt_every=args.ckpt_every, log_every=args.log_every)


def parse_overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items -> config overrides (JSON values)."""
    return parse_key_values(items, "--set", nested=True)
