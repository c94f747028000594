"""Checkpoints: the one module that knows their on-disk keys, and never executes code loading one.

A checkpoint is one file written with ``torch.save`` holding only tensors and plain Python
containers/scalars, and read back with ``torch.load(weights_only=True)``: a downloaded
checkpoint cannot run code on the user's machine (a plain ``torch.load`` unpickles anything).
Writes are atomic (temporary file, then rename), so a run killed mid-save keeps its previous
checkpoint.

Typed views (use these; the raw dict is for this module only):

* :class:`RunCheckpoint` — the envelope of every file (a training run's ``last.pt``:
  model, EMA, optimizer, RNG states; a bundle: EMA weights only)
* :class:`VAECheckpoint` — an Inter-VAE: config, hand kind, weights (``kind='vae'`` runs)
* :class:`GeneratorCheckpoint` — everything generation needs: flow config + weights, the
  frozen VAE (or None for pose tokens), token statistics, hands, fps; read from a ``flow``
  run or a ``pipeline`` bundle, written as a bundle

Layout (all keys optional except ``format``, ``format_version``, ``kind``, ``config``, ``model``)::

    format          "hoflow-checkpoint"
    format_version  int (CHECKPOINT_VERSION)
    hoflow_version  str, the writer's package version
    kind            "vae" | "flow" | "pipeline" | ...
    config          JSON-able dict: everything needed to rebuild the model
                      vae:            {"vae": VAEConfig dict, "hand": "builtin" | "mano"}
                      flow, pipeline: {"flow": FlowConfig dict, "token_mean", "token_std":
                                       lists (D,), "vae": the VAE's config above or None
                                       (pose tokens), "hands": [...], "fps", "frames",
                                       "hand_presence": "predicted" (only then; absent =
                                       "fixed"), "pose_vae": {"config": PoseVAEConfig
                                       dict, "hand"} (only R2, LatentHOI's tokens),
                                       "few_step": FewStepConfig dict (only with a
                                       distilled few-step head)}
    train_config    TrainConfig dict (runs)
    model           state_dict
    ema             state_dict of the EMA weights (or absent)
    ema_state, optimizer, step, world_size, rng (runs)
    extra           dict: "data", "vae_checkpoint" (runs), "source", "card" (bundles) and,
                    for flow runs and bundles, "vae_state": the frozen VAE's state_dict
                    (R2: "pose_vae_state", the per-frame hand-pose VAE's; a few-step
                    head: "few_step_state", its state_dict)
"""

from __future__ import annotations

import dataclasses
import io
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from hoflow.config import FlowConfig, VAEConfig
from hoflow.errors import InputError
from hoflow.utils.io import atomic_write_bytes
from hoflow.version import __version__

