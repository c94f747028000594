"""Read speed of the sharded store vs loading the original motion files.

    python -m benchmarks.data [--num-seqs 2000] [--frames 160] [--out benchmarks/results/data.md]

Builds ``--num-seqs`` GraspXL-like sequences (155 frames, right hand, objects of ~1,500
vertices shared by 10 sequences each), saves them as hoflow ``.npz`` motion files, prepares a
store from that folder (timed: the conversion throughput), then measures items per second for

* motion files: ``Sequence.load`` + pad to F (what a per-file training loop would do),
* store, random single items through ``StoreDataset[i]`` (torch tensors),
* store, batches of 64 through ``make_loader`` (sequential order, and shuffled with
  ``DistributedShardSampler``), via the batched ``__getitems__`` path.

The page cache is warm for both sides (everything fits in RAM here): this measures software
overhead, not disk speed. Prints a markdown table and saves it to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.store import Store, StoreWriter, pad_frames, record_from_sequence
from hoflow.data.torch_dataset import DistributedShardSampler, StoreDataset, make_loader


def make_motion_folder(root: Path, num: int, per_object: int = 10, frames: int = 155) -> list[Path]:
    rng = np.random.default_rng(0)
    files, obj = [], None
    for k in range(num):
        if k % per_object == 0:
            m = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 2,562 vertices
            m.vertices *= rng.uniform(0.5, 1.5, size=3)
            obj = ObjectInfo.from_mesh(f"obj{k // per_object:05d}", m.vertices, m.faces, seed=k)
        pose = np.tile(np.eye(4, dtype=np.float32), (frames, 1, 1))
        pose[:, :3, :3] = Rotation.random(frames, random_state=k).as_matrix()
        pose[:, :3, 3] = rng.normal(size=(frames, 3)) * 0.1
        hand = HandParams(rng.normal(size=(frames, 3)), rng.normal(size=(frames, 45)) * 0.3,
                          rng.normal(size=(frames, 3)) * 0.1)
        seq = Sequence(fps=100.0, text=f"grasp the {obj.name}", object=obj, object_pose=pose,
                       hands={"right": hand}, metadata={"source": f"m{k:06d}.npz"})
        files.append(seq.save(root / f"m{k:06d}.npz"))
    return files


def _rate(n: int, fn) -> float:
    t = time.perf_counter()
    fn()
    return n / (time.perf_counter() - t)


def bench(num: int, frames: int, workdir: Path) -> list[tuple[str, float]]:
    motion, store_dir = workdir / "motions", workdir / "store"
    motion.mkdir()
    t = time.perf_counter()
    files = make_motion_folder(motion, num)
    print(f"wrote {num} motion files in {time.perf_counter() - t:.1f} s")
    rows = []

    def prepare():
        w = StoreWriter(store_dir, dataset="synthetic", frames=frames, shard_size=512)
        for f in files:
            w.add("train", record_from_sequence(Sequence.load(f)))
        w.close()
    rows.append(("prepare: motion files -> store (StoreWriter, incl. BPS per object)",
                 _rate(num, prepare)))
    from hoflow.cli import main as cli
    for w in (0, 2):
        argv = ["data", "prepare", "--dataset", "synthetic", "--root", str(motion), "--out",
                str(workdir / f"cli{w}"), "--frames", str(frames), "--workers", str(w)]
        rows.append((f"prepare: `hoflow data prepare --workers {w}`", _rate(num, lambda: cli(argv))))
    gx = Path(os.environ.get("HOFLOW_SHARED_DATA", "/work/shared/data")) / "graspxl_example"
    if gx.is_dir():
        n_gx = len(list(gx.rglob("mano_*.npy")))
        argv = ["data", "prepare", "--dataset", "graspxl", "--root", str(gx), "--out",
                str(workdir / "gx"), "--splits", "all", "--hands", "right"]
        rows.append((f"prepare: real GraspXL example ({n_gx} files, mesh load + sampling + BPS)",
                     _rate(n_gx, lambda: cli(argv))))
        from hoflow.data import LOADERS
        rows.append(("real GraspXL example: original files through the loader",
                     _rate(n_gx, lambda: list(LOADERS["graspxl"](gx, "all")))))
        gds = StoreDataset(Store(workdir / "gx"), "all")
        rows.append(("real GraspXL example: its store, batches of 64 (shuffled)",
                     _rate(len(gds), lambda: [b for b in make_loader(
                         gds, 64, sampler=DistributedShardSampler(gds, 1, 0))])))
    store = Store(store_dir)
    rng = np.random.default_rng(1)
    order = rng.permutation(num)
    n_files = min(num, 500)

    def load_files():
        for i in order[:n_files]:
            s = Sequence.load(files[i])
            h = s.hands["right"]
            for a in (s.object_pose, h.global_orient, h.hand_pose, h.transl):
                torch.from_numpy(pad_frames(a, frames))
    rows.append(("motion files: Sequence.load + pad, random order", _rate(n_files, load_files)))

    ds = StoreDataset(store, "train")

    def single():
        for i in order:
            ds[int(i)]
    rows.append(("store: StoreDataset[i] (all fields), random order", _rate(num, single)))

    def views():
        sp = store.split("train")
        for i in order:
            sp[int(i)]
    rows.append(("store: Split[i] zero-copy views, random order", _rate(num, views)))
    for name, kw in [("sequential", {}),
                     ("shuffled (DistributedShardSampler)",
                      {"sampler": DistributedShardSampler(ds, 1, 0, seed=0)})]:
        loader = make_loader(ds, batch_size=64, **kw)
        rows.append((f"store: batches of 64, {name}", _rate(len(ds), lambda: [b for b in loader])))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num-seqs", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=160)
    ap.add_argument("--out", default="benchmarks/results/data.md")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    with tempfile.TemporaryDirectory() as d:
        rows = bench(args.num_seqs, args.frames, Path(d))
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rates = dict(rows)
    gx_base = "real GraspXL example: original files through the loader"
    base_of = {name: (rates.get(gx_base) if name.startswith("real GraspXL example:")
                      else rates["motion files: Sequence.load + pad, random order"])
               for name, _ in rows if not name.startswith("prepare")}
    lines = [f"# Data loading: store vs motion files\n",
             f"{args.num_seqs} GraspXL-like sequences (155 frames padded to {args.frames}, one "
             f"right hand, ~2.5k-vertex objects, 10 sequences per object); warm page cache; "
             f"{platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} CPU(s), 1-minute load average {load0:.1f} at start / "
             f"{load1:.1f} at end (other jobs share the machine: compare rows within one run). "
             f"Command: `python -m benchmarks.data --num-seqs {args.num_seqs} --frames "
             f"{args.frames}`.\n",
             "| path | items/s | vs loading the original files |", "|---|---:|---:|"]
    for name, r in rows:
        ratio = f"{r / base_of[name]:.1f}x" if name in base_of else ""
        lines.append(f"| {name} | {r:,.0f} | {ratio} |")
    lines.append("\nRatios: synthetic rows against `Sequence.load` of the hoflow motion files, "
                 "GraspXL rows against the GraspXL loader on the original `mano_*.npy` files.")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
