"""hoflow.checkpoints: the typed views read every checkpoint the old code wrote (flow runs,
pipeline bundles, VAE runs, the bundled model), write files ``torch.load(weights_only=True)``
reads, and round-trip."""

from __future__ import annotations

import dataclasses
import pickle

import pytest
import torch


from hoflow.checkpoints import (CHECKPOINT_FORMAT, GeneratorCheckpoint, RunCheckpoint,
                                VAECheckpoint, load_checkpoint, save_checkpoint)
from hoflow.config import FlowConfig, get_flow_config, get_vae_config
from hoflow.errors import InputError
from hoflow.models.flow.mar import FlowModel
from hoflow.models.vae import build_vae
from hoflow.pipeline import bundled_checkpoint
from hoflow.training.bundle import bundle

ENVELOPE = {"format": CHECKPOINT_FORMAT, "format_version": 1, "hoflow_version": "0.1.0"}


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    vae_cfg, flow_cfg = get_vae_config("tiny"), get_flow_config("tiny", token_dim=32)
    return vae_cfg, build_vae(vae_cfg).state_dict(), flow_cfg, FlowModel(flow_cfg).state_dict()


def _old_flow_run(models, with_vae=True) -> dict:
    """A flow run checkpoint exactly as the Trainer and train_flow wrote it before."""
    vae_cfg, vae_sd, flow_cfg, flow_sd = models
    ema = {k: v + 1 for k, v in flow_sd.items()}
    extra = {"data": "store", "vae_checkpoint": "store/vae/last.pt"}
    if with_vae:
        extra["vae_state"] = vae_sd
    return {**ENVELOPE, "kind": "flow",
            "config": {"flow": flow_cfg.to_dict(), "token_mean": [0.5] * 32,
                       "token_std": [2.0] * 32,
                       "vae": {"vae": vae_cfg.to_dict(), "hand": "builtin"} if with_vae
                       else None, "hands": ["right"], "fps": 20.0, "frames": 32},
            "train_config": {"max_steps": 4, "lr": 1e-4}, "model": flow_sd, "ema": ema,
            "ema_state": {"decay": 0.9999, "num_updates": 4}, "optimizer": {"state": {}},
            "step": 4, "world_size": 1, "rng": [], "extra": extra}


def _old_bundle(ck: dict, source: str) -> dict:
    """The pipeline checkpoint the old training/bundle.py made of flow run ``ck``."""
    half = {k: v.half() if v.is_floating_point() else v for k, v in ck["ema"].items()}
    vae = ck["extra"]["vae_state"]
    return {**ENVELOPE, "kind": "pipeline", "config": ck["config"], "model": half,
            "step": ck["step"], "extra": {
                "vae_state": {k: v.half() if v.is_floating_point() else v
                              for k, v in vae.items()}, "source": source, "card": {}}}


