"""Evaluate motion files / :class:`hoflow.data.sequence.Sequence` objects: per-sequence metrics,
per-dataset tables, SD grouped by prompt, and a JSON report with every metric, its unit and
the protocol.

Per sequence (one row): for each present hand ``r`` / ``l``: IV (cm^3), ID (cm), CR (fraction),
hand area M (cm^2, mean posed open-hand area over <= 16 evaluated frames); both-hand means IV / ID / CR (mean over the
hands present); IVU (cm, pooled formula); Phy (fraction); Phy_moving (exact protocol only);
with both hands, hand-hand interpenetration IV_hh (cm^3) and ID_hh (cm)
(:mod:`hoflow.metrics.hand_hand`; NaN with one hand).
Hand vertices come from ``HandModel`` forward passes on the sequence's MANO parameters; the
exact protocol uses ``hand.sealed_faces()``, latenthoi the plain ``hand.faces`` (as the
reference). Objects are posed by ``object_pose`` (world-from-object); metric structures are
built once per distinct object mesh (after :func:`hoflow.geometry.repair.repair_mesh`) and
reused across sequences. How far to trust the numbers, per row: ``IV_method`` ('boolean' exact,
'proxy' / 'voxel' approximate, 'shell' the latenthoi reference, 'mixed', 'none' = no frame
needed a volume), ``approximate`` (True when IV came from proxy/voxel or the mesh stayed open
after repair, so inside/outside is approximate too) and ``mesh_repairs`` (what was repaired).

Per dataset (``metadata['dataset']``, else 'all'): the mean of each per-sequence metric
(latenthoi: sequences whose object never moves have NaN Phy and are dropped from every mean,
as the reference does; exact: NaN values are skipped per metric), IVU pooled again from the
dataset means, SD/OD over the dataset's prompt groups (prompt = object name + text),
``num_approximate`` (sequences flagged approximate) and ``IV_methods`` (count per method).

Which motion the numbers are of (from each file's ``metadata['refine']``, written by
:mod:`hoflow.pipeline`): per sequence ``refined`` (True: refined by :mod:`hoflow.refine`, False:
the model's raw output, None: not recorded, e.g. dataset files); per report ``refinement``
('refined' | 'raw' | 'mixed' | 'not recorded') and ``refinement_counts``; the table's first
line says it too.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from hoflow.errors import InputError
from hoflow.metrics.contact import (APPROXIMATE_METHODS, ObjectEvaluator, evaluation_frames,
                                    iv_method, ivu, mesh_area_cm2, moving_frames,
                                    object_displacement, phy, reduce_hand)
from hoflow.metrics.diversity import diversity_by_prompt
from hoflow.metrics.hand_hand import MISSING as HAND_HAND_MISSING
from hoflow.metrics.hand_hand import UNITS as HAND_HAND_UNITS
from hoflow.metrics.hand_hand import hand_hand_frames, reduce_hand_hand
from hoflow.metrics.protocols import get_protocol

__all__ = ["UNITS", "SequenceEvaluator", "find_motion_files", "evaluate_files", "format_table",
           "TABLE_COLUMNS", "to_json"]

UNITS = {
    "IV": "cm^3", "ID": "cm", "CR": "fraction (0-1)", "IVU": "cm", "IVU_mean_of_sequences": "cm",
    "Phy": "fraction (0-1)",
    "Phy_moving": "fraction (0-1)", "M": "cm^2", "penetrating_frames": "fraction (0-1)",
    "SD_rms": "m", "SD_squared": "m^2", "SD_squared_per_vertex": "m^2", "OD_rms": "m",
    **HAND_HAND_UNITS,
}
TABLE_COLUMNS = ("IV_r", "IV_l", "IV_hh", "ID_r", "ID_l", "ID_hh", "CR_r", "CR_l", "IVU", "Phy",
                 "Phy_moving", "SD_rms")
_SIDE = {"right": "r", "left": "l"}


def _unit(key: str) -> str:
    base = key.rsplit("_", 1)[0] if key[-2:] in ("_r", "_l") else key
    return UNITS.get(base, "")


def find_motion_files(paths: list[str]) -> list[Path]:
    """Expand files and folders (recursively, ``*.npz``) into a sorted, de-duplicated list."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.rglob("*.npz")))
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(p, None, "an existing motion file (.npz) or folder",
                             got="no such file or folder")
    seen, uniq = set(), []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            uniq.append(p)
    if not uniq:
        raise InputError(" ".join(paths), None, "at least one .npz motion file", got="none found")
    return uniq


