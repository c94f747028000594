import math
import os
import subprocess
import sys

import pytest
import torch

from hoflow.errors import InputError, OutputExistsError
from hoflow.checkpoints import load_checkpoint, save_checkpoint
from hoflow.training.distributed import GlobalBatchSampler
from hoflow.training.optim import EMA, warmup_cosine
from _paths import TESTS

from _toy_training import make_trainer  # noqa: E402


def test_warmup_cosine_closed_form():
    kw = dict(base_lr=2e-4, min_lr=2e-5, warmup=10, total=110)
    assert warmup_cosine(0, **kw) == pytest.approx(2e-5)
    assert warmup_cosine(9, **kw) == pytest.approx(2e-4)
    assert warmup_cosine(10, **kw) == pytest.approx(2e-4)
    mid = 2e-5 + 0.5 * (2e-4 - 2e-5) * (1 + math.cos(math.pi * 0.5))
    assert warmup_cosine(60, **kw) == pytest.approx(mid)
    assert warmup_cosine(110, **kw) == pytest.approx(2e-5)
    lrs = [warmup_cosine(s, **kw) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))


def test_ema_matches_recurrence():
    m = torch.nn.Linear(2, 1, bias=False)
    ema = EMA(m, decay=0.5, warmup=False)
    w0 = m.weight.detach().clone()
    with torch.no_grad():
        m.weight.fill_(1.0)
    ema.update(m)
    torch.testing.assert_close(ema.shadow["weight"], 0.5 * w0 + 0.5)
    e2 = EMA(m, decay=0.9999)
    assert e2.current_decay() == pytest.approx(0.1)  # (1+0)/(10+0) warm-up


def test_sampler_ranks_union_equals_single_process():
    single = GlobalBatchSampler(50, 8, 0, 1, seed=3)
    ranks = [GlobalBatchSampler(50, 8, r, 2, seed=3) for r in range(2)]
    for step in range(20):  # crosses epoch boundaries (50 is not a multiple of 8)
        union = sorted(sum((r.indices(step).tolist() for r in ranks), []))
        assert union == sorted(single.indices(step).tolist())
        assert len(set(ranks[0].indices(step)) & set(ranks[1].indices(step))) == 0
    seen = sorted(sum((single.indices(s).tolist() for s in range(7)), [])[:50])
    assert seen == list(range(50))  # first epoch is a permutation


def test_loss_decreases(tmp_path):
    t = make_trainer(tmp_path / "a", steps=40)
    st = t.fit()
    first = sum(h["mse"] for h in st.history[:5]) / 5
    last = sum(h["mse"] for h in st.history[-5:]) / 5
    assert last < 0.5 * first
    assert (tmp_path / "a" / "log.csv").read_text().count("\n") == 41


def test_killed_and_resumed_run_equals_uninterrupted(tmp_path):
    full = make_trainer(tmp_path / "full")
    full.fit()
    part = make_trainer(tmp_path / "part")
    part.fit(until_step=13)          # "killed" at step 13; last checkpoint is step 10
    assert load_checkpoint(tmp_path / "part" / "last.pt")["step"] == 10
    resumed = make_trainer(tmp_path / "part", resume=True)
    assert resumed.state.step == 10
    resumed.fit()
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k
    for k, v in full.ema.shadow.items():
        assert torch.equal(v, resumed.ema.shadow[k]), k


def test_refuses_to_overwrite_a_run(tmp_path):
    make_trainer(tmp_path / "r", steps=5).fit()
    with pytest.raises(OutputExistsError):
        make_trainer(tmp_path / "r", steps=5)


def test_checkpoint_never_unpickles_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    bad = tmp_path / "bad.pt"
    torch.save({"format": "hoflow-checkpoint", "evil": Evil()}, bad)
    with pytest.raises(InputError, match="weights_only"):
        load_checkpoint(bad)
    ok = tmp_path / "ok.pt"
    save_checkpoint(ok, {"kind": "toy", "config": {"a": 1}, "model": {"w": torch.ones(2)}})
    data = torch.load(ok, weights_only=False)
    data["format_version"] = 99
    torch.save(data, ok)
    with pytest.raises(InputError, match="format 99"):
        load_checkpoint(ok)


@pytest.mark.ddp
@pytest.mark.slow
def test_ddp_two_ranks_match_single_process(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    root = TESTS
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(root / "_toy_training.py"), str(tmp_path / "ddp")]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    w0 = torch.load(tmp_path / "ddp" / "rank0.pt")
    w1 = torch.load(tmp_path / "ddp" / "rank1.pt")
    single = make_trainer(tmp_path / "single", steps=6, batch=16, dropout=0.0)
    single.fit()
    for k, v in single.model.state_dict().items():
        assert torch.equal(w0[k], w1[k]), k                # ranks bit-identical
        torch.testing.assert_close(w0[k], v, rtol=1e-5, atol=1e-6)  # = single process


def test_keep_every_keeps_step_snapshots(tmp_path):
    # --keep-every N: step_NNNNNNN.pt at every multiple of N, each the state at that step
    from hoflow.checkpoints import RunCheckpoint
    t = make_trainer(tmp_path / "run", steps=12, keep_every=4)
    t.fit()
    kept = sorted(p.name for p in (tmp_path / "run").glob("step_*.pt"))
    assert kept == ["step_0000004.pt", "step_0000008.pt", "step_0000012.pt"]
    assert RunCheckpoint.from_file(tmp_path / "run" / "step_0000008.pt").step == 8
    last = RunCheckpoint.from_file(tmp_path / "run" / "last.pt")
    twelve = RunCheckpoint.from_file(tmp_path / "run" / "step_0000012.pt")
    assert all(torch.equal(last.model[k], twelve.model[k]) for k in last.model)


def test_init_may_lack_only_the_named_new_parts(tmp_path):
    # a fine-tune may add a head the pre-trained model lacked (the hand-presence head when a
    # right-only run initialises a mixed-hands run): only prefixes named in init_new may be
    # missing from the --init checkpoint; the rest must match exactly
    from _toy_training import ToyData, toy_loss, toy_model

    from hoflow.checkpoints import RunCheckpoint
    from hoflow.errors import InputError
    from hoflow.training import TrainConfig, Trainer

    class WithHead(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body, self.presence = toy_model(0.0), torch.nn.Linear(3, 2)

        def forward(self, x):
            return self.body(x)

    torch.manual_seed(7)
    pre = toy_model(0.0)
    for p in pre.parameters():
        torch.nn.init.normal_(p)
    path = RunCheckpoint(kind="toy", config={"name": "toy"},
                         model={f"body.{k}": v for k, v in pre.state_dict().items()}
                         ).save(tmp_path / "pre.pt")
    cfg = TrainConfig(max_steps=1, batch_size=4, device="cpu", warmup_steps=0)
    with pytest.raises(InputError, match="missing"):
        Trainer(WithHead(), toy_loss, ToyData(), cfg, tmp_path / "a", kind="toy",
                model_config={"name": "toy"}, init=path, progress=False)
    t = Trainer(WithHead(), toy_loss, ToyData(), cfg, tmp_path / "b", kind="toy",
                model_config={"name": "toy"}, init=path, progress=False,
                init_new=("presence.",))
    for k, v in pre.state_dict().items():
        assert torch.equal(t.model.body.state_dict()[k], v)
