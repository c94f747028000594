"""Distillation of the few-step flow head (``hoflow train distill``, issue 19).

    hoflow train distill --checkpoint small --data STORE --out runs/distill --max-steps 2000

1. **Teacher rows** (:func:`teacher_rows`, once; cached in ``OUT/rows.pt``): sequences of the
   store's ``train`` split (standardised tokens, as the flow trained on them) get a mask from
   the training schedule (cosine ratio); the frozen MAR backbone gives the conditional and the
   text-dropped context of ``rows_per_sequence`` masked positions each; from noise x0 the
   teacher solves the **guided** ODE dx/dτ = v_u + w (v_c − v_u) (w = ``FewStepConfig.cfg``,
   ``teacher_solver`` with ``teacher_steps`` steps) and its states on the grid τ = j / G
   (G = the largest of ``grid_steps``) are kept.
2. **Student** (:class:`~hoflow.models.flow.few_step.FewStepHead`, initialised from the
   teacher head): per row a random grid g of ``grid_steps`` and a random step k < g; the loss is
   the endpoint error ``|x_{(k+1)/g} − (x_{k/g} + (1/g) u(x_{k/g}, k/g, 1/g | h_c))|²`` (mean
   over the token's channels), on the teacher's states.
3. ``OUT/generator.pt``: the teacher's generator with the (EMA) student attached
   (``GeneratorCheckpoint.few_step``), ready for ``hoflow generate --checkpoint``; ``hoflow
   sample`` / ``generate`` use it by default when the requested guidance is the distilled one.

The run folder is a normal :class:`~hoflow.training.loop.Trainer` run (``last.pt``,
resumable; ``log.csv``; progress bar); the teacher rows are regenerated bit-identically from the
seed when ``rows.pt`` is missing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torch import Tensor

from hoflow.checkpoints import GeneratorCheckpoint
from hoflow.config import TrainConfig
from hoflow.config.few_step import FewStepConfig
from hoflow.data.store import Store
from hoflow.errors import InputError, OutputExistsError
from hoflow.models.flow.few_step import FewStepHead
from hoflow.models.flow.masking import sample_train_mask
from hoflow.models.flow.mar import FlowModel
from hoflow.sampling.ode import integrate
from hoflow.training.flow import TOKEN_FIELD, FlowItems, store_presence
from hoflow.training.loop import Trainer
from hoflow.training.runs import check_run_folder, note, seed_everything
from hoflow.utils.io import atomic_open

KIND = "distill"
ROWS_FILE = "rows.pt"
GENERATOR_FILE = "generator.pt"
TRAIN_DEFAULTS = dict(max_steps=2000, batch_size=256, lr=1e-4, min_lr=1e-5, warmup_steps=50,
                      ema_decay=0.999, ckpt_every=250, log_every=20)

__all__ = ["KIND", "TRAIN_DEFAULTS", "default_train_config", "context_rows", "teacher_rows",
           "TeacherRows", "distill_loss", "token_items", "train_distill", "write_generator"]


def default_train_config(**changes) -> TrainConfig:
    """:class:`TrainConfig` with the distillation stage's defaults and ``changes``."""
    return TrainConfig(**{**TRAIN_DEFAULTS, **changes})


def guided_velocity(head, hc: Tensor, hu: Tensor, w: float):
    """The teacher's guided field ``(x, τ) -> v_u + w (v_c − v_u)`` for contexts hc, hu (N, C)."""
    hh = torch.cat([hc, hu])

    def vel(x: Tensor, tau: Tensor) -> Tensor:
        vc, vu = head.velocity(torch.cat([x, x]), torch.cat([tau, tau]), hh).chunk(2)
        return vu + w * (vc - vu)
    return vel


def solve_on_grid(vel, x0: Tensor, fs: FewStepConfig) -> Tensor:
    """Teacher states (N, G + 1, D) at τ = j / G, G = max(grid_steps): the ODE solved segment
    by segment, ``teacher_steps / G`` solver steps per segment."""
    G = max(fs.grid_steps)
    per = fs.teacher_steps // G if fs.teacher_steps % G == 0 else None
    if per is None:
        raise InputError("few-step config", "teacher_steps", f"a multiple of {G}",
                         got=fs.teacher_steps)
    states, x = [x0], x0
    for j in range(G):
        x = integrate(vel, x, steps=per, solver=fs.teacher_solver, t0=j / G,
                      t1=(j + 1) / G).x
        states.append(x)
    return torch.stack(states, 1)