class SequenceEvaluator:
    """Evaluate Sequences under one protocol.

    Args:
        hands: {'right': HandModel, 'left': HandModel} (sides the data may use).
        protocol: 'exact' | 'latenthoi'.  contact_threshold: metres or None (protocol's).
        show_progress: a per-frame volume progress bar (tqdm) for each hand of a sequence:
            large objects take seconds per sequence.
    """

    def __init__(self, hands, protocol: str = "exact", contact_threshold: float | None = None,
                 show_progress: bool = False):
        # a dict side -> HandModel, or a callable side -> HandModel (loaded on first use)
        self._hand_factory = hands if callable(hands) else None
        self.hands = {} if callable(hands) else dict(hands)
        self.protocol = get_protocol(protocol)
        self.contact_threshold = contact_threshold
        self.show_progress = show_progress
        self._objects: dict[str, ObjectEvaluator] = {}

    def _object(self, seq) -> ObjectEvaluator:
        v, f = np.ascontiguousarray(seq.object.vertices), np.ascontiguousarray(seq.object.faces)
        key = hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()
        if key not in self._objects:   # repaired once per distinct mesh (warns if it stays open)
            name = getattr(seq.object, "name", None) or "object"
            self._objects[key] = ObjectEvaluator(v, f, self.protocol, self.contact_threshold,
                                                 name=str(name))
        return self._objects[key]

    def hand_vertices(self, seq, side: str) -> np.ndarray:
        """(N,V,3) float64 world-frame vertices of one hand over all frames."""
        import torch

        if side not in self.hands and self._hand_factory is not None:
            self.hands[side] = self._hand_factory(side)
        if side not in self.hands:
            raise InputError(seq.metadata.get("source", "sequence"), "hands",
                             f"a hand model for the '{side}' hand", got=sorted(self.hands))
        with torch.no_grad():
            return seq.hand_vertices(self.hands[side], side).cpu().numpy().astype(np.float64)

    def evaluate(self, seq) -> tuple[dict, np.ndarray | None]:
        """Metrics of one sequence -> (row dict, (N, V_total, 3) both-hand vertices for SD)."""
        p = self.protocol
        if not seq.hands:
            raise InputError(seq.metadata.get("source", "sequence"), "hands", "at least one hand",
                             got="none")
        ev = self._object(seq)
        idx = evaluation_frames(seq.num_frames, p)
        poses = seq.object_pose[idx].astype(np.float64)
        row: dict = {"num_frames": int(seq.num_frames), "evaluated_frames": int(len(idx))}
        cr = {}
        per_hand = {}
        all_verts = []
        methods: list[str] = []
        world = {}
        for side in seq.hands:
            verts = self.hand_vertices(seq, side)
            model = self.hands[side]
            all_verts.append(verts)
            world[side] = verts
            faces_open = model.faces.cpu().numpy()
            faces = model.sealed_faces().cpu().numpy() if p.volume == "exact" else faces_open
            fm = ev.evaluate(verts[idx], faces, poses, show_progress=self.show_progress)
            methods += fm.volume_method
            red = reduce_hand(fm, p)
            # hand area barely changes with pose: mean over <= 16 evenly spaced frames
            area_frames = idx[np.unique(np.linspace(0, len(idx) - 1, 16).round().astype(int))]
            red["M"] = float(mesh_area_cm2(verts[area_frames], faces_open).mean())
            s = _SIDE[side]
            for k, v in red.items():
                row[f"{k}_{s}"] = v
            per_hand[side] = red
            cr[side] = fm.contact_ratio
        zeros = np.zeros(len(idx))
        cr_r, cr_l = cr.get("right", zeros), cr.get("left", zeros)
        for k in ("IV", "ID", "CR"):
            row[k] = float(np.mean([h[k] for h in per_hand.values()]))
        g = lambda side, k: per_hand[side][k] if side in per_hand else 0.0  # noqa: E731
        row["IVU"] = ivu(g("right", "IV"), g("left", "IV"), g("right", "CR"), g("left", "CR"),
                         g("right", "M"), g("left", "M"))
        disp = object_displacement(ev.vertices, poses)
        if p.name == "latenthoi":
            row["Phy"] = phy(cr_r, cr_l, moving_frames(disp, p), rule=p.phy_rule)
        else:
            dt = float(np.diff(idx).mean()) / seq.fps if len(idx) > 1 else None
            row["Phy"] = phy(cr_r, cr_l, None, rule=p.phy_rule)
            row["Phy_moving"] = (phy(cr_r, cr_l, moving_frames(disp, p, dt), rule=p.phy_rule)
                                 if dt else float("nan"))
        if len(world) == 2:   # hand-hand interpenetration, sealed surfaces (metrics.hand_hand)
            sealed = {s: self.hands[s].sealed_faces().cpu().numpy() for s in world}
            row.update(reduce_hand_hand(hand_hand_frames(
                world["right"][idx], sealed["right"], world["left"][idx], sealed["left"],
                volume=p.volume != "none")))
        else:
            row.update(HAND_HAND_MISSING)
        row["IV_method"] = iv_method(methods)
        row["approximate"] = bool(ev.approximate_mesh or APPROXIMATE_METHODS & set(methods))
        row["mesh_repairs"] = ev.mesh_repairs
        both = np.concatenate(all_verts, axis=1) if all_verts else None
        return row, both


