"""Inter-VAE config: :class:`PointNetConfig`, :class:`VAELossConfig`, :class:`VAEConfig`, and
the presets ``tiny`` / ``small`` / ``paper`` / ``paper-exact`` (:data:`VAE_PRESETS`,
:func:`get_vae_config`).

``paper`` is the paper's sizes with our two measured improvements (the squared translation
term ``loss.w_trans_l2`` and the ``'full'`` scene frame); ``paper-exact`` is the paper's own
objective, frame and augmentation (see :func:`_vae_paper_exact` for the line of the paper
behind each value)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

from hoflow.config.strict import apply_overrides, check_positive, from_dict, to_dict
from hoflow.errors import InputError

PAD_LOSSES = ("hold", "mask")


@dataclass(frozen=True)
class PointNetConfig:
    """PointNet++ spatial encoder (three set-abstraction layers + a global layer).

    Radii are FRACTIONS of the object's bounding radius (max distance of its canonical points
    from their centroid), not metres: objects span 3-25 cm, so one metric radius would make
    neighbourhoods empty on a small object and cover all of a large one. This mirrors
    PointNet++'s own setting (shapes normalised to the unit sphere, radii 0.2 / 0.4).
    """

    sa_npoints: tuple[int, ...] = (512, 128, 32)        # centroids per SA layer (FPS)
    sa_radii: tuple[float, ...] = (0.2, 0.4, 0.8)       # ball radius / object radius
    sa_nsamples: tuple[int, ...] = (32, 64, 32)         # neighbours per ball
    sa_mlps: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256), (256, 256, 512))
    global_mlp: tuple[int, ...] = (512, 768)            # last width = frame feature size
    cache_size: int = 4096                              # objects kept in the grouping LRU


@dataclass(frozen=True)
class VAELossConfig:
    """Weights of the Inter-VAE objective (paper eq. vae_loss: all 1, beta 1e-4)."""

    w_pose: float = 1.0        # L1 on the 16 joint 6D rotations
    w_trans: float = 1.0       # L1 on the hand translation relative to the object (m)
    w_mesh: float = 1.0        # L1 on hand vertices (m), through the HandModel
    w_obj_rot: float = 1.0     # L1 on the object 6D rotation
    w_obj_trans: float = 1.0   # L1 on the object translation relative to frame 0 (m)
    beta_kl: float = 1e-4      # weight of KL_h + KL_o
    # Added squared-error term on both translations (hand-to-object and object), in dm^2
    # (our choice; the paper has L1 only). Measured: under L1 alone the decoded translations
    # sit at the per-sequence median for hundreds of steps (the L1 gradient has the same size
    # for every frame, so nothing pulls a decoder towards the frames far from the median);
    # with this term the object-translation L1 fell 0.047 -> 0.009 m in 160 steps.
    # 0 recovers the paper's objective exactly.
    w_trans_l2: float = 1.0
    # L_mesh on every k-th frame only (1 = all frames, the paper). The hand model's forward
    # pass dominates a small model's step on a CPU; neighbouring frames are nearly identical
    # and L_pose / L_trans still cover every frame.
    mesh_frame_stride: int = 1
    # Frames after a sequence's end (the store pads every sequence to ``frames`` by repeating
    # its last frame): 'hold' (default) supervises them like any other frame, i.e. the
    # decoder learns to hold the last pose still, as the paper does (appendix: "padded to 160
    # frames by repeating the last original frame"); generation decodes all frames, so a tail
    # that was never supervised would drift. 'mask': padded frames are left out of every term
    # (the behaviour before this field existed; a checkpoint config without it loads as
    # 'mask', so a resumed old run keeps its objective).
    pad_loss: str = "hold"


@dataclass(frozen=True)
class VAEConfig:
    """Inter-VAE sizes. ``frames`` must be divisible by 4 (two stride-2 stages)."""

    name: str = "paper"
    num_points: int = 1024              # canonical object points per sequence
    frames: int = 160                   # training sequence length (padded)
    pointnet: PointNetConfig = field(default_factory=PointNetConfig)
    branch_dim: int = 256               # frame feature + descriptor -> 2 MLP layers -> this
    hidden_dim: int = 512               # temporal conv width
    res_depth: int = 3                  # dilated residual blocks per down/up stage
    dilation_growth: int = 3            # dilations 1, 3, 9, ... inside a stage
    latent_dim: int = 32                # per branch, per latent step (N/4 steps)
    # 'full' (default): the whole scene is expressed in the object's frame-0 frame (frame-0
    # object pose = identity; the paper's "object motion relative to the first frame").
    # 'translation': only the frame-0 object translation is removed (world axes kept).
    # Measured on the synthetic data (small preset, same 55 steps): object-rotation L1 0.09
    # with 'full' against 0.44 with 'translation', where the absolute yaw must be carried
    # through the latent. Gravity survives 'full' for data whose objects start upright
    # (synthetic, GRAB): the yaw is the only frame-0 rotation there.
    object_relative: str = "full"
    # 'kaiming': He-normal weights and zero-initialised residual projections (each ResBlock
    # starts as the identity, as in Fixup / DiT's zero-init); measured, PyTorch's default init
    # shrinks the signal through the temporal stacks so far that at init mu_o varied by 3e-5
    # over time, drowned by the unit reparameterisation noise. 'default': PyTorch's init.
    init: str = "kaiming"
    loss: VAELossConfig = field(default_factory=VAELossConfig)
    # Ablation switches of the paper's Table abl_vae (defaults: the full model, R4/R5).
    # object_kinematics=False (R1): no world-frame point block (the PointNet++ sees the
    # canonical points only) and the object pose enters the object descriptor as axis-angle +
    # translation instead of 6D + translation. hand_kinematics=False (R1, R2): no points in
    # the hand's frames (the root-relative and the 16 joint-frame blocks) and no object pose
    # in the joint frames in the hand descriptor (it keeps the 16 joint 6D rotations and the
    # hand translation). A removed block is fed as zeros: exactly a network without those
    # input channels (their first-layer weights get no gradient), same parameter count.
    # separate_latents=False (R1-R3): one encoder over [frame feature, object descriptor,
    # hand descriptor] gives one code of 2 x latent_dim per step that both decoders read (its
    # halves fill the z_o / z_h slots of a token, so tokens keep their layout).
    object_kinematics: bool = True
    hand_kinematics: bool = True
    separate_latents: bool = True

    @property
    def frame_dim(self) -> int:
        """Size of the shared per-frame PointNet++ feature (768 in the paper)."""
        return int(self.pointnet.global_mlp[-1])

    def validate(self, source: str = "VAEConfig") -> "VAEConfig":
        """Check cross-field consistency; returns ``self`` or raises :class:`InputError`."""
        p = self.pointnet
        check_positive(self, source, ("num_points", "frames", "branch_dim", "hidden_dim",
                                      "dilation_growth", "latent_dim"))
        check_positive(self, source, ("res_depth",), minimum=0)
        check_positive(p, f"{source}: pointnet", ("sa_npoints", "sa_nsamples", "sa_mlps",
                                                  "global_mlp", "cache_size"))
        if not all(r > 0 for r in p.sa_radii):
            raise InputError(source, "pointnet.sa_radii", "positive fractions of the object "
                             "radius", got=p.sa_radii)
        loss = self.loss
        check_positive(loss, f"{source}: loss", [f.name for f in dataclasses.fields(loss)
                                                 if f.name not in ("mesh_frame_stride",
                                                                   "pad_loss")], minimum=0)
        if loss.pad_loss not in PAD_LOSSES:
            raise InputError(source, "loss.pad_loss", " or ".join(map(repr, PAD_LOSSES)),
                             got=repr(loss.pad_loss))
        check_positive(loss, f"{source}: loss", ("mesh_frame_stride",))
        n_layers = len(p.sa_npoints)
        if not (len(p.sa_radii) == len(p.sa_nsamples) == len(p.sa_mlps) == n_layers):
            raise InputError(source, "pointnet", "sa_npoints/sa_radii/sa_nsamples/sa_mlps of "
                             "equal length", got=(len(p.sa_npoints), len(p.sa_radii),
                                                  len(p.sa_nsamples), len(p.sa_mlps)))
        if list(p.sa_npoints) != sorted(p.sa_npoints, reverse=True) or p.sa_npoints[0] > self.num_points:
            raise InputError(source, "pointnet.sa_npoints",
                             f"decreasing centroid counts <= num_points={self.num_points}",
                             got=p.sa_npoints)
        if self.frames % 4:
            raise InputError(source, "frames", "a multiple of 4", got=self.frames)
        if self.init not in ("kaiming", "default"):
            raise InputError(source, "init", "'kaiming' or 'default'", got=repr(self.init))
        if self.object_relative not in ("translation", "full"):
            raise InputError(source, "object_relative", "'translation' or 'full'",
                             got=repr(self.object_relative))
        return self

    def to_dict(self) -> dict:
        """Plain JSON-able dict (for checkpoints)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "checkpoint config") -> "VAEConfig":
        """Inverse of :meth:`to_dict` (missing keys take defaults; unknown keys are errors),
        except ``loss.pad_loss``: a config written before it existed trained with padded
        frames masked out, so a missing ``pad_loss`` reads as 'mask' (resuming or fine-tuning
        an old run keeps its objective)."""
        if isinstance(data, dict):
            loss = data.get("loss", {})
            if isinstance(loss, dict) and "pad_loss" not in loss:
                data = {**data, "loss": {**loss, "pad_loss": "mask"}}
        return from_dict(cls, data, source).validate(source)


