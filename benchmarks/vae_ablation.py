"""The paper's Inter-VAE ablation (Table abl_vae, R1-R5) on a store, at one fixed budget.

    python -m benchmarks.vae_ablation --data data/store --steps 4000      # saves the table
    python -m benchmarks.vae_ablation --data data/store --steps 4000 \\
        --graspxl ../shared/data/graspxl_example --graspxl-synth data/synth_right
    python -m benchmarks.vae_ablation --data /tmp/tiny --preset tiny --steps 3 \\
        --results-dir /tmp/abl                                          # a smoke run

Rows (``VAEConfig`` switches, all reachable by ``hoflow train vae --set``):

| row | object kinematics | hand kinematics | separate latents | pre-train |
|---|---|---|---|---|
| R1 | off | off | off | no |
| R2 | on  | off | off | no |
| R3 | on  | on  | off | no |
| R4 | on  | on  | on  | no (the full model) |
| R5 | on  | on  | on  | GraspXL-format store, then fine-tuned on ``--data`` |

Every row trains ``--steps`` steps on the train split of ``--data`` with the same optimiser
settings and seed, and is evaluated on its test split with the EMA weights and z = mu
(:func:`hoflow.training.vae.evaluate_vae`: E_v, E_j per hand in mm, E_o mm, CD_o cm²). R5
first pre-trains ``--pretrain-steps`` (default ``--steps``) on a GraspXL-format store made of
the real GraspXL examples (``--graspxl``) plus, with ``--graspxl-synth DIR``, the right-hand-
only hoflow motion files of DIR written in GraspXL's own layout (:func:`write_graspxl_layout`;
e.g. ``hoflow data synth --hands right``), then fine-tunes at half the learning rate (the
paper's 2e-4 -> 1e-4). The pre-training store has ``--data``'s frame count (GraspXL's 155
frames are padded by repeating the last one, or truncated).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import (Table, busy_warning, command_line, fmt, machine_info,
                               render_report, save_report)

ROWS = {
    "R1": {"object_kinematics": False, "hand_kinematics": False, "separate_latents": False},
    "R2": {"hand_kinematics": False, "separate_latents": False},
    "R3": {"separate_latents": False},
    "R4": {},
    "R5": {},
}
# Table abl_vae of the paper (GRAB, mm / cm²): E_v^r, E_j^r, E_v^l, E_j^l, E_o, CD_o
PAPER = {"R1": (23.93, 24.34, 19.14, 19.55, 16.34, 1.36),
         "R2": (22.15, 22.56, 20.51, 20.58, 8.93, 0.71),
         "R3": (21.69, 21.97, 16.59, 16.90, 5.19, 0.37),
         "R4": (17.29, 17.61, 13.05, 13.33, 3.70, 0.26),
         "R5": (9.13, 9.41, 8.03, 8.31, 2.33, 0.12)}
METRICS = ("E_v_right_mm", "E_j_right_mm", "E_v_left_mm", "E_j_left_mm", "E_o_mm", "CD_o_cm2")
COLUMNS = ["row", "obj. kine.", "hand kine.", "sep. latents", "pre-train", "E_v^r (mm)",
           "E_j^r (mm)", "E_v^l (mm)", "E_j^l (mm)", "E_o (mm)", "CD_o (cm²)"]
GRASPXL_EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "data" / "graspxl_example"


# =============================================================================================
# Synthetic data in GraspXL's layout
# =============================================================================================


def write_graspxl_layout(files: list[Path], root: Path, part: str = "mano_dataset_9") -> int:
    """Write the right-hand-only motion files among ``files`` as GraspXL data under ``root``:
    ``root/<part>/large/<id>/mano_<k>.npy`` (a dict ``{'right_hand': {trans, rot, pose},
    <id>: {trans, rot, angle}}``, float32) and ``root/object_dataset/large/<id>/<id>.obj``.

    The inverse of :func:`hoflow.data.graspxl.read_graspxl_file`: ``pose`` = absolute finger
    pose minus MANO's ``hands_mean``; ``trans`` moved so the rest wrist is MANO's zero-beta J0
    (the wrist joint stays where it was); object ``rot`` = rotation vector of the pose. Returns
    the number of sequences written."""
    import trimesh
    from scipy.spatial.transform import Rotation

    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    from hoflow.hands.mano_arrays import MANO_REST_J0, MANO_RIGHT_HANDS_MEAN

    j0_mano = MANO_REST_J0["right"].astype(np.float64)
    builtin_j0 = load_hand("builtin", side="right").rest_joints[0].double().numpy()
    count: dict[str, int] = {}
    for path in files:
        seq = Sequence.load(path)
        if set(seq.hands) != {"right"}:
            continue
        h = seq.hands["right"]
        oid = hashlib.md5(seq.object.name.encode()).hexdigest()   # GraspXL-style 32-hex id
        mesh = root / "object_dataset" / "large" / oid / f"{oid}.obj"
        if not mesh.is_file():
            mesh.parent.mkdir(parents=True, exist_ok=True)
            trimesh.Trimesh(seq.object.vertices, seq.object.faces, process=False).export(mesh)
        j0 = (np.asarray(h.rest_wrist, np.float64) if h.rest_wrist is not None else
              builtin_j0 if h.hand_model == "builtin" else j0_mano)
        pose = np.asarray(h.hand_pose, np.float64) - (MANO_RIGHT_HANDS_MEAN if h.flat_hand_mean
                                                      else 0.0)
        T = np.asarray(seq.object_pose, np.float64)
        count[oid] = count.get(oid, 0) + 1
        out = root / part / "large" / oid / f"mano_{count[oid]}.npy"
        out.parent.mkdir(parents=True, exist_ok=True)
        n = seq.num_frames
        np.save(out, {"right_hand": {"trans": (h.transl + j0 - j0_mano).astype(np.float32),
                                     "rot": np.asarray(h.global_orient, np.float32),
                                     "pose": pose.astype(np.float32)},
                      oid: {"trans": T[:, :3, 3].astype(np.float32),
                            "rot": Rotation.from_matrix(T[:, :3, :3]).as_rotvec().astype(
                                np.float32),
                            "angle": np.zeros((n, 1), np.float32)}})
    return sum(count.values())


def graspxl_store(out: Path, frames: int, examples: Path | None, synth: Path | None,
                  limit: int | None, progress: bool) -> Path:
    """A GraspXL-format store (train split only) from the real examples and/or synthetic data
    in GraspXL's layout, with ``frames`` frames per sequence."""
    from hoflow.data.prepare import prepare_store

    root = out / "graspxl_root"
    n = 0
    if examples is not None:
        for sub in ("mano_dataset_1", "object_dataset"):
            for src in sorted((examples / sub).glob("*/*")):
                dst = root / sub / src.parent.name / src.name
                dst.parent.mkdir(parents=True, exist_ok=True)
                if not dst.exists():
                    dst.symlink_to(src.resolve(), target_is_directory=True)
        n += len(list((root / "mano_dataset_1").glob("*/*/mano_*.npy")))
    if synth is not None:
        n += write_graspxl_layout(sorted(synth.rglob("*.npz")), root)
    if n == 0:
        raise SystemExit("vae_ablation: R5 needs GraspXL data (--graspxl and/or --graspxl-synth)")
    prepare_store("graspxl", root, out / "graspxl_store", frames=frames, splits=["train"],
                  limit=limit, hands=["right"], bps=False, loader_options=["num_test=0"],
                  force=True, progress=progress)
    return out / "graspxl_store"


