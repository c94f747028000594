"""A generation run written to a folder: motion files, ``metrics.json`` and the viewer page.

    >>> from hoflow import Pipeline
    >>> pipe = Pipeline.from_pretrained("small")
    >>> run = pipe.generate_to([("pick up the mug", "mug.obj")], "out/mug", num_samples=4)
    >>> run.files        # [out/mug/pick_up_the_mug_mug_0.npz, ..._1.npz, ..._2.npz, ..._3.npz]

Order of work (``hoflow generate``, ``demo`` and ``sample`` all go through
:func:`write_outputs`): prepare every mesh and plan every output path first (nothing is written,
and the folder not created, unless every output can be), load the hand models (a broken MANO
file fails before sampling), sample all requests in one batched
:meth:`~hoflow.pipeline.Pipeline.generate_many` (raw), refine them all in one
:meth:`~hoflow.pipeline.Pipeline.refine` call (on by default; on a CPU each sample on its own,
several side by side; ``refine=False`` keeps the raw output),
write the motion files (the refined ones), then the per-file metrics (``metrics.json``: the
written files' metrics and, beside them, the raw output's) and the viewer page (``index.html``).

``metrics.json``::

    {"files": [...], "generation_seconds": s, "sequences": n, "seconds_per_sequence": s,
     "refined": true, "refine": {settings} | null, "refine_seconds": s,   # wall, all files
     "refine_seconds_per_sequence": s,
     "metrics": [{"file": "x_0.npz", "CR": .., "ID": .., "IV": .., "Phy": ..,   # the file
                  "IV_method": .., "approximate": .., "mesh_repairs": [..],
                  "refine_seconds": s,                                       # refined only
                  "raw": {"CR": .., "ID": .., "IV": .., "Phy": .., ...}},     # refined only
                 ...]}

With refinement off ``refined`` is false, ``refine`` null, and the rows are the raw output's
(no ``raw`` entry).

File names: ``<stem>_<k>.npz`` for sample k of a request; the stem is the prompt's slug plus
the object name unless given, made distinct by :func:`unique_names`. ``force`` replaces only
files hoflow wrote, never a user's file that happens to share a name.
"""

from __future__ import annotations

import hashlib
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence as Seq

from hoflow.errors import HoflowError, InputError, stage
from hoflow.utils.io import (atomic_write_text, check_output_dir, check_replaceable,
                             nearest_existing, remove_empty_dirs)

__all__ = ["GenerationRun", "write_outputs", "output_paths", "slug", "unique_names",
           "request_key", "refine_config", "METRIC_KEYS"]

# per-sequence keys of the evaluator's row copied into metrics.json (when it has them)
METRIC_KEYS = ("CR", "ID", "IV", "Phy", "IV_method", "approximate", "mesh_repairs")


@dataclass
class GenerationRun:
    """What :func:`write_outputs` wrote.

    ``files``: the motion files, request by request, sample by sample; ``generation_seconds``:
    wall time of the sampling (model forward passes and decoding, not the refinement nor the
    writing); ``refine``: the refinement settings (a dict), None when it was off;
    ``refine_seconds``: one wall time per file (s: its share of its refinement batch's;
    empty when off; on a CPU batches run side by side, so they add up to more than the
    refinement's); ``refine_wall_seconds``: wall time of the whole refinement (the objects'
    SDF lattices included; 0 when off); ``metrics``: one row per
    file (``CR``, ``ID`` in cm, ``IV`` in cm^3, ``Phy``, or an ``error``; refined: the raw
    output's under ``raw``), None when metrics were off; ``viewer``: the page, None when it was
    off."""

    files: list[Path]
    generation_seconds: float
    metrics: list[dict] | None = None
    viewer: Path | None = None
    refine: dict | None = None
    refine_seconds: list[float] | None = None
    refine_wall_seconds: float = 0.0

    @property
    def sequences(self) -> int:
        """Number of motion files written."""
        return len(self.files)

    @property
    def seconds_per_sequence(self) -> float:
        """Sampling time per motion file (s)."""
        return self.generation_seconds / max(1, len(self.files))

    @property
    def failed(self) -> list[str]:
        """Names of the files whose metrics could not be computed."""
        return [r["file"] for r in self.metrics or [] if "error" in r]

    @property
    def refined(self) -> bool:
        """Whether the motion files are refined (else the model's raw output)."""
        return self.refine is not None

    def summary(self) -> dict:
        """The JSON-able summary ``metrics.json`` holds (files, timing, refinement, metric
        rows; layout in the module docstring)."""
        wall = float(self.refine_wall_seconds)
        out = {"files": [str(f) for f in self.files],
               "generation_seconds": self.generation_seconds, "sequences": self.sequences,
               "seconds_per_sequence": self.seconds_per_sequence, "refined": self.refined,
               "refine": self.refine, "refine_seconds": wall,
               "refine_seconds_per_sequence": wall / max(1, len(self.refine_seconds or []))}
        if self.metrics is not None:
            out["metrics"] = self.metrics
        return out


