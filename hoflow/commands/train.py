"""``hoflow train vae|flow|evaluator|distill``: one training loop for CPU, one GPU or torchrun
DDP."""

from __future__ import annotations

import argparse

from hoflow.commands._train_args import add_training_args, parse_overrides, train_config

EXAMPLES = """examples:
  hoflow train vae --data data/store --preset small --out runs/vae --max-steps 4000
  hoflow train flow --vae runs/vae/last.pt --data data/store --preset small --out runs/flow
  hoflow train vae --data data/grab --init runs/vae_graspxl/last.pt --lr 1e-4 --out runs/vae_grab
  hoflow train vae --data data/store --out runs/vae --resume          # after a crash
  torchrun --nproc_per_node 4 -m hoflow train vae --data data/graspxl --preset paper --out runs/p
  hoflow train pose-vae --data data/store --out runs/pose_vae          # R2's per-frame VAE
  hoflow train flow --variant latenthoi --vae runs/pose_vae/last.pt --data data/store --out runs/r2
  hoflow train flow --variant pose --set autoregressive=false --data data/store --out runs/r1
                                  # the paper's R1 / R2 are non-autoregressive (one iteration)
  hoflow train distill --checkpoint runs/flow/last.pt --data data/store --out runs/distill
"""


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="stage", metavar="{vae,flow,pose-vae,evaluator,distill}")
    v = sub.add_parser("vae", help="train the Inter-VAE", epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_training_args(v, "vae")
    v.add_argument("--hand", choices=("builtin", "mano"), default="builtin")
    v.add_argument("--mano-dir", default=None)
    v.add_argument("--augment", choices=("so3", "z", "none"), default="so3",
                   help="random global rotation of each sequence: uniform SO(3) (the paper), "
                   "about the up axis only, or none (default so3; a no-op, hence skipped, with the "
                   "default object_relative='full' scene frame)")
    f = sub.add_parser("flow", help="train the masked autoregressive flow model",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_training_args(f, "flow")
    f.add_argument("--vae", default=None, help="the frozen VAE checkpoint (not for --variant "
                   "pose; for latenthoi: the pose VAE of `hoflow train pose-vae`)")
    f.add_argument("--variant", choices=("mar", "parallel", "pose", "latenthoi"), default="mar",
                   help="mar = R4 full model; parallel = R3 (all tokens in one step); "
                   "pose = R1 (pose-space tokens from `hoflow encode --pose`, no VAE); "
                   "latenthoi = R2 (LatentHOI's representation: `hoflow encode` with a "
                   "pose-VAE checkpoint); --set autoregressive=false trains any of them "
                   "non-autoregressively (the paper's R1-R3)")
    from hoflow.commands import train_pose_vae
    pv = sub.add_parser("pose-vae", help="train R2's per-frame hand-pose VAE (LatentHOI's "
                        "representation)", epilog=train_pose_vae.EXAMPLES,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    train_pose_vae.configure(pv)
    from hoflow.commands import train_evaluator
    e = sub.add_parser("evaluator", help="train the text-motion evaluator (hoflow evaluate "
                       "--evaluator)", epilog=train_evaluator.EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    train_evaluator.configure(e)
    from hoflow.commands import train_distill
    d = sub.add_parser("distill", help="distil a few-step flow head for a trained generator",
                       epilog=train_distill.EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    train_distill.configure(d)


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError

    if args.stage is None:
        print("usage: hoflow train {vae,flow,pose-vae,evaluator,distill} ...  (see hoflow train "
              "--help)")
        return 2
    if args.stage == "distill":
        from hoflow.commands.train_distill import run as run_distill
        return run_distill(args)
    if args.stage == "pose-vae":
        from hoflow.commands.train_pose_vae import run as run_pose_vae
        return run_pose_vae(args)
    if args.stage == "evaluator":
        from hoflow.commands.train_evaluator import run as run_evaluator
        return run_evaluator(args)
    over = parse_overrides(args.set)
    train = train_config(args).validate()   # every option checked before data or models load
    if args.stage == "vae":
        from hoflow.training.vae import train_vae

        t = train_vae(args.data, args.out, args.preset, train=train,
                      hand=args.hand, mano_dir=args.mano_dir, init=args.init,
                      resume=args.resume, force=args.force, augment=args.augment,
                      overrides=over, progress=not args.no_progress)
    else:
        from hoflow.training.flow import train_flow

        if args.vae is None and args.variant != "pose":
            raise InputError("--vae", None, "the frozen pose-VAE checkpoint of the R2 tokens"
                             if args.variant == "latenthoi" else
                             "the frozen VAE checkpoint of the latent tokens")
        if args.variant != "mar":
            over["variant"] = args.variant
        t = train_flow(args.data, args.vae, args.out, args.preset, train=train,
                       init=args.init, resume=args.resume, force=args.force, overrides=over,
                       progress=not args.no_progress)
    if t.dist.is_main:
        print(f"{args.stage}: {t.state.step} steps; checkpoint {t.ckpt_path}")
    return 0
