"""Throughput of the full per-frame metric set (IV, ID, CR, penetrating), both protocols.

Setup: a watertight 778-vertex stand-in hand (palm box + five finger capsules, decimated to
778 vertices / 1552 faces; plus the built-in hand in a half-closed pose when installed) against a ~10k-face non-convex mug (a manifold3d level set of a
cup with a torus handle: near-uniform, scan-like triangles), over a 160-frame grasp trajectory: the hand
approaches the mug's side, presses up to ~1 cm into it, holds, and leaves; the mug is lifted
and rotated (world-from-object poses change every frame). Metrics go through
:class:`ObjectEvaluator` (structures built once per object), as ``hoflow evaluate`` does.

Run: ``python -m benchmarks.metrics`` -> prints a markdown table and writes
``benchmarks/results/metrics.md``. The GRAB-test estimate is 17 prompts x 4 samples x 160
frames x 2 hands hand-frames divided by the measured rate (exact protocol: all frames;
latenthoi: 50 evaluated frames per sequence).
"""

from __future__ import annotations

import math
import os
import platform
import time
from pathlib import Path

import igl
import manifold3d as m3
import numpy as np

from hoflow.geometry.distance import is_watertight
from hoflow.metrics import ObjectEvaluator

N_FRAMES = 160
REPEATS = 3
RESULTS = Path(__file__).resolve().parent / "results" / "metrics.md"


def _to_np(man: m3.Manifold) -> tuple[np.ndarray, np.ndarray]:
    mesh = man.to_mesh()
    return np.asarray(mesh.vert_properties)[:, :3].astype(np.float64), \
        np.asarray(mesh.tri_verts).astype(np.int64)


def _decimate(v, f, faces):
    out = igl.decimate(np.asfortranarray(v), np.asfortranarray(f, dtype=np.int32), faces)
    return np.asarray(out[0], np.float64), np.asarray(out[1], np.int64)


def _mug_sdf(x: float, y: float, z: float) -> float:
    """Mug as a level set (positive inside): a 4 cm radius, 10 cm tall cup with 5 mm walls, a
    6 mm floor, and a torus handle (major radius 2.5 cm, minor 6 mm)."""
    rho = math.hypot(x, y)
    outer = min(0.04 - rho, z, 0.10 - z)
    cavity = min(0.035 - rho, z - 0.006, 0.2 - z)
    q = math.hypot(x - 0.045, z - 0.05) - 0.025
    return max(min(outer, -cavity), 0.006 - math.hypot(q, y))


def make_mug(target_faces: int = 10000) -> tuple[np.ndarray, np.ndarray]:
    """~10k-face watertight mug with scan-like, near-uniform triangles (manifold3d level set,
    then igl.decimate to exactly ``target_faces``), metres, base at z = 0."""
    man = m3.Manifold.level_set(_mug_sdf, [-0.05, -0.05, -0.01, 0.085, 0.05, 0.11], 0.006)
    v, f = _to_np(man)
    return _decimate(v, f, target_faces) if len(f) > target_faces else (v, f)


def make_standin_hand() -> tuple[np.ndarray, np.ndarray]:
    """Watertight hand-sized stand-in with 778 vertices (palm 9x2.5x9 cm + 5 fingers)."""
    palm = m3.Manifold.cube((0.09, 0.025, 0.09), center=True)
    parts = [palm]
    for k, (x, length) in enumerate(zip((-0.033, -0.011, 0.011, 0.033), (0.07, 0.08, 0.075, 0.06))):
        cyl = m3.Manifold.cylinder(length, 0.009, 0.008, 24).translate((x, 0, 0.045))
        parts.append(cyl + m3.Manifold.sphere(0.008, 24).translate((x, 0, 0.045 + length)))
    thumb = m3.Manifold.cylinder(0.06, 0.01, 0.009, 24).rotate((0, -60, 0)).translate((-0.045, 0, 0.0))
    parts.append(thumb)
    hand = m3.Manifold.batch_boolean(parts, m3.OpType.Add)
    v, f = _to_np(hand.refine(3))
    return _decimate(v, f, 1552)


