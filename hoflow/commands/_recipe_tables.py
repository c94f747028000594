"""The paper's table layout from ``hoflow evaluate`` reports (the last step of
``hoflow recipe paper``): one table per benchmark, a row per protocol, and the paper's own
HO-Flow row (w/ GraspXL pre-training) underneath.

Units as in the paper: IV cm³, ID cm, CR and Phy in %, IVU cm, SD the RMS per-vertex distance
in metres (``SD_rms``, the magnitude of the paper's SD, see shared/reference/metrics.md §2.7).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

# (column header, report key, scale): CR and Phy are fractions in the reports
BIMANUAL = [("IV_r", "IV_r", 1), ("IV_l", "IV_l", 1), ("ID_r", "ID_r", 1), ("ID_l", "ID_l", 1),
            ("CR_r %", "CR_r", 100), ("CR_l %", "CR_l", 100), ("IVU", "IVU", 1),
            ("Phy %", "Phy", 100), ("SD", "SD_rms", 1)]
SINGLE = [("IV", "IV", 1), ("ID", "ID", 1), ("CR_r %", "CR_r", 100), ("IVU", "IVU", 1),
          ("Phy %", "Phy", 100), ("SD", "SD_rms", 1)]
# HO-Flow, w pt: Tables sota_grab, sota_oakink, sota_dexycb of the paper (DexYCB's ID in mm)
PAPER_ROWS = {"grab": (5.31, 1.24, 0.61, 0.26, 11.38, 3.96, 0.07, 98.25, 0.31),
              "oakink": (4.10, 1.72, 0.45, 0.26, 8.85, 3.78, 0.09, 89.76, 0.33),
              "dexycb": (6.37, 1.20, 13.83, 0.10, 95.41, 0.20)}
TITLES = {"grab": "GRAB (Table sota_grab)", "oakink": "OakInk (Table sota_oakink)",
          "dexycb": "DexYCB (Table sota_dexycb; the paper's ID in mm, ours in cm)"}


def _cell(v, scale) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v * scale:.2f}" if abs(v * scale) >= 0.01 or v == 0 else f"{v * scale:.2e}"


def _summary(report: dict) -> tuple[dict, int]:
    """The report's dataset entry with the most sequences, and that count."""
    ds = max(report["datasets"].values(), key=lambda d: d.get("num_sequences", 0))
    return ds, int(ds.get("num_sequences", 0))


def tables(work: Path, benchmarks: list[str]) -> str:
    """Markdown: per benchmark, our rows (one per protocol found in ``work/eval``) and the
    paper's."""
    out = ["# HO-Flow recipe: the paper's tables", "",
           f"Reports: {work / 'eval'}/<benchmark>_<protocol>.json (`hoflow evaluate`). Units: "
           "IV cm³, ID cm, CR / Phy %, IVU cm, SD m (RMS per vertex).", ""]
    for b in benchmarks:
        cols = SINGLE if b == "dexycb" else BIMANUAL
        out += [f"## {TITLES[b]}", "",
                "| | n | " + " | ".join(c[0] for c in cols) + " |",
                "|---|---|" + "---|" * len(cols)]
        for prot in ("exact", "latenthoi"):
            f = work / "eval" / f"{b}_{prot}.json"
            if not f.is_file():
                continue
            rep = json.loads(f.read_text(encoding="utf-8"))
            ds, n = _summary(rep)
            motion = rep.get("refinement", "?")
            out.append(f"| ours, {prot} ({motion}) | {n} | "
                       + " | ".join(_cell(ds.get(k), s) for _, k, s in cols) + " |")
        out.append("| paper, HO-Flow w pt | - | " + " | ".join(
            f"{v:.2f}" for v in PAPER_ROWS[b]) + " |")
        out.append("")
    return "\n".join(out)


def write_tables(work: Path, benchmarks: list[str]) -> str:
    """Write ``work/paper_tables.md`` atomically; return its text."""
    from hoflow.errors import InputError
    from hoflow.utils.io import atomic_write_text

    if not any((work / "eval").glob("*.json")):
        raise InputError(work / "eval", None, "hoflow evaluate reports <benchmark>_<protocol>"
                         ".json (run the recipe's evaluation steps first)", got="none")
    text = tables(work, benchmarks)
    atomic_write_text(work / "paper_tables.md", text + "\n")
    return text
