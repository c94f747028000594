"""Neural models. Inter-VAE: :mod:`features` (57-d point / 9-d object / 246-d hand
descriptors and the decoder targets), :mod:`pointnet2` (spatial encoder with once-per-object
grouping), :mod:`vae` (:class:`InterVAE`), :mod:`losses` (:func:`vae_losses`).

>>> from hoflow.config import get_vae_config
>>> from hoflow.hands import load_hand
>>> from hoflow.models import InterVAE, vae_losses
>>> model = InterVAE(get_vae_config("small"), load_hand("builtin"))
>>> out = model(batch)                       # batch: dict of tensors, see hoflow.models.vae
>>> losses = vae_losses(out, model.hand_model, model.cfg.loss); losses.total.backward()
"""

from __future__ import annotations

from hoflow.models.losses import VAELosses, kl_to_standard_normal, vae_losses
from hoflow.models.vae import InterVAE, VAEOutput

__all__ = ["InterVAE", "VAEOutput", "VAELosses", "vae_losses", "kl_to_standard_normal"]
