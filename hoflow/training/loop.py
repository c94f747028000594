"""One training loop for one CPU, one GPU, or many GPUs / nodes under ``torchrun``.

    trainer = Trainer(model, loss_fn, dataset, TrainConfig(max_steps=1000), out_dir="runs/vae",
                      kind="vae", model_config=cfg.to_dict())
    trainer.fit()

* ``loss_fn(model, batch) -> (loss, {name: scalar})`` is wrapped in a module so DDP's gradient
  hooks see the whole computation (DDP only syncs what runs through ``forward``).
* Data: ``dataset.__getitems__(indices)`` (batched, fast) or ``dataset[i]`` stacked; the batch
  of step ``s`` is a pure function of (seed, s) (:class:`GlobalBatchSampler`), so a resumed
  run continues bit-for-bit and a W-process DDP run sees exactly the single-process batches.
* Checkpoints (``out_dir/last.pt``, rank 0, atomic, ``weights_only``-loadable) hold model, EMA,
  optimizer, step, per-rank RNG states and the full config; ``resume=True`` continues from it;
  ``init=CKPT`` starts from another run's weights (pre-train → fine-tune).
* Logs: ``out_dir/log.csv`` and TensorBoard (if installed) on rank 0; a tqdm bar with the loss
  and items per second.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
import torch.distributed as dist
from torch import nn

from hoflow.checkpoints import RunCheckpoint
from hoflow.config import TrainConfig
from hoflow.errors import InputError
from hoflow.training.rng import rng_state, set_rng_state
from hoflow.training.distributed import GlobalBatchSampler, barrier, setup_distributed
from hoflow.training.optim import EMA, make_adamw, warmup_cosine
from hoflow.training.runs import CHECKPOINT_NAME, check_run_folder
from hoflow.utils.io import atomic_write_text

LossFn = Callable[[nn.Module, dict], "tuple[torch.Tensor, dict[str, Any]]"]


class _LossModule(nn.Module):
    def __init__(self, model: nn.Module, loss_fn: LossFn):
        super().__init__()
        self.model, self.loss_fn = model, loss_fn

    def forward(self, batch: dict):
        return self.loss_fn(self.model, batch)


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _default_fetch(dataset, indices) -> dict:
    if hasattr(dataset, "__getitems__"):
        return dataset.__getitems__(list(indices))
    items = [dataset[int(i)] for i in indices]
    return torch.utils.data.default_collate(items)


@dataclass
class TrainState:
    """Progress of a run: the next step and the logged rows."""

    step: int = 0
    history: list = field(default_factory=list)


class Trainer:
    """See the module docstring. ``augment(batch, generator) -> batch`` runs per rank."""

    def __init__(self, model: nn.Module, loss_fn: LossFn, dataset, cfg: TrainConfig,
                 out_dir: str | Path, kind: str, model_config: dict,
                 init: str | Path | None = None, resume: bool | RunCheckpoint = False,
                 force: bool = False,
                 augment: Callable | None = None, progress: bool = True,
                 fetch: Callable | None = None, extra: dict | None = None,
                 init_new: tuple[str, ...] = ()):
        self.cfg, self.kind, self.model_config = cfg.validate(), kind, model_config
        self.out_dir = Path(out_dir)
        # ``resume``: a checkpoint already checked by check_run_folder (the train_*
        # functions check the folder before loading data), or a flag to check it here
        resumed = resume if isinstance(resume, RunCheckpoint) else check_run_folder(
            self.out_dir, kind, cfg, resume=bool(resume), force=force)
        self.dist = setup_distributed(cfg.device)
        self.device = self.dist.device
        if cfg.batch_size % self.dist.world_size:
            raise InputError("--batch-size", None, f"a multiple of the {self.dist.world_size} "
                             "processes (the global batch is split evenly)", got=cfg.batch_size)
        self.progress, self.augment, self.extra = progress, augment, extra or {}
        self.fetch = fetch or _default_fetch
        self.dataset = dataset
        if len(dataset) == 0:
            raise InputError(extra.get("data", "dataset") if extra else "dataset", None,
                             "at least one training item", got="an empty training split")
        self.ckpt_path = self.out_dir / CHECKPOINT_NAME
        torch.manual_seed(cfg.seed + self.dist.rank)

        self.model = model.to(self.device)
        if init is not None:
            ck = RunCheckpoint.from_file(init, map_location=self.device)
            missing, unexpected = self.model.load_state_dict(ck.model, strict=False)
            # ``init_new``: parameter-name prefixes of parts the init checkpoint may lack (a
            # head the pre-training model did not have, e.g. the hand-presence head when a
            # right-only GraspXL run initialises a mixed-hands fine-tune): kept as built
            missing = [k for k in missing if not k.startswith(tuple(init_new))] \
                if init_new else missing
            if missing or unexpected:
                raise InputError(init, "model", "weights matching this model's architecture",
                                 got=f"{len(missing)} missing / {len(unexpected)} unexpected keys")
        self.ema = EMA(self.model, cfg.ema_decay, cfg.ema_warmup)
        self.opt = make_adamw(self.model, cfg.lr, cfg.weight_decay)
        self.sampler = GlobalBatchSampler(len(dataset), cfg.batch_size, self.dist.rank,
                                          self.dist.world_size, cfg.seed)
        self.state = TrainState()
        if resumed is not None:
            self._load(resumed)
        wrapped: nn.Module = _LossModule(self.model, loss_fn)
        if self.dist.enabled:
            ids = [self.device.index] if self.device.type == "cuda" else None
            wrapped = nn.parallel.DistributedDataParallel(
                wrapped, device_ids=ids, find_unused_parameters=cfg.find_unused_parameters)
        self.wrapped = wrapped

    # -- checkpoints ------------------------------------------------------------------------
    def _gather_rng(self) -> list:
        mine = rng_state()
        if not self.dist.enabled:
            return [mine]
        out: list = [None] * self.dist.world_size
        dist.all_gather_object(out, mine)
        return out

    def save(self, path: Path | None = None) -> None:
        """Write ``last.pt`` (or ``path``) atomically; collective: every rank must call it."""
        rngs = self._gather_rng()  # collective: every rank calls save()
        if not self.dist.is_main:
            return
        RunCheckpoint(
            kind=self.kind, config=self.model_config, train_config=self.cfg.to_dict(),
            model=self.model.state_dict(), ema=self.ema.shadow,
            ema_state={"decay": self.ema.decay, "num_updates": self.ema.num_updates},
            optimizer=self.opt.state_dict(), step=self.state.step,
            world_size=self.dist.world_size, rng=rngs, extra=self.extra,
        ).save(path or self.ckpt_path)

    def _load(self, ck: RunCheckpoint) -> None:
        """Continue from run checkpoint ``ck`` (tensors on any device: copied over)."""
        self.model.load_state_dict(ck.model)
        self.ema.load_state_dict({**ck.ema_state, "shadow": ck.ema})
        self.opt.load_state_dict(ck.optimizer)
        self.state.step = int(ck.step)
        rngs = ck.rng or []
        if len(rngs) == self.dist.world_size:
            set_rng_state(rngs[self.dist.rank])

    # -- the loop ---------------------------------------------------------------------------
    def _lr(self, step: int) -> float:
        c = self.cfg
        return warmup_cosine(step, base_lr=c.lr, min_lr=c.min_lr, warmup=c.warmup_steps,
                             total=c.max_steps)

    def train_step(self, step: int) -> dict[str, float]:
        """One optimisation step on the batch of ``step``; returns detached logs."""
        idx = self.sampler.indices(step)
        batch = _to_device(self.fetch(self.dataset, idx), self.device)
        if self.augment is not None:
            g = torch.Generator(device="cpu").manual_seed(
                (self.cfg.seed * 1_000_003 + step) * 131 + self.dist.rank)
            batch = self.augment(batch, g)
        for group in self.opt.param_groups:
            group["lr"] = self._lr(step)
        self.wrapped.train()
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.bf16):
            loss, logs = self.wrapped(batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = None
        if self.cfg.grad_clip > 0:
            gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.ema.update(self.model)
        out = {"loss": loss.detach()}
        out.update({k: (v.detach() if torch.is_tensor(v) else v) for k, v in logs.items()})
        if gnorm is not None:
            out["grad_norm"] = gnorm.detach()
        out["lr"] = self._lr(step)
        return out

    def fit(self, until_step: int | None = None) -> TrainState:
        """Train to ``cfg.max_steps`` (or stop early at ``until_step`` without saving)."""
        from tqdm.auto import tqdm

        cfg, main = self.cfg, self.dist.is_main
        end = cfg.max_steps if until_step is None else min(until_step, cfg.max_steps)
        writer = csv_file = tb = None
        if main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(self.out_dir / "config.json", json.dumps(
                {"kind": self.kind, "model": self.model_config, "train": cfg.to_dict()},
                indent=2))
            csv_file = _open_log(self.out_dir / "log.csv", self.state.step)
            tb = _tensorboard(self.out_dir / "tb")
        bar = tqdm(total=cfg.max_steps, initial=self.state.step, disable=not (main and
                   self.progress), desc=f"train {self.kind}", dynamic_ncols=True)
        t0, n0 = time.perf_counter(), self.state.step
        try:
            while self.state.step < end:
                step = self.state.step
                logs = self.train_step(step)
                self.state.step = step + 1
                if self.state.step % cfg.log_every == 0 or self.state.step == end:
                    vals = {k: float(v) for k, v in logs.items()}
                    ips = (self.state.step - n0) * cfg.batch_size / max(
                        1e-9, time.perf_counter() - t0)
                    vals["items_per_s"] = ips
                    self.state.history.append({"step": self.state.step, **vals})
                    if main:
                        bar.set_postfix(loss=f"{vals['loss']:.4f}", it_s=f"{ips:.1f}")
                        row = {"step": self.state.step, **vals}
                        if writer is None:
                            writer = csv.DictWriter(csv_file, fieldnames=list(row),
                                                    extrasaction="ignore")
                            if csv_file.tell() == 0:
                                writer.writeheader()
                        writer.writerow(row)
                        csv_file.flush()
                        if tb is not None:
                            for k, v in vals.items():
                                tb.add_scalar(f"{self.kind}/{k}", v, self.state.step)
                bar.update(1)
                if self.state.step % cfg.ckpt_every == 0 or self.state.step == cfg.max_steps:
                    self.save()
                if cfg.keep_every and self.state.step % cfg.keep_every == 0:
                    self.save(self.out_dir / f"step_{self.state.step:07d}.pt")
            barrier(self.dist)   # rank 0 wrote the last checkpoint before any rank goes on
        finally:
            bar.close()
            if csv_file is not None:
                csv_file.close()
            if tb is not None:
                tb.close()
        return self.state


def _open_log(path: Path, start: int):
    """``log.csv`` opened for appending rows after step ``start``: rows of later steps (logged
    by a run killed after its last checkpoint, or by the run ``--force`` replaces) are dropped
    first, so a resumed run's log has each step once."""
    if path.exists():
        lines = path.read_text().splitlines(keepends=True)
        keep = lines[:1] + [ln for ln in lines[1:] if _log_step(ln) <= start] if start else []
        if len(keep) != len(lines):
            atomic_write_text(path, "".join(keep) if len(keep) > 1 else "", force=True)
    return open(path, "a", newline="")


def _log_step(line: str) -> float:
    try:
        return int(line.split(",", 1)[0])
    except ValueError:
        return math.inf


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard is an optional extra
        return None
    return SummaryWriter(str(path))
