"""The per-frame hand-pose VAE of R2 (LatentHOI's representation, paper Table abl_fm).

One frame's local hand pose x (the 15 finger joints' axis-angle, 45 numbers in radians, in the
hand model's convention as the data store holds it; a left hand mirrored into a right one) is
standardised with the training data's per-channel mean / std (buffers, set once from the data
by :meth:`PoseVAE.set_stats`), then

    encoder: MLP(45 -> hidden x depth) -> (μ, log σ²) in R^Z
    decoder: MLP(Z -> hidden x depth) -> x̂ (45, radians)

Frames are independent (no temporal model: the point of R2). Loss (:func:`pose_vae_losses`):
mean squared error of x̂ in radians over the valid frames + β KL(q(z|x) ‖ N(0, I)).

A trained model also decodes R2 tokens (:meth:`PoseVAE.decode_motion`, the codec of
:mod:`hoflow.models.latenthoi`), which is how :func:`hoflow.models.codec.decode_motion`
recognises it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hoflow.config.pose_vae import PoseVAEConfig
from hoflow.models.latenthoi import decode_latenthoi_tokens

__all__ = ["PoseVAE", "PoseVAELosses", "pose_vae_losses", "build_pose_vae", "pose_vae_of"]


def _mlp(inp: int, hidden: int, depth: int, out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Linear(inp if i == 0 else hidden, hidden), nn.SiLU()]
    layers.append(nn.Linear(hidden if depth else inp, out))
    return nn.Sequential(*layers)


class PoseVAE(nn.Module):
    """Per-frame finger-pose VAE (module docstring). Shapes: any leading dims (..., 45)."""

    def __init__(self, cfg: PoseVAEConfig):
        super().__init__()
        self.cfg = cfg.validate()
        D, Z = cfg.input_dim, cfg.latent_dim
        self.encoder = _mlp(D, cfg.hidden, cfg.depth, 2 * Z)
        self.decoder = _mlp(Z, cfg.hidden, cfg.depth, D)
        self.register_buffer("pose_mean", torch.zeros(D))
        self.register_buffer("pose_std", torch.ones(D))

    @torch.no_grad()
    def set_stats(self, mean: Tensor, std: Tensor) -> None:
        """Per-channel mean / std (45,) of the training frames' finger pose (std >= 1e-4)."""
        self.pose_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.pose_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-4))

    def encode(self, hand_pose: Tensor) -> tuple[Tensor, Tensor]:
        """(..., 45) radians -> (μ, log σ²), each (..., Z)."""
        x = (hand_pose.float() - self.pose_mean) / self.pose_std
        mu, logvar = self.encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-30.0, 20.0)

    def decode(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., 45) finger pose, radians."""
        return self.decoder(z.float()) * self.pose_std + self.pose_mean

    def forward(self, hand_pose: Tensor, sample: bool = True) -> dict[str, Tensor]:
        """(..., 45) -> {"recon" (..., 45), "mu", "logvar" (..., Z)}; z ~ q(z|x) when
        ``sample`` (training), else z = μ."""
        mu, logvar = self.encode(hand_pose)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if sample else mu
        return {"recon": self.decode(z), "mu": mu, "logvar": logvar}

    @torch.no_grad()
    def decode_motion(self, tokens: Tensor, hands: tuple[str, ...] = ("right",),
                      presence: Tensor | None = None) -> dict:
        """R2 tokens (B, L, D) -> decoded motion (:func:`hoflow.models.latenthoi.
        decode_latenthoi_tokens`; the dict of :mod:`hoflow.models.codec`)."""
        return decode_latenthoi_tokens(tokens, self.cfg.latent_dim, self.decode, hands,
                                       presence)


@dataclass
class PoseVAELosses:
    """The weighted objective and its terms (scalars)."""

    total: Tensor
    recon: Tensor      # mean squared finger-pose error, rad^2 (per number, valid frames)
    kl: Tensor         # KL per frame, summed over the latent's dimensions
    mae_deg: Tensor    # mean absolute finger-pose error, degrees (for the log)


def pose_vae_losses(model: PoseVAE, hand_pose: Tensor, valid: Tensor | None = None,
                    sample: bool = True) -> PoseVAELosses:
    """Loss of a batch of frames: ``hand_pose`` (B, N, 45) radians, ``valid`` (B, N) bool
    (padded frames out; None: all frames)."""
    out = model(hand_pose, sample=sample)
    w = torch.ones(hand_pose.shape[:-1], device=hand_pose.device) if valid is None \
        else valid.float()
    n = w.sum().clamp_min(1.0)
    err = out["recon"] - hand_pose.float()
    recon = ((err ** 2).mean(-1) * w).sum() / n
    kl_f = 0.5 * (out["mu"] ** 2 + out["logvar"].exp() - 1.0 - out["logvar"]).sum(-1)
    kl = (kl_f * w).sum() / n
    mae = (err.abs().mean(-1) * w).sum() / n * (180.0 / torch.pi)
    return PoseVAELosses(recon + model.cfg.beta * kl, recon, kl, mae)


def build_pose_vae(config: dict | PoseVAEConfig, weights: dict | None = None,
                   source: str = "pose VAE config") -> PoseVAE:
    """A PoseVAE from its config (a dict is read strictly) and, if given, its state_dict
    (float16 weights of a bundle are cast back), in eval mode."""
    cfg = config if isinstance(config, PoseVAEConfig) else PoseVAEConfig.from_dict(config,
                                                                                  source)
    model = PoseVAE(cfg)
    if weights is not None:
        model.load_state_dict({k: v.float() if torch.is_tensor(v) and v.is_floating_point()
                               else v for k, v in weights.items()})
    return model.eval()


def pose_vae_of(generator, device: str | torch.device = "cpu") -> PoseVAE | None:
    """The frozen pose VAE of a :class:`hoflow.checkpoints.GeneratorCheckpoint` (an R2
    generator) on ``device``, or None for every other generator."""
    pv = getattr(generator, "pose_vae", None)
    if pv is None:
        return None
    return build_pose_vae(pv["config"], pv["weights"]).to(device)
