"""``hoflow train pose-vae``: the per-frame hand-pose VAE of R2 (LatentHOI's representation,
the paper's Table abl_fm) — options and ``run`` (``hoflow train`` dispatches here)."""

from __future__ import annotations

import argparse

from hoflow.commands._train_args import _HELP, add_training_args, parse_overrides

EXAMPLES = """examples:
  hoflow train pose-vae --data data/store --out runs/pose_vae
  hoflow train pose-vae --data data/store --out runs/pv_tiny --preset tiny --max-steps 50
  hoflow train pose-vae --data data/store --out runs/pose_vae --max-steps 4000 --resume
  hoflow encode --checkpoint runs/pose_vae/last.pt --data data/store      # R2 tokens
  hoflow train flow --variant latenthoi --vae runs/pose_vae/last.pt --data data/store \\
      --out runs/r2
  hoflow sample --checkpoint runs/r2/last.pt --data data/store --out samples/r2

R2 encodes every frame on its own: this VAE maps one frame's finger pose (45 axis-angle
numbers of each hand, a left hand mirrored into a right one) to a latent (--set latent_dim=N;
presets: small 16, tiny 8), while the global hand and object motion stay explicit. Trains on
the store's 'train' split (padded frames masked out); writes OUT/last.pt (resumable),
OUT/log.csv (loss, recon in rad^2, kl, mae_deg), OUT/config.json.
"""


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hoflow train pose-vae`` (defaults: the stage's own)."""
    from hoflow.config.pose_vae import POSE_VAE_PRESETS, POSE_VAE_TRAIN_DEFAULTS

    add_training_args(p, "vae")
    p.set_defaults(**POSE_VAE_TRAIN_DEFAULTS)   # replaces the VAE's defaults (and their --help)
    for a in p._actions:
        if a.dest == "preset":
            a.choices = sorted(POSE_VAE_PRESETS)
            a.help = " | ".join(sorted(POSE_VAE_PRESETS)) + " (default small)"
        elif a.dest == "set":
            a.help = ("override a pose-VAE config field (JSON value), e.g. --set latent_dim=12, "
                      "--set beta=1e-4, --set hidden=128")
    p.add_argument("--hand", choices=("builtin", "mano"), default="builtin",
                   help="the hand model whose convention the store's finger pose is in "
                   "(default builtin; recorded, and the rest wrist of the 'full' scene frame "
                   "when the R2 tokens are written)")


def run(args: argparse.Namespace) -> int:
    """Train (or resume) the pose VAE with the parsed options; 0 on success."""
    from hoflow.training.pose_vae import default_train_config, train_pose_vae

    over = parse_overrides(args.set)
    train = default_train_config(**{k: getattr(args, k) for k in _HELP}).validate()
    t = train_pose_vae(args.data, args.out, args.preset, train=train, hand=args.hand,
                       init=args.init, resume=args.resume, force=args.force, overrides=over,
                       progress=not args.no_progress)
    if t.dist.is_main:
        print(f"pose-vae: {t.state.step} steps; checkpoint {t.ckpt_path}")
    return 0