def _same_state(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k


def test_old_flow_run_loads_as_generator(models, tmp_path):
    old = _old_flow_run(models)
    torch.save(old, tmp_path / "last.pt")
    gen = GeneratorCheckpoint.from_file(tmp_path / "last.pt")
    assert gen.kind == "flow" and gen.step == 4 and gen.hands == ["right"] and gen.fps == 20.0
    assert gen.flow_config == models[2] and gen.vae.config == models[0]
    assert gen.hand == "builtin" and gen.token_mean == [0.5] * 32 and gen.frames == 32
    _same_state(gen.flow_weights, old["ema"])                  # EMA preferred
    _same_state(GeneratorCheckpoint.from_file(tmp_path / "last.pt", use_ema=False)
                .flow_weights, old["model"])
    _same_state(gen.vae.weights, old["extra"]["vae_state"])
    assert gen.config_dict() == old["config"]                   # written back unchanged
    run = RunCheckpoint.from_file(tmp_path / "last.pt")
    assert run.optimizer == old["optimizer"] and run.extra["data"] == "store"


def test_old_pose_token_run_has_no_vae(models, tmp_path):
    torch.save(_old_flow_run(models, with_vae=False), tmp_path / "r1.pt")
    gen = GeneratorCheckpoint.from_file(tmp_path / "r1.pt")
    assert gen.vae is None and gen.hand == "builtin"
    assert gen.run_extra(data="x") == {"data": "x"}


def test_old_pipeline_bundle_loads_and_bundle_writes_the_old_layout(models, tmp_path):
    run = _old_flow_run(models)
    torch.save(run, tmp_path / "last.pt")
    old = _old_bundle(run, str(tmp_path / "last.pt"))
    torch.save(old, tmp_path / "old.pt")
    gen = GeneratorCheckpoint.from_file(tmp_path / "old.pt")
    assert gen.kind == "pipeline" and gen.source == str(tmp_path / "last.pt") and gen.step == 4
    _same_state(gen.flow_weights, old["model"])
    _same_state(gen.vae.weights, old["extra"]["vae_state"])
    # the new bundle() writes what the old one did, key for key
    new = torch.load(bundle(tmp_path / "last.pt", tmp_path / "new.pt"), weights_only=True)
    assert list(new) == list(old) and list(new["extra"]) == list(old["extra"])
    assert new["config"] == old["config"] and new["step"] == old["step"]
    assert new["extra"]["source"] == old["extra"]["source"] and new["extra"]["card"] == {}
    _same_state(new["model"], old["model"])
    _same_state(new["extra"]["vae_state"], old["extra"]["vae_state"])
    with pytest.raises(InputError, match="'flow'"):   # a bundle is not bundled again
        bundle(tmp_path / "new.pt", tmp_path / "again.pt")


def test_old_vae_run_loads(models, tmp_path):
    vae_cfg, vae_sd = models[:2]
    old = {**ENVELOPE, "kind": "vae", "config": {"vae": vae_cfg.to_dict(), "hand": "builtin"},
           "model": vae_sd, "ema": {k: v * 2 for k, v in vae_sd.items()}, "step": 3,
           "extra": {"data": "store"}}
    torch.save(old, tmp_path / "vae.pt")
    ck = VAECheckpoint.from_file(tmp_path / "vae.pt")
    assert ck.config == vae_cfg and ck.hand == "builtin"
    _same_state(ck.weights, old["ema"])
    assert ck.config_dict() == old["config"]
    with pytest.raises(InputError, match="cannot generate"):
        GeneratorCheckpoint.from_file(tmp_path / "vae.pt")
    torch.save(_old_flow_run(models), tmp_path / "flow.pt")
    with pytest.raises(InputError, match="'vae' checkpoint"):
        VAECheckpoint.from_file(tmp_path / "flow.pt")


def test_generator_round_trip_is_weights_only(models, tmp_path):
    vae_cfg, vae_sd, flow_cfg, flow_sd = models
    gen = GeneratorCheckpoint(flow_config=flow_cfg, flow_weights=flow_sd,
                              token_mean=[0.0] * 32, token_std=[1.0] * 32,
                              vae=VAECheckpoint(vae_cfg, "builtin", vae_sd),
                              hands=["right", "left"], fps=30.0, frames=32, step=7,
                              source="runs/flow/last.pt", card={"license": "MIT"})
    path = gen.save(tmp_path / "g.pt")
    raw = torch.load(path, weights_only=True)          # no code runs loading it
    assert raw["kind"] == "pipeline" and raw["format"] == CHECKPOINT_FORMAT
    back = GeneratorCheckpoint.from_file(path)
    assert dataclasses.replace(back, flow_weights={}, vae=None) == dataclasses.replace(
        gen, flow_weights={}, vae=None)
    _same_state(back.flow_weights, flow_sd)
    _same_state(back.vae.weights, vae_sd)
    half = GeneratorCheckpoint.from_file(gen.save(tmp_path / "h.pt", half=True))
    assert all(v.dtype == torch.float16 for v in half.flow_weights.values()
               if v.is_floating_point())
    light = back.without_weights()
    assert light.flow_weights == {} and light.vae.weights is None and light.hand == "builtin"


def test_bundled_checkpoint_equals_a_raw_load():
    path = bundled_checkpoint("small")
    raw = torch.load(path, map_location="cpu", weights_only=True)
    gen = GeneratorCheckpoint.from_file(path)
    conf = gen.config_dict()
    assert gen.kind == "pipeline" and set(conf) == set(raw["config"])
    assert {k: v for k, v in conf.items() if k not in ("flow", "vae")} == \
        {k: v for k, v in raw["config"].items() if k not in ("flow", "vae")}
    # VAE config: the stored keys unchanged; keys added since at the values of the model the
    # checkpoint was trained as (issue 18: ablation switches on, padded frames masked)
    vae, raw_vae = conf["vae"]["vae"], raw["config"]["vae"]["vae"]
    assert conf["vae"]["hand"] == raw["config"]["vae"]["hand"]
    assert {k: vae[k] for k in raw_vae if k != "loss"} == {k: v for k, v in raw_vae.items()
                                                            if k != "loss"}
    assert {k: vae["loss"][k] for k in raw_vae["loss"]} == raw_vae["loss"]
    added = {k: True for k in ("object_kinematics", "hand_kinematics", "separate_latents")}
    assert {k: vae[k] for k in set(vae) - set(raw_vae)} == {
        k: v for k, v in added.items() if k not in raw_vae}
    assert {k: vae["loss"][k] for k in set(vae["loss"]) - set(raw_vae["loss"])} == (
        {} if "pad_loss" in raw_vae["loss"] else {"pad_loss": "mask"})
    # flow config: the stored keys unchanged; keys added since load at their legacy defaults
    flow = conf["flow"]
    assert {k: flow[k] for k in raw["config"]["flow"]} == raw["config"]["flow"]
    legacy = FlowConfig().to_dict()
    assert {k: flow[k] for k in set(flow) - set(raw["config"]["flow"])} == \
        {k: legacy[k] for k in set(flow) - set(raw["config"]["flow"])}
    assert gen.flow_config.name == "small" and gen.vae is not None
    _same_state(gen.flow_weights, raw["model"])
    _same_state(gen.vae.weights, raw["extra"]["vae_state"])
    assert gen.token_mean == raw["config"]["token_mean"] and gen.step == raw["step"]


def test_refusals_are_one_line(tmp_path, models):
    class Evil:
        def __reduce__(self):
            return (print, ("ran",))
    with open(tmp_path / "evil.pt", "wb") as f:
        pickle.dump({"format": CHECKPOINT_FORMAT, "x": Evil()}, f)
    with pytest.raises(InputError, match="refused") as e:
        load_checkpoint(tmp_path / "evil.pt")
    assert "\n" not in str(e.value)
    save_checkpoint(tmp_path / "v2.pt", {"kind": "flow", "config": {}, "model": {}})
    data = torch.load(tmp_path / "v2.pt", weights_only=True)
    torch.save({**data, "format_version": 2}, tmp_path / "v2.pt")
    with pytest.raises(InputError, match="format 2"):
        GeneratorCheckpoint.from_file(tmp_path / "v2.pt")
    broken = _old_flow_run(models)
    del broken["extra"]["vae_state"]
    torch.save(broken, tmp_path / "novae.pt")
    with pytest.raises(InputError, match="extra.vae_state"):
        GeneratorCheckpoint.from_file(tmp_path / "novae.pt")
    broken = _old_flow_run(models)
    broken["config"]["flow"]["hiden"] = 3
    torch.save(broken, tmp_path / "typo.pt")
    with pytest.raises(InputError, match="'hiden'"):
        GeneratorCheckpoint.from_file(tmp_path / "typo.pt")


def test_trainer_writes_the_old_run_layout(tmp_path):
    from _toy_training import make_trainer

    t = make_trainer(tmp_path / "run", steps=2)
    t.fit()
    raw = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert list(raw) == ["format", "format_version", "hoflow_version", "kind", "config",
                         "train_config", "model", "ema", "ema_state", "optimizer", "step",
                         "world_size", "rng", "extra"]
    assert raw["step"] == 2 and raw["ema_state"]["num_updates"] == 2