def hand_meshes() -> list[tuple[np.ndarray, np.ndarray, str]]:
    """The 778-vertex stand-in (the headline size) and, when installed, the built-in hand."""
    v, f = make_standin_hand()
    out = [(v - v.mean(0), f, "stand-in hand")]
    try:
        import torch

        from hoflow.hands import load_hand
        hand = load_hand("builtin", side="right")
        pose = torch.zeros(1, 45)
        if hasattr(hand, "flexion_pose"):
            pose = torch.as_tensor(hand.flexion_pose(0.4), dtype=torch.float32).reshape(1, 45)
        with torch.no_grad():
            hv = hand(torch.zeros(1, 3), pose, torch.zeros(1, 3)).vertices[0].numpy()
        out.append((hv.astype(np.float64) - hv.mean(0), hand.sealed_faces().numpy(),
                    "builtin hand (half-closed)"))
    except Exception:  # noqa: BLE001 - built-in hand asset not installed: stand-in only
        pass
    return out


def trajectory(hand_v: np.ndarray, mug_radius: float = 0.04, n: int = N_FRAMES):
    """(N,V,3) world hand vertices and (N,4,4) world-from-object mug poses."""
    t = np.linspace(0, 1, n)
    # hand's extreme -x side ends ~1 cm inside the mug wall between 35 % and 65 % of the clip
    gap = np.interp(t, [0, 0.3, 0.35, 0.65, 0.7, 1.0], [0.10, 0.005, -0.01, -0.01, 0.005, 0.10])
    xmin = hand_v[:, 0].min()
    local = hand_v[None] + np.stack([mug_radius + gap - xmin, np.zeros(n), np.full(n, 0.05)],
                                    1)[:, None]
    poses = np.tile(np.eye(4), (n, 1, 1))
    lift = np.clip((t - 0.35) / 0.3, 0, 1)
    ang = 0.6 * lift
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(ang), -np.sin(ang)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(ang), np.cos(ang)
    poses[:, :3, 3] = np.stack([0.3 * lift, 0.1 * lift, 0.2 * lift], 1)
    world = np.einsum("nij,nvj->nvi", poses[:, :3, :3], local) + poses[:, None, :3, 3]
    return world, poses


def run_benchmark() -> str:
    mug_v, mug_f = make_mug()
    rows = []
    for hand_v, hand_f, hand_name in hand_meshes():
        assert is_watertight(hand_f)
        world, poses = trajectory(hand_v)
        for protocol in ("exact", "latenthoi"):
            t0 = time.perf_counter()
            ev = ObjectEvaluator(mug_v, mug_f, protocol)
            ev.evaluate(world, hand_f, poses)  # builds the lazy culling grid, warms caches
            build = time.perf_counter() - t0
            walls, cpus = [], []
            for _ in range(REPEATS):
                t0, c0 = time.perf_counter(), time.process_time()
                fm = ev.evaluate(world, hand_f, poses)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
            fps, fpc = N_FRAMES / min(walls), N_FRAMES / min(cpus)
            frames_per_seq = N_FRAMES if protocol == "exact" else 50
            rows.append((f"{hand_name}, {len(hand_v)} v / {len(hand_f)} f", protocol,
                         len(ev.faces), fps, fpc, float(fm.penetrating.mean()),
                         sum(m in ("boolean", "proxy", "voxel", "shell") for m in fm.volume_method),
                         build, 17 * 4 * 2 * frames_per_seq / fps,
                         17 * 4 * 2 * frames_per_seq / fpc))
    cpu = os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        f"Per-frame metric throughput (IV, ID, CR, penetrating) vs a {len(mug_f)}-face mug over "
        f"a {N_FRAMES}-frame grasp trajectory; {platform.machine()}, {cpu} CPUs visible, "
        f"1-min load average {load:.1f} at the end (the machine is shared).",
        "",
        "| hand | protocol | object faces used | frames/s (wall) | frames per CPU-second | "
        "penetrating frames | volume computed on | one-time object setup (s) | "
        "GRAB test estimate, wall (s) | GRAB test estimate, CPU (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for hand, p, nf, fps, fpc, pen, nvol, build, grab_w, grab_c in rows:
        lines.append(f"| {hand} | {p} | {nf} | {fps:.0f} | {fpc:.0f} | {pen:.0%} | "
                     f"{nvol}/{N_FRAMES} | {build:.2f} | {grab_w:.0f} | {grab_c:.0f} |")
    lines += ["", "GRAB estimate = 17 prompts x 4 samples x 2 hands x (160 exact | 50 latenthoi) "
              "frames / rate (hand forward passes and file loading not included; object "
              "setup is once per distinct object: 4 in the GRAB test split).",
              "Wall time is the best of the repeats; on a shared machine it includes waiting "
              "for CPU, so the CPU-second column is the steadier number."]
    return "\n".join(lines) + "\n"


def main() -> int:
    text = run_benchmark()
    print(text)
    from hoflow.utils.io import atomic_write_text
    atomic_write_text(RESULTS, text)
    os.chmod(RESULTS, 0o644)
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