def slug(text: str) -> str:
    """File-name stem from a prompt: lower-case ASCII words joined by '_', <= 40 chars."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:40] or "prompt"


def unique_names(names: list[str], keys: list[str] | None = None) -> list[str]:
    """Make output stems distinct: a stem shared by different requests gets ``_<6 hex>`` of its
    key (prompt + mesh path: stable across runs), and any repeat left a ``_2``, ``_3``..."""
    keys = keys or names
    groups: dict[str, set] = {}
    for n, k in zip(names, keys):
        groups.setdefault(n, set()).add(k)
    out, used = [], set()
    for n, k in zip(names, keys):
        if len(groups[n]) > 1:
            n = f"{n}_{hashlib.sha1(k.encode('utf-8')).hexdigest()[:6]}"
        base, i = n, 2
        while n in used:
            n, i = f"{base}_{i}", i + 1
        used.add(n)
        out.append(n)
    return out


def request_key(text: str, mesh, obj=None) -> str:
    """What tells two requests apart: the prompt and the mesh file (or, for a mesh given as an
    ObjectInfo ``obj``, its name and vertices)."""
    if isinstance(mesh, (str, Path)):
        return f"{text}\0{Path(mesh).resolve()}"
    return f"{text}\0{obj.name}\0" + hashlib.sha1(obj.vertices.tobytes()).hexdigest()


def output_paths(out: str | Path, stems: list[str], num_samples: int, *, metrics: bool = True,
                 view: bool = True, force: bool = False) -> list[list[Path]]:
    """Planned motion-file paths per stem (``out/<stem>_<k>.npz``); refuse, before any work, an
    ``out`` that is a file or not writable, and planned files (``metrics.json`` and
    ``index.html`` included when on) that exist without ``force`` or are not hoflow's."""
    out = Path(out)
    check_output_dir(out)
    paths = [[out / f"{n}_{k}.npz" for k in range(num_samples)] for n in stems]
    extra = ([out / "metrics.json"] if metrics else []) + ([out / "index.html"] if view else [])
    for p in [q for row in paths for q in row] + extra:
        check_replaceable(p, force)
    return paths