def _nanmean(vals) -> float:
    v = np.asarray([x for x in vals if x is not None], dtype=float)
    v = v[~np.isnan(v)]
    return float(v.mean()) if len(v) else float("nan")


def _aggregate(rows: list[dict], groups: dict, protocol) -> dict:
    keep = [r for r in rows if not (protocol.drop_unmoving and math.isnan(r["Phy"]))]
    keys = sorted({k for r in rows for k in r if isinstance(r[k], (int, float))
                   and not isinstance(r[k], bool) and k not in ("num_frames", "evaluated_frames")})
    out = {k: _nanmean([r.get(k) for r in keep]) for k in keys}
    g = lambda k: out.get(k, 0.0) if not math.isnan(out.get(k, float("nan"))) else 0.0  # noqa
    out["IVU"] = ivu(g("IV_r"), g("IV_l"), g("CR_r"), g("CR_l"), g("M_r"), g("M_l"))
    out["IVU_mean_of_sequences"] = _nanmean([r.get("IVU") for r in keep])
    div = diversity_by_prompt(groups)
    out.update({k: div[k] for k in ("SD_rms", "SD_squared", "SD_squared_per_vertex", "OD_rms")})
    out["num_prompts_with_samples"] = div["num_prompts"]
    out["num_sequences"] = len(rows)
    out["num_dropped_unmoving"] = len(rows) - len(keep)
    out["num_approximate"] = sum(bool(r.get("approximate")) for r in rows)
    methods = [r["IV_method"] for r in rows if "IV_method" in r]
    out["IV_methods"] = {m: methods.count(m) for m in sorted(set(methods))}
    return out


