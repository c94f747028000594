"""Training throughput of the Inter-VAE and the flow model, reading from a data store.

    python -m benchmarks.training                   # small + paper, fp32 / bf16 (CPU: ~30 min)
    python -m benchmarks.training --quick           # tiny presets smoke run (seconds)
    python -m benchmarks.training --data data/store # a real store instead of the synthetic one
    python -m benchmarks.training --device cuda

Without ``--data`` a small temporary store of synthetic sequences is written (two objects, a
box and a sphere; smooth object motion; builtin-hand parameters), as tests/test_end_to_end.py
does. Flow training needs latent ``tokens``: random ones are added to the temporary store
(speed does not depend on their values); with ``--data`` the store must have been encoded.

Each configuration runs ``--warmup`` untimed steps, then ``--steps`` timed ones; the batch fetch
(store read + left-hand mirroring + random rotation for the VAE + copy to the device) is
timed separately from forward + backward + optimizer step. The VAE also runs with per-frame
PointNet++ grouping (``InterVAE.forward(batch, per_frame_grouping=True)``) to measure the
once-per-object grouping lever.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import (Table, busy_warning, command_line, fmt, machine_info,
                               render_report, resolve_device, save_report, sync)

# =============================================================================================
# A temporary synthetic store
# =============================================================================================


def _sequence(k: int, obj, frames: int):
    from scipy.spatial.transform import Rotation

    from hoflow.data.sequence import HandParams, Sequence

    rng = np.random.default_rng(k)
    t = np.linspace(0, 1, frames)[:, None]
    pose = np.tile(np.eye(4, dtype=np.float32), (frames, 1, 1))
    pose[:, :3, :3] = Rotation.from_rotvec(t * rng.normal(size=3) * 0.5).as_matrix()
    pose[:, :3, 3] = t * rng.normal(size=3) * 0.1 + np.array([0, 0, 0.05])

    def hand(sign):
        go = np.tile(rng.normal(size=3) * 0.3, (frames, 1))
        hp = np.tile(np.abs(rng.normal(size=45)) * 0.2, (frames, 1)) * t
        tr = pose[:, :3, 3] + np.array([sign * 0.08, 0.0, 0.02]) - np.array(
            [0.0957, 0.0064, 0.0062])
        return HandParams(go, hp, tr, hand_model="builtin")
    hands = {"right": hand(1.0)}
    if k % 4 == 3:
        hands["left"] = hand(-1.0)
    return Sequence(fps=20.0, text=("lift the " if k % 2 else "pass the ") + obj.name,
                    object=obj, object_pose=pose, hands=hands)


def build_store(root: Path, frames: int, n_train: int, token_dim: int | None = None) -> Path:
    """Write ``root/store`` with ``n_train`` train and 2 test sequences (+ random tokens)."""
    import trimesh

    from hoflow.data.sequence import ObjectInfo
    from hoflow.data.store import Store, StoreWriter, record_from_sequence

    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    objs = [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]
    path = root / "store"
    w = StoreWriter(path, dataset="bench", frames=frames, shard_size=max(8, n_train))
    for k in range(n_train):
        w.add("train", record_from_sequence(_sequence(k, objs[k % 2], frames)))
    for k in range(n_train, n_train + 2):
        w.add("test", record_from_sequence(_sequence(k, objs[k % 2], frames)))
    w.close()
    if token_dim is not None:
        store = Store(path)
        g = np.random.default_rng(0)
        for split in store.splits:
            n = len(store.split(split))
            store.add_array(split, "tokens", g.normal(size=(n, frames // 4, token_dim))
                            .astype(np.float32))
    return path


# =============================================================================================
# Timed training steps
# =============================================================================================


def _to(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v)
            for k, v in batch.items()}


def time_training(model, loss_fn, fetch, *, batch: int, n_items: int, device: torch.device,
                  bf16: bool, warmup: int, steps: int, seed: int = 0) -> dict:
    """items/s, data share, per-step fetch and compute seconds of ``steps`` timed steps."""
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rng = np.random.default_rng(seed)
    t_fetch = t_step = 0.0
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        b = fetch(rng.choice(n_items, size=batch, replace=n_items < batch).tolist())
        sync(device)
        t1 = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = loss_fn(model, b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sync(device)
        t2 = time.perf_counter()
        if i >= warmup:
            t_fetch += t1 - t0
            t_step += t2 - t1
    total = t_fetch + t_step
    return {"items_s": batch * steps / total, "data_share": t_fetch / total,
            "fetch_ms": 1e3 * t_fetch / steps, "step_ms": 1e3 * t_step / steps,
            "loss": float(loss.detach())}


def bench_vae(store_path: Path, preset: str, device: torch.device, args, bf16: bool,
              per_frame: bool) -> dict:
    from hoflow.config import get_vae_config
    from hoflow.data.store import Store
    from hoflow.models.vae import build_vae, vae_losses
    from hoflow.training.augment import RandomRotation
    from hoflow.training.hand_items import HandItems

    store = Store(store_path)
    model = build_vae(get_vae_config(preset, frames=store.frames)).to(device)
    items = HandItems(store, "train")
    rot = RandomRotation({"right": model.hand_model.rest_joints[0].detach().cpu()})
    g = torch.Generator().manual_seed(0)

    def fetch(idx):
        return rot(_to(items.__getitems__(idx), device), g)

    def loss_fn(m, b):
        out = m(b, per_frame_grouping=per_frame)
        return vae_losses(out, m.hand_model, m.cfg.loss).total
    r = time_training(model, loss_fn, fetch, batch=args.batch_size, n_items=len(items),
                      device=device, bf16=bf16, warmup=args.warmup, steps=args.steps)
    r["params"] = model.num_params()
    return r


def bench_flow(store_path: Path, preset: str, device: torch.device, args, bf16: bool) -> dict:
    from hoflow.data.store import Store
    from hoflow.config import get_flow_config
    from hoflow.models.flow.mar import FlowModel
    from hoflow.training.flow import FlowItems, token_stats

    store = Store(store_path)
    tok = store.split("train").batch([0], ["tokens"])["tokens"]
    # text embeddings are computed once per prompt before training, so the offline 'hash'
    # encoder stands in for CLIP / MiniLM here (only the tiny text projection changes size)
    cfg = get_flow_config(preset, num_tokens=int(tok.shape[1]), token_dim=int(tok.shape[2]),
                          text_encoder="hash")
    mean, std = token_stats(store)
    items = FlowItems(store, "train", cfg.text_encoder, mean, std)
    model = FlowModel(cfg).to(device)

    def fetch(idx):
        return _to(items.__getitems__(idx), device)
    r = time_training(model, lambda m, b: m(b)[0], fetch, batch=args.batch_size,
                      n_items=len(items), device=device, bf16=bf16, warmup=args.warmup,
                      steps=args.steps)
    r["params"] = model.num_params()
    return r


# =============================================================================================
# CLI
# =============================================================================================


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.training", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny presets smoke run (seconds)")
    p.add_argument("--data", default=None, help="an existing store (default: a temporary one)")
    p.add_argument("--presets", default=None, help="comma-separated (default small,paper)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--batch-size", type=int, default=None, help="default 16 (quick: 4)")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps per configuration")
    p.add_argument("--steps", type=int, default=5, help="timed steps per configuration")
    p.add_argument("--train-items", type=int, default=32, help="sequences in the temp store")
    p.add_argument("--threads", type=int, default=None,
                   help="torch.set_num_threads (default: all cores; 1 with --quick)")
    p.add_argument("--results-dir", default=None)
    p.add_argument("--name", default=None, help="result file name (training / training_quick)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads or args.quick:
        torch.set_num_threads(args.threads or 1)
    dev = resolve_device(args.device)
    if args.quick:
        presets = (args.presets or "tiny").split(",")
        args.batch_size = args.batch_size or 4
        args.warmup, args.steps = min(args.warmup, 1), min(args.steps, 2)
        frames, n_train = 16, 8
    else:
        presets = (args.presets or "small,paper").split(",")
        args.batch_size = args.batch_size or 16
        frames, n_train = 160, args.train_items
    machine = machine_info(dev)
    print(machine, flush=True)
    busy = busy_warning()     # before our own threads raise the load average
    tmp = None
    if args.data:
        store_path = Path(args.data)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="hoflow_bench_")
        t0 = time.perf_counter()
        store_path = build_store(Path(tmp.name), frames, n_train, token_dim=128)
        print(f"temporary store: {n_train} train sequences x {frames} frames "
              f"({time.perf_counter() - t0:.1f} s)", flush=True)
    t = Table(["model", "preset", "precision", "PointNet++ grouping", "batch", "items/s",
               "data loading share", "fetch ms/step", "fwd+bwd+opt ms/step", "params"])
    try:
        for p in presets:
            for bf16 in (False, True):
                for per_frame in ((False, True) if not bf16 else (False,)):
                    r = bench_vae(store_path, p, dev, args, bf16, per_frame)
                    t.add(["Inter-VAE", p, "bf16" if bf16 else "fp32",
                           "per frame" if per_frame else "once per object",
                           str(args.batch_size), fmt(r["items_s"]),
                           f"{100 * r['data_share']:.1f}%", fmt(r["fetch_ms"]),
                           fmt(r["step_ms"]), f"{r['params'] / 1e6:.2f} M"])
                    print(t.rows[-1], flush=True)
            for bf16 in (False, True):
                r = bench_flow(store_path, p, dev, args, bf16)
                t.add(["flow (MAR + head)", p, "bf16" if bf16 else "fp32", "-",
                       str(args.batch_size), fmt(r["items_s"]), f"{100 * r['data_share']:.1f}%",
                       fmt(r["fetch_ms"]), fmt(r["step_ms"]), f"{r['params'] / 1e6:.1f} M"])
                print(t.rows[-1], flush=True)
    finally:
        if tmp is not None:
            tmp.cleanup()
    notes = [f"{args.warmup} warm-up + {args.steps} timed steps per row; items = sequences "
             "(VAE: one (sequence, hand) pair each); data = store read, mirroring, random "
             "rotation (VAE) and the copy to the device",
             "the VAE's once-per-object grouping is cached per object id (2 objects here), so "
             "after warm-up it is never recomputed; per-frame grouping recomputes FPS + ball "
             "query for every frame"]
    if busy:
        notes.append(busy)
    if args.quick:
        notes.insert(0, "QUICK SMOKE RUN: tiny presets, 16 frames; numbers mean nothing")
    argv_list = sys.argv[1:] if argv is None else list(argv)
    text = render_report("Training benchmark", [("Training throughput", t)],
                         command=command_line(["training"] + argv_list), machine=machine,
                         notes=notes)
    print(t)
    path = save_report(args.name or ("training_quick" if args.quick else "training"), text,
                       args.results_dir)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
