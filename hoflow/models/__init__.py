"""Neural models and the token codec.

* :mod:`.features` — the motion representation: Inter-VAE's 57-d point / 9-d object / 246-d
  hand descriptors, the decoders' 9 + 99 targets and their inverse (shared by both codecs)
* :mod:`.vae` — Inter-VAE (:class:`InterVAE`, :func:`build_vae`, :func:`vae_losses`)
* :mod:`.flow` — the MAR backbone + flow-matching head (:class:`FlowModel`)
* :mod:`.codec` — tokens <-> motion (latent tokens through the VAE, or R1 pose tokens)

>>> from hoflow.config import get_vae_config
>>> from hoflow.models import build_vae, vae_losses
>>> model = build_vae(get_vae_config("small"), "builtin")
>>> out = model(batch)                       # batch: dict of tensors, see hoflow.models.vae
>>> losses = vae_losses(out, model.hand_model, model.cfg.loss); losses.total.backward()
"""

from __future__ import annotations

from hoflow.models.codec import decode_motion, decode_pose_tokens, decode_tokens, encode_latents
from hoflow.models.flow.mar import FlowModel
from hoflow.models.vae.losses import VAELosses, kl_to_standard_normal, vae_losses
from hoflow.models.vae.model import InterVAE, VAEOutput, build_vae

__all__ = ["InterVAE", "VAEOutput", "build_vae", "VAELosses", "vae_losses",
           "kl_to_standard_normal", "FlowModel", "encode_latents", "decode_tokens",
           "decode_pose_tokens", "decode_motion"]
