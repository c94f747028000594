"""The flow model's hand-presence head (FlowConfig.presence_head) and the checkpoint field that
says which hand rule a generator uses (GeneratorCheckpoint.hand_presence)."""

from __future__ import annotations

import math

import pytest
import torch

from hoflow.checkpoints import GeneratorCheckpoint, RunCheckpoint
from hoflow.config import FlowConfig, get_flow_config
from hoflow.errors import InputError
from hoflow.models.flow.mar import FlowModel


def _batch(cfg, B=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"tokens": torch.randn(B, cfg.num_tokens, cfg.token_dim, generator=g),
            "e_text": torch.nn.functional.normalize(torch.randn(B, cfg.text_dim, generator=g),
                                                    dim=-1),
            "e_bps": torch.rand(B, cfg.bps_dim, generator=g) * 0.1,
            "presence": torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])[:B]}


def test_defaults_off_presets_on_and_weight_checked():
    d = get_flow_config("small").to_dict()
    for k in ("presence_head", "presence_weight"):
        d.pop(k)
    assert FlowConfig.from_dict(d).presence_head is False      # configs written before
    assert all(get_flow_config(n).presence_head for n in ("tiny", "small", "paper"))
    with pytest.raises(InputError, match="presence_weight"):
        get_flow_config("tiny", presence_weight=-1.0)
    assert FlowModel(get_flow_config("tiny", presence_head=False)).presence is None
    with pytest.raises(ValueError, match="no presence head"):
        FlowModel(get_flow_config("tiny", presence_head=False)).hand_presence(
            torch.zeros(1, 64), torch.zeros(1, 4096))


def test_loss_adds_weighted_bce_on_the_real_text():
    """loss(batch with presence) - loss(batch without) = w x BCE(hand_presence, flags), with
    the BCE written out from its formula; the logits do not depend on the text dropout (the
    head sees the real text: cond_drop = 1 changes the flow loss, never the head's input)."""
    cfg = get_flow_config("tiny", presence_weight=0.25, cond_drop=1.0)
    torch.manual_seed(0)
    m = FlowModel(cfg).eval()
    b = _batch(cfg)
    torch.manual_seed(1)
    with_p, logs = m(b)
    torch.manual_seed(1)
    without, logs0 = m({k: v for k, v in b.items() if k != "presence"})
    z = m.hand_presence(b["e_text"], b["e_bps"])
    y = b["presence"]
    bce = -(y * torch.log(torch.sigmoid(z)) + (1 - y) * torch.log(1 - torch.sigmoid(z))).mean()
    torch.testing.assert_close(with_p - without, 0.25 * bce, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(logs["presence_bce"], bce, rtol=1e-4, atol=1e-6)
    assert "presence_bce" not in logs0
    # the head's condition is c of the real text: it differs from the null-text condition
    c_real = m.cond(b["e_text"], b["e_bps"])
    torch.testing.assert_close(z, m.presence(c_real))
    c_null = m.cond(b["e_text"], b["e_bps"], torch.ones(4, dtype=torch.bool))
    assert not torch.allclose(m.presence(c_null), z)


def test_prior_sets_the_base_rates():
    m = FlowModel(get_flow_config("tiny"))
    m.presence.set_prior([0.9, 0.25])
    torch.testing.assert_close(torch.sigmoid(m.presence.net[-1].bias), torch.tensor([0.9, 0.25]))
    m.presence.set_prior([1.0, 0.0])                       # clipped: finite logits
    assert torch.isfinite(m.presence.net[-1].bias).all()
    assert math.isclose(float(torch.sigmoid(m.presence.net[-1].bias[0].detach())), 0.98,
                        rel_tol=1e-6)


def _generator(cfg, presence="predicted"):
    return GeneratorCheckpoint(flow_config=cfg, flow_weights=FlowModel(cfg).state_dict(),
                               token_mean=[0.0] * cfg.token_dim, token_std=[1.0] * cfg.token_dim,
                               hands=["right", "left"], frames=32, hand_presence=presence)


def test_checkpoint_records_the_rule(tmp_path):
    cfg = get_flow_config("tiny", token_dim=32)
    gen = _generator(cfg)
    assert gen.config_dict()["hand_presence"] == "predicted"
    back = GeneratorCheckpoint.from_file(gen.save(tmp_path / "p.pt"))
    assert back.hand_presence == "predicted" and back.hands == ["right", "left"]
    fixed = _generator(cfg, "fixed")
    assert "hand_presence" not in fixed.config_dict()      # the old layout, key for key
    assert GeneratorCheckpoint.from_file(fixed.save(tmp_path / "f.pt")).hand_presence == "fixed"
    # "predicted" needs a presence head; an unknown rule is refused
    run = RunCheckpoint.from_file(tmp_path / "p.pt")
    for conf in ({**run.config, "hand_presence": "sometimes"},
                 {**run.config, "flow": {**run.config["flow"], "presence_head": False}}):
        with pytest.raises(InputError, match="hand_presence"):
            GeneratorCheckpoint.from_run(RunCheckpoint(**{**run.__dict__, "config": conf}))
