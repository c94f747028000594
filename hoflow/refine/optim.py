"""The refinement's optimisers, each sequence of a batch on its own: its result does not
depend on what else is in the batch (as a generated sample does not).

* :class:`MaskedAdam` — Adam (elementwise, so sequences never interact), with a per-sequence
  freeze: a sequence stops moving once nothing of it is deeper than ``adam_until``; and
  optional per-knot step scales and momentum drops (the caller's step limits), and a bound
  applied to each step's proposed update (the caller's: :func:`hoflow.refine.core._step_bound`).
* :class:`BatchLBFGS` — L-BFGS with one memory, one step length and one line search per
  sequence, one batch evaluation per step: every sequence either accepts its trial point
  (Armijo sufficient decrease) and takes a new L-BFGS direction, or halves its step.
  Curvature-aware, so a hand lands on a margin instead of overshooting it when a hinge
  switches off, and a nearly right hand is barely moved.

Parameters are a list of tensors whose leading axis is a knot; ``knot_seq`` (per tensor, (K,)
int64) says which sequence each knot belongs to.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

__all__ = ["MaskedAdam", "BatchLBFGS", "run_lbfgs"]


class MaskedAdam:
    """Adam over ``params`` where only sequences in ``active`` (S,) bool move."""

    def __init__(self, params: list[Tensor], knot_seq: list[Tensor], lr: float,
                 betas: tuple[float, float], eps: float):
        self.params, self.knot_seq = params, knot_seq
        self.lr, (self.b1, self.b2), self.eps = lr, betas, eps
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self.t = None   # per-knot step counts (bias correction), per tensor

    @torch.no_grad()
    def step(self, active: Tensor, limits: list | None = None, bound=None) -> None:
        """One step for the sequences ``active`` (S,) bool; gradients in ``p.grad``;
        ``limits``: per tensor None or (scale (K,1), drop (K,1) bool): the knots' steps as
        fractions of ``lr``, and the knots whose momentum is dropped before this step.
        ``bound``: None or a function of the proposed updates (one per tensor) returning
        per tensor a (K,1) factor (or None) applied to them."""
        if self.t is None:
            self.t = [torch.zeros(len(p), device=p.device) for p in self.params]
        limits = limits or [None] * len(self.params)
        updates = []
        for p, m, v, t, ks, lim in zip(self.params, self.m, self.v, self.t, self.knot_seq,
                                       limits):
            sc = None
            if lim is not None:
                sc, drop = lim
                m.mul_(~drop)
            on = active[ks]
            g = p.grad if p.grad is not None else torch.zeros_like(p)
            w = on.to(p.dtype)[:, None]
            m.mul_(1 - w * (1 - self.b1)).add_(w * (1 - self.b1) * g)
            v.mul_(1 - w * (1 - self.b2)).add_(w * (1 - self.b2) * g * g)
            t.add_(on.to(t.dtype))
            tc = t.clamp_min(1)[:, None]
            mh = m / (1 - self.b1 ** tc)
            vh = v / (1 - self.b2 ** tc)
            lr = self.lr if sc is None else self.lr * sc
            updates.append(w * lr * mh / (vh.sqrt() + self.eps))
        factors = bound(updates) if bound is not None else [None] * len(updates)
        for p, u, f in zip(self.params, updates, factors):
            p.sub_(u if f is None else u * f)


class BatchLBFGS:
    """Per-sequence L-BFGS (see the module docstring).

    Args:
        params: the leaf tensors (updated in place: they hold the trial point while the
            objective is evaluated, the accepted point after :meth:`tell`).
        knot_seq: per tensor, the sequence of each knot (K,) int64. num_seqs: S.
        history: pairs kept per sequence. max_step: no parameter moves more than this per
            step (parameter units, ~mm: a trust region; a step that overshoots into the
            object between two re-selections of the watched vertices would go unseen).
    """

    def __init__(self, params: list[Tensor], knot_seq: list[Tensor], num_seqs: int,
                 history: int = 10, c1: float = 1e-4, max_step: float = 2.0):
        self.params, self.S, self.history, self.c1 = params, num_seqs, history, c1
        self.max_step = max_step
        self.seg = torch.cat([ks[:, None].expand(p.shape[0], p[0].numel()).reshape(-1)
                              for p, ks in zip(params, knot_seq)])
        self.reset()

    def reset(self) -> None:
        """Forget the memory (the objective changed: the watched vertices were re-chosen)."""
        self.x = None
        self.mem: list[tuple[Tensor, Tensor, Tensor]] = []

    def _flat(self, grads: bool = False) -> Tensor:
        if grads:
            return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                              for p in self.params])
        return torch.cat([p.detach().reshape(-1) for p in self.params])

    def _set(self, flat: Tensor) -> None:
        with torch.no_grad():
            i = 0
            for p in self.params:
                n = p.numel()
                p.copy_(flat[i:i + n].view_as(p))
                i += n

    def _dot(self, a: Tensor, b: Tensor) -> Tensor:
        return torch.zeros(self.S, dtype=a.dtype, device=a.device).index_add_(0, self.seg, a * b)

    def _direction(self, g: Tensor) -> Tensor:
        """Two-loop recursion, per sequence; for a sequence without memory (or without
        descent) steepest descent ``-g * min(1, 1 / |g|_1)`` as torch's L-BFGS starts (a
        small gradient gives a small step: 1 parameter unit is ~1 mm)."""
        q = -g
        alphas = []
        for s, y, rho in reversed(self.mem):
            a = rho * self._dot(s, q)
            q = q - a[self.seg] * y
            alphas.append(a)
        q = q * self.gamma[self.seg]
        for (s, y, rho), a in zip(self.mem, reversed(alphas)):
            b = rho * self._dot(y, q)
            q = q + (a - b)[self.seg] * s
        l1 = torch.zeros(self.S, dtype=g.dtype, device=g.device).index_add_(0, self.seg, g.abs())
        steep = -g * (1.0 / l1.clamp_min(1.0))[self.seg]
        fallback = (self.count == 0) | (self._dot(g, q) >= 0)
        return torch.where(fallback[self.seg], steep, q)

    @torch.no_grad()
    def tell(self, f: Tensor) -> None:
        """After an evaluation at the current trial point: ``f`` (S,) objective values,
        gradients in ``p.grad``. Accept or shorten per sequence and place the next trial."""
        xt, gt = self._flat(), self._flat(grads=True)
        if self.x is None:                      # first evaluation: the start point
            self.x, self.f, self.g = xt, f.clone(), gt
            self.count = torch.zeros(self.S, dtype=torch.long, device=f.device)
            self.gamma = torch.ones(self.S, dtype=f.dtype, device=f.device)
            self.d = self._direction(gt)
            self.step = self._cap(self.d)
        else:
            slope = self._dot(self.g, self.d)
            ok = f <= self.f + self.c1 * self.step * slope
            okv = ok[self.seg]
            s, y = xt - self.x, gt - self.g
            sy = self._dot(s, y)
            good = ok & (sy > 1e-10)
            if good.any():
                gv = good[self.seg]
                rho = torch.where(good, 1.0 / sy.clamp_min(1e-10), torch.zeros_like(sy))
                self.mem.append((s * gv, y * gv, rho))
                self.mem = self.mem[-self.history:]
                self.gamma = torch.where(good, sy / self._dot(y, y).clamp_min(1e-20), self.gamma)
                self.count = self.count + good.long()
            self.x = torch.where(okv, xt, self.x)
            self.g = torch.where(okv, gt, self.g)
            self.f = torch.where(ok, f, self.f)
            self.d = torch.where(okv, self._direction(self.g), self.d)
            self.step = torch.where(ok, self._cap(self.d), 0.5 * self.step)
        self._set(self.x + self.step[self.seg] * self.d)

    def _cap(self, d: Tensor) -> Tensor:
        """Per-sequence step length 1, shortened so no component exceeds ``max_step``."""
        big = torch.zeros(self.S, dtype=d.dtype, device=d.device).scatter_reduce(
            0, self.seg, d.abs(), "amax")
        return (self.max_step / big.clamp_min(1e-12)).clamp(max=1.0)

    @torch.no_grad()
    def finish(self) -> None:
        """Put the best accepted point back into the parameters."""
        if self.x is not None:
            self._set(self.x)


def run_lbfgs(opt: BatchLBFGS, evaluate: Callable[[], Tensor], steps: int,
              reselect: Callable[[], None], every: int) -> int:
    """``steps`` evaluations of ``evaluate()`` (returns (S,) objectives, gradients in the
    params), ``reselect()`` and a fresh memory every ``every`` (0: never). Returns the
    number of evaluations."""
    for k in range(steps):
        if every and k and k % every == 0:
            opt.finish()
            reselect()
            opt.reset()
        opt.tell(evaluate())
    opt.finish()
    return steps
