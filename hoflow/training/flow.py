"""Flow-stage training on latent tokens written into a store by ``hoflow encode``.

    hoflow train flow --vae runs/vae/last.pt --data STORE --preset small --out runs/flow

Tokens are standardised per channel with the train split's mean / std (stored in the
checkpoint; the sampler undoes it) — our choice, as latent diffusion models do, because a VAE
with β = 1e-4 leaves latents of arbitrary scale while the flow's noise prior is N(0, I).
Text embeddings are computed once per distinct prompt of the store with the config's frozen
encoder; BPS codes come from the store's object table (computed once per object).

A flow run's checkpoint is a complete generator (:class:`hoflow.checkpoints.
GeneratorCheckpoint`): the flow config and weights, the token statistics, the frozen VAE's
config and weights (so decoding needs nothing else) and the hands the training data had.

Which hands (``GeneratorCheckpoint.hand_presence``), decided by the train split's
``{side}_present`` flags:

* **fixed** — every sequence has the same hand set (right-only GraspXL or ``--hands right``
  synthetic data; or ``presence_head`` off): the store's tokens as written (a missing hand
  duplicates the other's code, the paper's rule), every sample decodes ``hands``. Exactly the
  training of earlier versions (the presence head is not built).
* **predicted** — the hand sets differ between sequences ("mixed": right-only, left-only and
  two-hand sequences) and ``FlowConfig.presence_head`` is on (the presets): the token mean /
  std are computed per slot over the sequences that have that hand, an absent hand's slot is
  set to the neutral code (0 after standardisation; the flow loss stays on every channel, so
  the model learns to emit it and no sampler change is needed), and the presence head is
  trained on the flags (BCE, its bias starting at the data's presence rates).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from hoflow.checkpoints import GeneratorCheckpoint, VAECheckpoint
from hoflow.config import TrainConfig, get_flow_config
from hoflow.data.store import Store
from hoflow.data.torch_dataset import StoreDataset
from hoflow.errors import InputError
from hoflow.models.codec import SIDES, hand_slots
from hoflow.models.flow.conditioning import get_text_encoder
from hoflow.models.flow.mar import FlowModel
from hoflow.training.latenthoi_tokens import LATENTHOI_FIELD, check_pose_vae
from hoflow.training.loop import Trainer
from hoflow.training.pose_tokens import POSE_FIELD, pose_token_info
from hoflow.training.pose_vae import read_pose_vae
from hoflow.training.runs import check_init, check_run_folder, note, seed_everything
from hoflow.training.vae import TOKEN_FIELD

KIND = "flow"


def present_hands(store: Store, split: str = "train") -> list[str]:
    """The hands the model will generate: those present in at least one ``split`` sequence.

    A store keeps columns for every hand it was prepared with (``--hands right,left`` by
    default), but right-hand-only data (GraspXL, the synthetic generator) leaves ``left_present``
    false everywhere; decoding that hand's latent would add a phantom hand to every sample."""
    sp = store.split(split)
    columns = list(store.info.get("hands", ["right"]))
    flags = sp.batch(np.arange(len(sp)), [f"{h}_present" for h in columns])  # always stored
    return [h for h in columns if flags[f"{h}_present"].any()] or columns


def store_presence(store: Store, split: str = "train") -> np.ndarray:
    """(n, 2) bool: which of [right, left] each sequence of ``split`` has (a side the store
    has no columns for is absent everywhere)."""
    sp = store.split(split)
    columns = [s for s in SIDES if f"{s}_present" in sp.fields]
    flags = sp.batch(np.arange(len(sp)), [f"{s}_present" for s in columns]) if columns else {}
    return np.stack([np.asarray(flags[f"{s}_present"], bool) if s in columns
                     else np.zeros(len(sp), bool) for s in SIDES], axis=1)


def mixed_hands(presence: np.ndarray) -> bool:
    """Whether sequences with the flags ``presence`` (n, 2) differ in their hand sets (both
    sides occur and not every sequence has the same set): the data a presence head is for."""
    return bool(presence.any(0).all() and len(np.unique(presence, axis=0)) > 1)


