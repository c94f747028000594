"""Shared pieces of the benchmark scripts: timing, a matmul-peak probe, machine info, and
markdown tables saved atomically under ``benchmarks/results/``.

    from benchmarks.common import Table, time_call, matmul_peak, machine_info, save_report
    t = Table(["config", "s/seq"]); t.add(["T=18", fmt(0.12)])
    save_report("sampling", [("Sampling", t)], argv=sys.argv)

Timings are wall-clock (``time.perf_counter``) after warm-up, best of ``repeats`` (the
machine is shared, so the minimum is the steadiest estimate of the code's own cost), with a
device synchronisation before each clock read on CUDA.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import torch

from hoflow.utils.io import atomic_write_text

RESULTS_DIR = Path(__file__).resolve().parent / "results"


# =============================================================================================
# Devices and timing
# =============================================================================================


def resolve_device(name: str | None) -> torch.device:
    """'auto' -> cuda when available else cpu; anything else as torch.device(name)."""
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def sync(device: torch.device | str) -> None:
    """Wait for queued device work (a no-op on CPU), so a clock read means finished work."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


@dataclass
class Timing:
    best: float      # seconds, minimum over the timed repeats
    mean: float      # seconds, mean over the timed repeats
    repeats: int


def time_call(fn: Callable[[], object], *, warmup: int = 1, repeats: int = 3,
              device: torch.device | str = "cpu", max_seconds: float | None = None) -> Timing:
    """Run ``fn`` ``warmup`` times untimed, then time up to ``repeats`` calls.

    ``max_seconds``: stop repeating once this much timed wall time has been spent (at least
    one timed call always runs) — slow configurations on a 2-core CPU get one repeat.
    """
    for _ in range(warmup):
        fn()
    sync(device)
    times: list[float] = []
    spent = 0.0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        sync(device)
        dt = time.perf_counter() - t0
        times.append(dt)
        spent += dt
        if max_seconds is not None and spent >= max_seconds:
            break
    return Timing(min(times), sum(times) / len(times), len(times))


def matmul_peak_sized(dtype: torch.dtype = torch.float32, n: int = 2048, repeats: int = 3,
                      device: torch.device | str = "cpu", max_seconds: float = 0.5
                      ) -> tuple[float, int]:
    """(achieved FLOP/s, size used) of an m x m x m matmul (2 m^3 FLOPs), best of ``repeats``,
    with m the largest of 256, 512, ..., ``n`` whose single call stays under ``max_seconds``.

    bf16 on CPU goes through oneDNN (AMX on Sapphire Rapids and later); this is the ceiling
    the sampler's achieved FLOP/s is compared against. Without AVX512-BF16 / AMX a bf16
    2048^3 matmul takes ~40 s on a 2-core EPYC (measured): the size steps down instead.
    """
    g = torch.Generator().manual_seed(0)
    m = min(256, n)
    while True:
        a = torch.randn(m, m, generator=g).to(device=device, dtype=dtype)
        b = torch.randn(m, m, generator=g).to(device=device, dtype=dtype)
        t = time_call(lambda: a @ b, warmup=1, repeats=1, device=device)
        # the next size costs 8x: grow only while that stays within the budget
        if 2 * m > n or t.best * 8 > max_seconds:
            break
        m *= 2
    t = time_call(lambda: a @ b, warmup=0, repeats=repeats, device=device)
    return 2.0 * m ** 3 / t.best, m


def matmul_peak(dtype: torch.dtype = torch.float32, n: int = 2048, repeats: int = 3,
                device: torch.device | str = "cpu", max_seconds: float = 0.5) -> float:
    """Achieved FLOP/s of :func:`matmul_peak_sized`."""
    return matmul_peak_sized(dtype, n, repeats, device, max_seconds)[0]


# =============================================================================================
# Machine description
# =============================================================================================


