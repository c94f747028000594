"""A toy model + dataset for the training-loop tests (also the torchrun worker)."""

from __future__ import annotations

import sys

import torch
from torch import nn

from hoflow.training import TrainConfig, Trainer


class ToyData:
    def __init__(self, n: int = 64, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, 8, generator=g)
        w = torch.randn(8, 3, generator=g)
        self.y = self.x @ w + 0.01 * torch.randn(n, 3, generator=g)

    def __len__(self):
        return len(self.x)

    def __getitems__(self, idx):
        idx = torch.as_tensor(idx)
        return {"x": self.x[idx], "y": self.y[idx]}


def toy_model(dropout: float = 0.1) -> nn.Module:
    torch.manual_seed(123)
    return nn.Sequential(nn.Linear(8, 32), nn.GELU(), nn.Dropout(dropout), nn.Linear(32, 3))


def toy_loss(model, batch):
    err = (model(batch["x"]) - batch["y"]).pow(2).mean()
    return err, {"mse": err.detach()}


def make_trainer(out, steps=20, batch=16, resume=False, force=False, dropout=0.1, **kw):
    cfg = TrainConfig(max_steps=steps, batch_size=batch, lr=1e-2, min_lr=1e-3, warmup_steps=3,
                      ckpt_every=5, log_every=1, ema_decay=0.9, device="cpu", **kw)
    return Trainer(toy_model(dropout), toy_loss, ToyData(), cfg, out, kind="toy",
                   model_config={"name": "toy"}, resume=resume, force=force, progress=False)


if __name__ == "__main__":  # torchrun worker: python -m torch.distributed.run ... this OUT
    t = make_trainer(sys.argv[1], steps=6, batch=16, force=True, dropout=0.0)
    t.fit()
    torch.save({k: v.clone() for k, v in t.model.state_dict().items()},
               f"{sys.argv[1]}/rank{t.dist.rank}.pt")