# =============================================================================================
# Training and evaluation of the rows
# =============================================================================================


def _train(data, out, args, overrides, steps, lr, init=None):
    from hoflow.config import TrainConfig
    from hoflow.training.vae import train_vae

    if args.reuse and (out / "last.pt").exists():   # a finished row of an earlier run
        return out / "last.pt"

    tc = TrainConfig(max_steps=steps, batch_size=args.batch_size, lr=lr, min_lr=lr / 10,
                     warmup_steps=min(500, max(1, steps // 10)), ckpt_every=steps,
                     log_every=max(1, steps // 20), seed=args.seed, device=args.device)
    train_vae(data, out, args.preset, train=tc, overrides=overrides, init=init, force=True,
              progress=not args.no_progress)
    return out / "last.pt"


def run_rows(args, work: Path) -> dict[str, dict]:
    """Train and evaluate every requested row; {row: metrics + seconds}."""
    from hoflow.data.store import Store
    from hoflow.training.vae import evaluate_vae, load_vae

    results = {}
    pre = None
    for row in args.rows:
        t0 = time.perf_counter()
        reused = args.reuse and (work / row / "last.pt").exists()
        over = dict(ROWS[row])
        init = None
        lr = args.lr
        if row == "R5":
            if pre is None:
                store = graspxl_store(work, Store(args.data).frames, args.graspxl,
                                      args.graspxl_synth, args.graspxl_limit,
                                      not args.no_progress)
                pre = _train(store, work / "R5_pretrain", args, over,
                             args.pretrain_steps or args.steps, args.lr)
            init, lr = str(pre), args.lr / 2
        ck = _train(args.data, work / row, args, over, args.steps, lr, init)
        res = evaluate_vae(load_vae(ck, device=args.device), args.data, "test",
                           device=args.device, max_items=args.max_eval,
                           progress=not args.no_progress)
        res["seconds"] = float("nan") if reused else time.perf_counter() - t0
        results[row] = res
        print(f"{row}: " + ", ".join(f"{k} {fmt(res.get(k))}" for k in METRICS)
              + f" ({res['seconds']:.0f} s)", flush=True)
    return results


def tables(results: dict[str, dict]) -> tuple[Table, Table]:
    """(ours, the paper's) in the paper's column layout."""
    def marks(row):
        flags = ROWS[row]
        return ["yes" if flags.get(k, True) else "no" for k in
                ("object_kinematics", "hand_kinematics", "separate_latents")] + [
            "yes" if row == "R5" else "no"]
    ours, paper = Table(COLUMNS + ["train + eval s"]), Table(COLUMNS)
    for row, res in results.items():
        ours.add([row, *marks(row), *[res.get(k) for k in METRICS], res["seconds"]])
    for row, ref in PAPER.items():
        paper.add([row, *marks(row), *ref])
    return ours, paper


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--data", required=True, help="the store to train (train) and test (test) on")
    p.add_argument("--preset", default="small", help="VAE preset (default small)")
    p.add_argument("--steps", type=int, default=2000, help="training steps per row")
    p.add_argument("--pretrain-steps", type=int, default=None, help="R5 pre-training steps "
                   "(default --steps)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-4, help="peak lr (R5 fine-tunes at half)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--rows", default="R1,R2,R3,R4,R5", help="comma-separated rows")
    p.add_argument("--graspxl", type=Path, default=GRASPXL_EXAMPLES, help="real GraspXL "
                   "files (default ../shared/data/graspxl_example; 'none' to skip)")
    p.add_argument("--graspxl-synth", type=Path, default=None, help="a folder of hoflow "
                   "motion files to add in GraspXL's layout (right-hand-only ones are used)")
    p.add_argument("--graspxl-limit", type=int, default=None, help="at most this many "
                   "GraspXL files")
    p.add_argument("--max-eval", type=int, default=None, help="at most this many test items")
    p.add_argument("--work", type=Path, default=None, help="run folder (default: a temp dir)")
    p.add_argument("--results-dir", default=None, help="where vae_ablation.md goes "
                   "(default benchmarks/results)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--reuse", action="store_true", help="keep the rows (and R5's pre-training) "
                   "already trained in --work (their time shows as nan)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    if str(args.graspxl).lower() == "none":
        args.graspxl = None
    args.rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    bad = [r for r in args.rows if r not in ROWS]
    if bad or args.steps < 1:
        p.error(f"--rows: one of {sorted(ROWS)}; --steps >= 1 (got {bad or args.steps})")
    with tempfile.TemporaryDirectory(prefix="vae_ablation_") as tmp:
        work = args.work or Path(tmp)
        results = run_rows(args, work)
    ours, paper = tables(results)
    notes = [f"{args.steps} steps per row, batch {args.batch_size}, lr {args.lr:g} -> "
             f"{args.lr / 10:g} (R5: pre-train {args.pretrain_steps or args.steps} steps, "
             f"fine-tune at {args.lr / 2:g}), preset {args.preset}, seed {args.seed}; "
             "EMA weights, z = mu, test split of --data",
             "E_v / E_j per hand in mm (left hands are mirrored into the right-hand VAE), "
             "E_o mm, CD_o cm² (the store's object points, both directions summed)"]
    if busy_warning():
        notes.append(busy_warning())
    text = render_report("Inter-VAE ablation (paper Table abl_vae)",
                         [("Measured", ours), ("The paper (GRAB)", paper)],
                         command=command_line(["vae_ablation"] + list(argv or sys.argv[1:])),
                         machine=machine_info(args.device), notes=notes)
    print(text)
    print(f"saved {save_report('vae_ablation', text, args.results_dir)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
