"""Inter-VAE training, loading, evaluation (E_j, E_v, E_o, CD_o) and latent encoding.

    hoflow train vae --data STORE --preset small --out runs/vae
    hoflow evaluate-vae --checkpoint runs/vae/last.pt --data STORE --split test
    hoflow encode --checkpoint runs/vae/last.pt --data STORE

A VAE checkpoint is read and written as a :class:`hoflow.checkpoints.VAECheckpoint` (config,
hand kind, weights); the MANO data itself is never stored (it is licensed): a MANO-trained
checkpoint needs ``--mano-dir`` / ``HOFLOW_MANO_DIR`` again to be used.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hoflow.checkpoints import VAECheckpoint
from hoflow.config import TrainConfig, apply_overrides, get_vae_config
from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.metrics.recon import object_chamfer_cm2
from hoflow.models.features import params_from_targets
from hoflow.models.codec import encode_latents, join_hands
from hoflow.models.vae import InterVAE, build_vae, vae_losses
from hoflow.training.augment import RandomRotation
from hoflow.training.hand_items import HandItems
from hoflow.training.loop import Trainer
from hoflow.training.runs import check_init, check_run_folder, note, seed_everything

KIND = "vae"
TOKEN_FIELD = "tokens"   # (num_seqs, L, 4 * latent) added to the store by `hoflow encode`


def vae_loss_fn(model: InterVAE, batch: dict):
    """Trainer loss: the weighted Inter-VAE objective and each term for logging."""
    out = model(batch)
    losses = vae_losses(out, model.hand_model, model.cfg.loss)
    logs = {k: getattr(losses, k).detach() for k in
            ("pose", "trans", "mesh", "obj_rot", "obj_trans", "trans_l2", "kl_o",
                           "kl_h")}
    return losses.total, logs


def load_vae(path: str | Path, device: str | torch.device = "cpu", use_ema: bool = True,
             mano_dir: str | None = None) -> InterVAE:
    """Rebuild a trained Inter-VAE (EMA weights by default), in eval mode."""
    ck = VAECheckpoint.from_file(path, use_ema=use_ema)
    model = build_vae(ck.config, ck.hand, mano_dir)
    model.load_state_dict(ck.weights)
    return model.to(device).eval()


def train_vae(data: str | Path, out: str | Path, preset: str = "small", *,
              train: TrainConfig | None = None, hand: str = "builtin",
              mano_dir: str | None = None, init: str | None = None, resume: bool = False,
              force: bool = False, augment: bool | str = True, overrides: dict | None = None,
              progress: bool = True) -> Trainer:
    """Train (or resume / fine-tune) an Inter-VAE on the ``train`` split of a store.

    ``augment``: True / 'so3' (uniform random rotations, the paper), 'z' (about the up axis
    only, easier for short runs on z-up data), False / 'none'. Ignored (no augmentation) when
    the config's ``object_relative`` is 'full', where such a rotation cancels exactly."""
    train = (train or TrainConfig.for_stage(KIND)).validate()
    resumed = check_run_folder(out, KIND, train, resume=resume, force=force)
    check_init(init, ("vae",))   # fail now, not after the data and model are built
    if resumed is None:       # --preset / --set checked before the store is opened
        if "frames" in (overrides or {}):
            raise InputError("--set", "frames", "no value: the sequence length is the data "
                             "store's", got=overrides["frames"])
        cfg = apply_overrides(get_vae_config(preset), overrides, "--set")
    store = Store(data)
    if resumed is not None:   # the run's own config (model sizes, hand) wins on resume
        run_vae = VAECheckpoint.from_run(resumed)
        cfg, was = run_vae.config, run_vae.hand
        if overrides or was != hand:
            note(f"--resume: the run's own model config is used (hand {was!r}); "
                 "--preset / --set / --hand apply to new runs only")
        hand = was
        if cfg.frames != store.frames:
            raise InputError(data, "frames", f"{cfg.frames} frames per sequence, as the run "
                             "being resumed", got=store.frames)
    else:
        cfg = dataclasses.replace(cfg, frames=store.frames).validate(f"{data} (store frames)")
    seed_everything(train.seed)   # the initial weights follow --seed
    model = build_vae(cfg, hand, mano_dir)
    items = HandItems(store, "train")
    rest = {"right": model.hand_model.rest_joints[0].detach().cpu()}
    if cfg.object_relative == "full":
        # a global rotation of the whole sequence cancels exactly in the object's frame-0
        # frame (tests/models/test_features.py): augmenting would only cost time
        augment = False
    trainer = Trainer(model, vae_loss_fn, items, train, out, kind=KIND,
                      model_config=VAECheckpoint(cfg, hand).config_dict(),
                      init=init, resume=False if resumed is None else resumed, force=force,
                      progress=progress,
                      augment=None if augment in (False, "none") else RandomRotation(
                          rest, axis="z" if augment == "z" else None),
                      extra={"data": str(data)})
    trainer.fit()
    return trainer


# --------------------------------------------------------------------------- evaluation
def _hand_geometry(hand, go, hp, tr, betas):
    out = hand(go, hp, tr, betas)
    return out.vertices, out.keypoints