def write_outputs(pipe, requests: Seq[tuple[str, object]], out: str | Path, *,
                  num_samples: int = 1, seed: int = 0, steps: int | None = None,
                  ode_steps: int | None = None, cfg: float | None = None,
                  solver: str | None = None, frames: int | None = None, bf16: bool = False,
                  scale: float | None = None, names: list[str] | None = None,
                  keys: list[str] | None = None, force: bool = False, metrics: bool = True,
                  view: bool = True, hand: str = "builtin", mano_dir: str | None = None,
                  progress: bool | None = None, refine=True, hands=None,
                  precision: str = "auto") -> GenerationRun:
    """Generate ``num_samples`` motions per request with ``pipe`` and write them into ``out``.

    Args:
        pipe: a :class:`~hoflow.pipeline.Pipeline` (anything with its ``prepare_object``,
            ``generate_many`` and ``hands``).
        requests: (prompt, mesh path | ObjectInfo) pairs; paths are read in metres, times
            ``scale``.
        seed, steps, ode_steps, cfg, solver, frames, bf16, precision: the sampler settings of
            :meth:`~hoflow.pipeline.Pipeline.generate_many` (``steps`` = unmasking iterations,
            ``ode_steps`` = flow-head ODE steps per iteration; None: the model's defaults).
        names: output stems (default: prompt slug + object name), made distinct with
            :func:`unique_names`; ``keys`` tell requests apart (default :func:`request_key`).
        force: replace outputs hoflow wrote before (never other files).
        metrics: write ``metrics.json`` (contact / penetration / Phy per file, refined and raw;
            each file's line printed, raw -> refined; a file whose metrics fail gets an
            ``error`` row instead of stopping).
        view: write the viewer page ``index.html``.
        hand, mano_dir: the hand model of the metrics and the viewer ('builtin' | 'mano').
        progress: a progress bar on stderr (None: when stderr is a terminal).
        refine: True (default: :class:`~hoflow.config.RefineConfig` defaults), a RefineConfig
            or a dict of its settings: refine the samples (:meth:`Pipeline.refine`) and write
            the refined ones; False: write the raw model output.
        hands: which hands each sample has: None / "auto" (the model decides: the
            checkpoint's fixed hands or its per-prompt prediction), "right", "left", "both"
            (see :meth:`~hoflow.pipeline.Pipeline.generate_many`).

    Nothing is written (and ``out`` not created) unless every output can be; a folder this call
    created is removed again if it fails before writing.
    """
    out = Path(out)
    with stage("checking inputs"):
        rcfg = refine_config(refine)
        objs = [pipe.prepare_object(m, scale=scale) for _, m in requests]
        stems = names or [f"{slug(t)}_{o.name}" for (t, _), o in zip(requests, objs)]
        stems = unique_names(stems, keys or [request_key(t, m, o)
                                             for (t, m), o in zip(requests, objs)])
        paths = output_paths(out, stems, num_samples, metrics=metrics, view=view, force=force)
    with stage("loading the hand model"):
        models = _load_hands(pipe.hands, hand, mano_dir) if metrics or view else {}
        if rcfg is not None:
            pipe.refine_hands()   # the refinement's own hand models (the checkpoint's kind)
    existed = nearest_existing(out)
    try:
        t0 = time.perf_counter()
        with stage("sampling"):
            raw = _sample(pipe, [(t, o) for (t, _), o in zip(requests, objs)], progress,
                          num_samples=num_samples, seed=seed, iterations=steps, cfg=cfg,
                          solver=solver, steps=ode_steps, frames=frames, bf16=bf16,
                          refine=False, hands=hands, precision=precision)
        run = GenerationRun([], time.perf_counter() - t0)
        seqs = raw
        if rcfg is not None:
            with stage("refining"):
                t1 = time.perf_counter()
                res = _bar(lambda tick: pipe.refine([s for row in raw for s in row], rcfg,
                                                    seed=seed, progress=tick),
                           "refine", progress)
                run.refine_wall_seconds = time.perf_counter() - t1
            it = iter(res)
            seqs = [[next(it).sequence for _ in row] for row in raw]
            run.refine = _settings(rcfg)
            run.refine_seconds = [float(r.seconds) for r in res]
        with stage("writing motion files"):
            for row, prow in zip(seqs, paths):
                for s, p in zip(row, prow):
                    s.save(p, force=force)
                    run.files.append(p)
    finally:
        remove_empty_dirs(out, existed)  # only empty folders: undoes a failure before writing
    if metrics:
        with stage("computing metrics"):
            run.metrics = _metrics(run.files, models, hand, mano_dir,
                                   raw=[s for row in raw for s in row] if run.refined else None,
                                   refine_seconds=run.refine_seconds)
        with stage("writing metrics.json"):
            from hoflow.metrics.evaluate import to_json  # strict JSON: NaN -> null
            atomic_write_text(out / "metrics.json", to_json(run.summary()), force=True)
    if view:
        from hoflow.viz import write_viewer
        with stage("writing the viewer page"):
            run.viewer = write_viewer(run.files, out / "index.html", force=True, hand=hand,
                                      mano_dir=mano_dir)
    return run


