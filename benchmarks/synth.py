"""Throughput and rejection rate of the synthetic GraspXL-like generator.

    python -m benchmarks.synth [--num-objects 24] [--per-object 4] [--workers 2]
                               [--hands mix|right|left|both] [--objects DIR] [--preview PNG]
                               [--previews DIR] [--out benchmarks/results/synth.md]

Runs :func:`hoflow.synth.synthesize` into a temporary folder (procedural objects: the 12
one-hand families, with large two-hand ones mixed in for ``--hands mix|both``, or the meshes
of ``--objects``) and reports sequences per second (wall clock of the whole run, including
per-object setup and the per-process hand setup), the grasp-attempt rejection rate by reason
and by hand set, the quality-gate rejection rate, a table per intent and hand set (draws,
written, rejections by reason, build time per written sequence) and the quality of what was
written. Previews (matplotlib, 4 frames: object, right and left hand coloured by contact) of
the first bimanual and the first hand-over sequence go to ``--previews``
(``synth_preview_bimanual.png``, ``synth_preview_handover.png``); ``--preview`` renders the
first sequence. Prints a markdown table and saves it to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def preview_frames(seq) -> list[int]:
    """4 frames that show a sequence: one-hand (approach start, touch, closed, mid-manipulation),
    bimanual (approach start, both closed, mid-manipulation, last), hand-over (approach start,
    arrival at the hand-over pose, both holding, last)."""
    ph, n = seq.metadata["phases"], seq.num_frames
    if "both_holding" in ph:
        return [ph["approach"][0], ph["carry"][1], ph["both_holding"][0], n - 1]
    m0, m1 = ph["manipulate"]
    if len(seq.hands) == 2:
        return [ph["approach"][0], ph["close"][1], (m0 + m1) // 2, n - 1]
    return [ph["approach"][0], ph["close"][0], ph["close"][1], (m0 + m1) // 2]


def render_preview(motion_file: str | Path, png: str | Path, hands=None) -> Path:
    """Draw 4 frames (:func:`preview_frames`) of a motion file: object blue, right hand skin
    coloured, left hand green; a hand in contact with the object (its per-frame contact
    label) is drawn darker. ``hands``: side -> HandModel (default: the built-in hands)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    seq = Sequence.load(motion_file)
    hands = hands or {s: load_hand("builtin", side=s) for s in seq.hands}
    colours = {"right": ((0.95, 0.7, 0.55), (0.75, 0.4, 0.25)),
               "left": ((0.6, 0.9, 0.6), (0.2, 0.6, 0.25))}
    verts = {s: seq.hand_vertices(hands[s], s).numpy() for s in seq.hands}
    frames = preview_frames(seq)
    fig = plt.figure(figsize=(5 * len(frames), 5.2))
    for i, f in enumerate(frames):
        ax = fig.add_subplot(1, len(frames), i + 1, projection="3d")
        T = seq.object_pose[f]
        ov = seq.object.vertices @ T[:3, :3].T + T[:3, 3]
        ax.add_collection3d(Poly3DCollection(ov[seq.object.faces], facecolor=(0.3, 0.5, 0.9, 0.5),
                                             edgecolor="none"))
        for s, hv in verts.items():
            c = seq.hands[s].contact
            col = colours[s][1 if c is not None and c[f] else 0]
            ax.add_collection3d(Poly3DCollection(hv[f][hands[s].faces.numpy()],
                                                 facecolor=col + (0.9,),
                                                 edgecolor=(0.3, 0.2, 0.1, 0.15), linewidth=0.2))
        allv = np.concatenate([ov] + [hv[f] for hv in verts.values()])
        c, r = 0.5 * (allv.min(0) + allv.max(0)), max(0.14, 0.55 * float(np.ptp(allv, 0).max()))
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=25, azim=-60 + 30 * i)
        held = [s for s in seq.hands if seq.hands[s].contact is not None and seq.hands[s].contact[f]]
        ax.set_title(f"frame {f}; contact: {', '.join(held) or 'none'}", fontsize=9)
    fig.suptitle(f'"{seq.text}"  ({Path(motion_file).name}, hands {", ".join(seq.hands)}, z up, '
                 f'table z = {seq.metadata["table_z"]} m)')
    plt.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    plt.savefig(png, dpi=60)
    plt.close(fig)
    return png