@torch.no_grad()
def evaluate_vae(model: InterVAE, data: str | Path, split: str = "test", batch_size: int = 16,
                 device: str | torch.device = "cpu", max_items: int | None = None,
                 progress: bool = True) -> dict:
    """Reconstruction metrics of the paper's Table abl_vae on one store split.

    E_v / E_j (mm) per hand side, E_o (mm), CD_o (cm², 1024 object points, both directions
    summed), over valid (unpadded) frames, with z = μ (no sampling). All in the scene frame
    (the object's frame-0 translation removed), which leaves every error unchanged.
    """
    if batch_size < 1 or (max_items is not None and max_items < 1):
        raise InputError("--batch-size/--max-items", None, "at least 1",
                         got=f"{batch_size}/{max_items}")
    items = HandItems(Store(data), split)
    n = len(items) if max_items is None else min(max_items, len(items))
    if n == 0:
        raise InputError(data, f"split {split!r}", "at least one hand sequence to evaluate",
                         got="none")
    hand = model.hand_on(torch.device(device))
    acc = {s: {"v": [], "j": []} for s in ("right", "left")}
    e_o, cd = [], []
    for lo in tqdm(range(0, n, batch_size), disable=not progress, desc=f"evaluate vae {split}"):
        batch = items.__getitems__(list(range(lo, min(n, lo + batch_size))))
        batch = {k: v.to(device) for k, v in batch.items()}
        out = model(batch, sample=False)
        f = out.features
        pred = params_from_targets(out.object, out.hand)
        valid = out.valid
        B, N = valid.shape
        betas = batch["right_betas"][:, None].expand(B, N, -1)
        gt_tr = f.transl_rel + f.object_pose[..., :3, 3]
        sel = valid.reshape(-1)

        def flat(x):
            return x.reshape(B * N, *x.shape[2:])[sel]
        vp, kp = _hand_geometry(hand, flat(pred["global_orient"]), flat(pred["hand_pose"]),
                                flat(pred["transl"]), flat(betas))
        vg, kg = _hand_geometry(hand, flat(f.global_orient),
                                flat(batch["right_hand_pose"]), flat(gt_tr), flat(betas))
        side = batch["side"][:, None].expand(B, N).reshape(-1)[sel]
        dv = (vp - vg).norm(dim=-1).mean(-1) * 1000
        dj = (kp - kg).norm(dim=-1).mean(-1) * 1000
        for si, s in enumerate(("right", "left")):
            acc[s]["v"].append(dv[side == si].cpu())
            acc[s]["j"].append(dj[side == si].cpu())
        e_o.append(((flat(pred["object_pose"])[:, :3, 3] - flat(f.object_pose)[:, :3, 3])
                    .norm(dim=-1) * 1000).cpu())
        pts = batch["object_points"]
        for b in range(B):
            m = valid[b]
            pw = (pred["object_pose"][b, m, None, :3, :3] @ pts[b, None, :, :, None])[..., 0] + \
                pred["object_pose"][b, m, None, :3, 3]
            gw = (f.object_pose[b, m, None, :3, :3] @ pts[b, None, :, :, None])[..., 0] + \
                f.object_pose[b, m, None, :3, 3]
            # frame-weighted, so the result is the mean over all valid frames
            cd.append(object_chamfer_cm2(pw.cpu().numpy(), gw.cpu().numpy()) * int(m.sum()))
    frames_total = sum(int(x.numel()) for x in e_o)
    res = {"split": split, "items": n, "frames": frames_total,
           "E_o_mm": float(torch.cat(e_o).mean()) if e_o else float("nan"),
           "CD_o_cm2": float(sum(cd) / max(1, frames_total))}
    for s in ("right", "left"):
        v = torch.cat(acc[s]["v"]) if acc[s]["v"] else torch.zeros(0)
        j = torch.cat(acc[s]["j"]) if acc[s]["j"] else torch.zeros(0)
        res[f"E_v_{s}_mm"] = float(v.mean()) if v.numel() else None
        res[f"E_j_{s}_mm"] = float(j.mean()) if j.numel() else None
    allv = torch.cat([torch.cat(acc[s]["v"]) for s in acc if acc[s]["v"]])
    allj = torch.cat([torch.cat(acc[s]["j"]) for s in acc if acc[s]["j"]])
    res["E_v_mm"], res["E_j_mm"] = float(allv.mean()), float(allj.mean())
    return res


# --------------------------------------------------------------------------- encoding
@torch.no_grad()
def encode_store(model: InterVAE, data: str | Path, splits: list[str] | None = None,
                 batch_size: int = 32, device: str | torch.device = "cpu", force: bool = False,
                 progress: bool = True) -> dict[str, tuple]:
    """Write latent token targets ``tokens`` (num_seqs, N/4, 4·Z) into the store, per split.

    Token layout (paper Eq. token_def): [z_o^r ‖ z_h^r ‖ z_o^l ‖ z_h^l] with z = μ. A left
    hand is encoded after mirroring it into a right hand; a missing hand duplicates the
    present hand's latents (the paper's single-hand pre-training duplicates right into left).
    """
    store = Store(data)
    written = {}
    for split in splits or store.splits:
        items = HandItems(store, split)
        n_seq = len(store.split(split))
        L, Z = store.frames // 4, model.cfg.latent_dim
        lat = {s: np.zeros((n_seq, L, 2 * Z), np.float32) for s in (0, 1)}
        have = {s: np.zeros(n_seq, bool) for s in (0, 1)}
        for lo in tqdm(range(0, len(items), batch_size), disable=not progress,
                       desc=f"encode {split}"):
            batch = items.__getitems__(list(range(lo, min(len(items), lo + batch_size))))
            idx, side = batch["store_index"].numpy(), batch["side"].numpy()
            batch = {k: v.to(device) for k, v in batch.items()}
            z = encode_latents(model, batch).float().cpu().numpy()
            for s in (0, 1):
                m = side == s
                lat[s][idx[m]] = z[m]
                have[s][idx[m]] = True
        tokens = join_hands(lat[0], lat[1], have[0], have[1])
        store.add_array(split, TOKEN_FIELD, tokens, force=force)
        written[split] = tokens.shape
    return written