@torch.no_grad()
def context_rows(flow: FlowModel, items: FlowItems, rows: int, rows_per_sequence: int = 8,
                 seed: int = 0, batch: int = 32, progress: bool = True
                 ) -> tuple[Tensor, Tensor]:
    """``rows`` pairs of MAR contexts (conditional (N, C), text-dropped (N, C)) of masked
    positions: sequences of ``items`` drawn at random, masked by the training schedule (cosine
    ratio), up to ``rows_per_sequence`` masked positions of each (seeded)."""
    from tqdm import tqdm

    g = torch.Generator().manual_seed(seed)
    cs, us, n = [], [], 0
    bar = tqdm(total=rows, desc="context rows", disable=not progress, dynamic_ncols=True)
    while n < rows:
        idx = torch.randint(len(items), (batch,), generator=g).tolist()
        b = items.__getitems__(idx)
        tok = b["tokens"]
        B, L, _ = tok.shape
        masked = sample_train_mask(B, L, generator=g)
        drop = torch.ones(B, dtype=torch.bool)
        hc = flow.context(tok, masked, b["e_text"], b["e_bps"])
        hu = flow.context(tok, masked, b["e_text"], b["e_bps"], drop)
        score = torch.rand(B, L, generator=g).masked_fill(~masked, 2.0)
        k = min(rows_per_sequence, L)
        pos = score.argsort(1)[:, :k]
        keep = masked.gather(1, pos).reshape(-1)
        for H, out in ((hc, cs), (hu, us)):
            out.append(H.gather(1, pos[..., None].expand(B, k, H.shape[-1]))
                       .reshape(B * k, -1)[keep])
        n += int(keep.sum())
        bar.update(int(keep.sum()))
    bar.close()
    return torch.cat(cs)[:rows].contiguous(), torch.cat(us)[:rows].contiguous()


@torch.no_grad()
def teacher_rows(flow: FlowModel, items: FlowItems, fs: FewStepConfig, seed: int = 0,
                 progress: bool = True) -> dict[str, Tensor]:
    """Distillation rows (module docstring, step 1): ``cond`` (N, C) conditional contexts and
    ``states`` (N, G + 1, D) of the guided teacher ODE, N = ``fs.rows``."""
    c, u = context_rows(flow, items, fs.rows, fs.rows_per_sequence, seed, progress=progress)
    g = torch.Generator().manual_seed(seed + 1)
    x0 = torch.randn(c.shape[0], flow.cfg.token_dim, generator=g)
    states = [solve_on_grid(guided_velocity(flow.head, c[i:i + 1024], u[i:i + 1024], fs.cfg),
                            x0[i:i + 1024], fs) for i in range(0, len(c), 1024)]
    return {"cond": c, "states": torch.cat(states)}


class TeacherRows:
    """The rows as a Trainer dataset: batches of ``cond`` (B, C) and ``states`` (B, G+1, D)."""

    def __init__(self, rows: dict[str, Tensor]):
        self.cond, self.states = rows["cond"], rows["states"]

    def __len__(self) -> int:
        return len(self.cond)

    def __getitems__(self, indices) -> dict[str, Tensor]:
        i = torch.as_tensor(list(indices), dtype=torch.long)
        return {"cond": self.cond[i], "states": self.states[i]}


def distill_loss(student: FewStepHead, batch: dict, grid_steps: tuple[int, ...]):
    """Endpoint error of one random student step per row (module docstring, step 2)."""
    states, cond = batch["states"], batch["cond"]
    N, G = states.shape[0], states.shape[1] - 1
    dev = states.device
    grids = torch.tensor(sorted(grid_steps), device=dev)
    gsel = grids[torch.randint(len(grids), (N,), device=dev)]                   # g per row
    k = (torch.rand(N, device=dev) * gsel).long().clamp_max(gsel - 1)           # k < g
    stride = G // gsel
    rows = torch.arange(N, device=dev)
    x_t, x_n = states[rows, k * stride], states[rows, (k + 1) * stride]
    d = 1.0 / gsel.to(states.dtype)
    tau = k.to(states.dtype) * d
    pred = x_t + d[:, None] * student.average_velocity(x_t, tau, d, cond)
    err = (pred - x_n).float().pow(2).mean(-1)
    logs = {f"err_{int(s)}": err[gsel == s].mean().detach() for s in grid_steps
            if bool((gsel == s).any())}
    return err.mean(), logs


def _load_teacher(path: str | Path) -> tuple[GeneratorCheckpoint, FlowModel]:
    ck = GeneratorCheckpoint.from_file(path)
    if ck.flow_config.variant != "mar":
        raise InputError(path, "config.flow.variant", "a 'mar' generator (the few-step head "
                         "replaces the per-token ODE of the MAR sampler)",
                         got=repr(ck.flow_config.variant))
    flow = FlowModel(ck.flow_config)
    flow.load_state_dict(ck.flow_weights)
    return ck, flow.eval()