def evaluate_files(paths: list[Path], hands, protocol: str = "exact",
                   contact_threshold: float | None = None, show_progress: bool = True) -> dict:
    """Evaluate motion files -> the JSON-ready report dict (see module docstring)."""
    from hoflow.data.sequence import Sequence

    prot = get_protocol(protocol)
    se = SequenceEvaluator(hands, prot, contact_threshold)
    rows, by_dataset, groups = [], {}, {}
    it = paths
    if show_progress:
        from tqdm import tqdm
        it = tqdm(paths, desc=f"evaluate ({prot.name})", unit="file")
    for path in it:
        seq = Sequence.load(path)
        row, verts = se.evaluate(seq)
        dataset = str(seq.metadata.get("dataset", "all")) or "all"
        prompt = f"{seq.object.name} | {seq.text}"
        rows.append({"path": str(path), "dataset": dataset, "prompt": prompt,
                     "refined": refine_state(seq.metadata), **row})
        by_dataset.setdefault(dataset, []).append(rows[-1])
        key = (dataset, prompt, verts.shape[1])
        groups.setdefault(dataset, {}).setdefault(key, []).append(verts)
    datasets = {}
    for name, drows in by_dataset.items():
        g = {f"{k[1]} [{k[2]} vertices]": v for k, v in groups[name].items()}
        datasets[name] = _aggregate(drows, g, prot)
    thr = prot.contact_threshold if contact_threshold is None else contact_threshold
    units = {k: _unit(k) for d in datasets.values() for k in d if _unit(k)}
    label, counts = refinement_label([r["refined"] for r in rows])
    return {"protocol": prot.name, "protocol_settings": asdict(prot),
            "contact_threshold_m": thr, "refinement": label, "refinement_counts": counts,
            "units": units, "datasets": datasets, "sequences": rows}


def refine_state(metadata: dict) -> bool | None:
    """True if a motion file's metadata records a refinement (``metadata['refine']`` a dict of
    settings), False if it records none (``False``: raw model output), None if it says
    nothing (dataset files, files written before refinement existed)."""
    r = metadata.get("refine") if isinstance(metadata, dict) else None
    return True if isinstance(r, dict) else (False if r is False else None)


def refinement_label(states: list) -> tuple[str, dict]:
    """'refined' | 'raw' | 'not recorded' when every file agrees, else 'mixed'; and the counts
    {'refined': n, 'raw': n, 'not recorded': n}."""
    counts = {"refined": states.count(True), "raw": states.count(False),
              "not recorded": sum(s is None for s in states)}
    present = [k for k, n in counts.items() if n]
    return (present[0] if len(present) == 1 else "mixed"), counts


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.4g}"


_MOTION = {"refined": "refined (hoflow.refine)", "raw": "raw model output (not refined)",
           "not recorded": "refinement not recorded (dataset or older files)"}


def format_table(report: dict) -> str:
    """Markdown table: one row per dataset, the headline columns with units."""
    head = ["dataset", "n"] + [f"{c} ({_unit(c)})".replace(" (fraction (0-1))", " (0-1)")
                               for c in TABLE_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    if "refinement" in report:   # which motion: refined, raw model output, mixed, unknown
        c = report.get("refinement_counts", {})
        lines.insert(0, "motion: " + _MOTION.get(report["refinement"], "mixed (" + ", ".join(
            f"{n} {k}" for k, n in c.items() if n) + ")"))
    for name, d in report["datasets"].items():
        cells = [name, str(d["num_sequences"])] + [_fmt(d.get(c)) for c in TABLE_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + f"\n(protocol: {report['protocol']})"
    n_apx = sum(int(d.get("num_approximate", 0)) for d in report["datasets"].values())
    if n_apx:
        n = sum(int(d["num_sequences"]) for d in report["datasets"].values())
        text += (f"\n(approximate: {n_apx} of {n} sequences: IV from a proxy/voxel fallback or "
                 "an object mesh that is not a closed solid; see 'approximate' per sequence)")
    return text


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if math.isnan(float(x)) or math.isinf(float(x)) else float(x)
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def to_json(report: dict) -> str:
    """Strict JSON text of a report (NaN, e.g. Phy with no moving frame, becomes null)."""
    import json
    return json.dumps(_json_safe(report), indent=2, allow_nan=False) + "\n"