def cpu_model() -> str:
    """The CPU's model name (:func:`hoflow.utils.precision.cpu_model`), else the machine."""
    from hoflow.utils.precision import cpu_model as _model
    return _model() or platform.machine()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (:func:`hoflow.utils.precision.cpu_flags`)."""
    from hoflow.utils.precision import cpu_flags as _flags
    return set(_flags())


def machine_info(device: torch.device | str = "cpu") -> str:
    """One line: CPU model, cores/threads, AMX, torch version, device, load, UTC date."""
    flags = cpu_flags()
    amx = "AMX" if {"amx_bf16", "amx_tile"} & flags else "no AMX"
    # the flags that decide whether bf16 is fast (hoflow.utils.precision)
    amx += ", AVX512-BF16" if "avx512_bf16" in flags else ", no AVX512-BF16"
    amx += ", AVX-512" if "avx512f" in flags else ", no AVX-512"
    parts = [f"CPU: {cpu_model()} ({os.cpu_count()} logical CPUs, torch threads "
             f"{torch.get_num_threads()}, {amx})", f"torch {torch.__version__}",
             f"python {platform.python_version()}"]
    dev = torch.device(device)
    if dev.type == "cuda":
        parts.append(f"GPU: {torch.cuda.get_device_name(dev)}")
    else:
        parts.append("device: cpu")
    try:
        parts.append("load avg %.1f" % os.getloadavg()[0])
    except OSError:
        pass
    parts.append(_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"))
    return "; ".join(parts)


def busy_warning() -> str | None:
    """A warning when other work occupies the cores torch's threads want: OpenMP threads then
    spin at barriers waiting for a descheduled peer, and few-row matmuls get 10-20x slower
    (measured here: a 4 x 1792 x 1792 bf16 linear took 7.6 ms on 2 threads with the other core
    busy, 0.32 ms on 1 thread)."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return None
    n = torch.get_num_threads()
    if n > 1 and load > 0.5 * (os.cpu_count() or 1):
        return (f"machine busy (load {load:.1f}, {n} torch threads): timings are unreliable; "
                "rerun on a quiet machine or with --threads 1")
    return None


# =============================================================================================
# Tables and reports
# =============================================================================================


def fmt(v, digits: int = 3) -> str:
    """Compact number formatting for table cells: None/NaN -> '-', else ``digits`` sig. figs."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    v = float(v)
    if v != v:
        return "-"
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def fmt_flops(v: float | None) -> str:
    """FLOPs or FLOP/s with an SI prefix (G/T)."""
    if v is None:
        return "-"
    for unit, scale in (("T", 1e12), ("G", 1e9), ("M", 1e6)):
        if abs(v) >= scale:
            return f"{v / scale:.3g} {unit}"
    return f"{v:.3g}"


class Table:
    """A markdown table built row by row; ``str(table)`` renders it."""

    def __init__(self, columns: Sequence[str]):
        self.columns = list(columns)
        self.rows: list[list[str]] = []

    def add(self, cells: Sequence) -> None:
        if len(cells) != len(self.columns):
            raise ValueError(f"row has {len(cells)} cells, table has {len(self.columns)} columns")
        self.rows.append([c if isinstance(c, str) else fmt(c) for c in cells])

    def __str__(self) -> str:
        lines = ["| " + " | ".join(self.columns) + " |", "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines)


def command_line(argv: Sequence[str] | None = None) -> str:
    """The invocation as ``python -m benchmarks.NAME ARGS`` (shell-quoted)."""
    argv = list(sys.argv if argv is None else argv)
    name = Path(argv[0]).stem if argv else "?"
    return "python -m benchmarks." + name + "".join(" " + shlex.quote(a) for a in argv[1:])


def render_report(title: str, sections: Sequence[tuple[str, object]], *, command: str,
                  machine: str, notes: Sequence[str] = ()) -> str:
    """Markdown text: title, command line, machine line, then (heading, table/text) sections."""
    out = [f"# {title}", "", f"Command: `{command}`", "", f"Machine: {machine}", ""]
    for heading, body in sections:
        out += [f"## {heading}", "", str(body), ""]
    if notes:
        out += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(out)


def save_report(name: str, text: str, results_dir: Path | str | None = None) -> Path:
    """Write ``text`` to ``results_dir/NAME.md`` atomically (replacing the previous table:
    a benchmark's saved result is meant to be the latest run)."""
    path = Path(results_dir or RESULTS_DIR) / f"{name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text, force=True)
    return path
