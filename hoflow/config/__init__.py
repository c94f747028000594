"""Typed, JSON-able configs for every model and for training, with named presets.

A checkpoint stores ``cfg.to_dict()`` (plain dicts / lists / numbers / strings, no pickled
objects) and is rebuilt with ``VAEConfig.from_dict(d)`` / ``FlowConfig.from_dict(d)``: a
downloaded checkpoint never needs code execution to describe its model. Every config is
strict: an unknown key or a wrongly typed value is a one-line
:class:`~hoflow.errors.InputError` naming the key, from a checkpoint as from ``--set``.

* :mod:`.strict` — :func:`to_dict`, :func:`from_dict`, :func:`apply_overrides` (type-checked
  ``--set`` overrides) for any (nested) config dataclass
* :mod:`.vae`    — Inter-VAE: :class:`PointNetConfig`, :class:`VAELossConfig`,
  :class:`VAEConfig`; presets ``tiny`` / ``small`` / ``paper`` (:data:`VAE_PRESETS`,
  :func:`get_vae_config`)
* :mod:`.flow`   — flow stage: :class:`FlowConfig`; presets ``tiny`` / ``small`` / ``paper``
  (:data:`FLOW_PRESETS`, :func:`get_flow_config`)
* :mod:`.train`  — optimisation: :class:`TrainConfig` (``TrainConfig.for_stage('vae' |
  'flow')``: the defaults of ``hoflow train``)
* :mod:`.refine` — the contact-aware refinement after decoding: :class:`RefineConfig`
"""

from hoflow.config.flow import (FLOW_PRESETS, SOLVER_NAMES, TEXT_DIMS, VARIANTS, FlowConfig,
                                get_flow_config)
from hoflow.config.refine import RefineConfig
from hoflow.config.strict import (apply_overrides, check_positive, from_dict, replace_nested,
                                  to_dict)
from hoflow.config.train import OPTION_NAMES, STAGE_DEFAULTS, TrainConfig
from hoflow.config.vae import (VAE_PRESETS, PointNetConfig, VAEConfig, VAELossConfig,
                               get_vae_config)

__all__ = [
    "FLOW_PRESETS", "OPTION_NAMES", "SOLVER_NAMES", "STAGE_DEFAULTS", "TEXT_DIMS", "VAE_PRESETS",
    "VARIANTS", "FlowConfig", "PointNetConfig", "RefineConfig", "TrainConfig", "VAEConfig",
    "VAELossConfig",
    "apply_overrides", "check_positive", "from_dict", "get_flow_config", "get_vae_config",
    "replace_nested", "to_dict",
]
