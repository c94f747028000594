"""Training and loading of R2's per-frame hand-pose VAE (:mod:`hoflow.models.pose_vae`).

    hoflow train pose-vae --data STORE --preset small --out runs/pose_vae
    hoflow encode --checkpoint runs/pose_vae/last.pt --data STORE     # R2 tokens
    hoflow train flow --variant latenthoi --vae runs/pose_vae/last.pt --data STORE --out runs/r2

Training items are the train split's (sequence, hand) pairs as a right hand
(:class:`~hoflow.training.hand_items.HandItems`: a left hand mirrored), every valid frame of a
sequence a sample of the per-frame model (padded frames are masked out of the loss). The
input standardisation (per-channel mean / std of the finger pose over the valid frames) is
computed once from the train split of a new run and stored in the model's buffers.

A run's checkpoint (``kind='pose-vae'``, resumable like every run) holds
``config = {"pose_vae": PoseVAEConfig dict, "hand": kind}``: the hand model whose convention
the finger pose is in ('builtin' | 'mano'; also the rest wrist of the 'full' scene frame when
the R2 tokens are written).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from hoflow.checkpoints import RunCheckpoint
from hoflow.config import TrainConfig
from hoflow.config.pose_vae import POSE_VAE_TRAIN_DEFAULTS, PoseVAEConfig, get_pose_vae_config
from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.models.pose_vae import PoseVAE, build_pose_vae, pose_vae_losses
from hoflow.training.hand_items import HandItems
from hoflow.training.loop import Trainer
from hoflow.training.runs import check_init, check_run_folder, note, seed_everything

KIND = "pose-vae"
HANDS = ("builtin", "mano")

__all__ = ["KIND", "default_train_config", "train_pose_vae", "read_pose_vae",
           "load_pose_vae", "pose_vae_fingerprint", "finger_stats"]


def default_train_config(**changes) -> TrainConfig:
    """The stage's optimisation defaults (:data:`POSE_VAE_TRAIN_DEFAULTS`) with ``changes``."""
    return TrainConfig(**{**POSE_VAE_TRAIN_DEFAULTS, **changes})


class FingerItems:
    """Batches ``{"hand_pose": (B, F, 45), "valid": (B, F) bool}`` of (sequence, hand) pairs
    (a left hand mirrored into a right one, as Inter-VAE's items)."""

    def __init__(self, store: Store, split: str = "train"):
        self.items = HandItems(store, split)

    def __len__(self) -> int:
        return len(self.items)

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        b = self.items.__getitems__(list(indices))
        return {"hand_pose": b["right_hand_pose"].float(), "valid": b["valid_mask"].bool()}


def finger_stats(items: FingerItems, batch: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std (45,) of the finger pose over every valid frame (float64)."""
    s = np.zeros(45)
    s2 = np.zeros(45)
    n = 0
    for lo in range(0, len(items), batch):
        b = items.__getitems__(range(lo, min(len(items), lo + batch)))
        x = b["hand_pose"][b["valid"]].double().numpy()
        s, s2, n = s + x.sum(0), s2 + (x ** 2).sum(0), n + len(x)
    if n == 0:
        raise InputError("train", None, "at least one valid frame with a hand", got="none")
    mean = s / n
    return mean, np.sqrt(np.maximum(s2 / n - mean ** 2, 0.0))


def _loss_fn(model: PoseVAE, batch: dict):
    losses = pose_vae_losses(model, batch["hand_pose"], batch["valid"])
    return losses.total, {"recon": losses.recon.detach(), "kl": losses.kl.detach(),
                          "mae_deg": losses.mae_deg.detach()}


def train_pose_vae(data: str | Path, out: str | Path, preset: str = "small", *,
                   train: TrainConfig | None = None, hand: str = "builtin",
                   init: str | None = None, resume: bool = False, force: bool = False,
                   overrides: dict | None = None, progress: bool = True) -> Trainer:
    """Train (or resume / fine-tune from ``init``) the pose VAE on the ``train`` split."""
    train = (train or default_train_config()).validate()
    if hand not in HANDS:
        raise InputError("--hand", None, " or ".join(map(repr, HANDS)), got=repr(hand))
    resumed = check_run_folder(out, KIND, train, resume=resume, force=force)
    check_init(init, (KIND,))
    if resumed is None:   # --preset / --set checked before the store is opened
        cfg = get_pose_vae_config(preset, overrides)
    else:                 # the run's own config wins on resume
        was = read_pose_vae(resumed)
        cfg = PoseVAEConfig.from_dict(was["config"], resumed.source)
        if overrides or was["hand"] != hand:
            note(f"--resume: the run's own model config is used (hand {was['hand']!r}); "
                 "--preset / --set / --hand apply to new runs only")
        hand = was["hand"]
    store = Store(data)
    items = FingerItems(store, "train")
    if len(items) == 0:
        raise InputError(data, "train", "at least one training sequence with a hand",
                         got="none")
    seed_everything(train.seed)   # the initial weights follow --seed
    model = PoseVAE(cfg)
    if resumed is None and init is None:
        model.set_stats(*(torch.from_numpy(a) for a in finger_stats(items)))
    trainer = Trainer(model, _loss_fn, items, train, out, kind=KIND,
                      model_config={"pose_vae": cfg.to_dict(), "hand": hand}, init=init,
                      resume=False if resumed is None else resumed, force=force,
                      progress=progress, extra={"data": str(data)})
    trainer.fit()
    return trainer


def read_pose_vae(run: RunCheckpoint | str | Path, use_ema: bool = True) -> dict:
    """A ``pose-vae`` run checkpoint -> ``{"config": PoseVAEConfig dict, "hand", "weights"}``
    (EMA weights by default): what an R2 generator stores (``GeneratorCheckpoint.pose_vae``).
    Any other checkpoint kind is an InputError."""
    if not isinstance(run, RunCheckpoint):
        run = RunCheckpoint.from_file(run, kind=KIND)
    elif run.kind != KIND:
        raise InputError(run.source, "kind", f"a {KIND!r} checkpoint", got=repr(run.kind))
    conf = run.config if isinstance(run.config, dict) else {}
    cfg = PoseVAEConfig.from_dict(conf.get("pose_vae"), f"{run.source} config.pose_vae")
    return {"config": cfg.to_dict(), "hand": conf.get("hand", "builtin"),
            "weights": run.weights(use_ema)}


def load_pose_vae(path: str | Path, device: str | torch.device = "cpu",
                  use_ema: bool = True) -> tuple[PoseVAE, dict]:
    """(model in eval mode on ``device``, :func:`read_pose_vae` record) of a checkpoint."""
    rec = read_pose_vae(path, use_ema)
    return build_pose_vae(rec["config"], rec["weights"]).to(device), rec


def pose_vae_fingerprint(weights: dict) -> str:
    """A short SHA-256 of a state_dict (names, shapes and float32 values): the pose VAE an R2
    token field was written with, so a flow run cannot pair it with another one."""
    h = hashlib.sha256()
    for k in sorted(weights):
        v = weights[k]
        h.update(k.encode())
        if torch.is_tensor(v):
            t = v.detach().to("cpu", torch.float32).contiguous()
            h.update(str(tuple(t.shape)).encode())
            h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]
