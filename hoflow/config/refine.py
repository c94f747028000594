"""Settings of the contact-aware refinement (:func:`hoflow.refine.refine_sequences`):
:class:`RefineConfig`, strict like every config here (``from_dict`` refuses unknown keys and
wrongly typed values with a one-line :class:`~hoflow.errors.InputError`).

Lengths are metres, speeds m/s, times seconds, angles radians. The energy's terms and what
each weight multiplies are described in :mod:`hoflow.refine.energy`; the defaults were
chosen on held-out raw samples with ``benchmarks/refine_heldout.py``
(``benchmarks/results/refine_heldout.md``; speed: ``benchmarks/results/refine_speed.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

from hoflow.config.strict import check_positive, from_dict, to_dict
from hoflow.errors import InputError

__all__ = ["RefineConfig", "OPTIMIZERS"]

OPTIMIZERS = ("adam", "lbfgs", "adam+lbfgs")


@dataclass(frozen=True)
class RefineConfig:
    """Refinement settings (see :mod:`hoflow.refine` for the energy).

    ``iterations`` 0 leaves every sequence as it is (the energies are still reported).
    """

    # -- optimiser ---------------------------------------------------------------------------
    iterations: int = 30              # energy evaluations with a gradient, in all
    # 'adam+lbfgs': Adam while some vertex is deeper than adam_until (at most iterations -
    # lbfgs_steps steps), then L-BFGS with the rest; 'adam' / 'lbfgs' alone
    optimizer: str = "adam+lbfgs"
    lbfgs_steps: int = 5
    adam_until: float = 0.001
    # Adam step in metres for translations; rotations step lr / 0.1 m (wrist) and lr / 0.05 m
    # (finger joints) radians, i.e. about the same displacement at the hand's extremities.
    # Decays linearly to lr_final_fraction * lr over the Adam steps.
    # 0.01: deep penetration (a hand 3 cm inside a cylinder) needs the travel; 0.003 (the
    # first setting) left IV_r 3.5 cm^3 at 30 steps on a 32-file held-out subset, 0.01 0.86
    # (benchmarks/results/refine_heldout.md)
    lr: float = 0.01
    lr_final_fraction: float = 0.05
    # on knots no contact row uses (nothing pulls the hand back there), each Adam step is at
    # most what is left to fix (the farthest a watched vertex still has to go past its
    # margin; at least 0.1 lr) and the momentum is dropped once nothing is: Adam's early
    # steps are ~lr whatever the gradient, so a hand 3 mm inside a still object was thrown
    # 1-2 cm off (benchmarks/results/refine_heldout.md, sixth session)
    limit_free_steps: bool = True
    # in a sequence that is nearly right (no knot with more than step_bound_until to fix at
    # the first step), each knot's Adam update is scaled so that no hand vertex moves
    # (bounded from the update's size) farther than the knot still has to fix (at least
    # step_bound_floor). Adam's first step is ~lr in every parameter whatever the gradient,
    # so a grip 1.5-3 mm inside a held object was thrown and pulled back, ending 1-10 cm from
    # where it was (the ground truth itself, refined: CR_r 0.029 -> 0.014, Phy 0.63 -> 0.50).
    # Not in deeper sequences (nor the second round): bounded there, hands 3 cm inside a mug
    # or in the walls of tubs and bowls stayed inside, their way out being longer than their
    # depth (258 held-out raw samples with every knot bounded: CR_r 0.0194 -> 0.0240 but
    # IV_r 0.17 -> 0.43 cm^3). 4 mm: every one of the 258 samples is refined as before, bit
    # for bit (5 mm bounds 7 of them: one bowl 2.2 -> 7.0 cm^3); refining the ground truth,
    # CR_r 0.0139 -> 0.0212 and Phy 0.495 -> 0.610 (benchmarks/results/refine_heldout.md)
    step_bound: bool = True
    step_bound_floor: float = 0.0005
    step_bound_until: float = 0.004
    adam_beta1: float = 0.5           # little momentum: no overshoot when a hinge switches off
    adam_beta2: float = 0.99
    # Adam's eps, in energy per parameter unit: gradients well below it (a fraction of a mm of
    # violation on a few vertices) take proportionally small steps, as in gradient descent,
    # instead of Adam's full normalised step, so a hand that is nearly right is barely moved
    adam_eps: float = 10.0
    # corrections are linear between knots every knot_frames frames (1 = every frame): one
    # knot sees the gradients of several frames, the correction cannot flicker
    knot_frames: int = 2
    # the watched vertices (near the object; the closest contact vertices) are chosen again
    # at the current pose, and re-skinned exactly, every this many Adam steps (0: at the
    # start). 4, not 8: Adam's early steps move a hand up to lr each, so in 8 steps vertices
    # outside the 8 mm band reach the object unseen (32 held-out samples: IV_r 0.81 -> 0.51
    # cm^3, about +25 % time; benchmarks/results/refine_heldout.md)
    reselect_every: int = 4
    # Adam's penetration term alternates between even and odd frames (about half the cost of
    # a step), except in its last final_full_steps steps
    alternate_frames: bool = True
    final_full_steps: int = 5
    # a second round for the few sequences still deep inside after ``iterations`` (a hand in
    # a tub or bowl: half the mean IV is in the worst tenth of the sequences): those whose
    # watched vertices are, summed, deeper than extra_depth_sum per frame (metres; a proxy
    # of the intersection volume, mean over frames; the deepest vertex alone is past 2 mm in
    # nearly every sequence) get extra_iterations more, as a batch of their own, from where
    # the first round left them (0: no second round), Adam starting at extra_lr_fraction * lr
    # (the full lr's first steps undo much of what the first round settled). On 32 held-out
    # samples: IV_r 0.61 -> 0.28 cm^3 (full lr: 0.31; 20 more: 0.36, at the full lr 0.61);
    # on all 258, about 1 sequence in 5 and +15 % time (30 more for every sequence: IV_r
    # 0.55 -> 0.27, +85 %; benchmarks/results/refine_heldout.md). 60, not 30: the demo's hard
    # sample ('pick up the mug', seed 0, a hand 3 cm inside the mug) ended 0.66-1.59 cm^3
    # inside over 6 draws of 1e-6 m noise on its input with 30 (the optimisation is chaotic
    # at that scale), 0.49-0.73 with 60 (eighth session)
    extra_iterations: int = 60
    extra_depth_sum: float = 0.004
    extra_lr_fraction: float = 0.5
    # -- weights (energies per frame; lengths in mm, angles in rad) --------------------------
    # 60 (was 30) with contact_vertices_max 60: more vertices pulled in need a firmer push
    # out (258 held-out samples: IV_r 0.260 -> 0.221 cm^3, CR_r 0.0156 -> 0.0187;
    # benchmarks/results/refine_heldout.md, fifth session)
    w_penetration: float = 60.0       # sum over hand vertices of relu(margin - d)^2
    w_contact: float = 10.0           # sum over the k closest region vertices of relu(d - m)^2
    # on contact rows that are at most shallow_depth inside the object (their deepest watched
    # vertex, at the last re-selection of the watched vertices), the contact weight is
    # w_contact_shallow instead (None: w_contact everywhere, the default): a grip that is
    # out of the object closes harder, a hand still deep inside is not held in by the pull.
    # The CR-leaning choice, off by default: 30 on all 258 held-out raw samples raised CR_r
    # 0.0194 -> 0.0233 (0.79x the ground truth's; held frames' median vertices within 4.5 mm
    # 30 -> 37) at IV_r 0.174 -> 0.200, Phy 0.670 -> 0.682 (the ground truth's + 3.6), and
    # +22 % CPU (more sequences deep enough for the second round); the demo's hard sample
    # 0.49 -> 0.70 cm^3 (0.61-1.01 over 6 draws of 1e-6 m noise, against 0.49-0.73).
    # 40 reaches the CR (0.0241, 0.81x) at IV_r 0.209, Phy 0.683, +27 % CPU, that
    # sample 0.91 (up to 1.16). w_contact 30 everywhere: CR_r 0.0243, but that sample
    # 1.6-2.1 cm^3; shallow_depth 4 mm: 1.6-1.7 (benchmarks/results/refine_heldout.md)
    w_contact_shallow: float | None = None
    shallow_depth: float = 0.002
    w_keep: float = 10.0              # sum over the kept contact vertices of relu(d - m')^2
    w_hand_hand: float = 30.0         # sum over vertices of relu(margin - capsule distance)^2
    w_velocity: float = 0.1           # |change of the correction between frames|^2
    w_acceleration: float = 0.1       # |second difference of the correction|^2
    w_transl: float = 0.05            # |translation correction|^2 (mm^2)
    w_orient: float = 250.0           # |wrist rotation correction|^2 (rad^2)
    w_pose: float = 50.0              # |finger pose correction|^2 (rad^2, 45 values)
    w_joint_limits: float = 100.0     # squared excursion outside the model's joint limits
    w_object: float = 1.0             # object correction prior (mm^2 and 100 x rad^2)
    # -- geometry ----------------------------------------------------------------------------
    penetration_margin: float = 0.001   # hand vertices are pushed to d >= this
    # on contact rows (held frames within reach; keep_depth's frames) the push stops at this
    # margin instead (None: penetration_margin; may be negative: a grip may sink a fraction
    # of a mm, as the ground truth's do). Off by default: 0.5 mm (with contact_vertices_max
    # 90) raised CR_r 0.0187 -> 0.0229 on 258 held-out samples but IV_r 0.213 -> 0.261 cm^3,
    # and 0.5 mm alone sinks the sphere tests' hands 1.1-1.3 mm (the spec: within 1 mm)
    contact_penetration_margin: float | None = None
    penetration_band: float = 0.008   # only vertices nearer than this (at selection) watched
    contact_margin: float = 0.004     # contact vertices are pulled to d <= this
    contact_reach: float = 0.03       # a hand farther than this from a held object is left
    # k: the closest region vertices pulled, per hand+frame (a good synthetic grasp of a 4 cm
    # ball has ~33 within 4 mm: more would drag a resting hand)
    contact_vertices: int = 30
    # more on rows where the generated hand has more region vertices within contact_margin
    # (or inside): k = that count, clamped to [contact_vertices, contact_vertices_max]
    # (0: k is contact_vertices everywhere). A generated wrap grasp keeps more of its wrap
    # (the ground truth's held frames have a median 54 vertices within 4.5 mm); a resting
    # hand with few vertices that close keeps k = contact_vertices and is not dragged
    contact_vertices_max: int = 60
    # and on the same rows, up to this many region vertices that the generated hand has within
    # contact_margin (or inside the object) are kept within contact_margin +
    # penetration_margin (weight w_keep): pushed out, a grasp stays as closed as it was
    # generated instead of only its k closest vertices touching. Off (0) by default: on 32
    # held-out samples 60 (w_keep 1) raised CR_r 0.0152 -> 0.0192 but IV_r 0.31 -> 0.53 cm^3
    keep_contact_vertices: int = 0
    # frames (held or not) where the generated hand's contact regions reach d <= -keep_depth
    # (positive: at least this deep inside the object; negative: within -keep_depth of its
    # surface) get the contact term too: the hand stays at the surface where it was
    # generated touching it, instead of ending wherever the push out left it (None: held
    # frames only)
    keep_depth: float | None = 0.005
    hand_hand_margin: float = 0.002   # one hand's vertices vs the other's (inner) bone capsules
    moving_speed: float = 0.03        # object surface speed above which it moves (m/s)
    hold_padding: float = 0.15        # s: held frames extend this far around moving ones
    smooth_vertices: int = 32         # vertices (with the 16 joints) in the smoothness terms
    sdf_pitch: float = 0.002          # object SDF lattice spacing (coarsened for big objects)
    sdf_max_points: int = 2_000_000   # lattice points at most
    object_corrections: bool = False  # also correct the object pose on held frames
    # rows (hand x frame) optimised together on other devices than a CPU. On a CPU each
    # sequence is a batch of its own: a 160-frame sequence costs the same there alone or
    # with others (32 held-out files: 2.593 s/seq one by one, 2.594 in batches of 8), and a
    # sample's refinement then never depends on which samples were drawn with it
    max_batch_frames: int = 4096
    # torch threads while refining on a CPU (0: leave torch's setting). Its ops are small:
    # measured on the 2-core machine, 2 threads were no faster than 1 on a quiet machine and
    # 10x slower (6.7 s against 0.66 s) while another process kept the other core busy
    cpu_threads: int = 1
    # sequences refined side by side (Python threads, one batch each) on a CPU; 0: the cores
    # this process may use, at most 4. The ops release the GIL, so 2 threads on the 2-core
    # machine refined 12 held-out files 1.5-1.7x faster, with the same result to the bit
    cpu_workers: int = 0

    def validate(self, source: str = "RefineConfig") -> "RefineConfig":
        """Check ranges; returns ``self`` or raises :class:`InputError` naming the field."""
        check_positive(self, source, ("iterations", "smooth_vertices", "reselect_every",
                                      "final_full_steps", "lbfgs_steps", "cpu_threads",
                                      "cpu_workers", "extra_iterations", "keep_contact_vertices",
                                      "contact_vertices_max"),
                       minimum=0)
        check_positive(self, source, ("contact_vertices", "max_batch_frames", "sdf_max_points",
                                      "knot_frames"))
        check_positive(self, source, [n for n in self.__dataclass_fields__ if n.startswith("w_")
                                      and n != "w_contact_shallow"]
                       + ["lr_final_fraction", "adam_beta1", "adam_eps", "adam_until",
                          "extra_depth_sum", "step_bound_floor", "shallow_depth",
                          "penetration_margin", "contact_margin", "hand_hand_margin",
                          "hold_padding"], minimum=0)
        for name in ("lr", "extra_lr_fraction", "adam_beta2", "penetration_band",
                     "contact_reach", "moving_speed", "sdf_pitch"):
            if not getattr(self, name) > 0:
                raise InputError(source, name, "a positive number", got=getattr(self, name))
        for name in ("adam_beta1", "adam_beta2"):
            if not getattr(self, name) < 1:
                raise InputError(source, name, "a number in [0, 1)", got=getattr(self, name))
        if self.optimizer not in OPTIMIZERS:
            raise InputError(source, "optimizer", " or ".join(map(repr, OPTIMIZERS)),
                             got=repr(self.optimizer))
        if self.keep_depth is not None and not -self.contact_reach < self.keep_depth < 1.0:
            raise InputError(source, "keep_depth", "None or metres in (-contact_reach, 1)",
                             got=self.keep_depth)
        if self.w_contact_shallow is not None and not self.w_contact_shallow >= 0:
            raise InputError(source, "w_contact_shallow", "None or a weight >= 0",
                             got=self.w_contact_shallow)
        if not self.step_bound_until > 0:
            raise InputError(source, "step_bound_until", "a positive length in metres",
                             got=self.step_bound_until)
        cpm = self.contact_penetration_margin
        if cpm is not None and not -0.005 <= cpm < self.penetration_band:
            raise InputError(source, "contact_penetration_margin", "None or metres in "
                             f"[-0.005, penetration_band)", got=cpm)
        if self.penetration_margin >= self.penetration_band:
            raise InputError(source, "penetration_band", "more than penetration_margin "
                             f"({self.penetration_margin:g} m)", got=self.penetration_band)
        return self

    def to_dict(self) -> dict:
        """Plain JSON-able dict (recorded in each refined sequence's metadata)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "refine config") -> "RefineConfig":
        """Inverse of :meth:`to_dict`: missing keys take the defaults; an unknown key or a
        wrongly typed value is an :class:`InputError` naming it; then validated."""
        return from_dict(cls, data, source).validate(source)

    @classmethod
    def from_metadata(cls, refine_meta: dict, source: str = "metadata.refine") -> "RefineConfig":
        """The config recorded in a refined sequence's ``metadata['refine']`` (its keys are
        :meth:`to_dict`'s plus ``'summary'``, which is ignored here)."""
        if not isinstance(refine_meta, dict):
            raise InputError(source, None, "a dict", got=type(refine_meta).__name__)
        return cls.from_dict({k: v for k, v in refine_meta.items() if k != "summary"}, source)
