"""Every real mesh through ``hoflow generate --num-samples 1`` (metrics on), then ``hoflow
evaluate`` on each motion file written: does it work, how long, which IV path, what was
repaired.

    python -m benchmarks.meshes [--quick] [--data ../shared/data] [--work DIR] [--no-large]

Meshes: the 100 OakInk PLY (``oakink_novel/**/*.ply``) and 30 GraspXL OBJ
(``graspxl_example/object_dataset/**/*.obj``) of ``--data``, plus (unless ``--no-large``) a
synthetic 327,680-face sphere (icosphere, 7 subdivisions, 5 cm radius: the size the issue
timed at 147 s). Both datasets are in metres (``shared/reference/datasets.md`` §5.2, §6.1),
so no ``--scale`` is passed; a dataset whose meshes the loader flags as millimetres would get
``--scale 0.001``, as ``hoflow generate`` asks a user to do.

As a user would run it, in-process through :func:`hoflow.cli.main`: per dataset, ONE
``generate --prompts rows.csv --num-samples 1 --no-view`` (a single model load and one
batched sampling run for all its meshes; prompts '<first action> the <category>' for
OakInk, 'lift the object' for GraspXL), then one ``evaluate FILE --out FILE.json`` per motion
file (its wall time is the table's 'eval s': the metrics of that mesh: repair, distance
structures, per-frame volumes).

Table columns: mesh, vertices, faces, watertight (every edge in two faces, as loaded),
manifold (manifold3d accepts the mesh as loaded), repairs (from the evaluation), IV path
(``IV_method``), approx (``approximate``), eval seconds, CR (%), ID (cm), IV (cm^3), Phy (%),
status (ok, or the failure: a non-zero exit, or an ``error`` row in generate's metrics.json).
Saves ``benchmarks/results/meshes.md`` (``--quick``: ``meshes_quick.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

from benchmarks.common import Table, command_line, fmt, machine_info, render_report, save_report

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
OAKINK_ACTIONS = {   # LatentHOI's obj_to_action, first action per category (datasets.md §5.2)
    "binoculars": "see", "bowl": "drink", "camera": "takepicture", "can": "inspect",
    "drill": "pass", "eyeglasses": "clean", "flashlight": "on", "fryingpan": "cook",
    "gamecontroller": "play", "hammers": "use", "headphones": "use", "knife": "chop",
    "lightbulb": "pass", "mouse": "use", "mug": "drink", "phone": "call", "teapot": "pour",
    "toothbrush": "brush", "waterbottle": "open", "wineglass": "drink"}


def oakink_prompt(path: Path) -> str:
    cat = path.stem.split("_")[0]
    return f"{OAKINK_ACTIONS.get(cat, 'lift')} the {cat}"


DATASETS = {   # name -> (glob under --data, prompt for a mesh path)
    "oakink": ("oakink_novel/**/*.ply", oakink_prompt),
    "graspxl": ("graspxl_example/object_dataset/**/*.obj", lambda p: "lift the object"),
}


def mesh_facts(path: Path) -> dict:
    """Vertices, faces, watertight and manifold3d acceptance of a mesh as loaded."""
    from hoflow.geometry.mesh import load_mesh, watertight_report
    from hoflow.geometry.solid import to_manifold

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = load_mesh(path)
    return {"vertices": len(m.vertices), "faces": len(m.faces),
            "watertight": watertight_report(m.vertices, m.faces).watertight,
            "manifold": to_manifold(m.vertices, m.faces, allow_negative=True) is not None,
            "millimetres": m.likely_millimetres}


def large_sphere(work: Path) -> Path:
    import trimesh

    p = work / "large_sphere_327680.ply"
    if not p.exists():
        trimesh.creation.icosphere(subdivisions=7, radius=0.05).export(p)
    return p


def run_cli(argv: list[str]) -> tuple[int, str, float]:
    """(exit code, captured stdout+stderr, seconds) of ``hoflow ARGV`` in this process."""
    from hoflow.cli import main

    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            rc = main(argv)
        except SystemExit as e:   # argparse errors
            rc = e.code if isinstance(e.code, int) else 1
    return int(rc or 0), buf.getvalue(), time.perf_counter() - t0


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return (lines[-1] if lines else "no output")[:200]


def run_dataset(name: str, meshes: list[Path], prompt, work: Path) -> tuple[list[dict], dict]:
    """Generate (one CLI call) and evaluate (one per file) every mesh of a dataset."""
    rows = [{"dataset": name, "mesh": p.name, "path": p, **mesh_facts(p)} for p in meshes]
    scale = 0.001 if any(r["millimetres"] for r in rows) else None
    out = work / name
    csv_path = work / f"{name}.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["text", "mesh"])
        w.writerows([prompt(p), str(p)] for p in meshes)
    argv = ["generate", "--prompts", str(csv_path), "--num-samples", "1", "--out", str(out),
            "--force", "--no-view", "--seed", "0"] + (["--scale", str(scale)] if scale else [])
    rc, log, secs = run_cli(argv)
    info = {"generate_seconds": secs, "scale": scale, "generate_rc": rc}
    summary = {}
    if (out / "metrics.json").is_file():
        summary = json.loads((out / "metrics.json").read_text())
    files = [Path(f) for f in summary.get("files", [])]
    metric_rows = summary.get("metrics", [])
    if rc != 0 or len(files) != len(meshes):
        for r in rows:
            r["status"] = f"generate exit {rc}: {_last_line(log)}"
        return rows, info
    for r, f, m in zip(rows, files, metric_rows + [{}] * len(files)):
        r["file"] = f
        if "error" in m:
            r["status"] = f"generate metrics: {m['error'][:200]}"
            continue
        js = f.with_suffix(".eval.json")
        erc, elog, esecs = run_cli(["evaluate", str(f), "--out", str(js), "--force",
                                    "--no-progress"])
        r["eval_seconds"] = esecs
        if erc != 0 or not js.is_file():
            r["status"] = f"evaluate exit {erc}: {_last_line(elog)}"
            continue
        seq = json.loads(js.read_text())["sequences"][0]
        r.update({k: seq.get(k) for k in ("CR", "ID", "IV", "Phy", "IV_method", "approximate",
                                         "mesh_repairs")})
        missing = [k for k in ("IV_method", "approximate", "mesh_repairs") if k not in seq]
        gen_keys = [k for k in ("IV_method", "approximate", "mesh_repairs") if k not in m]
        r["status"] = ("ok" if not missing else f"evaluate row lacks {missing}") + \
            (f" (metrics.json lacks {gen_keys})" if gen_keys else "")
    return rows, info


def _pct(x):
    return None if x is None else 100 * x


def tables(rows: list[dict]) -> tuple[Table, Table]:
    t = Table(["mesh", "V", "F", "watertight", "manifold", "repairs", "IV path", "approx",
               "eval s", "CR %", "ID cm", "IV cm^3", "Phy %", "status"])
    for r in rows:
        rep = r.get("mesh_repairs")
        t.add([f"{r['dataset']}/{r['mesh'][:24]}", r["vertices"], r["faces"], r["watertight"],
               r["manifold"], "-" if rep is None else ("; ".join(rep) or "none"),
               r.get("IV_method") or "-", r.get("approximate"), r.get("eval_seconds"),
               _pct(r.get("CR")), r.get("ID"), r.get("IV"), _pct(r.get("Phy")),
               r.get("status", "not run")])
    s = Table(["dataset", "meshes", "ok", "failed", "watertight", "manifold (as loaded)",
               "repaired", "approximate", "IV paths", "eval s (total / max)"])
    for ds in sorted({r["dataset"] for r in rows}):
        d = [r for r in rows if r["dataset"] == ds]
        ok = [r for r in d if r.get("status") == "ok"]
        paths = Counter(r.get("IV_method") for r in ok)
        es = [r.get("eval_seconds") or 0.0 for r in d]
        s.add([ds, len(d), len(ok), len(d) - len(ok), sum(r["watertight"] for r in d),
               sum(r["manifold"] for r in d), sum(bool(r.get("mesh_repairs")) for r in ok),
               sum(bool(r.get("approximate")) for r in ok),
               ", ".join(f"{k} {v}" for k, v in sorted(paths.items())),
               f"{fmt(sum(es))} / {fmt(max(es))}"])
    return s, t


def select(data: Path, quick: bool) -> dict[str, list[Path]]:
    out = {}
    for name, (pattern, _) in DATASETS.items():
        paths = sorted(p for p in data.glob(pattern) if "__MACOSX" not in p.parts)
        if quick and paths:   # the first two and the largest (by file size)
            paths = sorted(set(paths[:2] + [max(paths, key=lambda p: p.stat().st_size)]))
        out[name] = paths
    return out


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="the shared data folder")
    ap.add_argument("--quick", action="store_true",
                    help="3 meshes per dataset (the first two and the largest) + the sphere")
    ap.add_argument("--no-large", action="store_true", help="skip the 327,680-face sphere")
    ap.add_argument("--work", default=None, help="keep outputs here (default: a temp dir)")
    ap.add_argument("--out", default=None, help="results file (default benchmarks/results/"
                    "meshes.md, meshes_quick.md with --quick)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    data = Path(args.data)
    chosen = select(data, args.quick)
    if not any(chosen.values()):
        print(f"no meshes under {data}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="hoflow_meshes_") as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        runs = [(n, p, DATASETS[n][1]) for n, p in chosen.items() if p]
        if not args.no_large:
            runs.append(("large", [large_sphere(work)], lambda p: "lift the ball"))
        rows, notes, t0 = [], [], time.perf_counter()
        for name, paths, prompt in runs:
            print(f"{name}: {len(paths)} meshes ...", flush=True)
            r, info = run_dataset(name, paths, prompt, work)
            rows += r
            notes.append(f"{name}: generate (one call, {len(paths)} meshes, model load and "
                         f"metrics included) {info['generate_seconds']:.1f} s; --scale "
                         f"{info['scale'] or 'not passed (metres)'}")
        total = time.perf_counter() - t0
    n_ok = sum(r.get("status") == "ok" for r in rows)
    real = [r for r in rows if r["dataset"] != "large"]
    notes.insert(0, f"{sum(r.get('status') == 'ok' for r in real)} of {len(real)} real meshes "
                    f"ok ({n_ok} of {len(rows)} with the synthetic sphere); total "
                    f"{total:.0f} s")
    notes.append("watertight: every edge shared by exactly two faces, as loaded (vertices "
                 "merged by position); manifold: manifold3d accepts the mesh as loaded "
                 "(volume sign not checked). Repairs and IV path come from the evaluation "
                 "(the repaired mesh); 'approx' is True when IV came from the proxy/voxel "
                 "fallback or the mesh is not a closed solid after repair.")
    notes.append("Before this benchmark's fixes (issue 13): 90 of 106 real meshes crashed in "
                 "the metrics (ManifoldError), and the 327,680-face mesh took 147 s.")
    summary, table = tables(rows)
    text = render_report("Real meshes through generate + evaluate",
                         [("Summary", summary), ("Per mesh", table)],
                         command=command_line(["meshes"] + list(argv if argv is not None
                                                                else sys.argv[1:])),
                         machine=machine_info(), notes=notes)
    print(text)
    name = "meshes_quick" if args.quick and args.out is None else "meshes"
    if args.out:
        out = Path(args.out)
        save_report(out.stem, text, out.parent)
    else:
        save_report(name, text)
    return 0 if n_ok == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