class FlowItems:
    """Batches of ``tokens`` (B,L,D) standardised, ``e_text`` (B,T), ``e_bps`` (B,4096).

    With ``presence`` ((n, 2) bool per sequence of the split, the predicted-presence rule;
    ``pose``: the tokens are pose tokens) an absent hand's slot channels are set to 0 (the
    token mean) and the batch has ``presence`` (B, 2) float flags [right, left]."""

    def __init__(self, store: Store, split: str, text_encoder: str, mean: np.ndarray,
                 std: np.ndarray, token_field: str = TOKEN_FIELD,
                 presence: np.ndarray | None = None, pose: bool = False):
        if token_field not in store.split(split).fields:
            raise InputError(store.path, token_field, f"latent tokens in split {split!r} "
                             "(run `hoflow encode --checkpoint VAE --data STORE` first)")
        self.data = StoreDataset(store, split, fields=[token_field, "prompt_id", "object_bps"])
        self.field = token_field
        self.text = get_text_encoder(text_encoder).encode(store.prompts)
        self.mean = torch.as_tensor(mean, dtype=torch.float32)
        self.std = torch.as_tensor(std, dtype=torch.float32)
        self.presence = self.slots = None
        if presence is not None:
            self.presence = torch.as_tensor(np.asarray(presence, bool))
            self.slots = torch.from_numpy(hand_slots(len(mean), pose))     # (2, D)

    def __len__(self) -> int:
        return len(self.data)

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        raw = self.data.batch(list(indices))
        out = {"tokens": (raw[self.field].float() - self.mean) / self.std,
               "e_text": self.text[raw["prompt_id"].long()],
               "e_bps": raw["object_bps"].float()}
        if self.presence is not None:
            pres = self.presence[torch.as_tensor(list(indices), dtype=torch.long)]   # (B, 2)
            absent = ((~pres).float() @ self.slots.float()) > 0                  # (B, D)
            out["tokens"] = out["tokens"].masked_fill(absent[:, None, :], 0.0)
            out["presence"] = pres.float()
        return out


