"""Throughput and rejection rate of the synthetic GraspXL-like generator.

    python -m benchmarks.synth [--num-objects 24] [--per-object 4] [--workers 2]
                               [--objects DIR] [--preview PNG] [--out benchmarks/results/synth.md]

Runs :func:`hoflow.synth.synthesize` into a temporary folder (procedural objects cycling
through the 12 families, or the meshes of ``--objects``) and reports sequences per second
(wall clock of the whole run, including per-object setup and the per-process hand setup),
the grasp-attempt rejection rate by reason, the quality-gate rejection rate and the quality
of what was written. ``--preview`` renders 4 frames of the first sequence (hand + object,
matplotlib) to a PNG. Prints a markdown table and saves it to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
from pathlib import Path

import numpy as np


def render_preview(motion_file: str | Path, png: str | Path, hand=None) -> Path:
    """Draw 4 frames (approach start, touch, closed, mid-manipulation) of a motion file."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    seq = Sequence.load(motion_file)
    hand = hand or load_hand("builtin", side="right")
    hv = seq.hand_vertices(hand).numpy()
    hf = hand.faces.numpy()
    ph = seq.metadata["phases"]
    m0, m1 = ph["manipulate"]
    frames = [ph["approach"][0], ph["close"][0], ph["close"][1], (m0 + m1) // 2]
    fig = plt.figure(figsize=(5 * len(frames), 5.2))
    for i, f in enumerate(frames):
        ax = fig.add_subplot(1, len(frames), i + 1, projection="3d")
        T = seq.object_pose[f]
        ov = seq.object.vertices @ T[:3, :3].T + T[:3, 3]
        ax.add_collection3d(Poly3DCollection(ov[seq.object.faces], facecolor=(0.3, 0.5, 0.9, 0.5),
                                             edgecolor="none"))
        ax.add_collection3d(Poly3DCollection(hv[f][hf], facecolor=(0.95, 0.7, 0.55, 0.9),
                                             edgecolor=(0.4, 0.2, 0.1, 0.15), linewidth=0.2))
        c, r = ov.mean(0), 0.14
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=25, azim=-60 + 30 * i)
        ax.set_title(f"frame {f}", fontsize=9)
    fig.suptitle(f'"{seq.text}"  ({Path(motion_file).name}, z up, table z = '
                 f'{seq.metadata["table_z"]} m)')
    plt.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    plt.savefig(png, dpi=60)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--num-objects", type=int, default=24)
    ap.add_argument("--per-object", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", default=None, help="folder of meshes instead of procedural")
    ap.add_argument("--preview", default=None, help="PNG path for a 4-frame preview")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "synth.md"))
    args = ap.parse_args(argv)

    from hoflow.synth import synthesize
    from hoflow.utils.io import atomic_write_text
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        rep = synthesize(tmp, args.num_objects, args.per_object, objects_dir=args.objects,
                         workers=args.workers, seed=args.seed, progress=True)
        if args.preview and rep["sequences"]:
            print("preview:", render_preview(Path(tmp) / rep["sequences"][0]["file"], args.preview))
    load1 = os.getloadavg()[0]
    c, seqs = rep["counts"], rep["sequences"]
    q = lambda k: np.array([s["quality"][k] for s in seqs], dtype=float)  # noqa: E731
    slots = args.num_objects * args.per_object
    by_reason = {k[6:]: v for k, v in c.items() if k.startswith("grasp_") and k not in
                 ("grasp_attempts", "grasp_rejected", "grasp_ok")}
    intents, fams = {}, {}
    for s in seqs:
        intents[s["intent"]] = intents.get(s["intent"], 0) + 1
        fams[s["category"]] = fams.get(s["category"], 0) + 1
    src = args.objects or "procedural (12 families)"
    lines = [
        "# Synthetic generator: throughput and rejection rate\n",
        f"`python -m benchmarks.synth --num-objects {args.num_objects} --per-object "
        f"{args.per_object} --workers {args.workers}` on {platform.machine()}, "
        f"{os.cpu_count()} CPU(s); 1-minute load average {load0:.1f} at start / {load1:.1f} at "
        f"end (the machine is shared: other jobs slow this down). Objects: {src}; built-in "
        "hand; 160 frames at 20 fps.\n",
        "| metric | value |", "|---|---:|",
        f"| sequences written / slots | {rep['new_sequences']} / {slots} |",
        f"| wall clock (s) | {rep['elapsed_s']:.1f} |",
        f"| **sequences per second** ({args.workers} workers) | **{rep['sequences_per_s']:.2f}** |",
        f"| grasp attempts | {c.get('grasp_attempts', 0)} |",
        f"| grasp-attempt rejection rate | {100 * rep['grasp_rejection_rate']:.1f} % |",
        f"| quality-gate rejection rate (sequences) | {100 * rep['sequence_rejection_rate']:.1f} % |",
        f"| slots without a valid sequence | {c.get('failed_slots', 0)} |",
    ]
    if seqs:
        lines += [
            f"| max penetration, worst / median sequence (mm) | {q('max_penetration_mm').max():.2f}"
            f" / {np.median(q('max_penetration_mm')):.2f} |",
            f"| holding-frame contact ratio, min over sequences (%) | "
            f"{100 * q('min_holding_contact_ratio').min():.1f} |",
            f"| holding-frame contact ratio, mean (%) | {100 * q('mean_holding_contact_ratio').mean():.1f} |",
            f"| grasp attempts per accepted grasp, mean | {q('grasp_attempts').mean():.1f} |",
        ]
    lines += ["", "Grasp rejections by reason: " + ", ".join(
        f"{k} {v}" for k, v in sorted(by_reason.items(), key=lambda x: -x[1])) + ".",
        "Intents written: " + ", ".join(f"{k} {v}" for k, v in sorted(intents.items())) + ".",
        "Sequences per object category: " + ", ".join(f"{k} {v}" for k, v in sorted(fams.items()))
        + f" (of {args.per_object} slots per object).",
        "Gates: penetration <= 5 mm on every frame; contact ratio (signed distance <= 4.5 mm) "
        "> 1 % on every holding frame; object >= -1 mm and hand >= -3 mm relative to the table."]
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
