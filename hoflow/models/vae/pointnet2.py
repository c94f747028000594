"""PointNet++ spatial encoder for the 57-d kinematic-aware point descriptors.

Input per frame: the object's P points, each with the 57-d descriptor of
:func:`hoflow.models.features.point_features` (canonical, world, root-relative and 16
joint-frame coordinates, metres). Output: one frame feature (768-d in the paper preset).
Three set-abstraction (SA) layers (farthest point sampling + ball query + shared MLP + max
pool) and a global layer (shared MLP over the last centroids + max pool), as in PointNet++ SSG.

Why the neighbourhoods are computed once per OBJECT, on the canonical points
--------------------------------------------------------------------------------
Every 3-channel block of the descriptor is the same canonical point set moved by a rigid
transform (object pose; object pose then the inverse of a joint transform). Rigid transforms
preserve distances, so "the k points within radius r of centroid c" is the same set in every
block and every frame: the object surface patch is a property of the object, not of where the
hand or object is. Computing FPS and ball query in canonical coordinates gives exactly that
set, once, independent of the frame, and free of the floating-point tie flips that grouping
by world coordinates (different rounding per frame) could cause. So the indices are computed
once per object, shared by all N frames of a sequence, and kept in an LRU cache across
training steps; recomputing them per frame (``per_frame_grouping=True``, kept for tests and
benchmarks) gives bit-identical results. Radii are fractions of the object's bounding radius
so small (3 cm) and large (25 cm) objects get comparable neighbourhoods.

Two exact reparametrisations that make it cheap
-------------------------------------------------
1. PointNet++ feeds each neighbour's [x_n - x_c, f_n] to a shared MLP; we use the full 57-d
   descriptor as "x" and also give the first layer the centre's own x_c (where the patch is,
   in every frame). The first layer is linear, so on [x_n - x_c, x_c, f_n] it equals
   ``W_a x_n + W_f f_n - W_c x_c + b`` (W_a = weight of x_n - x_c, W_a - W_c = weight of x_c).
2. Each descriptor is affine in the canonical point: ``x = M_f p + c_f`` with M_f (57,3) per
   frame. So ``W_a x_n = (W_a M_f) p_n + W_a c_f``: the first layer becomes a per-frame (C,3)
   matrix applied to the frame-independent grouped canonical points. The (B,N,P,57) descriptor
   tensor is never built and points outside every ball are never touched.
   :meth:`PointNet2Encoder.forward_explicit` is the same network evaluated the textbook way on
   materialised descriptors; the tests check both agree.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hoflow.config import PointNetConfig
from hoflow.errors import InputError

POINT_DIM = 57      # width of the kinematic-aware point descriptor
INPUT_SCALE = 10.0  # metres -> decimetres: puts coordinates at O(1) for default inits

# =============================================================================================
# Sampling and grouping (pure functions, device-agnostic)
# =============================================================================================


def farthest_point_sample(points: Tensor, npoint: int) -> Tensor:
    """Iterative farthest point sampling starting from index 0.

    Args: points (B,P,3). Returns (B,npoint) int64 indices; ties go to the lowest index.
    """
    B, P, _ = points.shape
    if npoint > P:
        raise InputError("farthest_point_sample", "npoint", f"<= the {P} points", got=npoint)
    batch = torch.arange(B, device=points.device)
    idx = torch.zeros(B, npoint, dtype=torch.long, device=points.device)
    min_d2 = torch.full((B, P), float("inf"), dtype=points.dtype, device=points.device)
    far = torch.zeros(B, dtype=torch.long, device=points.device)
    for i in range(npoint):
        idx[:, i] = far
        d2 = ((points - points[batch, far][:, None]) ** 2).sum(-1)
        min_d2 = torch.minimum(min_d2, d2)
        far = min_d2.argmax(-1)
    return idx


def ball_query(centroids: Tensor, points: Tensor, radius: Tensor, nsample: int) -> Tensor:
    """The first ``nsample`` points (in index order) with squared distance < radius^2.

    Args: centroids (B,S,3), points (B,P,3), radius (B,) per-batch radius (same units).
    Returns (B,S,nsample) int64; short balls are padded with their first index (as the
    reference CUDA kernel does). Each centroid must be one of the points (so a ball is
    never empty).
    """
    B, P, _ = points.shape
    d2 = ((centroids[:, :, None, :] - points[:, None, :, :]) ** 2).sum(-1)   # (B,S,P)
    inside = d2 < (radius.to(points.dtype) ** 2)[:, None, None]
    order = torch.arange(P, device=points.device).expand_as(d2)
    order = torch.where(inside, order, torch.full_like(order, P))
    first = order.sort(dim=-1).values[..., :nsample]                          # (B,S,<=K)
    if first.shape[-1] < nsample:
        pad = torch.full((*first.shape[:-1], nsample - first.shape[-1]), P,
                         dtype=first.dtype, device=first.device)
        first = torch.cat([first, pad], dim=-1)
    return torch.where(first == P, first[..., :1], first)


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """x (B,F,P,C) per-frame point values, idx (B,...) int64 shared by all F frames
    -> (B,F,...,C)."""
    B, F, P, C = x.shape
    flat = idx.reshape(B, 1, -1, 1).expand(B, F, -1, C)
    return torch.gather(x, 2, flat).reshape(B, F, *idx.shape[1:], C)


@dataclass
class Grouping:
    """Per SA level l: ``centroids[l]`` (B,S_l) indices into level l-1's points (level -1 =
    the P input points) and ``neighbours[l]`` (B,S_l,K_l) indices into the same set."""

    centroids: list[Tensor]
    neighbours: list[Tensor]

    def select(self, b: int) -> "Grouping":
        """The grouping of batch item ``b`` (batch size 1)."""
        return Grouping([c[b:b + 1] for c in self.centroids], [n[b:b + 1] for n in self.neighbours])

    def to(self, device: torch.device) -> "Grouping":
        """A copy with every index tensor on ``device``."""
        return Grouping([c.to(device) for c in self.centroids],
                        [n.to(device) for n in self.neighbours])

    @staticmethod
    def cat(parts: list["Grouping"]) -> "Grouping":
        """Concatenate groupings along the batch dimension."""
        n_levels = len(parts[0].centroids)
        return Grouping([torch.cat([p.centroids[l] for p in parts]) for l in range(n_levels)],
                        [torch.cat([p.neighbours[l] for p in parts]) for l in range(n_levels)])


def object_radius(points: Tensor) -> Tensor:
    """(B,P,3) -> (B,) max distance of the points from their centroid (metres)."""
    return (points - points.mean(1, keepdim=True)).norm(dim=-1).amax(-1).clamp_min(1e-6)


@torch.no_grad()
def compute_grouping(canonical: Tensor, cfg: PointNetConfig) -> Grouping:
    """FPS + ball query for every SA level, from canonical points (B,P,3) (metres)."""
    radius = object_radius(canonical)
    xyz = canonical
    cents, nbrs = [], []
    for npoint, frac, nsample in zip(cfg.sa_npoints, cfg.sa_radii, cfg.sa_nsamples):
        cidx = farthest_point_sample(xyz, npoint)
        centre_xyz = torch.gather(xyz, 1, cidx[..., None].expand(-1, -1, 3))
        nbrs.append(ball_query(centre_xyz, xyz, frac * radius, nsample))
        cents.append(cidx)
        xyz = centre_xyz
    return Grouping(cents, nbrs)


class GroupingCache:
    """LRU of per-object :class:`Grouping` (batch size 1 each), keyed by object id or by a
    SHA-1 of the canonical points. An id must identify one canonical point set: do not reuse
    ids across stores, and never augment canonical points (rotate the object POSE instead)."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._store: OrderedDict = OrderedDict()
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key_for(points: Tensor, object_id: int | None) -> tuple:
        """Cache key of one object's canonical points (P,3): its id if >= 0, else a SHA-1."""
        if object_id is not None and int(object_id) >= 0:
            return ("id", int(object_id), int(points.shape[0]))
        digest = hashlib.sha1(points.detach().float().cpu().contiguous().numpy().tobytes())
        return ("sha1", digest.hexdigest())

    def get(self, canonical: Tensor, cfg: PointNetConfig,
            object_ids: Tensor | None = None) -> Grouping:
        """canonical (B,P,3), object_ids (B,) or None -> Grouping for the batch."""
        ids = object_ids.tolist() if object_ids is not None else [None] * canonical.shape[0]
        parts: list[Grouping | None] = []
        missing: list[int] = []
        keys = [self.key_for(canonical[b], ids[b]) for b in range(canonical.shape[0])]
        for b, key in enumerate(keys):
            if key in self._store:
                self._store.move_to_end(key)
                parts.append(self._store[key].to(canonical.device))
                self.hits += 1
            else:
                parts.append(None)
                missing.append(b)
        if missing:
            self.misses += len(missing)
            fresh = compute_grouping(canonical[missing], cfg)
            for j, b in enumerate(missing):
                parts[b] = fresh.select(j)
                self._store[keys[b]] = parts[b]
                while len(self._store) > self.maxsize:
                    self._store.popitem(last=False)
        return Grouping.cat(parts)  # type: ignore[arg-type]


