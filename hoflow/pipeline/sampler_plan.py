"""Which sampler a generation call runs: the distilled few-step head or the multi-step ODE
head, and in which precision (issue 19). One decision, recorded in every sample's
``metadata["sampler"]``.

* **Head.** A checkpoint with a few-step head (``hoflow train distill``) uses it when the call
  names neither a solver nor ODE steps and asks for the guidance weight it was distilled at
  (the checkpoint's default CFG); ``solver="distilled"`` asks for it explicitly (``steps``:
  its steps per iteration, one of the distilled grids); any ODE solver (``"heun"``, ...), ODE
  steps, or another guidance weight runs the multi-step ODE head, which every checkpoint has.
* **Precision.** ``"auto"`` (default): :func:`hoflow.utils.precision.resolve_precision` (bf16
  only where it measures faster: CUDA, AMX / AVX512-BF16 CPUs, or a CPU whose cached probe says
  so; the environment variable ``HOFLOW_PRECISION`` pins the answer); ``"fp32"`` / ``"bf16"`` /
  ``"fp16"`` as given; the old ``bf16=True`` means ``"bf16"``.
"""

from __future__ import annotations

from dataclasses import dataclass

from hoflow.config import FlowConfig
from hoflow.config.few_step import FewStepConfig
from hoflow.errors import InputError
from hoflow.utils.precision import resolve_precision


@dataclass(frozen=True)
class SamplerPlan:
    """The resolved sampler settings of one generation call."""

    distilled: bool          # the few-step head (True) or the multi-step ODE head
    solver: str              # 'distilled' | 'euler' | 'midpoint' | 'heun' | 'dopri5'
    steps: int               # student steps or ODE steps per unmasking iteration
    cfg: float               # guidance weight (the distilled one for the few-step head)
    precision: str           # 'fp32' | 'bf16' | 'fp16'
    precision_reason: str

    def metadata(self, iterations: int) -> dict:
        """``metadata["sampler"]`` of a generated sequence."""
        return {"iterations": iterations, "cfg": self.cfg, "solver": self.solver,
                "steps": self.steps, "precision": self.precision,
                "precision_reason": self.precision_reason}


def plan_sampler(flow_cfg: FlowConfig, few_step: dict | None, *, solver: str | None = None,
                 steps: int | None = None, cfg: float | None = None,
                 precision: str | None = "auto", bf16: bool = False,
                 device="cpu") -> SamplerPlan:
    """The sampler for a call's options (module docstring). ``few_step``: the checkpoint's
    ``GeneratorCheckpoint.few_step`` (or None)."""
    choice = resolve_precision("bf16" if bf16 else (precision or "auto"), device)
    w = flow_cfg.cfg if cfg is None else float(cfg)
    fs = FewStepConfig.from_dict(few_step["config"]) if few_step else None
    if solver == "distilled":
        if fs is None:
            raise InputError("--solver", None, "an ODE solver (euler | midpoint | heun | "
                             "dopri5): this checkpoint has no few-step head (`hoflow train "
                             "distill` adds one)", got="'distilled'")
        if abs(w - fs.cfg) > 1e-9:
            raise InputError("--cfg", None, f"{fs.cfg:g}, the guidance weight distilled into "
                             "the few-step head (other weights: --solver heun)", got=w)
    use = fs is not None and (solver == "distilled" or (
        solver is None and steps is None and abs(w - fs.cfg) <= 1e-9))
    if use:
        k = fs.steps if steps is None else int(steps)
        if k not in fs.grid_steps:
            raise InputError("--ode-steps", None, "with --solver distilled, one of the "
                             f"distilled step counts {tuple(fs.grid_steps)}", got=k)
        return SamplerPlan(True, "distilled", k, fs.cfg, choice.precision, choice.reason)
    return SamplerPlan(False, solver or flow_cfg.solver, int(steps or flow_cfg.ode_steps), w,
                       choice.precision, choice.reason)
