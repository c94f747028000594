"""Settings of the few-step flow head (:mod:`hoflow.models.flow.few_step`) and of its
distillation (:mod:`hoflow.training.distill`): :class:`FewStepConfig`, strict like every
config here.

The head is distilled from a trained flow head: a guided teacher ODE (CFG weight ``cfg``,
``teacher_solver`` with ``teacher_steps`` steps) is solved from noise to data for context rows
of the frozen MAR backbone, and the student learns its flow map on the dyadic grids of
``grid_steps`` (1 step of size 1, 2 of 1/2, 4 of 1/4). Sampling then takes ``steps`` student
steps per unmasking iteration, one backbone pass over the conditional rows only (the guidance
is in the student's weights), instead of ~2 x ``ode_steps`` head evaluations over
[conditional ‖ unconditional] rows.
"""

from __future__ import annotations

from dataclasses import dataclass

from hoflow.config.strict import check_positive, from_dict, to_dict
from hoflow.errors import InputError

__all__ = ["FewStepConfig"]

TEACHER_SOLVERS = ("euler", "midpoint", "heun")


@dataclass(frozen=True)
class FewStepConfig:
    """What the few-step head was distilled for and how (see the module docstring)."""

    cfg: float = 1.5                  # guidance weight in the teacher (distilled in)
    grid_steps: tuple[int, ...] = (1, 2, 4)   # step counts whose grid points are trained
    steps: int = 1                    # student steps per unmasking iteration when sampling
    teacher_solver: str = "heun"
    teacher_steps: int = 8            # a multiple of every grid step count
    rows: int = 16384                 # distillation rows (context x noise) drawn from the store
    rows_per_sequence: int = 8        # masked positions taken from one masked sequence

    @classmethod
    def from_dict(cls, d: dict, source: str = "few-step config") -> "FewStepConfig":
        """Rebuild from :meth:`to_dict` output (strict), validated."""
        return from_dict(cls, d, source).validate(source)

    def to_dict(self) -> dict:
        """Plain JSON-able dict."""
        return to_dict(self)

    def validate(self, source: str = "FewStepConfig") -> "FewStepConfig":
        """Range checks; returns self. One-line InputError naming the field."""
        check_positive(self, source, ("teacher_steps", "rows", "rows_per_sequence", "steps"))
        if not self.grid_steps or any(int(k) < 1 for k in self.grid_steps):
            raise InputError(source, "grid_steps", "step counts >= 1", got=self.grid_steps)
        bad = [k for k in self.grid_steps if self.teacher_steps % k]
        if bad:
            raise InputError(source, "teacher_steps", "a multiple of every grid step count "
                             f"{tuple(self.grid_steps)}", got=self.teacher_steps)
        if self.steps not in self.grid_steps:
            raise InputError(source, "steps", f"one of the trained grids {tuple(self.grid_steps)}",
                             got=self.steps)
        if self.teacher_solver not in TEACHER_SOLVERS:
            raise InputError(source, "teacher_solver", " | ".join(TEACHER_SOLVERS),
                             got=repr(self.teacher_solver))
        if not self.cfg >= 0:
            raise InputError(source, "cfg", "a guidance weight >= 0", got=self.cfg)
        return self