def _intent_table(c: dict) -> list[str]:
    """Per intent and hand set: draws, sequences written, rejections, build time."""
    labels = sorted({k.split(":", 1)[1] for k in c if k.startswith("drawn:")},
                    key=lambda x: (x.split("/")[1], x))
    rows = ["| intent | hands | draws | written | no grasp | gate rejected (rate) | gate reasons "
            "| build s / written |", "|---|---|---:|---:|---:|---:|---|---:|"]
    for lab in labels:
        intent, hands = lab.split("/")
        drawn, ok = c.get("drawn:" + lab, 0), c.get("ok:" + lab, 0)
        rej = {k.rsplit(":", 1)[1]: v for k, v in c.items() if k.startswith(f"rejected:{lab}:")}
        nog = rej.pop("no_grasp", 0) + rej.pop("no_second_grasp", 0)
        gate = sum(rej.values())
        rate = gate / max(1, gate + ok)
        t = c.get("time_s:" + lab, 0.0)
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(rej.items())) or "-"
        per = f"{t / ok:.2f}" if ok else "-"
        rows.append(f"| {intent} | {hands} | {drawn} | {ok} | {nog} | {gate} ({100 * rate:.1f} %) "
                    f"| {reasons} | {per} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--num-objects", type=int, default=24)
    ap.add_argument("--per-object", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hands", default="mix", choices=("mix", "right", "left", "both"))
    ap.add_argument("--objects", default=None, help="folder of meshes instead of procedural")
    ap.add_argument("--preview", default=None, help="PNG path for a 4-frame preview of the "
                    "first sequence")
    ap.add_argument("--previews", default=str(RESULTS), metavar="DIR",
                    help="where the bimanual and hand-over previews go (synth_preview_"
                         "{bimanual,handover}.png; '' for none)")
    ap.add_argument("--out", default=str(RESULTS / "synth.md"))
    args = ap.parse_args(argv)

    from benchmarks.common import machine_info
    from hoflow.synth import synthesize
    from hoflow.utils.io import atomic_write_text
    load0 = os.getloadavg()[0]
    shown = []
    with tempfile.TemporaryDirectory() as tmp:
        rep = synthesize(tmp, args.num_objects, args.per_object, objects_dir=args.objects,
                         workers=args.workers, seed=args.seed, progress=True, hands=args.hands)
        if args.preview and rep["sequences"]:
            print("preview:", render_preview(Path(tmp) / rep["sequences"][0]["file"], args.preview))
        for kind in ("bimanual", "handover") if args.previews else ():
            rec = next((r for r in rep["sequences"] if r["intent"].startswith(kind)), None)
            if rec is not None:
                png = render_preview(Path(tmp) / rec["file"],
                                     Path(args.previews) / f"synth_preview_{kind}.png")
                root = RESULTS.parent.parent
                name = png.resolve().relative_to(root) if png.resolve().is_relative_to(root) else png
                shown.append(f"{kind}: `{name}` ({rec['file'].split('/')[-1]}, "
                             f"\"{rec['prompt']}\")")
                print("preview:", png)
    load1 = os.getloadavg()[0]
    c, seqs = rep["counts"], rep["sequences"]
    q = lambda k: np.array([s["quality"][k] for s in seqs], dtype=float)  # noqa: E731
    slots = args.num_objects * args.per_object
    by_reason = {k[6:]: v for k, v in c.items() if k.startswith("grasp_") and ":" not in k
                 and k not in ("grasp_attempts", "grasp_rejected", "grasp_ok")}
    fams = {}
    for s in seqs:
        fams[s["category"]] = fams.get(s["category"], 0) + 1
    src = args.objects or ("procedural (12 one-hand families" + (", every 4th object a large "
                           "one)" if args.hands == "mix" else ", every 2nd a large one)"
                           if args.hands == "both" else ")"))
    grasp_sets = {hs: (c.get(f"grasp_ok:{hs}", 0), c.get(f"grasp_rejected:{hs}", 0))
                  for hs in ("right", "left", "both")}
    lines = [
        "# Synthetic generator: throughput and rejection rate\n",
        f"`python -m benchmarks.synth --num-objects {args.num_objects} --per-object "
        f"{args.per_object} --workers {args.workers} --hands {args.hands}`; {machine_info()}; "
        f"1-minute load average {load0:.1f} at start / {load1:.1f} at end (the machine is "
        f"shared: other jobs slow this down). Objects: {src}; built-in hands; 160 frames at "
        "20 fps.\n",
        "| metric | value |", "|---|---:|",
        f"| sequences written / slots | {rep['new_sequences']} / {slots} |",
        f"| hand sets written | " + ", ".join(f"{k} {v}" for k, v in sorted(rep["hand_sets"].items()))
        + " |",
        f"| share using the left hand or both | {100 * rep['left_or_both_share']:.1f} % |",
        f"| wall clock (s) | {rep['elapsed_s']:.1f} |",
        f"| **sequences per second** ({args.workers} workers) | **{rep['sequences_per_s']:.2f}** |",
        f"| grasp attempts | {c.get('grasp_attempts', 0)} |",
        f"| grasp-attempt rejection rate | {100 * rep['grasp_rejection_rate']:.1f} % |",
    ] + [f"| grasp-attempt rejection rate, {hs} | {100 * r / max(1, o + r):.1f} % of {o + r} |"
         for hs, (o, r) in grasp_sets.items() if o + r] + [
        f"| quality-gate rejection rate (sequences) | {100 * rep['sequence_rejection_rate']:.1f} % |",
        f"| slots without a valid sequence | {c.get('failed_slots', 0)} |",
    ]
    if seqs:
        two = [s for s in seqs if len(s["hands"]) == 2]
        lines += [
            f"| max penetration, worst / median sequence (mm) | {q('max_penetration_mm').max():.2f}"
            f" / {np.median(q('max_penetration_mm')):.2f} |",
            f"| holding-frame contact ratio, min over sequences (%) | "
            f"{100 * q('min_holding_contact_ratio').min():.1f} |",
            f"| holding-frame contact ratio, mean (%) | {100 * q('mean_holding_contact_ratio').mean():.1f} |",
            f"| grasp attempts per accepted grasp, mean | {q('grasp_attempts').mean():.1f} |",
        ]
        if two:
            hh = np.array([s["quality"]["hand_hand_max_depth_mm"] for s in two])
            lines.append(f"| hand-hand max depth, worst two-hand sequence (mm) | {hh.max():.2f} |")
    lines += ["", "Per intent and hand set (draws: trajectories tried, including redraws after "
              "a rejection; no grasp: draws whose grasp search (for a hand-over: the receiving "
              "grasp) ran out, intent '-' when that happened before a one-hand intent was "
              "drawn; gate rate = gate rejections / (gate rejections + written); build "
              "s: worker wall clock of all draws of the label per written sequence, without the "
              "per-object setup):", ""] + _intent_table(c) + [
        "", "Grasp rejections by reason: " + ", ".join(
            f"{k} {v}" for k, v in sorted(by_reason.items(), key=lambda x: -x[1])) + ".",
        "Sequences per object category: " + ", ".join(f"{k} {v}" for k, v in sorted(fams.items()))
        + f" (of {args.per_object} slots per object).",
        "Gates: penetration <= 5 mm on every frame; contact ratio (signed distance <= 4.5 mm) "
        "> 1 % on every holding frame; object >= -1 mm and hand >= -3 mm relative to the table; "
        "two hands: each hand on its own holding frames, no vertex of one hand > 2 mm inside the "
        "other, and every move of the object held by both hands (bimanual) or one (hand-over)."]
    if shown:
        lines += ["", "Previews (4 frames each; right hand skin, left hand green, darker = in "
                  "contact): " + "; ".join(shown) + "."]
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