# =============================================================================================
# Layers
# =============================================================================================


def _mlp(widths: list[int]) -> nn.Sequential:
    """ReLU after each Linear widths[0]->widths[1]->...; the input is already activated."""
    layers: list[nn.Module] = []
    for i in range(len(widths) - 1):
        layers += [nn.Linear(widths[i], widths[i + 1]), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _gather_xyz(xyz: Tensor, idx: Tensor) -> Tensor:
    """xyz (B,P,3), idx (B,...) -> (B,...,3)."""
    B = xyz.shape[0]
    return torch.gather(xyz, 1, idx.reshape(B, -1, 1).expand(-1, -1, 3)).reshape(*idx.shape, 3)


class SetAbstraction(nn.Module):
    """One SA level: group (given indices), shared MLP on [x_n - x_c, x_c, f_n], max over ball.

    ``in_feat`` = width of the incoming point features (0 at the first level, where the 57-d
    descriptor x itself is the only input)."""

    def __init__(self, in_feat: int, widths: tuple[int, ...]):
        super().__init__()
        self.in_feat = in_feat
        self.point_in = nn.Linear(POINT_DIM + in_feat, widths[0])      # U = W_a x + W_f f + b
        self.centre_in = nn.Linear(POINT_DIM, widths[0], bias=False)   # V = W_c x_c
        self.rest = _mlp([widths[0], *widths[1:]])
        self.norm = nn.LayerNorm(widths[-1])

    def _finish(self, h: Tensor) -> Tensor:
        return self.norm(self.rest(torch.relu(h)).amax(dim=-2))    # max over the ball

    def forward(self, xyz: Tensor, M: Tensor, c: Tensor, feat: Tensor | None, cidx: Tensor,
                nidx: Tensor) -> tuple[Tensor, Tensor]:
        """Factored form. xyz (B,P,3) canonical positions of this level's input points;
        descriptors x = M p + c with M (B,F,57,3), c (B,F,57) (never materialised); feat
        (B,F,P,C) or None; cidx (B,S), nidx (B,S,K). -> (centre xyz (B,S,3), (B,F,S,C_out)).

        Grouped activations use the layout (B,S,K,F,C): the big product then comes out of one
        bmm without a permuting copy, and frames share the ball indices."""
        B, F = M.shape[:2]
        S, K = nidx.shape[1:]
        Wa, Wc = self.point_in.weight[:, :POINT_DIM], self.centre_in.weight
        C1 = Wa.shape[0]
        A = (Wa @ M).permute(0, 3, 1, 2).reshape(B, 3, F * C1)        # (B,3,F*C1)
        p_n, p_c = _gather_xyz(xyz, nidx), _gather_xyz(xyz, cidx)      # frame-independent
        # per (frame, centre) offset: (W_a - W_c) c + b - (W_c M) p_c     (B,F,S,C1), small
        e = (c @ (Wa - Wc).T + self.point_in.bias)[:, :, None] \
            - torch.einsum("bsj,bfcj->bfsc", p_c, Wc @ M)
        h = torch.bmm(p_n.reshape(B, S * K, 3), A).view(B, S, K, F, C1) \
            + e.permute(0, 2, 1, 3)[:, :, None]
        if feat is not None:
            u = (feat @ self.point_in.weight[:, POINT_DIM:].T).permute(0, 2, 1, 3)  # (B,P,F,C1)
            idx = nidx.reshape(B, S * K, 1, 1).expand(-1, -1, F, C1)
            h = h + torch.gather(u, 1, idx).view(B, S, K, F, C1)
        h = self.rest(torch.relu_(h)).max(dim=2).values                 # (B,S,F,C_out)
        return p_c, self.norm(h.transpose(1, 2))

    def forward_explicit(self, x: Tensor, feat: Tensor | None, cidx: Tensor, nidx: Tensor
                         ) -> tuple[Tensor, Tensor]:
        """Reference form on materialised descriptors x (B,F,P,57) -> (x_c, features)."""
        u = self.point_in(x if feat is None else torch.cat([x, feat], dim=-1))
        x_c = gather_points(x, cidx)
        h = gather_points(u, nidx) - self.centre_in(x_c)[..., None, :]
        return x_c, self._finish(h)


class PointNet2Encoder(nn.Module):
    """Per-frame PointNet++ over the 57-d descriptors -> (B,F,D) frame features.

    The descriptor of canonical point p in frame f is affine in p: ``x = M_f p + c_f`` (every
    block is a rigid transform, see :func:`hoflow.models.features.point_affine`), so the first
    layer of each level is applied as per-frame 3-column matrices to the shared canonical
    points: the (B,F,P,57) tensor is never built. :meth:`forward_explicit` is the same
    network on materialised descriptors (the reference the tests compare against)."""

    def __init__(self, cfg: PointNetConfig):
        super().__init__()
        self.cfg = cfg
        layers, c = [], 0
        for widths in cfg.sa_mlps:
            layers.append(SetAbstraction(c, widths))
            c = widths[-1]
        self.sa = nn.ModuleList(layers)
        self.global_in = nn.Linear(POINT_DIM + c, cfg.global_mlp[0])
        self.global_rest = _mlp(list(cfg.global_mlp))
        self.out_norm = nn.LayerNorm(cfg.global_mlp[-1])
        self.cache = GroupingCache(cfg.cache_size)

    @property
    def out_dim(self) -> int:
        """Width D of the frame feature."""
        return int(self.cfg.global_mlp[-1])

    def grouping(self, canonical: Tensor, object_ids: Tensor | None = None) -> Grouping:
        """Cached per-object indices for canonical points (B,P,3)."""
        return self.cache.get(canonical, self.cfg, object_ids)

    def _global(self, h: Tensor) -> Tensor:
        return self.out_norm(self.global_rest(torch.relu(h)).amax(dim=-2))

    def forward(self, canonical: Tensor, M: Tensor, c: Tensor, object_ids: Tensor | None = None,
                per_frame_grouping: bool = False) -> Tensor:
        """canonical (B,P,3) metres; M (B,F,57,3), c (B,F,57) descriptor maps (metres);
        object_ids (B,) or None. ``per_frame_grouping`` recomputes FPS + ball query for every
        frame (from canonical points, uncached): same result, for tests and benchmarks only.
        Returns (B,F,D)."""
        B, F = M.shape[:2]
        if canonical.dim() != 3 or canonical.shape[0] != B or canonical.shape[-1] != 3 \
                or M.shape[2:] != (POINT_DIM, 3) or c.shape != (B, F, POINT_DIM):
            raise InputError("PointNet2Encoder", "inputs", f"canonical (B,P,3), M (B,F,{POINT_DIM},3), "
                             f"c (B,F,{POINT_DIM})", got=(tuple(canonical.shape), tuple(M.shape),
                                                         tuple(c.shape)))
        if per_frame_grouping:
            canonical = canonical.repeat_interleave(F, dim=0)
            groups = compute_grouping(canonical, self.cfg)
            M, c = M.reshape(B * F, 1, POINT_DIM, 3), c.reshape(B * F, 1, POINT_DIM)
        else:
            groups = self.grouping(canonical, object_ids)
        M, c = M * INPUT_SCALE, c * INPUT_SCALE   # scaling x scales both maps
        xyz, feat = canonical, None
        for layer, cidx, nidx in zip(self.sa, groups.centroids, groups.neighbours):
            xyz, feat = layer(xyz, M, c, feat, cidx, nidx)
        Wx = self.global_in.weight[:, :POINT_DIM]
        geo = torch.einsum("bsj,bfcj->bfsc", xyz, Wx @ M) + (c @ Wx.T)[:, :, None]
        h = geo + feat @ self.global_in.weight[:, POINT_DIM:].T + self.global_in.bias
        return self._global(h).reshape(B, F, -1)

    def forward_explicit(self, x: Tensor, canonical: Tensor) -> Tensor:
        """Reference: x (B,F,P,57) materialised descriptors, canonical (B,P,3) -> (B,F,D)."""
        groups = compute_grouping(canonical, self.cfg)
        x, feat = x * INPUT_SCALE, None
        for layer, cidx, nidx in zip(self.sa, groups.centroids, groups.neighbours):
            x, feat = layer.forward_explicit(x, feat, cidx, nidx)
        return self._global(self.global_in(torch.cat([x, feat], dim=-1)))

    def flops_per_frame(self, num_points: int) -> int:
        """Forward FLOPs (2 per multiply-add) of the factored :meth:`forward` for one frame,
        counted from the layer shapes (matrix products only; norms, ReLU, max not counted)."""
        del num_points  # the factored form never touches points outside the balls
        macs, c_prev, n_prev = 0, 0, None
        for npoint, nsample, widths in zip(self.cfg.sa_npoints, self.cfg.sa_nsamples,
                                           self.cfg.sa_mlps):
            c1 = widths[0]
            macs += 2 * c1 * POINT_DIM * 3 + POINT_DIM * c1    # A, Cm, d (per frame)
            macs += npoint * nsample * 3 * c1 + npoint * 3 * c1  # geometric part, grouped
            if c_prev:
                macs += n_prev * c_prev * c1                      # feature part per point
            macs += npoint * nsample * sum(a * b for a, b in zip(widths[:-1], widths[1:]))
            n_prev, c_prev = npoint, widths[-1]
        g = self.cfg.global_mlp
        macs += g[0] * POINT_DIM * 3 + n_prev * 3 * g[0] + POINT_DIM * g[0]
        macs += n_prev * c_prev * g[0] + n_prev * sum(a * b for a, b in zip(g[:-1], g[1:]))
        return 2 * macs
