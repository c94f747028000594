"""Training stage of the text-motion evaluator (``hoflow train evaluator``).

    hoflow train evaluator --data STORE --out runs/evaluator --max-steps 3000

Data: every sequence of the store's ``train`` split becomes features
(:func:`hoflow.evaluator.features.motion_features`, computed once, held in memory: fine for
stores of thousands of sequences), its prompt's frozen text embedding and its intent label
(:mod:`hoflow.evaluator.labels`; a store without any intent is refused).

Loss per batch (B motions, their B prompts): symmetric multi-positive InfoNCE on the unit
embeddings, logits ``m_i . t_j / tau`` (tau learned): the positives of motion i are the texts
that are the same string as its prompt; texts of *another* prompt with the same intent and
hand set (a synonym, or the same intent on another object, which the motion features cannot
tell apart) are masked out, neither positive nor negative; the rest are negatives. Plus
``w_action`` x cross-entropy of the action head on the intent. Augmentation: a random turn
about the scene frame's z axis (:func:`~hoflow.evaluator.features.yaw_rotate`).

The run folder gets ``last.pt`` (resumable, :class:`~hoflow.training.loop.Trainer`),
``log.csv``, ``config.json`` and, at the end, ``evaluator.pt`` (inference-only, float16, with
its held-out scores in ``extra["card"]``) and ``heldout.json`` (the text-motion report of the
``test`` split with FID against the train split) when the store has a test split.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from hoflow.config import TrainConfig
from hoflow.errors import InputError
from hoflow.evaluator.checkpoint import KIND, EvaluatorCheckpoint
from hoflow.evaluator.evaluate import (Evaluator, evaluate_text_motion, format_text_motion,
                                       read_motions)
from hoflow.evaluator.features import pad_features, yaw_rotate
from hoflow.evaluator.config import TRAIN_DEFAULTS, get_evaluator_config
from hoflow.evaluator.model import TextMotionEvaluator
from hoflow.models.flow.conditioning import get_text_encoder
from hoflow.training.loop import Trainer
from hoflow.training.runs import check_init, check_run_folder, note, seed_everything
from hoflow.utils.io import atomic_write_text

__all__ = ["TRAIN_DEFAULTS", "default_train_config", "EvaluatorItems", "contrastive_loss",
           "train_evaluator"]

def default_train_config(**changes) -> TrainConfig:
    """:class:`TrainConfig` with the evaluator stage's defaults and ``changes``."""
    return TrainConfig(**{**TRAIN_DEFAULTS, **changes})


class EvaluatorItems:
    """Batches of ``features`` (B,T,D), ``lengths`` (B,), ``e_text`` (B,text_dim), ``prompt``,
    ``intent`` (-1: no label) and ``key`` (intent x hand-set id; unique when unlabelled)."""

    def __init__(self, items, intents: list[str], text_encoder: str):
        x, n = pad_features([it.features for it in items])
        self.features, self.lengths = torch.as_tensor(x), torch.as_tensor(n)
        prompts = sorted({it.text for it in items})
        pid = {p: k for k, p in enumerate(prompts)}
        self.prompt = torch.tensor([pid[it.text] for it in items])
        self.text = get_text_encoder(text_encoder).encode(prompts)
        iid = {s: k for k, s in enumerate(intents)}
        self.intent = torch.tensor([iid.get(it.intent, -1) for it in items])
        keys: dict = {}
        self.key = torch.tensor([keys.setdefault((it.intent, it.hands), len(keys))
                                 if it.intent is not None else -1 - k
                                 for k, it in enumerate(items)])

    def __len__(self) -> int:
        return len(self.features)

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        i = torch.as_tensor(list(indices), dtype=torch.long)
        return {"features": self.features[i], "lengths": self.lengths[i],
                "e_text": self.text[self.prompt[i]], "prompt": self.prompt[i],
                "intent": self.intent[i], "key": self.key[i]}