def token_stats(store: Store, split: str = "train", token_field: str = TOKEN_FIELD,
                max_items: int = 100_000, presence: np.ndarray | None = None,
                pose: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std of the tokens of ``split`` (float64 accumulation).

    With ``presence`` ((n, 2) bool flags of the split's sequences; ``pose``: pose tokens)
    each hand slot's channels are averaged over the sequences that have that hand only."""
    sp = store.split(split)
    n = min(len(sp), max_items)
    tok = sp.batch(np.arange(n), [token_field])[token_field].astype(np.float64)
    if presence is None:
        tok = tok.reshape(-1, tok.shape[-1])
        return tok.mean(0).astype(np.float32), np.maximum(tok.std(0), 1e-4).astype(np.float32)
    mean, std = np.zeros(tok.shape[-1]), np.ones(tok.shape[-1])
    for s, chans in enumerate(hand_slots(tok.shape[-1], pose)):
        rows = tok[np.asarray(presence, bool)[:n, s]][..., chans].reshape(-1, int(chans.sum()))
        if len(rows):
            mean[chans], std[chans] = rows.mean(0), rows.std(0)
    return mean.astype(np.float32), np.maximum(std, 1e-4).astype(np.float32)


def train_flow(data: str | Path, vae_checkpoint: str | Path | None, out: str | Path,
               preset: str = "small", *, train: TrainConfig | None = None,
               init: str | None = None, resume: bool = False, force: bool = False,
               overrides: dict | None = None, progress: bool = True) -> Trainer:
    """Train (or resume / fine-tune) the flow model on a store's encoded ``train`` split.

    ``overrides={"variant": "pose"}`` trains R1 on pose tokens (``hoflow encode --pose``),
    for which ``vae_checkpoint`` may be None; ``{"variant": "latenthoi"}`` trains R2 on
    LatentHOI-style tokens (``hoflow encode`` with a pose-VAE checkpoint), ``vae_checkpoint``
    then being that pose VAE (``hoflow train pose-vae``)."""
    train = (train or TrainConfig.for_stage(KIND)).validate()
    resumed = check_run_folder(out, KIND, train, resume=resume, force=force)
    check_init(init, (KIND, "pipeline"))   # fail now, not after the data and model are built
    overrides = dict(overrides or {})
    run_cfg = None
    if resumed is not None:   # the run's own config wins on resume (variant included)
        run_cfg = GeneratorCheckpoint.from_run(resumed).flow_config
        if set(overrides) - {"variant"} or overrides.get("variant", run_cfg.variant) != \
                run_cfg.variant:
            note(f"--resume: the run's own model config is used (variant {run_cfg.variant!r}); "
                 "--preset / --set / --variant apply to new runs only")
    for key in ("num_tokens", "token_dim"):
        if key in overrides:
            raise InputError("--set", key, "no value: it is the shape of the store's tokens",
                             got=overrides[key])
    # --preset / --set checked now; the token shape is the store's, filled in below
    cfg = run_cfg or get_flow_config(preset, **overrides)
    pose = (run_cfg.variant if run_cfg else overrides.get("variant")) == "pose"
    r2 = (run_cfg.variant if run_cfg else overrides.get("variant")) == "latenthoi"
    if vae_checkpoint is None and not pose:
        raise InputError("--vae", None, "the frozen pose-VAE checkpoint of the R2 tokens" if r2
                         else "the frozen VAE checkpoint of the latent tokens")
    store = Store(data)
    field = POSE_FIELD if pose else LATENTHOI_FIELD if r2 else TOKEN_FIELD
    pose_vae = read_pose_vae(vae_checkpoint) if r2 else None   # R2: stored in the run, frozen
    r2_info = check_pose_vae(store, pose_vae) if r2 else None
    vae_ck = None if (pose and vae_checkpoint is None) or r2 else VAECheckpoint.from_file(
        vae_checkpoint)   # its EMA weights are stored in the run, frozen
    if len(store.split("train")) == 0:
        raise InputError(data, "train", "at least one training sequence", got="an empty split")
    tok_shape = None
    if field in store.split("train").fields:
        tok_shape = store.split("train").batch([0], [field])[field].shape[1:]
    if tok_shape is None:
        raise InputError(data, field, "tokens (run `hoflow encode" + (" --pose" if pose else "")
                         + "` first)")
    if run_cfg is None:
        cfg = dataclasses.replace(cfg, num_tokens=int(tok_shape[0]),
                                  token_dim=int(tok_shape[1])).validate()
    if (cfg.num_tokens, cfg.token_dim) != tuple(int(x) for x in tok_shape):
        raise InputError(data, field, f"tokens of shape (L, D) = ({cfg.num_tokens}, "
                         f"{cfg.token_dim}) as the run being resumed",
                         got=tuple(int(x) for x in tok_shape))
    presence = store_presence(store)
    if run_cfg is None and cfg.presence_head and not mixed_hands(presence):
        if overrides.get("presence_head"):
            note(f"presence_head: off, every training sequence has the same hands "
                 f"({present_hands(store)})")
        cfg = dataclasses.replace(cfg, presence_head=False)   # the model of earlier versions
    predicted = cfg.presence_head and mixed_hands(presence)
    if cfg.presence_head and not predicted:   # resumed from a run on other data
        raise InputError(data, "train", "sequences with different hand sets (the run being "
                         "resumed predicts which hands a sample has)", got="one hand set")
    pres = presence if predicted else None
    mean, std = token_stats(store, token_field=field, presence=pres, pose=pose)
    items = FlowItems(store, "train", cfg.text_encoder, mean, std, token_field=field,
                      presence=pres, pose=pose)
    seed_everything(train.seed)   # the initial weights follow --seed
    model = FlowModel(cfg)
    if predicted:
        model.presence.set_prior(presence.mean(0))
    # the run's generator description; the Trainer adds the flow weights at each save
    spec = GeneratorCheckpoint(
        flow_config=cfg, flow_weights={}, token_mean=mean.tolist(), token_std=std.tolist(),
        vae=vae_ck, hands=list(SIDES) if predicted else present_hands(store),
        fps=float(store.split("train").batch([0], ["fps"])["fps"][0]), frames=store.frames,
        kind=KIND, hand_presence="predicted" if predicted else "fixed", pose_vae=pose_vae)
    trainer = Trainer(model, lambda m, b: m(b), items, train, out, kind=KIND,
                      model_config=spec.config_dict(), init=init,
                      resume=False if resumed is None else resumed, force=force,
                      progress=progress, init_new=("presence.",),
                      extra=spec.run_extra(data=str(data), vae_checkpoint=str(vae_checkpoint),
                                           **({"pose_tokens": pose_token_info(store)} if pose
                                              else {}),
                                           **({"latenthoi_tokens": r2_info} if r2 else {})))
    trainer.fit()
    return trainer
