"""Training from scratch is reproducible: the same command and --seed give bit-identical
weights (model and EMA) for every trainer, a different seed does not, and a resumed run of
the real trainers equals the uninterrupted one."""

from pathlib import Path

import pytest
import torch

from _tiny_store import tiny_train_config, write_tiny_store  # noqa: E402


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny store with VAE latent tokens and pose tokens, and a 2-step VAE run."""
    from hoflow.training.pose_tokens import encode_pose_store
    from hoflow.training.vae import encode_store, load_vae, train_vae

    root = tmp_path_factory.mktemp("repro")
    data = write_tiny_store(root / "store")
    train_vae(data, root / "vae", "tiny", train=tiny_train_config(), progress=False)
    encode_store(load_vae(root / "vae" / "last.pt"), data, progress=False)
    encode_pose_store(data, progress=False)
    return root


def _differing(a: torch.nn.Module | dict, b: torch.nn.Module | dict) -> list[str]:
    sa = a.state_dict() if isinstance(a, torch.nn.Module) else a
    sb = b.state_dict() if isinstance(b, torch.nn.Module) else b
    assert sa.keys() == sb.keys()
    return [k for k in sa if not torch.equal(sa[k], sb[k])]


def _train(kind: str, runs: Path, out: str, seed: int = 0, **kw):
    from hoflow.training.flow import train_flow
    from hoflow.training.vae import train_vae

    cfg = tiny_train_config(seed=seed, **kw.pop("train", {}))
    if kind == "vae":
        return train_vae(runs / "store", runs / out, "tiny", train=cfg, progress=False, **kw)
    vae = None if kind == "pose" else runs / "vae" / "last.pt"
    return train_flow(runs / "store", vae, runs / out, "tiny", train=cfg, progress=False,
                      overrides={"variant": kind}, **kw)


@pytest.mark.parametrize("kind", ["vae", "mar", "parallel", "pose"])
def test_same_seed_same_weights(runs, kind):
    a = _train(kind, runs, f"{kind}_a")
    b = _train(kind, runs, f"{kind}_b")
    assert _differing(a.model, b.model) == []
    assert _differing(a.ema.shadow, b.ema.shadow) == []
    c = _train(kind, runs, f"{kind}_c", seed=1)
    # another seed starts elsewhere: nearly every weight tensor differs (the test can fail)
    assert len(_differing(a.model, c.model)) > len(a.model.state_dict()) // 2


@pytest.mark.parametrize("kind", ["vae", "mar"])
def test_interrupted_real_run_resumes_bit_exactly(runs, kind, monkeypatch, capsys):
    from hoflow.training.loop import Trainer

    steps = {"max_steps": 4, "ckpt_every": 2}
    full = _train(kind, runs, f"{kind}_full", train=steps)
    real_step = Trainer.train_step

    def interrupted(self, step):   # Ctrl-C during step 3 (the last checkpoint is step 2)
        if step == 3:
            raise KeyboardInterrupt
        return real_step(self, step)
    monkeypatch.setattr(Trainer, "train_step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _train(kind, runs, f"{kind}_part", train=steps)
    monkeypatch.setattr(Trainer, "train_step", real_step)
    capsys.readouterr()
    resumed = _train(kind, runs, f"{kind}_part", train=steps, resume=True)
    assert "note" not in capsys.readouterr().err      # same settings: nothing to say
    assert resumed.state.step == 4
    assert _differing(full.model, resumed.model) == []
    assert _differing(full.ema.shadow, resumed.ema.shadow) == []
    so, ro = full.opt.state_dict()["state"], resumed.opt.state_dict()["state"]
    assert all(torch.equal(so[i][k], ro[i][k]) for i in so for k in so[i])
    log = (runs / f"{kind}_part" / "log.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in log[1:]] == [1, 2, 3, 4]   # each step logged once