def contrastive_loss(m: torch.Tensor, t: torch.Tensor, inv_temp: torch.Tensor,
                     prompt: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
    """Symmetric multi-positive InfoNCE (see the module docstring); m, t (B, E) unit."""
    logits = (m @ t.T) * inv_temp
    pos = prompt[:, None] == prompt[None]
    ignore = (key[:, None] == key[None]) & ~pos
    neg_inf = torch.finfo(logits.dtype).min

    def one_way(lg: torch.Tensor) -> torch.Tensor:
        lg = lg.masked_fill(ignore, neg_inf)
        return (torch.logsumexp(lg, 1) - torch.logsumexp(lg.masked_fill(~pos, neg_inf), 1)).mean()
    return 0.5 * (one_way(logits) + one_way(logits.T))


def _loss(model: TextMotionEvaluator, batch: dict):
    m = model.encode_motion(batch["features"], batch["lengths"])
    t = model.encode_text(batch["e_text"])
    inv = model.inv_temperature()
    nce = contrastive_loss(m, t, inv, batch["prompt"], batch["key"])
    loss, logs = nce, {"nce": nce.detach(), "temperature": (1 / inv).detach()}
    if model.action is not None and (batch["intent"] >= 0).any():
        logits = model.classify(m)
        ce = torch.nn.functional.cross_entropy(logits, batch["intent"], ignore_index=-1)
        lab = batch["intent"] >= 0
        acc = (logits.argmax(1)[lab] == batch["intent"][lab]).float().mean()
        loss = loss + model.cfg.w_action * ce
        logs.update(ce=ce.detach(), acc=acc.detach())
    return loss, logs


def _yaw(batch: dict, g: torch.Generator) -> dict:
    angle = torch.rand(len(batch["features"]), generator=g) * (2 * math.pi)
    return {**batch, "features": yaw_rotate(batch["features"], angle.to(
        batch["features"].device))}


def train_evaluator(data: str | Path, out: str | Path, preset: str = "small", *,
                    train: TrainConfig | None = None, init: str | None = None,
                    resume: bool = False, force: bool = False, overrides: dict | None = None,
                    progress: bool = True, heldout: bool = True) -> Trainer:
    """Train (or resume) the evaluator on the ``train`` split of the store ``data``; then write
    ``evaluator.pt`` and (``heldout`` and a non-empty ``test`` split) ``heldout.json``."""
    from hoflow.data.store import Store

    train = (train or default_train_config()).validate()
    resumed = check_run_folder(out, KIND, train, resume=resume, force=force)
    check_init(init, (KIND,))
    store = Store(data)
    if "train" not in store.splits or len(store.split("train")) == 0:
        raise InputError(data, "train", "at least one training sequence", got="an empty split")
    spec = EvaluatorCheckpoint.from_run(resumed) if resumed is not None else None
    if spec is not None and overrides:
        note("--resume: the run's own evaluator config is used; --preset / --set apply to new "
             "runs only")
    cfg = spec.config if spec else get_evaluator_config(preset, **(overrides or {}))
    if spec is None:   # the text encoder's width is the encoder's
        cfg.text_dim = get_text_encoder(cfg.text_encoder).dim
    items = read_motions([data], "train", cfg.frame_step, progress=progress,
                         desc="features (train)")
    if spec is None:
        intents = sorted({it.intent for it in items if it.intent is not None})
        if not intents:
            raise InputError(data, "metadata.intent", "sequences labelled with an intent (as "
                             "synthetic data and GRAB are; or prompts of the synthetic "
                             "templates)", got="no labelled sequence in split 'train'")
        allf = np.concatenate([it.features for it in items]).astype(np.float64)
        spec = EvaluatorCheckpoint(cfg, intents, allf.mean(0).tolist(),
                                   np.maximum(allf.std(0), 1e-2).tolist(), data=str(data))
    dataset = EvaluatorItems(items, spec.intents, cfg.text_encoder)
    seed_everything(train.seed)
    model = TextMotionEvaluator(cfg, len(spec.intents), spec.feature_mean, spec.feature_std)
    trainer = Trainer(model, _loss, dataset, train, out, kind=KIND,
                      model_config=spec.config_dict(), init=init,
                      resume=False if resumed is None else resumed, force=force,
                      augment=_yaw if cfg.augment_yaw else None, progress=progress,
                      extra={"data": str(data)})
    trainer.fit()
    if trainer.dist.is_main:
        _finish(trainer, spec, store, items, heldout, progress)
    return trainer


def _finish(trainer: Trainer, spec: EvaluatorCheckpoint, store, train_items, heldout: bool,
            progress: bool) -> None:
    """Write ``evaluator.pt`` (EMA, float16) and the held-out report into the run folder."""
    import dataclasses

    out = trainer.out_dir
    ck = dataclasses.replace(spec, weights={k: v.detach().cpu().clone() for k, v in
                                            trainer.ema.shadow.items()},
                             step=trainer.state.step)
    card: dict = {"what": "hoflow text-motion evaluator", "data": spec.data,
                  "step": trainer.state.step}
    if heldout and "test" in store.splits and len(store.split("test")) >= 2:
        ev = Evaluator(dataclasses.replace(ck, path=out / "last.pt"))
        test = read_motions([store.path], "test", spec.config.frame_step, progress=progress,
                            desc="features (test)")
        rep = evaluate_text_motion(ev, test, reference=train_items,
                                   reference_info={"source": str(store.path), "split": "train"})
        atomic_write_text(out / "heldout.json", json.dumps(
            {k: v for k, v in rep.items() if k != "rows"}, indent=1), force=True)
        print(format_text_motion(rep))
        card["heldout"] = {k: rep[k] for k in ("num_sequences", "R_precision_top1",
                                               "R_precision_top2", "R_precision_top3", "FID",
                                               "MM_Dist", "Diversity", "action_accuracy")}
    ck.card = card
    ck.save(out / "evaluator.pt", half=True)