def _vae_tiny() -> VAEConfig:
    # For tests: a few ms per sequence on a CPU. Works with as few as 64 object points.
    return VAEConfig(
        name="tiny", num_points=128, frames=16,
        pointnet=PointNetConfig(sa_npoints=(32, 16, 8), sa_radii=(0.3, 0.6, 1.0),
                                sa_nsamples=(8, 8, 4), sa_mlps=((16, 16), (16, 32), (32, 32)),
                                global_mlp=(32, 32), cache_size=64),
        branch_dim=32, hidden_dim=32, res_depth=1, latent_dim=8)


def _vae_small() -> VAEConfig:
    # Trains on a 2-core CPU in about an hour on a few thousand 160-frame sequences:
    # the per-frame PointNet++ dominates, so its first layer keeps few centroids.
    return VAEConfig(
        name="small", num_points=1024, frames=160,
        pointnet=PointNetConfig(sa_npoints=(32, 16, 8), sa_radii=(0.3, 0.6, 1.0),
                                sa_nsamples=(16, 8, 8), sa_mlps=((32, 32), (64, 64), (128, 128)),
                                global_mlp=(128, 256), cache_size=4096),
        branch_dim=128, hidden_dim=128, res_depth=2, latent_dim=32,
        loss=VAELossConfig(mesh_frame_stride=4))