def _sample(pipe, requests: list, progress: bool | None, **kw) -> list[list]:
    """``pipe.generate_many`` with one tqdm bar over all its unmasking iterations."""
    return _bar(lambda tick: pipe.generate_many(requests, progress=tick, **kw), "generate",
                progress)


def _bar(work, desc: str, progress: bool | None):
    """``work(tick)`` with one tqdm bar on stderr that ``tick(done, total)`` moves (shown when
    ``progress``; None: when stderr is a terminal)."""
    from tqdm.auto import tqdm

    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=None, desc=desc, unit="it", disable=not show)

    def tick(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()
    try:
        return work(tick)
    finally:
        bar.close()


def refine_config(refine):
    """The refinement settings ``refine`` asks for: True -> the defaults, False / None -> None
    (raw output), a :class:`~hoflow.config.RefineConfig` as given, a dict via its strict
    ``from_dict`` (an unknown key is a one-line InputError)."""
    from hoflow.config import RefineConfig   # torch-free, like this module

    if refine is True:
        return RefineConfig()
    if refine is False or refine is None:
        return None
    if isinstance(refine, RefineConfig):
        return refine
    if isinstance(refine, dict):
        return RefineConfig.from_dict(refine)
    raise InputError("refine", None, "True, False, a RefineConfig or a dict of its settings",
                     got=type(refine).__name__)


def _settings(cfg) -> dict:
    """A RefineConfig as the JSON-able dict metrics.json records."""
    return cfg.to_dict()


def _load_hands(sides, hand: str, mano_dir: str | None) -> dict:
    """side -> HandModel for the sides the model generates, loaded before sampling (a bad
    MANO file fails now, not after a minute of sampling)."""
    from hoflow.hands import load_hand
    return {s: load_hand(hand, side=s, mano_dir=mano_dir) for s in sides}


def _metrics(files: list[Path], hands: dict, hand: str, mano_dir: str | None,
             raw: list | None = None, refine_seconds: list[float] | None = None) -> list[dict]:
    """Per-file metrics rows (and one printed line per file); with ``raw`` (the unrefined
    Sequence of each file) the row also holds the raw output's metrics under ``raw`` and its
    refinement time, and the line shows raw -> refined. A file whose metrics fail gets an
    ``error`` entry (and a line on stderr) instead of stopping the run after its motion files
    are written."""
    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator

    ev = SequenceEvaluator(lambda side: hands[side] if side in hands else load_hand(
        hand, side=side, mano_dir=mano_dir))
    rows = []
    for i, f in enumerate(files):
        try:
            r, _ = ev.evaluate(Sequence.load(f))
            r0 = ev.evaluate(raw[i])[0] if raw is not None else None
        except Exception as e:  # noqa: BLE001 - reported per file, the others still count
            msg = f"{type(e).__name__}: {e}" if not isinstance(e, HoflowError) else str(e)
            rows.append({"file": f.name, "error": msg})
            print(f"  {f.name}: metrics failed: {msg}", file=sys.stderr)
            continue
        rows.append({"file": f.name, **_row(r)})
        if r0 is not None:
            rows[-1]["refine_seconds"] = refine_seconds[i] if refine_seconds else None
            rows[-1]["raw"] = _row(r0)
        print(f"  {f.name}: {_line(r, r0)}")
    return rows


def _row(r: dict) -> dict:
    """The metrics.json keys of an evaluator row."""
    return {**{k: r.get(k) for k in METRIC_KEYS[:4]},
            **{k: r[k] for k in METRIC_KEYS[4:] if k in r}}


def _line(r: dict, raw: dict | None = None) -> str:
    """One file's printed metrics; with ``raw``: raw -> refined for each number."""
    def val(k, scale, fmt):
        a = fmt.format(scale * (r.get(k) or 0))
        return a if raw is None else fmt.format(scale * (raw.get(k) or 0)) + " -> " + a
    note = " (approximate)" if r.get("approximate") else ""
    tag = "raw -> refined: " if raw is not None else ""
    return (f"{tag}contact {val('CR', 100, '{:.1f}')} %  penetration {val('ID', 1, '{:.2f}')} "
            f"cm  IV {val('IV', 1, '{:.2f}')} cm^3{note}  Phy {val('Phy', 100, '{:.0f}')} %")
