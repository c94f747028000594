"""RefineConfig is strict like every config: unknown keys and wrong types are one-line
InputErrors naming the key; ranges are checked; metadata round-trips."""

from __future__ import annotations

import dataclasses
import json

import pytest

from hoflow.config import RefineConfig
from hoflow.errors import InputError


def test_unknown_key_names_it():
    with pytest.raises(InputError, match="'w_penetratoin'") as e:
        RefineConfig.from_dict({"w_penetratoin": 3.0})
    assert "\n" not in str(e.value)


def test_wrong_type_names_the_key():
    with pytest.raises(InputError, match="iterations"):
        RefineConfig.from_dict({"iterations": "many"})
    with pytest.raises(InputError, match="object_corrections"):
        RefineConfig.from_dict({"object_corrections": "yes"})


@pytest.mark.parametrize("change", [{"iterations": -1}, {"lr": 0.0}, {"w_contact": -1.0},
                                    {"optimizer": "sgd"}, {"adam_beta1": 1.0},
                                    {"contact_vertices": 0}, {"penetration_band": 0.0001},
                                    {"step_bound_until": 0.0}, {"step_bound_floor": -1e-3},
                                    {"w_contact_shallow": -1.0}, {"shallow_depth": -1e-3}])
def test_ranges_are_checked(change):
    with pytest.raises(InputError, match=next(iter(change))):
        RefineConfig.from_dict(change)


def test_round_trip_and_metadata():
    cfg = RefineConfig(iterations=12, object_corrections=True, optimizer="adam")
    d = cfg.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert RefineConfig.from_dict(d) == cfg
    assert RefineConfig.from_dict({}) == RefineConfig()          # missing keys: defaults
    assert RefineConfig.from_metadata({**d, "summary": {"iterations": 12}}) == cfg
    with pytest.raises(InputError):
        RefineConfig.from_metadata("not a dict")
    assert dataclasses.replace(cfg, lr=0.001).validate().lr == 0.001