def _vae_paper() -> VAEConfig:
    # The paper's sizes: 1024 points, 768-d frame feature, 256-d branch features, hidden 512,
    # latent N/4 x 32 per branch. SA widths follow PointNet++ SSG (the paper gives no widths).
    return VAEConfig(name="paper")


def _vae_paper_exact() -> VAEConfig:
    # The paper's sizes, objective, scene frame and augmentation, nothing of ours added
    # (line numbers: shared/paper/hoflow-paper.tex):
    # * sizes as 'paper': 1024 points (l. 162), 768-d frame feature, 256-d branch features,
    #   latents N/4 x 32 (l. 181), hidden 512 and two stride-2 stages (l. 289, 512);
    # * objective: "l1 losses for all reconstruction terms and beta = 1e-4" (l. 190-192), so
    #   no squared translation term (w_trans_l2 = 0) and L_mesh on every frame;
    # * frame: "object motions relative to the initial frame" (l. 54, 99, 501) with "random
    #   global 3D rotations to the whole manipulation sequence" (l. 292): the frame-0 object
    #   translation is removed and the world axes kept ('translation'), the only reading in
    #   which that augmentation does anything; `hoflow train vae` then applies uniform SO(3)
    #   rotations (--augment so3, its default);
    # * padding: "padded to 160 frames by repeating the last original frame" (l. 526), the
    #   padded frames supervised (pad_loss 'hold').
    # Not in the paper, kept as in 'paper': the He / zero-residual init (`init`), the PointNet++
    # SA widths, the KL normalisation (a mean per latent element).
    return VAEConfig(name="paper-exact", object_relative="translation",
                     loss=VAELossConfig(w_trans_l2=0.0, mesh_frame_stride=1, pad_loss="hold"))


VAE_PRESETS: dict[str, Callable[[], VAEConfig]] = {
    "tiny": _vae_tiny, "small": _vae_small, "paper": _vae_paper,
    "paper-exact": _vae_paper_exact,
}


def get_vae_config(name: str, **overrides: Any) -> VAEConfig:
    """A preset by name, with optional field overrides (a dict value partially overrides a
    nested config, e.g. ``get_vae_config('small', loss={'w_mesh': 10.0})``)."""
    if name not in VAE_PRESETS:
        raise InputError("--preset", None, f"one of {sorted(VAE_PRESETS)}", got=repr(name))
    return apply_overrides(VAE_PRESETS[name](), overrides, f"preset {name}")
