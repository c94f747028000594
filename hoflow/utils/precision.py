"""Which floating-point precision to sample in: chosen by measurement, not by a flag (issue 19).

``resolve_precision("auto", device)`` answers 'bf16' only where bf16 is faster:

* CUDA: 'bf16' when the GPU supports it (``torch.cuda.is_bf16_supported()``; tensor cores),
  else 'fp32';
* a CPU whose flags say it has a bf16 matrix unit (``amx_bf16``) or bf16 dot products
  (``avx512_bf16``): 'bf16';
* any other CPU: a short probe (:func:`probe_matmul`) times fp32 and bf16 matmuls of the shape
  batch-1 sampling runs (16 rows x 1024 x 1024, the flow head's) and picks bf16 only when it
  is at least :data:`MIN_SPEEDUP` x faster. Why: without AMX / AVX512-BF16, PyTorch emulates
  bf16 through fp32 conversions; on a 2-core Xeon with AVX-512 but no AMX the ``--bf16`` path
  was 1.3x *slower* than fp32 (16.7 vs 75.8 GFLOP/s, issue 19).

The probe's answer is cached per machine in ``$HOFLOW_CACHE_DIR/precision.json`` (default
``~/.cache/hoflow``), keyed by CPU model, flags, torch version and thread count, so it runs
once (about 0.2 s). 'fp32' / 'bf16' / 'fp16' are returned as given: the user's choice wins.
The environment variable ``HOFLOW_PRECISION=fp32|bf16|fp16`` pins what 'auto' resolves to
(the test suite pins fp32, so results do not depend on the CPU that runs it).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from hoflow.errors import InputError

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
ENV_VAR = "HOFLOW_PRECISION"     # pins what 'auto' resolves to (the test suite: fp32)
MIN_SPEEDUP = 1.15          # bf16 must beat fp32 by this factor to be chosen
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
PROBE_SHAPE = (16, 1024, 1024)   # rows x in x out: the flow head's linears at batch 1


@dataclass(frozen=True)
class PrecisionChoice:
    """The resolved precision and why (recorded in benchmark tables and sample metadata)."""

    precision: str            # 'fp32' | 'bf16' | 'fp16'
    reason: str               # one line, e.g. "CPU flag amx_bf16" or "probe: bf16 0.4x fp32"
    fp32_gflops: float | None = None
    bf16_gflops: float | None = None


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (or platform.processor()), '' if unknown."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or ""


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def probe_matmul(dtype: torch.dtype, shape: tuple[int, int, int] = PROBE_SHAPE,
                 min_seconds: float = 0.05) -> float:
    """GFLOP/s of ``(m, k) @ (k, n)`` in ``dtype`` on the CPU (best of repeated timings of at
    least ``min_seconds`` in all, after a warm-up)."""
    m, k, n = shape
    g = torch.Generator().manual_seed(0)
    a = torch.randn(m, k, generator=g).to(dtype)
    b = torch.randn(k, n, generator=g).to(dtype)
    a @ b                                            # warm-up (kernel selection, packing)
    best, spent, reps = float("inf"), 0.0, 0
    while spent < min_seconds or reps < 3:
        t0 = time.perf_counter()
        a @ b
        dt = time.perf_counter() - t0
        best, spent, reps = min(best, dt), spent + dt, reps + 1
    return 2.0 * m * k * n / max(best, 1e-9) / 1e9


def _cache_file() -> Path:
    root = os.environ.get("HOFLOW_CACHE_DIR") or Path.home() / ".cache" / "hoflow"
    return Path(root) / "precision.json"


def _machine_key(flags: frozenset[str]) -> str:
    raw = "|".join([cpu_model(), ",".join(sorted(flags)), torch.__version__,
                    str(torch.get_num_threads())])
    return hashlib.sha256(raw.encode()).hexdigest()[:16]


def _cpu_choice(flags: frozenset[str], use_cache: bool) -> PrecisionChoice:
    have = [f for f in BF16_CPU_FLAGS if f in flags]
    if have:
        return PrecisionChoice("bf16", f"CPU flag {have[0]}")
    key, path = _machine_key(flags), _cache_file()
    cache: dict = {}
    if use_cache and path.is_file():
        try:
            cache = json.loads(path.read_text())
            if key in cache:
                return PrecisionChoice(**cache[key])
        except (OSError, ValueError, TypeError):
            cache = {}     # unreadable cache: probe again and rewrite it
    fp32, bf16 = probe_matmul(torch.float32), probe_matmul(torch.bfloat16)
    ratio = bf16 / max(fp32, 1e-9)
    pick = "bf16" if ratio >= MIN_SPEEDUP else "fp32"
    choice = PrecisionChoice(pick, f"probe: bf16 {ratio:.2f}x fp32 (needs {MIN_SPEEDUP}x)",
                             round(fp32, 2), round(bf16, 2))
    if use_cache:
        try:
            from hoflow.utils.io import atomic_write_text
            cache[key] = asdict(choice)
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, json.dumps(cache, indent=1))
        except OSError:
            pass           # a read-only home: the probe simply runs again next time
    return choice


def resolve_precision(precision: str = "auto", device: str | torch.device = "cpu", *,
                      use_cache: bool = True, flags: frozenset[str] | None = None
                      ) -> PrecisionChoice:
    """``precision`` ('auto' | 'fp32' | 'bf16' | 'fp16') on ``device`` -> the precision to run
    (module docstring). ``flags``: the CPU flags to decide by (default: this CPU's)."""
    if precision not in PRECISIONS:
        raise InputError("--precision", None, " | ".join(PRECISIONS), got=repr(precision))
    if precision != "auto":
        return PrecisionChoice(precision, "chosen by the user")
    pinned = os.environ.get(ENV_VAR, "").strip()
    if pinned:
        if pinned not in PRECISIONS[1:]:
            raise InputError(ENV_VAR, None, " | ".join(PRECISIONS[1:]), got=repr(pinned))
        return PrecisionChoice(pinned, f"pinned by {ENV_VAR}")
    dev = torch.device(device)
    if dev.type == "cuda":
        ok = torch.cuda.is_bf16_supported()
        return PrecisionChoice("bf16" if ok else "fp32",
                               "CUDA with bf16 support" if ok else "CUDA without bf16 support")
    if dev.type != "cpu":
        return PrecisionChoice("fp32", f"device type {dev.type!r}: fp32")
    return _cpu_choice(cpu_flags() if flags is None else frozenset(flags), use_cache)
