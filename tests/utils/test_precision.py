"""Precision by measurement (hoflow.utils.precision): decisions from flags, probe and cache."""

import json

import pytest
import torch

from hoflow.errors import InputError
from hoflow.utils import precision as P


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HOFLOW_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(P.ENV_VAR, raising=False)     # the suite pins 'auto' to fp32
    return tmp_path / "precision.json"


def _fake_probe(monkeypatch, fp32, bf16):
    calls = []

    def probe(dtype, *a, **k):
        calls.append(dtype)
        return {torch.float32: fp32, torch.bfloat16: bf16}[dtype]
    monkeypatch.setattr(P, "probe_matmul", probe)
    return calls


def test_user_choice_wins_and_bad_value_is_one_line(cache):
    assert P.resolve_precision("fp32").precision == "fp32"
    assert P.resolve_precision("bf16", flags=frozenset()).precision == "bf16"
    with pytest.raises(InputError, match="--precision"):
        P.resolve_precision("int4")


@pytest.mark.parametrize("flag", ["amx_bf16", "avx512_bf16"])
def test_bf16_cpu_flags_pick_bf16_without_probing(cache, monkeypatch, flag):
    calls = _fake_probe(monkeypatch, 100.0, 1.0)      # the probe would say fp32
    c = P.resolve_precision("auto", flags=frozenset({"avx2", flag}))
    assert c.precision == "bf16" and flag in c.reason and calls == []


def test_probe_decides_without_flags_and_is_cached(cache, monkeypatch):
    # bf16 at 16.7 vs fp32 75.8 GFLOP/s (the AVX-512 Xeon without AMX): fp32
    calls = _fake_probe(monkeypatch, 75.8, 16.7)
    c = P.resolve_precision("auto", flags=frozenset({"avx512f"}))
    assert c.precision == "fp32" and c.fp32_gflops == 75.8 and len(calls) == 2
    again = P.resolve_precision("auto", flags=frozenset({"avx512f"}))
    assert again == c and len(calls) == 2             # the cached answer, no second probe
    assert next(iter(json.loads(cache.read_text()).values()))["precision"] == "fp32"


def test_probe_picks_bf16_only_when_clearly_faster(cache, monkeypatch):
    _fake_probe(monkeypatch, 100.0, 110.0)            # 1.1x: not worth it
    assert P.resolve_precision("auto", flags=frozenset(), use_cache=False).precision == "fp32"
    _fake_probe(monkeypatch, 100.0, 300.0)
    assert P.resolve_precision("auto", flags=frozenset(), use_cache=False).precision == "bf16"


def test_unreadable_cache_is_rewritten(cache, monkeypatch):
    cache.write_text("{not json")
    _fake_probe(monkeypatch, 50.0, 10.0)
    assert P.resolve_precision("auto", flags=frozenset()).precision == "fp32"
    json.loads(cache.read_text())                      # valid again


def test_probe_measures_flops_of_the_shape():
    # the probe's GFLOP/s is 2 m k n / seconds: a larger shape takes proportionally longer,
    # so the rate is positive and finite for both dtypes on any CPU
    for dt in (torch.float32, torch.bfloat16):
        r = P.probe_matmul(dt, shape=(4, 64, 64), min_seconds=0.001)
        assert 0 < r < 1e6


def test_environment_pins_auto_but_not_an_explicit_choice(cache, monkeypatch):
    calls = _fake_probe(monkeypatch, 10.0, 100.0)      # the probe would say bf16
    monkeypatch.setenv(P.ENV_VAR, "fp32")
    c = P.resolve_precision("auto", flags=frozenset())
    assert (c.precision, calls) == ("fp32", []) and P.ENV_VAR in c.reason
    assert P.resolve_precision("bf16").precision == "bf16"     # the user's choice still wins
    monkeypatch.setenv(P.ENV_VAR, "int4")
    with pytest.raises(InputError, match=P.ENV_VAR):
        P.resolve_precision("auto")
