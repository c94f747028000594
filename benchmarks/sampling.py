"""Sampling speed of the MAR + flow-head model, against a MARDM-style reference sampler.

    python -m benchmarks.sampling                 # small + paper presets (about 1-2 h, 2 cores)
    python -m benchmarks.sampling --quick         # tiny preset smoke run (seconds)
    python -m benchmarks.sampling --device cuda   # the same on a GPU

Weights are random (speed does not depend on them), but the zero-initialised modulation and
output layers are perturbed so the velocity field is not identically zero. Every configuration
uses the same per-position noise and the same orders (fixed seeds), so outputs are comparable.

Sections (not the full cross product): matmul peaks (fp32 / bf16, 2048^3, best of 3); a T
sweep at batch 1; a solver sweep at T = 18; a dtype sweep; a batch sweep at T = 18 bf16 (the
paper preset at batch 64 only); the reference comparison (paper preset, T = 18, CFG 1.5,
batch 1) with token RMS against fine-step solutions (``sample_tokens`` Heun 64 fp32 on the
same schedule as the run judged); decoding with a small Inter-VAE; each speed lever alone.

FLOPs per sequence = head.flops_per_eval() x head rows (CFG rows included) + backbone passes
x one-pass FLOPs (torch's FlopCounterMode on one MAR pass; paper preset: 1.03 GFLOP).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from benchmarks.common import (Table, busy_warning, command_line, fmt, fmt_flops, machine_info,
                               matmul_peak_sized, render_report, resolve_device, save_report,
                               sync, time_call)
from benchmarks.sampler_variants import (LeverSampler, default_reference_solver, mardm_counts,
                                         reference_sample_tokens)
from benchmarks.sampling_models import make_inputs, random_model, seq_flops
from hoflow.models.flow.mar import FlowModel
from hoflow.sampling import FastSampler, sample_tokens
from hoflow.sampling.schedule import mask_counts

FAST = dict(solver="heun", steps=4, precision="bf16")     # the configuration we recommend
# fast-path variants judged against the reference (speed and error) in the same run
OURS_VARIANTS = (("bf16", "heun", 4), ("bf16", "heun", 5), ("bf16", "heun", 6),
                 ("bf16", "heun", 8), ("fp32", "heun", 4), ("fp32", "heun", 8))


# =============================================================================================
# Runner
# =============================================================================================


class Bench:
    def __init__(self, args: argparse.Namespace, device: torch.device):
        self.args, self.device = args, device
        self.models: dict[str, FlowModel] = {}
        self.samplers: dict[tuple, FastSampler | LeverSampler] = {}
        self.peak: dict[str, float] = {}

    def model(self, preset: str) -> FlowModel:
        if preset not in self.models:
            self.models[preset] = random_model(preset, self.device)
        return self.models[preset]

    def sampler(self, preset: str, precision: str, **levers) -> FastSampler | LeverSampler:
        """The production FastSampler without levers; a LeverSampler with some switched."""
        key = (preset, precision, tuple(sorted(levers.items())))
        if key not in self.samplers:
            if not levers:
                self.samplers[key] = FastSampler(self.model(preset), precision=precision)
                return self.samplers[key]
            kw = dict(levers)
            if levers.get("fused", True) and not levers.get("compile") and \
                    "prepack" not in levers:           # share the base's fused weight copy
                kw["fused_head"] = self.sampler(preset, precision).fused_head
            self.samplers[key] = LeverSampler(self.model(preset), precision=precision, **kw)
        return self.samplers[key]

    def time(self, fn, batch: int) -> float:
        a = self.args
        t = time_call(fn, warmup=a.warmup, repeats=a.repeats, device=self.device,
                      max_seconds=a.max_seconds)
        return t.best / batch

    def run(self, preset: str, *, batch: int = 1, T: int = 18, solver: str = "heun",
            steps: int = 4, precision: str = "bf16", cfg: float = 1.5, plain: bool = False,
            sample_kw: dict | None = None, **levers) -> dict:
        """Time one configuration -> dict with s/seq, head rows/seq, FLOPs, FLOP/s, out."""
        m = self.model(preset)
        x = make_inputs(m, batch, self.device)
        kw = dict(iterations=T, cfg=cfg, solver=solver, steps=steps, noise=x.noise,
                  orders=x.orders, **(sample_kw or {}))
        if plain:      # hoflow.sampling.sample_tokens itself (fp32, model's own head)
            fn = lambda: sample_tokens(m, x.e_text, x.e_bps, **kw)          # noqa: E731
        else:
            smp = self.sampler(preset, precision, **levers)
            fn = lambda: smp.sample(x.e_text, x.e_bps, **kw)                # noqa: E731
        out = fn()
        s = self.time(fn, batch)
        passes = out.backbone_passes * (2 if cfg != 1.0 else 1)
        fl = seq_flops(m, out.head_rows, passes, batch)
        return {"s": s, "rows": out.head_rows / batch, "flops": fl, "rate": fl / s,
                "ratio": fl / s / self.peak["bf16" if precision == "bf16" else "fp32"],
                "out": out}


def _row(label: list, r: dict) -> list:
    return label + [fmt(r["s"]), fmt(r["rows"]), fmt_flops(r["flops"]),
                    fmt_flops(r["rate"]) + "/s", f"{100 * r['ratio']:.1f}%"]


RUN_COLS = ["s/seq", "head rows/seq", "FLOPs/seq", "achieved", "of matmul peak"]


def rms(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).pow(2).mean().sqrt())


# =============================================================================================
# Sections
# =============================================================================================


def sweeps(b: Bench, presets: list[str], Ts: list[int], batches: dict[str, list[int]]):
    out = []
    t = Table(["preset", "T", "solver", "precision", "batch"] + RUN_COLS)
    for p in presets:
        for T in Ts:
            t.add(_row([p, str(T), "heun 4", "bf16", "1"], b.run(p, T=T, **FAST)))
    out.append(("T sweep (batch 1, bf16, Heun 4 steps, CFG 1.5)", t))
    t = Table(["preset", "solver", "steps", "batch"] + RUN_COLS)
    for p in presets:
        for solver, steps in (("euler", 4), ("euler", 8), ("heun", 4), ("heun", 8),
                              ("midpoint", 4)):
            r = b.run(p, T=18, solver=solver, steps=steps, precision="bf16")
            t.add(_row([p, solver, str(steps), "1"], r))
    out.append(("Solver sweep (T = 18, batch 1, bf16)", t))
    t = Table(["preset", "path", "batch"] + RUN_COLS)
    for p in presets:
        t.add(_row([p, "sample_tokens fp32 (plain)", "1"],
                   b.run(p, T=18, solver="heun", steps=4, precision="fp32", plain=True)))
        t.add(_row([p, "fast fp32 (fused head)", "1"],
                   b.run(p, T=18, solver="heun", steps=4, precision="fp32")))
        t.add(_row([p, "fast bf16 (fused head)", "1"], b.run(p, T=18, **FAST)))
    out.append(("Dtype sweep (T = 18, batch 1, Heun 4)", t))
    t = Table(["preset", "batch"] + RUN_COLS)
    for p in presets:
        for B in batches.get(p, [1]):
            t.add(_row([p, str(B)], b.run(p, batch=B, T=18, **FAST)))
    out.append(("Batch sweep (T = 18, bf16, Heun 4; s/seq = batch time / batch)", t))
    return out


def reference_comparison(b: Bench, preset: str, T: int = 18, cfg: float = 1.5):
    """Our fast path vs the MARDM-style reference, with fine-step solutions on each one's own
    schedule: RMS(ours - ours_fine) against RMS(ref - ref_fine)."""
    m = b.model(preset)
    x = make_inputs(m, 1, b.device)
    L = m.cfg.num_tokens
    ref_solver, ref_steps = default_reference_solver()
    t_start = time.perf_counter()            # one run: it is the slow one
    ref = reference_sample_tokens(m, x.e_text, x.e_bps, iterations=T, cfg=cfg,
                                  solver=ref_solver, steps=ref_steps, noise=x.noise,
                                  orders=x.orders)
    sync(b.device)
    t_ref = time.perf_counter() - t_start
    fine = dict(iterations=T, cfg=cfg, solver="heun", steps=b.args.fine_steps, noise=x.noise,
                orders=x.orders)
    ours_fine = sample_tokens(m, x.e_text, x.e_bps, counts=mask_counts(L, T), **fine)
    ref_fine = sample_tokens(m, x.e_text, x.e_bps, counts=mardm_counts(L, T), **fine)
    scale = float(ours_fine.tokens.pow(2).mean().sqrt())
    e_ref = rms(ref.tokens, ref_fine.tokens)
    ref_fl = seq_flops(m, ref.head_rows, ref.backbone_passes, 1)
    t = Table(["sampler", "s/seq", "head rows/seq", "FLOPs/seq", "token RMS vs own fine-step",
               "relative", "speed-up vs reference", "error / reference's error"])
    t.add([f"reference (MARDM-style, fp32, {ref_solver} {ref_steps or 'adaptive'}, 2 passes, "
           "head on all masked)", fmt(t_ref), fmt(ref.head_rows), fmt_flops(ref_fl),
           fmt(e_ref), fmt(e_ref / scale), "1", "1"])
    notes = []
    for prec, solver, steps in OURS_VARIANTS:
        ours = b.run(preset, T=T, cfg=cfg, solver=solver, steps=steps, precision=prec)
        e = rms(ours["out"].tokens, ours_fine.tokens)
        fast = (prec, solver, steps) == (FAST["precision"], FAST["solver"], FAST["steps"])
        t.add([f"ours ({prec}, {solver} {steps}, 1 CFG pass, finalised only)"
               + (" [default]" if fast else ""), fmt(ours["s"]), fmt(ours["rows"]),
               fmt_flops(ours["flops"]), fmt(e), fmt(e / scale), f"{t_ref / ours['s']:.1f}x",
               f"{e / max(e_ref, 1e-12):.2f}"])
        if fast:
            notes.append(f"default fast path ({prec}, {solver} {steps}): "
                         f"{t_ref / ours['s']:.1f}x faster than the reference (target >= 30x), "
                         f"error ratio {e / max(e_ref, 1e-12):.2f} (target <= 1)")
    notes.append(f"fine-step solutions: sample_tokens, Heun {b.args.fine_steps} steps, fp32, "
                 "on each sampler's own schedule (ours: mask_counts; reference: mardm_counts); "
                 f"token RMS scale {scale:.3g}")
    return (f"Reference comparison ({preset}, T = {T}, CFG {cfg}, batch 1, same noise and "
            "orders)", t), notes


def decoding(b: Bench, preset: str, vae_preset: str):
    """Small-preset sampling at batch 1 plus decoding with an Inter-VAE (builtin hand)."""
    from hoflow.config import get_vae_config
    from hoflow.models.codec import decode_tokens
    from hoflow.models.vae import build_vae

    m = b.model(preset)
    frames = 4 * m.cfg.num_tokens
    vcfg = get_vae_config(vae_preset, frames=frames)
    if 4 * vcfg.latent_dim != m.cfg.token_dim:
        raise ValueError(f"token_dim {m.cfg.token_dim} != 4 x VAE latent {vcfg.latent_dim}")
    vae = build_vae(vcfg).to(b.device).eval()
    r = b.run(preset, T=18, **FAST)
    tok = r["out"].tokens
    d = b.time(lambda: decode_tokens(vae, tok), 1)
    t = Table(["preset", "sampling s/seq", "decoding s/seq", "total s/seq"])
    t.add([f"{preset} + {vae_preset} VAE", fmt(r["s"]), fmt(d), fmt(r["s"] + d)])
    return (f"{preset} preset, batch 1, including decoding ({frames} frames; bf16 Heun 4, "
            "T = 18)", t), [f"{preset} + decoding at batch 1: {r['s'] + d:.3f} s per sequence "
                            "(target <= 0.3 s)"]


def levers(b: Bench, preset: str, compile_head: bool):
    """The fast configuration with each lever turned OFF in turn (and compile turned ON)."""
    base = b.run(preset, T=18, **FAST)
    t = Table(["variant", "s/seq", "head rows/seq", "lever's speed-up"])
    t.add(["fast path: bf16, fused + prepacked head, Heun 4, finalised-only, 1 CFG pass, "
           "no sync",
           fmt(base["s"]), fmt(base["rows"]), "1 (baseline)"])
    variants = [
        ("head on all masked tokens (finalised_only=False)",
         dict(sample_kw={"finalised_only": False}, **FAST)),
        ("Euler 50 steps instead of Heun 4", dict(solver="euler", steps=50, precision="bf16")),
        ("two passes for CFG (backbone and head)", dict(cfg_batched=False, **FAST)),
        ("fp32 instead of bf16 autocast", dict(solver="heun", steps=4, precision="fp32")),
        ("unfused head (the model's own velocity)", dict(fused=False, **FAST)),
        ("fused head without oneDNN weight prepacking", dict(prepack=False, **FAST)),
        ("a host sync per head evaluation", dict(host_sync=True, **FAST)),
    ]
    for name, kw in variants:
        r = b.run(preset, T=18, **kw)
        t.add([name, fmt(r["s"]), fmt(r["rows"]), f"{r['s'] / base['s']:.2f}x"])
    notes = ["lever's speed-up = time with the lever off / time of the fast path "
             "(> 1: the lever pays). On CPU a host sync costs little (execution is synchronous);"
             " it matters on GPUs."]
    if compile_head:
        smp = b.sampler(preset, "bf16", compile=True, compile_mode=b.args.compile_mode)
        x = make_inputs(b.model(preset), 1, b.device)
        kw = dict(iterations=18, cfg=1.5, solver="heun", steps=4, noise=x.noise,
                  orders=x.orders)
        smp.sample(x.e_text, x.e_bps, **kw)
        if smp.compile_error:
            t.add(["torch.compile of the head velocity", "-", "-", "compile failed"])
            notes.append(f"torch.compile failed, skipped: {smp.compile_error}")
        else:
            s = b.time(lambda: smp.sample(x.e_text, x.e_bps, **kw), 1)
            t.add(["torch.compile of the head velocity (ON)", fmt(s), fmt(base["rows"]),
                   f"{base['s'] / s:.2f}x (compile {smp.compile_seconds:.1f} s once)"])
    else:
        notes.append("torch.compile not measured (--no-compile)")
    return (f"Levers, each alone ({preset}, T = 18, batch 1, CFG 1.5)", t), notes


# =============================================================================================
# CLI
# =============================================================================================


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sampling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny preset smoke run (seconds)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--presets", default=None, help="comma-separated (default small,paper)")
    p.add_argument("--repeats", type=int, default=2, help="timed repeats (best is reported)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--max-seconds", type=float, default=20.0,
                   help="stop repeating a configuration after this much timed time")
    p.add_argument("--fine-steps", type=int, default=64, help="Heun steps of the fine solution")
    p.add_argument("--no-reference", action="store_true", help="skip the reference comparison")
    p.add_argument("--sections", default="sweeps,reference,decoding,levers",
                   help="comma-separated subset of sweeps,reference,decoding,levers (default all)")
    p.add_argument("--no-compile", action="store_true", help="skip the torch.compile lever")
    p.add_argument("--compile", action="store_true", help="measure compile in --quick too")
    p.add_argument("--compile-mode", default=None,
                   help="torch.compile mode, e.g. reduce-overhead (CUDA graphs on a GPU)")
    p.add_argument("--reference-preset", default=None,
                   help="preset of the reference comparison (default paper)")
    p.add_argument("--lever-preset", default=None,
                   help="preset of the lever table (default paper if measured)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch.set_num_threads (default: all cores; 1 with --quick)")
    p.add_argument("--results-dir", default=None, help="where NAME.md goes (benchmarks/results)")
    p.add_argument("--name", default=None, help="result file name (sampling / sampling_quick)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads or args.quick:
        # quick runs share the CPU with other work: one thread avoids OpenMP oversubscription
        torch.set_num_threads(args.threads or 1)
    dev = resolve_device(args.device)
    b = Bench(args, dev)
    if args.quick:
        presets = (args.presets or "tiny").split(",")
        Ts, batches, ref_preset = [4, 8], {p: [1, 4] for p in presets}, presets[0]
        dec = (presets[0], "tiny")
        args.repeats, args.fine_steps = 1, min(args.fine_steps, 16)
        compile_head = args.compile
        overrides_note = "QUICK SMOKE RUN: tiny preset, numbers mean nothing about targets"
    else:
        presets = (args.presets or "small,paper").split(",")
        Ts, batches = [6, 12, 18, 24], {"small": [1, 16, 64], "paper": [64]}
        ref_preset = args.reference_preset or "paper"
        dec = ("small", "small")
        compile_head = not args.no_compile
        overrides_note = None
    if args.quick and dec[0] == "tiny":
        # tiny tokens must match the tiny VAE (latent 8 -> token_dim 32)
        b.models["tiny"] = random_model("tiny", dev, token_dim=32)
    machine = machine_info(dev)
    print(machine, flush=True)
    peaks = Table(["dtype", "matmul n^3, n <= 2048 (best of 3)", "n"])
    for k, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        # the largest power-of-2 size whose call takes < 0.5 s (bf16 without AMX is slow)
        b.peak[k], n = matmul_peak_sized(dtype, n=512 if args.quick else 2048, device=dev)
        peaks.add([k, fmt_flops(b.peak[k]) + "FLOP/s", n])
    sections, notes = [("Matmul peak", peaks)], []
    if overrides_note:
        notes.append(overrides_note)
    if busy_warning():
        notes.append(busy_warning())
    want = set(args.sections.split(","))
    unknown = want - {"sweeps", "reference", "decoding", "levers"}
    if unknown:
        raise SystemExit(f"--sections: unknown {sorted(unknown)}; expected sweeps, reference, "
                         "decoding, levers")
    if args.no_reference:
        want.discard("reference")
    if "sweeps" in want:
        sections += sweeps(b, presets, Ts, batches)
    print("\n\n".join(f"## {h}\n{t}" for h, t in sections), flush=True)
    extra = []
    if ref_preset in presets and "reference" in want:
        extra.append(reference_comparison(b, ref_preset))
    if (dec[0] in presets or args.quick) and "decoding" in want:
        extra.append(decoding(b, *dec))
    lever_preset = args.lever_preset or ("paper" if "paper" in presets else presets[0])
    if "levers" in want:
        extra.append(levers(b, lever_preset, compile_head))
    for sec, n in extra:
        sections.append(sec)
        notes += n
        print(f"## {sec[0]}\n{sec[1]}", flush=True)
    sync(dev)
    text = render_report("Sampling benchmark", sections, command=command_line(
        ["sampling"] + (sys.argv[1:] if argv is None else list(argv))), machine=machine,
        notes=notes)
    name = args.name or ("sampling_quick" if args.quick else "sampling")
    path = save_report(name, text, args.results_dir)
    print("\n".join(f"- {n}" for n in notes))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
