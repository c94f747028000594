"""ODE solvers for the flow head, integrating dx/dτ = v(x, τ) from τ = 0 (noise) to 1 (data).

Fixed-step ``euler`` (order 1), ``midpoint`` and ``heun`` (order 2) are a few lines each, need
no host synchronisation and are graph/compile friendly. ``dopri5`` goes through the optional
``torchdiffeq`` with SiT's default tolerances (atol 1e-6, rtol 1e-3), for paper-faithful runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from hoflow.errors import InputError

SOLVERS = ("euler", "midpoint", "heun", "dopri5")
Velocity = Callable[[Tensor, Tensor], Tensor]  # (x (N,D), tau (N,)) -> (N,D)


@dataclass
class ODEResult:
    """End state of an ODE solve and its velocity-evaluation count."""

    x: Tensor        # (N, D) state at τ = 1
    nfe: int         # velocity evaluations (each over all N rows)


def nfe_per_solve(solver: str, steps: int) -> int | None:
    """Velocity evaluations of one fixed-step solve (None for adaptive dopri5)."""
    return {"euler": steps, "midpoint": 2 * steps, "heun": 2 * steps}.get(solver)


def integrate(f: Velocity, x0: Tensor, steps: int = 8, solver: str = "heun",
              t0: float = 0.0, t1: float = 1.0, atol: float = 1e-6,
              rtol: float = 1e-3) -> ODEResult:
    """Integrate ``f`` from ``x0`` (N, D) over [t0, t1] with ``steps`` uniform steps."""
    if solver not in SOLVERS:
        raise InputError("--solver", None, f"one of {', '.join(SOLVERS)}", got=repr(solver))
    if solver == "dopri5":
        return _dopri5(f, x0, t0, t1, atol, rtol)
    if steps < 1:
        raise InputError("--steps", None, "at least 1 ODE step", got=steps)
    n = x0.shape[0]
    dt = (t1 - t0) / steps
    x, nfe = x0, 0

    def tau(t: float) -> Tensor:
        return torch.full((n,), t, device=x0.device, dtype=x0.dtype)

    for i in range(steps):
        t = t0 + i * dt
        if solver == "euler":
            x = x + dt * f(x, tau(t))
            nfe += 1
        elif solver == "midpoint":
            k1 = f(x, tau(t))
            x = x + dt * f(x + 0.5 * dt * k1, tau(t + 0.5 * dt))
            nfe += 2
        else:  # heun: explicit trapezoid
            k1 = f(x, tau(t))
            k2 = f(x + dt * k1, tau(t + dt))
            x = x + 0.5 * dt * (k1 + k2)
            nfe += 2
    return ODEResult(x, nfe)


def _dopri5(f: Velocity, x0: Tensor, t0: float, t1: float, atol: float,
            rtol: float) -> ODEResult:
    try:
        from torchdiffeq import odeint
    except ImportError:
        raise InputError("--solver dopri5", None, "the optional package torchdiffeq "
                         "(pip install torchdiffeq)", got="not installed")
    count = [0]
    n = x0.shape[0]

    def g(t: Tensor, x: Tensor) -> Tensor:
        count[0] += 1
        return f(x, t.expand(n).to(x.dtype))

    ts = torch.tensor([t0, t1], device=x0.device, dtype=x0.dtype)
    out = odeint(g, x0, ts, method="dopri5", atol=atol, rtol=rtol)
    return ODEResult(out[-1], count[0])
