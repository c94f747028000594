"""Inter-VAE, the stage that turns hand-object motion into latent tokens and back.

* :mod:`.model` — :class:`InterVAE` (object and hand branches, encode / decode) and
  :func:`build_vae` (an untrained model with its right hand model)
* :mod:`.temporal` — the 1-D convolutional encoder / decoder over frames (N -> N/4)
* :mod:`.pointnet2` — the spatial encoder of the object points (grouping once per object)
* :mod:`.losses` — the training objective :func:`vae_losses`

Its inputs and targets (the 57-d point / 9-d object / 246-d hand descriptors and the 9 + 99
decoder targets) are :mod:`hoflow.models.features`, shared with the pose-token codec.
"""

from hoflow.models.vae.losses import VAELosses, kl_to_standard_normal, vae_losses
from hoflow.models.vae.model import InterVAE, VAEOutput, build_vae

__all__ = ["InterVAE", "VAEOutput", "build_vae", "VAELosses", "vae_losses",
           "kl_to_standard_normal"]