def token_items(ck: GeneratorCheckpoint, data: str | Path, split: str = "train") -> FlowItems:
    """The encoded sequences of ``split`` standardised with the generator's token statistics
    (absent hands' slots neutral for a presence-predicting generator), as the flow trained."""
    store = Store(data)
    if split not in store.splits or len(store.split(split)) == 0:
        raise InputError(data, split, "at least one sequence", got="an empty split")
    if TOKEN_FIELD not in store.split(split).fields:
        raise InputError(data, TOKEN_FIELD, "latent tokens (run `hoflow encode --checkpoint "
                         "VAE --data STORE` with the generator's VAE first)")
    shape = tuple(store.split(split).batch([0], [TOKEN_FIELD])[TOKEN_FIELD].shape[1:])
    if shape != (ck.flow_config.num_tokens, ck.flow_config.token_dim):
        raise InputError(data, TOKEN_FIELD, f"tokens of shape (L, D) = "
                         f"({ck.flow_config.num_tokens}, {ck.flow_config.token_dim}) as the "
                         "generator's", got=shape)
    presence = store_presence(store, split)
    pres = presence if ck.hand_presence == "predicted" else None
    return FlowItems(store, split, ck.flow_config.text_encoder,
                     torch.tensor(ck.token_mean).numpy(), torch.tensor(ck.token_std).numpy(),
                     presence=pres)


def _rows(out: Path, flow: FlowModel, ck: GeneratorCheckpoint, data: str | Path,
          fs: FewStepConfig, seed: int, progress: bool, reuse: bool) -> dict[str, Tensor]:
    path = out / ROWS_FILE
    if reuse and path.is_file():   # a resumed run: its own rows
        rows = torch.load(path, map_location="cpu", weights_only=True)
        G = max(fs.grid_steps)
        if rows["states"].shape[1] == G + 1 and len(rows["cond"]) == fs.rows:
            return rows
        note(f"{path}: rows of another few-step config; drawing them again")
    rows = teacher_rows(flow, token_items(ck, data), fs, seed=seed, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        torch.save(rows, f)
    return rows


def train_distill(checkpoint: str | Path, data: str | Path, out: str | Path, *,
                  train: TrainConfig | None = None, few_step: FewStepConfig | None = None,
                  resume: bool = False, force: bool = False, progress: bool = True) -> Trainer:
    """Distil a few-step head for the generator ``checkpoint`` (a flow run or a pipeline
    bundle) on the encoded ``train`` split of store ``data`` (the tokens of the generator's own
    VAE); writes the run into ``out`` and ``out/generator.pt`` (module docstring)."""
    train = (train or default_train_config()).validate()
    fs = (few_step or FewStepConfig()).validate()
    out = Path(out)
    resumed = check_run_folder(out, KIND, train, resume=resume, force=force)
    if resumed is None and not force:   # a new run writes these names too
        for name in (ROWS_FILE, GENERATOR_FILE):
            if (out / name).exists():
                raise OutputExistsError(out / name)
    if resumed is not None:   # the run's own settings win on resume
        fs = FewStepConfig.from_dict(resumed.config["few_step"], f"{resumed.source} config")
    ck, flow = _load_teacher(checkpoint)
    rows = _rows(out, flow, ck, data, fs, train.seed, progress, reuse=resumed is not None)
    seed_everything(train.seed)
    student = FewStepHead.from_teacher(flow.head)
    grid = tuple(fs.grid_steps)
    trainer = Trainer(student, lambda m, b: distill_loss(m, b, grid), TeacherRows(rows), train,
                      out, kind=KIND, model_config={"few_step": fs.to_dict(),
                                                    "teacher": str(checkpoint)},
                      resume=False if resumed is None else resumed, force=force,
                      progress=progress, extra={"data": str(data)})
    trainer.fit()
    if trainer.dist.is_main:
        write_generator(trainer, ck, fs, out / GENERATOR_FILE)
    return trainer


def write_generator(trainer: Trainer, ck: GeneratorCheckpoint, fs: FewStepConfig,
                    path: Path) -> Path:
    """The teacher generator ``ck`` with the trainer's EMA student attached, saved to ``path``
    (a ``pipeline`` checkpoint)."""
    weights = {k: v.detach().cpu().clone() for k, v in trainer.ema.shadow.items()}
    gen = dataclasses.replace(ck, kind="pipeline",
                              few_step={"config": fs.to_dict(), "weights": weights})
    return gen.save(path)
