"""hoflow.config: one strict config system for the VAE, the flow model and training.

Unknown keys and bad values are one-line InputErrors naming the key (from a checkpoint dict,
from ``--set``, from the CLI); presets are factories; the defaults of ``hoflow train`` are the
dataclasses' own; the presets' parameter counts are pinned (a size change is deliberate)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from hoflow.cli import main
from hoflow.config import (FLOW_PRESETS, OPTION_NAMES, SOLVER_NAMES, STAGE_DEFAULTS,
                           VAE_PRESETS, FlowConfig, TrainConfig, VAEConfig, apply_overrides,
                           get_flow_config, get_vae_config)
from hoflow.errors import InputError

CONFIGS = [(VAEConfig, get_vae_config("tiny")), (FlowConfig, get_flow_config("tiny")),
           (TrainConfig, TrainConfig())]


@pytest.mark.parametrize("cls,cfg", CONFIGS, ids=lambda x: getattr(x, "__name__", ""))
def test_round_trip_and_unknown_key_is_named(cls, cfg):
    d = cfg.to_dict()
    assert cls.from_dict(d) == cfg
    with pytest.raises(InputError, match="'hiden'") as e:
        cls.from_dict({**d, "hiden": 3})
    assert "\n" not in str(e.value)
    # missing keys take the defaults: a checkpoint written before a field was added loads
    first = dataclasses.fields(cls)[0].name
    assert cls.from_dict({k: v for k, v in d.items() if k != first}) is not None


@pytest.mark.parametrize("cls,key,value,named", [
    (FlowConfig, "hidden", "64", "hidden: expected an integer"),
    (FlowConfig, "cfg", float("nan"), "cfg: expected a finite number"),
    (FlowConfig, "solver", "rk4", "solver"),
    (VAEConfig, "latent_dim", 2.5, "latent_dim: expected an integer"),
    (VAEConfig, "init", "xavier", "init"),
    (TrainConfig, "batch_size", "8", "batch_size: expected an integer"),
    (TrainConfig, "lr", -1.0, "--lr"),
])
def test_bad_value_is_one_line_naming_the_key(cls, key, value, named):
    base = {VAEConfig: get_vae_config("tiny"), FlowConfig: get_flow_config("tiny"),
            TrainConfig: TrainConfig()}[cls].to_dict()
    with pytest.raises(InputError, match=named) as e:
        cls.from_dict({**base, key: value})
    assert "\n" not in str(e.value)


def test_overrides_are_type_checked_and_named():
    with pytest.raises(InputError, match="'hiden'"):
        get_flow_config("tiny", hiden=512)
    with pytest.raises(InputError, match="'loss.w_msh'"):
        get_vae_config("tiny", loss={"w_msh": 1.0})
    with pytest.raises(InputError, match="hidden_dim: expected an integer"):
        apply_overrides(get_vae_config("tiny"), {"hidden_dim": "abc"})
    assert get_vae_config("tiny", loss={"w_mesh": 10}).loss.w_mesh == 10.0


@pytest.mark.parametrize("stage", ["vae", "flow"])
def test_set_typo_on_the_cli_is_exit_2_and_one_line(stage, tmp_path, capsys):
    extra = ["--vae", str(tmp_path / "none.pt")] if stage == "flow" else []
    rc = main(["train", stage, "--data", str(tmp_path / "no-store"), "--out",
               str(tmp_path / "run"), "--set", "hiden=512", "--no-progress", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "'hiden'" in err[0] and "Traceback" not in err[0]


def test_presets_are_factories():
    assert sorted(VAE_PRESETS) == sorted(FLOW_PRESETS) == ["paper", "paper-exact", "small",
                                                           "tiny"]
    for presets in (VAE_PRESETS, FLOW_PRESETS):
        for name, make in presets.items():
            a, b = make(), make()
            assert a == b and a is not b and a.name == name
    a = get_flow_config("tiny")
    a.hidden = 128                       # a caller's change does not leak into the preset
    assert get_flow_config("tiny").hidden == 64
    assert get_flow_config("tiny", variant="parallel").iterations == 1
    # Table abl_fm's "Auto-reg." column is its own switch (R1 and R2 are non-autoregressive)
    r1 = get_flow_config("tiny", variant="pose", autoregressive=False)
    assert r1.is_parallel and r1.iterations == 1 and r1.variant == "pose"
    assert get_flow_config("tiny", variant="parallel").is_parallel
    assert not get_flow_config("tiny", variant="pose").is_parallel
    with pytest.raises(InputError, match="autoregressive"):
        get_flow_config("tiny", variant="parallel", autoregressive=True)
    with pytest.raises(InputError, match="--preset"):
        get_flow_config("huge")


def test_solver_names_match_the_sampler():
    # config checks solver names without importing sampling (it sits below it)
    from hoflow.sampling.ode import SOLVERS

    assert tuple(SOLVER_NAMES) == tuple(SOLVERS)


def test_config_imports_neither_torch_models_nor_sampling():
    import subprocess
    import sys

    code = ("import sys, hoflow.config; bad = [m for m in sys.modules if m == 'torch' or "
            "m.startswith(('hoflow.models', 'hoflow.sampling', 'hoflow.training'))]; "
            "print(bad); sys.exit(bool(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("stage", ["vae", "flow"])
def test_cli_defaults_are_the_dataclass_defaults(stage):
    from hoflow.commands import train
    from hoflow.commands._train_args import train_config

    p = argparse.ArgumentParser()
    train.configure(p)
    args = p.parse_args([stage, "--data", "d", "--out", "o"])
    assert train_config(args) == TrainConfig.for_stage(stage)
    # the values `hoflow train` has always used
    lr, min_lr = {"vae": (2e-4, 2e-5), "flow": (1e-4, 1e-5)}[stage]
    assert TrainConfig.for_stage(stage).to_dict() == {
        "max_steps": 10000, "batch_size": 32, "lr": lr, "min_lr": min_lr, "warmup_steps": 500,
        "weight_decay": 0.0, "grad_clip": 1.0, "ema_decay": 0.9999, "ema_warmup": True,
        "bf16": False, "log_every": 10, "ckpt_every": 500, "keep_every": 0, "seed": 0,
        "device": "auto",
        "find_unused_parameters": False}
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    text = " ".join(sub.choices[stage].format_help().split())
    assert f"--lr LR peak learning rate (default {lr})" in text      # --help shows defaults
    assert "--max-steps MAX_STEPS optimisation steps (default 10000)" in text
    for option in OPTION_NAMES.values():
        assert option in text          # every TrainConfig option is on the command line


def test_train_stage_defaults_are_checked():
    assert set(STAGE_DEFAULTS) == {"vae", "flow"}
    with pytest.raises(InputError, match="stage"):
        TrainConfig.for_stage("gan")
    with pytest.raises(InputError, match="--max-steps"):
        TrainConfig(max_steps=0).validate()


# parameter counts of the presets (builtin hand): a change of a preset's size is deliberate
# (+ 4 x hidden: the two condition LayerNorms of cond_norm="layernorm"; + h^2 + 5 h + 2: the
# hand-presence head, LayerNorm + Linear(h, h) + Linear(h, 2))
FLOW_PARAMS = {"tiny": 418_176 + 4 * 64 + 64 ** 2 + 5 * 64 + 2,
               "small": 8_932_096 + 4 * 256 + 256 ** 2 + 5 * 256 + 2,
               "paper": 295_284_864 + 4 * 1024 + 1024 ** 2 + 5 * 1024 + 2}
VAE_PARAMS = {"tiny": 115_580, "small": 2_051_756, "paper": 36_948_588}


@pytest.mark.parametrize("name", ["tiny", "small", "paper"])
def test_preset_parameter_counts(name):
    from hoflow.models.flow.mar import FlowModel
    from hoflow.models.vae import build_vae

    assert FlowModel(get_flow_config(name)).num_params() == FLOW_PARAMS[name]
    assert build_vae(get_vae_config(name)).num_params() == VAE_PARAMS[name]