CHECKPOINT_FORMAT = "hoflow-checkpoint"
CHECKPOINT_VERSION = 1
GENERATOR_KINDS = ("flow", "pipeline")   # a flow run, or a bundle packed from one


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` (must contain ``kind``, ``config``, ``model``)."""
    for key in ("kind", "config", "model"):
        if key not in payload:
            raise ValueError(f"checkpoint payload lacks {key!r}")
    data = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
            "hoflow_version": __version__, **payload}
    buf = io.BytesIO()
    torch.save(data, buf)
    return atomic_write_bytes(path, buf.getvalue(), force=True)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu",
                    kind: str | None = None) -> dict[str, Any]:
    """Load a checkpoint safely (``weights_only=True``), checking format, version and kind."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise InputError(p, None, "an existing hoflow checkpoint file", got="no such file")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickles before refusing
            warnings.simplefilter("ignore", UserWarning)
            data = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling refused or corrupt file
        raise InputError(p, None, "a hoflow checkpoint", got=_why_refused(p, e)) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise InputError(p, "format", f"{CHECKPOINT_FORMAT!r}", got="another kind of file")
    ver = data.get("format_version")
    if ver != CHECKPOINT_VERSION:
        raise InputError(p, "format_version", f"checkpoint format {CHECKPOINT_VERSION} "
                         f"(hoflow {__version__})",
                         got=f"format {ver} written by hoflow {data.get('hoflow_version')}")
    if kind is not None and data.get("kind") != kind:
        raise InputError(p, "kind", f"a {kind!r} checkpoint", got=repr(data.get("kind")))
    return data


def is_checkpoint_file(path: str | Path) -> bool:
    """True when ``path`` is a hoflow checkpoint (memory-mapped: no tensor is read, however
    large; any unreadable file is not one)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # noqa: BLE001 - any unreadable file is not one of ours
        return False
    return isinstance(data, dict) and data.get("format") == CHECKPOINT_FORMAT


_ZIP_MAGIC = b"PK\x03\x04"   # torch.save's default container
_PICKLE_PROTO = 0x80          # first byte of a protocol >= 2 pickle (torch's legacy format)


def _why_refused(path: Path, err: Exception) -> str:
    """Plain words for a failed ``weights_only`` load (torch's own message advises turning the
    protection off, which is the one thing a user must not do with a file they cannot trust)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        return f"an unreadable file ({e.strerror or e})"
    text = str(err)
    if "Weights only load failed" in text and (head == _ZIP_MAGIC or
                                               head[:1] == bytes([_PICKLE_PROTO])):
        found = re.search(r"GLOBAL ([\w.]+)", text)
        what = f" ({found.group(1)})" if found else ""
        kind = "a PyTorch file" if head == _ZIP_MAGIC else "a Python pickle"
        return (f"{kind} holding Python objects{what} that could execute code when loaded; "
                "refused: it was not loaded and nothing in it ran (hoflow reads checkpoints "
                "with weights_only=True, tensors and plain containers only)")
    if not head:
        return "an empty file"
    if head == _ZIP_MAGIC:
        return "a damaged or truncated file, or a zip archive that is not a PyTorch checkpoint"
    return "a file that is not a PyTorch checkpoint"


# =============================================================================================
# Typed views
# =============================================================================================
@dataclass
class RunCheckpoint:
    """Any checkpoint file, key by key; a training run's ``last.pt`` fills every field.

    ``config`` is the model's config dict (its layout per kind: :meth:`VAECheckpoint.
    config_dict`, :meth:`GeneratorCheckpoint.config_dict`); ``path`` is where it was read."""

    kind: str
    config: dict
    model: dict                              # state_dict
    train_config: dict | None = None         # TrainConfig.to_dict()
    ema: dict | None = None                  # state_dict of the EMA weights
    ema_state: dict | None = None            # {"decay", "num_updates"}
    optimizer: dict | None = None
    step: int | None = None                  # the next step to run
    world_size: int | None = None
    rng: list | None = None                  # one RNG-state dict per rank
    extra: dict = field(default_factory=dict)
    path: Path | None = field(default=None, compare=False)

    # the order of the keys on disk (absent when None); a bundle has a subsequence of them
    _KEYS = ("kind", "config", "train_config", "model", "ema", "ema_state", "optimizer", "step",
             "world_size", "rng", "extra")

    def weights(self, use_ema: bool = True) -> dict:
        """The EMA weights when present and ``use_ema``, else the raw model weights."""
        return self.ema if use_ema and self.ema else self.model

    def save(self, path: str | Path) -> Path:
        """Atomically write the checkpoint to ``path`` (``weights_only``-loadable)."""
        payload = {k: getattr(self, k) for k in self._KEYS}
        return save_checkpoint(path, {k: v for k, v in payload.items()
                                      if v is not None or k == "extra"})

    @classmethod
    def from_file(cls, path: str | Path, map_location: str | torch.device = "cpu",
                  kind: str | None = None) -> "RunCheckpoint":
        """Read (and check, see :func:`load_checkpoint`) the checkpoint at ``path``."""
        data = load_checkpoint(path, map_location=map_location, kind=kind)
        return cls(**{k: data.get(k) for k in cls._KEYS if k != "extra"},
                   extra=data.get("extra") or {}, path=Path(path).expanduser())

    @property
    def source(self) -> str:
        """Names this checkpoint in error messages."""
        return str(self.path) if self.path is not None else f"{self.kind} checkpoint"


@dataclass
class VAECheckpoint:
    """A trained Inter-VAE: its config, the hand model kind it was trained with, weights.

    The MANO data itself is never stored (it is licensed): a MANO-trained checkpoint needs
    ``--mano-dir`` / ``HOFLOW_MANO_DIR`` again to be used."""

    config: VAEConfig
    hand: str = "builtin"                    # 'builtin' | 'mano'
    weights: dict | None = None              # state_dict (EMA preferred)

    def config_dict(self) -> dict:
        """The ``config`` entry of a VAE checkpoint (also nested in a generator's)."""
        return {"vae": self.config.to_dict(), "hand": self.hand}

    @classmethod
    def from_config_dict(cls, conf: dict, source: str, weights: dict | None = None
                         ) -> "VAECheckpoint":
        """Inverse of :meth:`config_dict` (strict: a bad config names its key)."""
        if not isinstance(conf, dict) or "vae" not in conf:
            raise InputError(source, "config.vae", "the VAE's config", got="none")
        return cls(VAEConfig.from_dict(conf["vae"], f"{source} config"),
                   conf.get("hand", "builtin"), weights)

    @classmethod
    def from_run(cls, run: RunCheckpoint, use_ema: bool = True) -> "VAECheckpoint":
        """The VAE of a ``vae`` run checkpoint (EMA weights by default)."""
        return cls.from_config_dict(run.config, run.source, run.weights(use_ema))

    @classmethod
    def from_file(cls, path: str | Path, use_ema: bool = True,
                  map_location: str | torch.device = "cpu") -> "VAECheckpoint":
        """Read a ``vae`` checkpoint (any other kind is an :class:`InputError`)."""
        return cls.from_run(RunCheckpoint.from_file(path, map_location, kind="vae"), use_ema)


def _half(state: dict) -> dict:
    """Floating-point tensors as float16 (loading casts them back into float32 parameters)."""
    return {k: (v.half() if torch.is_tensor(v) and v.is_floating_point() else v)
            for k, v in state.items()}


@dataclass
class GeneratorCheckpoint:
    """Everything :class:`hoflow.pipeline.Pipeline` needs to generate.

    Read from a ``flow`` run (the flow's EMA weights preferred, the frozen VAE from the run)
    or a ``pipeline`` bundle (:meth:`save`); ``vae`` is None for pose-token (R1) models.
    Tokens are standardised per channel: the sampler's output is ``x * token_std +
    token_mean`` (each a list of ``flow_config.token_dim`` floats).

    ``hand_presence``: "fixed" (every sample has ``hands``: right-only data, and every file
    written before this field existed) or "predicted" (trained on mixed hand sets: ``hands``
    are the sides the model can generate, and its presence head picks each sample's)."""

    flow_config: FlowConfig
    flow_weights: dict                       # state_dict of the FlowModel
    token_mean: list[float]
    token_std: list[float]
    vae: VAECheckpoint | None = None         # the frozen decoder; None: pose tokens
    hands: list[str] = field(default_factory=lambda: ["right"])
    fps: float = 20.0
    frames: int | None = None                # sequence length of the training data
    kind: str = "pipeline"                   # 'flow' (a run) or 'pipeline' (a bundle)
    step: int | None = None                  # training steps behind the weights
    source: str | None = None                # the flow run a bundle was packed from
    card: dict = field(default_factory=dict)  # model card entries of a bundle
    hand_presence: str = "fixed"             # 'fixed' | 'predicted' (see the class docstring)
    # the distilled few-step head (``hoflow train distill``): {"config": FewStepConfig dict,
    # "weights": state_dict of a FewStepHead}; None: the multi-step ODE head only
    few_step: dict | None = None
    # R2 (variant 'latenthoi'): the frozen per-frame hand-pose VAE of the finger latents,
    # {"config": PoseVAEConfig dict, "hand": kind, "weights": state_dict}; None otherwise
    pose_vae: dict | None = None

    @property
    def hand(self) -> str:
        """The hand model kind of the generated motion ('builtin' without a VAE)."""
        if self.vae is None and self.pose_vae is not None:
            return self.pose_vae.get("hand", "builtin")
        return self.vae.hand if self.vae is not None else "builtin"

    def config_dict(self) -> dict:
        """The ``config`` entry of a flow / pipeline checkpoint."""
        return {"flow": self.flow_config.to_dict(), "token_mean": list(self.token_mean),
                "token_std": list(self.token_std),
                "vae": self.vae.config_dict() if self.vae is not None else None,
                "hands": list(self.hands), "fps": self.fps, "frames": self.frames,
                **({"hand_presence": self.hand_presence}
                   if self.hand_presence != "fixed" else {}),   # old layout kept for "fixed"
                **({"few_step": dict(self.few_step["config"])} if self.few_step else {}),
                **({"pose_vae": {k: v for k, v in self.pose_vae.items() if k != "weights"}}
                   if self.pose_vae is not None else {})}

    def run_extra(self, **provenance: Any) -> dict:
        """The ``extra`` entry of a flow run: ``provenance`` (e.g. ``data``, ``vae_checkpoint``)
        and the frozen VAE's weights, which make the run a complete generator."""
        extra = dict(provenance)
        if self.vae is not None and self.vae.weights is not None:
            extra["vae_state"] = self.vae.weights
        if self.few_step and self.few_step.get("weights") is not None:
            extra["few_step_state"] = self.few_step["weights"]
        if self.pose_vae is not None and self.pose_vae.get("weights") is not None:
            extra["pose_vae_state"] = self.pose_vae["weights"]
        return extra

    def save(self, path: str | Path, half: bool = False) -> Path:
        """Write an inference-only ``pipeline`` checkpoint (``half``: float16 weights)."""
        conv = _half if half else (lambda s: s)
        extra: dict[str, Any] = {}
        if self.vae is not None:
            extra["vae_state"] = conv(self.vae.weights)
        if self.few_step:
            extra["few_step_state"] = conv(self.few_step["weights"])
        if self.pose_vae is not None:
            extra["pose_vae_state"] = conv(self.pose_vae["weights"])
        extra.update(source=self.source, card=dict(self.card))
        return RunCheckpoint(kind="pipeline", config=self.config_dict(),
                             model=conv(self.flow_weights), step=self.step,
                             extra=extra).save(path)

    @classmethod
    def from_run(cls, run: RunCheckpoint, use_ema: bool = True) -> "GeneratorCheckpoint":
        """The generator in a ``flow`` or ``pipeline`` checkpoint already read."""
        src = run.source
        if run.kind not in GENERATOR_KINDS:
            raise InputError(src, "kind", "a flow or pipeline checkpoint (a VAE checkpoint "
                             "alone cannot generate)", got=repr(run.kind))
        conf = run.config
        if not isinstance(conf, dict) or "flow" not in conf:
            raise InputError(src, "config.flow", "the flow model's config", got="none")
        vae = None
        if conf.get("vae"):   # R1 (pose tokens) has no VAE
            weights = run.extra.get("vae_state")
            if weights is None:
                raise InputError(src, "extra.vae_state", "the frozen VAE's weights",
                                 got="none")
            vae = VAECheckpoint.from_config_dict(conf["vae"], src, weights)
        pose_vae = None
        if conf.get("pose_vae"):   # R2 (LatentHOI's tokens): the per-frame hand-pose VAE
            from hoflow.config.pose_vae import PoseVAEConfig

            PoseVAEConfig.from_dict((conf["pose_vae"] or {}).get("config"),
                                    f"{src} config.pose_vae")
            if run.extra.get("pose_vae_state") is None:
                raise InputError(src, "extra.pose_vae_state", "the frozen pose VAE's weights",
                                 got="none")
            pose_vae = {**conf["pose_vae"], "weights": run.extra["pose_vae_state"]}
        for key in ("token_mean", "token_std"):
            if key not in conf:
                raise InputError(src, f"config.{key}", "the token statistics", got="none")
        flow_config = FlowConfig.from_dict(conf["flow"], f"{src} config")
        presence = conf.get("hand_presence", "fixed")
        if presence not in ("fixed", "predicted") or (presence == "predicted" and
                                                       not flow_config.presence_head):
            raise InputError(src, "config.hand_presence", "'fixed', or 'predicted' with the "
                             "flow config's presence_head on", got=repr(presence))
        few_step = None
        if conf.get("few_step") is not None:
            from hoflow.config.few_step import FewStepConfig

            FewStepConfig.from_dict(conf["few_step"], f"{src} config.few_step")
            weights = run.extra.get("few_step_state")
            if weights is None:
                raise InputError(src, "extra.few_step_state", "the few-step head's weights",
                                 got="none")
            few_step = {"config": dict(conf["few_step"]), "weights": weights}
        return cls(flow_config=flow_config,
                   flow_weights=run.weights(use_ema), token_mean=conf["token_mean"],
                   token_std=conf["token_std"], vae=vae,
                   hands=list(conf.get("hands", ["right"])), fps=float(conf.get("fps", 20.0)),
                   frames=conf.get("frames"), kind=run.kind, step=run.step,
                   source=run.extra.get("source"), card=dict(run.extra.get("card") or {}),
                   hand_presence=presence, few_step=few_step, pose_vae=pose_vae)

    @classmethod
    def from_file(cls, path: str | Path, use_ema: bool = True,
                  map_location: str | torch.device = "cpu",
                  kinds: tuple[str, ...] = GENERATOR_KINDS) -> "GeneratorCheckpoint":
        """Read a ``flow`` run or ``pipeline`` bundle (``kinds`` narrows what is accepted)."""
        run = RunCheckpoint.from_file(path, map_location)
        if run.kind in GENERATOR_KINDS and run.kind not in kinds:
            raise InputError(run.source, "kind", " or ".join(f"a {k!r}" for k in kinds) +
                             " checkpoint", got=repr(run.kind))
        return cls.from_run(run, use_ema)

    def without_weights(self) -> "GeneratorCheckpoint":
        """A copy that keeps the description and drops the state dicts (a loaded model holds
        its own copy of the weights)."""
        vae = None if self.vae is None else dataclasses.replace(self.vae, weights=None)
        few = None if not self.few_step else {"config": dict(self.few_step["config"]),
                                              "weights": None}
        pose_vae = None if self.pose_vae is None else {**self.pose_vae, "weights": None}
        return dataclasses.replace(self, flow_weights={}, vae=vae, few_step=few,
                                   pose_vae=pose_vae)
