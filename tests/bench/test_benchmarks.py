"""Benchmark scripts: shared helpers, head-row counts against closed forms, and smoke runs of
the quick modes of sampling and training (quality's quick mode takes minutes: only its table
building is tested here; run it with ``python -m benchmarks.quality --quick``)."""

import json
import math

import pytest
import torch

from benchmarks import common


@pytest.fixture(autouse=True)
def _keep_threads():
    """The quick modes set torch threads to 1; give the next tests their setting back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


# ------------------------------------------------------------------------------ common
def test_fmt_and_table():
    assert common.fmt(None) == "-" and common.fmt(float("nan")) == "-"
    assert common.fmt(0.12345) == "0.123" and common.fmt(12) == "12"
    assert common.fmt(1.5e-5) == "1.50e-05"
    assert common.fmt_flops(2.5e12) == "2.5 T"
    t = common.Table(["a", "b"])
    t.add(["x", 1.0])
    assert str(t).splitlines() == ["| a | b |", "|---|---|", "| x | 1 |"]
    with pytest.raises(ValueError):
        t.add(["only one"])


def test_time_call_counts_and_report(tmp_path):
    calls = []
    t = common.time_call(lambda: calls.append(1), warmup=2, repeats=3)
    assert len(calls) == 5 and t.repeats == 3 and 0 <= t.best <= t.mean
    assert common.matmul_peak(torch.float32, n=64, repeats=1) > 0
    # the size steps up by 2x only while the next call (8x the work) fits the budget
    assert common.matmul_peak_sized(torch.float32, n=64, repeats=1)[1] == 64
    assert common.matmul_peak_sized(torch.float32, n=1024, repeats=1, max_seconds=0)[1] == 256
    assert common.matmul_peak_sized(torch.float32, n=512, repeats=1, max_seconds=1e9)[1] == 512
    text = common.render_report("T", [("S", t)], command="python -m benchmarks.x --quick",
                                machine=common.machine_info())
    assert "Command: `python -m benchmarks.x --quick`" in text and "torch" in text
    p = common.save_report("x", text, tmp_path)
    common.save_report("x", text + "again", tmp_path)          # latest run replaces it
    assert p.read_text().endswith("again") and sorted(f.name for f in tmp_path.iterdir()) == \
        ["x.md"]


# ------------------------------------------------------------------------------ sampling
def test_sampling_head_rows_closed_form():
    from benchmarks.sampling import Bench, make_inputs, parse_args
    from benchmarks.sampler_variants import reference_sample_tokens

    b = Bench(parse_args(["--quick", "--warmup", "0", "--repeats", "1"]), torch.device("cpu"))
    b.peak = {"fp32": 1e9, "bf16": 1e9}
    r = b.run("tiny", T=4, solver="heun", steps=3, precision="fp32")
    L = b.model("tiny").cfg.num_tokens
    assert r["rows"] == L * 2 * (2 * 3)        # each token once, CFG x2, Heun 2 NFE per step
    assert r["out"].tokens.abs().mean() > 0.05  # the perturbed field is not trivial
    # MARDM's reference: every masked token, every iteration, Euler K steps, CFG x2
    T, K = 5, 10
    counts = [max(1, round(math.cos(math.pi / 2 * i / (T - 1)) * L)) for i in range(T)]
    m = b.model("tiny")
    x = make_inputs(m, 1, torch.device("cpu"))
    ref = reference_sample_tokens(m, x.e_text, x.e_bps, iterations=T, solver="euler",
                                  steps=K, noise=x.noise, orders=x.orders)
    assert ref.head_rows == sum(counts) * 2 * K


@pytest.mark.slow
def test_sampling_quick_smoke(tmp_path):
    from benchmarks.sampling import main
    assert main(["--quick", "--warmup", "0", "--results-dir", str(tmp_path)]) == 0
    text = (tmp_path / "sampling_quick.md").read_text()
    for part in ("Command: `python -m benchmarks.sampling --quick", "Machine: CPU:",
                 "Matmul peak", "T sweep", "Solver sweep", "Dtype sweep", "Batch sweep",
                 "Reference comparison", "including decoding", "Levers", "QUICK SMOKE RUN"):
        assert part in text, part


# ------------------------------------------------------------------------------ training
@pytest.mark.slow
def test_training_quick_smoke(tmp_path):
    from benchmarks.training import main
    assert main(["--quick", "--steps", "1", "--results-dir", str(tmp_path)]) == 0
    text = (tmp_path / "training_quick.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| Inter-VAE") or
            ln.startswith("| flow")]
    assert len(rows) == 5                       # VAE fp32 x2 groupings, VAE bf16, flow x2
    assert any("per frame" in r for r in rows)


# ------------------------------------------------------------------------------ quality
def test_quality_tables(tmp_path):
    from benchmarks.quality import paper_table, vae_table

    rep = {"datasets": {"all": {"num_sequences": 3, "IV_r": 1.5, "IV_l": 0.5, "ID_r": 0.2,
                                "CR_r": 0.05, "IVU": 0.3, "Phy": 0.25, "SD_rms": 0.01,
                                "SD_squared": 0.002}}}
    p = tmp_path / "e.json"
    p.write_text(json.dumps(rep))
    t = str(paper_table({"R4": {"exact": p, "latenthoi": p},
                         "R1 (pose space)": {"exact": "R1: not available (x)",
                                             "latenthoi": "R1: not available (x)"}}))
    lines = t.splitlines()
    assert lines[2] == ("| R4 | exact | 3 | 1.5 / 0.5 | 0.2 | 5 | 0.3 | 25 | 0.01 | 0.002 |")
    assert "R1: not available (x)" in lines[4]
    v = tmp_path / "v.json"
    v.write_text(json.dumps({"E_j_mm": 12.5, "E_v_mm": 13.0, "E_o_mm": 4.0,
                             "CD_o_cm2": 0.5, "items": 7}))
    assert str(vae_table(v)).splitlines()[2] == "| 12.5 | 13 | 4 | 0.5 | 7 |"


def test_quality_runner_reports_reused_steps_with_their_recorded_time(tmp_path):
    import os

    from benchmarks.quality import Runner, StepFailed

    first = Runner(tmp_path, reuse=False, env=dict(os.environ))
    first.step("cli_help", ["--help"])           # a real (fast) hoflow call
    recorded = json.loads((tmp_path / "logs" / "times.json").read_text())["cli_help"]
    assert recorded == round(first.times[0][1], 2) and recorded > 0
    with pytest.raises(StepFailed, match="bad_step"):
        first.step("bad_step", ["no-such-command"])
    assert "bad_step" not in json.loads((tmp_path / "logs" / "times.json").read_text())

    again = Runner(tmp_path, reuse=True, env=dict(os.environ))
    again.step("cli_help", ["--help"], done=tmp_path / "logs")   # output exists: reused
    again.step("never_ran", ["--help"], done=tmp_path / "logs")
    assert again.times[0] == ("cli_help", recorded, "reused (its time when it ran)")
    assert again.times[1] == ("never_ran", None, "reused")
    assert again.total_seconds() is None                          # one time unknown
