"""Text + mesh -> hand-object motion, in one object.

    >>> from hoflow import Pipeline
    >>> pipe = Pipeline.from_pretrained("small")          # the bundled checkpoint
    >>> seqs = pipe.generate("pick up the mug", "mug.obj", num_samples=4, seed=0)
    >>> seqs[0].save("mug_0.npz")

Steps: load + validate the mesh (metres; centred on its bounding box, as training objects
are), sample 1024 canonical points, BPS-encode them, embed the prompt with the checkpoint's
frozen text encoder, run the iterative unmasking sampler (CFG, flow head on finalised tokens
only), un-standardise the tokens, decode them with the frozen Inter-VAE decoders, refine each
decoded sequence's hand parameters against penetration, missing contact and jitter
(:func:`hoflow.refine.refine_sequences`; on by default, ``refine=False`` returns the decoder's
raw output), and return :class:`hoflow.data.sequence.Sequence` objects in the VAE's scene frame
(default ``object_relative='full'``: frame-0 object pose = identity, i.e. the mesh as given;
older 'translation' checkpoints: frame-0 object translation at the origin, the data's world
axes). Each sequence's ``metadata["refine"]`` records the refinement settings and its energy
summary, or is ``False`` for raw output.

Which hands a sample has (``metadata["hand_presence"]``: ``{"right": p_r, "left": p_l,
"source": ...}``): a checkpoint trained on one hand set ("fixed", e.g. the right-only bundled
model) decodes its ``hands`` for every sample (source "fixed", p = 1 / 0); one trained on mixed
hand sets ("predicted") decodes, per request, the sides whose presence head says
sigmoid(logit) > 0.5 for the prompt's real text and the object (at least one: the likelier
side), p = those probabilities (source "predicted"); ``hands=`` ("right" | "left" | "both" |
a tuple of sides; None / "auto": the model decides) overrides both (source "user").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from hoflow.checkpoints import GeneratorCheckpoint
from hoflow.config import FlowConfig
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.user_mesh import prepare_object
from hoflow.errors import InputError
from hoflow.geometry.bps import bps_encode
from hoflow.models.codec import SIDES, decode_motion
from hoflow.models.flow.conditioning import get_text_encoder
from hoflow.models.flow.mar import FlowModel
from hoflow.models.pose_vae import pose_vae_of
from hoflow.models.vae import build_vae
from hoflow.pipeline.outputs import refine_config
from hoflow.utils.checks import check_sampling
from hoflow.utils.device import resolve_device

BUNDLED = {"small": "hoflow-small.pt"}
HAND_CHOICES = {"right": ("right",), "left": ("left",), "both": SIDES, "auto": None}


def hands_option(hands) -> tuple[str, ...] | None:
    """The ``hands=`` option as sides in slot order, or None for "the model decides":
    None / "auto" -> None; "right" / "left" / "both"; or an iterable of "right" / "left"."""
    if hands is None or isinstance(hands, str):
        if hands is None or hands in HAND_CHOICES:
            return HAND_CHOICES.get(hands or "auto")
        raise InputError("--hands", None, " | ".join(HAND_CHOICES), got=repr(hands))
    sides = set(hands)
    if not sides or not sides <= set(SIDES) or not all(isinstance(h, str) for h in hands):
        raise InputError("hands", None, "a non-empty set of 'right' / 'left' (or 'both', "
                         "'auto')", got=repr(hands))
    return tuple(s for s in SIDES if s in sides)


def bundled_checkpoint(name: str = "small") -> Path:
    """Path of a checkpoint shipped inside the package (``hoflow/assets/checkpoints``)."""
    return Path(str(resources.files("hoflow") / "assets" / "checkpoints" / BUNDLED[name]))


@dataclass
class GenerationStats:
    """Timing and work of the last ``generate`` call."""

    seconds: float = 0.0          # sampling + decoding (s), refinement excluded
    sequences: int = 0
    head_rows: int = 0
    refine_seconds: float = 0.0   # refinement (s), 0 when off
    extra: dict = field(default_factory=dict)


class Pipeline:
    """A trained flow model + its frozen Inter-VAE, ready to generate."""

    def __init__(self, flow: FlowModel, vae, checkpoint: GeneratorCheckpoint,
                 device: torch.device, source: str = "checkpoint", mano_dir: str | None = None,
                 few_step=None):
        """``flow`` / ``vae`` (None for pose tokens): loaded models on ``device``;
        ``checkpoint``: their description (token statistics, hands, fps; its weights are not
        kept); ``source``: the checkpoint path, recorded in each sequence's metadata;
        ``mano_dir``: the MANO files, for a MANO checkpoint's refinement hand models;
        ``few_step``: the loaded few-step head (a :class:`~hoflow.models.flow.few_step.
        FewStepHead`) when the checkpoint has one."""
        self.flow, self.vae, self.device = flow, vae, device
        self.few_step = few_step
        self.checkpoint = checkpoint.without_weights()
        self.cfg: FlowConfig = flow.cfg
        self.mean = torch.tensor(checkpoint.token_mean, dtype=torch.float32, device=device)
        self.std = torch.tensor(checkpoint.token_std, dtype=torch.float32, device=device)
        self.fps = checkpoint.fps
        self.hands = tuple(checkpoint.hands)
        # 'fixed': every sample has self.hands; 'predicted': the presence head picks per request
        self.hand_presence = checkpoint.hand_presence
        self.hand_kind = checkpoint.hand
        self.source = source
        self.mano_dir = mano_dir
        self.last_stats = GenerationStats()
        self._samplers: dict[str, object] = {}
        self._refine_hands: dict[str, object] = {}

    def sampler(self, precision: str = "fp32"):
        """The fused fast sampling path (:class:`hoflow.sampling.FastSampler`, with the
        few-step head when there is one) in ``precision`` ('fp32' | 'bf16' | 'fp16'), cached."""
        if precision not in self._samplers:
            from hoflow.sampling.sampler import FastSampler
            self._samplers[precision] = FastSampler(self.flow, precision=precision,
                                                    few_step=self.few_step)
        return self._samplers[precision]

    def plan(self, solver: str | None = None, steps: int | None = None,
             cfg: float | None = None, precision: str | None = "auto", bf16: bool = False):
        """The :class:`~hoflow.pipeline.sampler_plan.SamplerPlan` a call with these options
        runs (few-step or ODE head, precision; :mod:`hoflow.pipeline.sampler_plan`)."""
        from hoflow.pipeline.sampler_plan import plan_sampler

        return plan_sampler(self.cfg, self.checkpoint.few_step, solver=solver, steps=steps,
                            cfg=cfg, precision=precision, bf16=bf16, device=self.device)

    # ------------------------------------------------------------------------ loading
    @classmethod
    def from_pretrained(cls, name_or_path: str | Path = "small", device: str = "auto",
                        mano_dir: str | None = None, use_ema: bool = True) -> "Pipeline":
        """Load a bundled model by name ('small') or a flow / pipeline checkpoint file."""
        path = bundled_checkpoint(str(name_or_path)) if str(name_or_path) in BUNDLED \
            else Path(name_or_path).expanduser()
        if str(name_or_path) in BUNDLED and not path.is_file():
            raise InputError(path, None, "the bundled checkpoint (it ships with hoflow; "
                             "reinstall the package)", got="missing")
        ck = GeneratorCheckpoint.from_file(path, use_ema=use_ema)   # a flow run or a bundle
        dev = resolve_device(device)
        flow = FlowModel(ck.flow_config)
        flow.load_state_dict(ck.flow_weights)
        vae = pose_vae_of(ck, dev)   # R2 (latenthoi): the per-frame pose VAE; else None
        if ck.vae is not None:   # R1 (pose tokens) has no VAE
            vae = build_vae(ck.vae.config, ck.vae.hand, mano_dir)
            vae.load_state_dict(ck.vae.weights)
            vae = vae.to(dev).eval()
        few_step = None
        if ck.few_step:   # the distilled few-step head (``hoflow train distill``)
            from hoflow.models.flow.few_step import FewStepHead
            few_step = FewStepHead.from_teacher(flow.head)
            few_step.load_state_dict(ck.few_step["weights"])
            few_step = few_step.to(dev).eval()
        return cls(flow.to(dev).eval(), vae, ck, dev, source=str(path), mano_dir=mano_dir,
                   few_step=few_step)

    # ------------------------------------------------------------------------ inputs
    def prepare_object(self, mesh, name: str | None = None, scale: float | None = None,
                       seed: int = 0) -> ObjectInfo:
        """A mesh path, a (vertices, faces) pair, or an ObjectInfo -> centred ObjectInfo
        (see :func:`hoflow.data.user_mesh.prepare_object`)."""
        return prepare_object(mesh, name=name, scale=scale, seed=seed)

    # ------------------------------------------------------------------------ generation
    def generate(self, text: str, mesh, num_samples: int = 1, seed: int = 0, **kw
                 ) -> list[Sequence]:
        """K samples for one prompt and one object (one batch); the options of
        :meth:`generate_many` (``refine=True`` by default)."""
        obj = self.prepare_object(mesh, name=kw.pop("name", None), scale=kw.pop("scale", None))
        return self.generate_many([(text, obj)], num_samples=num_samples, seed=seed, **kw)[0]

    def generate_to(self, requests: list[tuple[str, object]], out: str | Path, **kw):
        """Generate for (prompt, mesh) ``requests`` and write the motion files, metrics.json
        and the viewer page into folder ``out``: :func:`hoflow.pipeline.outputs.write_outputs`
        (its keyword options, ``refine=True`` by default: refined motion files, raw and refined
        metrics; returns its :class:`~hoflow.pipeline.outputs.GenerationRun`)."""
        from hoflow.pipeline.outputs import write_outputs
        return write_outputs(self, requests, out, **kw)

    def generate_many(self, requests: list[tuple[str, object]], num_samples: int = 1,
                      seed: int = 0, iterations: int | None = None, cfg: float | None = None,
                      solver: str | None = None, steps: int | None = None,
                      frames: int | None = None, hands: tuple[str, ...] | str | None = None,
                      bf16: bool = False, progress=None, max_batch: int = 64,
                      refine=True, precision: str = "auto") -> list[list[Sequence]]:
        """Many (prompt, mesh) requests x K samples, batched.

        Sample k of request r uses the generator seeded ``seed + 1000·r + k``, so a sample
        does not depend on what else is in the batch. The sampler runs over at most
        ``max_batch`` rows at a time (memory stays bounded for large K); ``progress(done,
        total)`` counts unmasking iterations over all batches. Settings out of range (see
        :func:`hoflow.utils.checks.check_sampling`) raise InputError before any work.

        ``refine``: True (default) refines every sample (:meth:`refine`, default
        :class:`~hoflow.config.RefineConfig`); a RefineConfig (or a dict of its settings) sets
        it up; False returns the decoder's raw output (``metadata["refine"] = False``),
        bit-identical to hoflow before refinement existed for the same seed and settings.

        ``solver`` / ``steps`` / ``cfg`` / ``precision``: see
        :mod:`hoflow.pipeline.sampler_plan` (default: the few-step head when the checkpoint
        has one, else its ODE solver; precision 'auto'; ``bf16=True`` is 'bf16').

        ``hands``: None / "auto" (default): the checkpoint's fixed hands, or for a model that
        predicts them each request's predicted set; "right" | "left" | "both" or a tuple of
        sides: those for every sample (sides the checkpoint cannot generate are refused).
        Recorded in ``metadata["hand_presence"]`` (module docstring).
        """
        cfg_refine = refine_config(refine)
        check_sampling(num_samples, seed, iterations, steps, cfg, frames)
        plan = self.plan(solver, steps, cfg, precision, bf16)
        hands = hands_option(hands)
        if hands is not None and not set(hands) <= set(self.hands):
            raise InputError("--hands", None, "sides this checkpoint generates ("
                             + ", ".join(self.hands) + ")", got=", ".join(hands))
        if cfg_refine is not None:
            self.refine_hands(hands)   # a broken MANO file fails before sampling
        results = self._sample_raw(requests, num_samples, seed, iterations, plan, frames,
                                   hands, progress, max_batch)
        if cfg_refine is None:
            return results
        flat = self.refine([s for row in results for s in row], cfg_refine, seed=seed)
        it = iter(r.sequence for r in flat)
        return [[next(it) for _ in row] for row in results]

    def refine_hands(self, sides=None) -> dict:
        """side -> HandModel of the checkpoint's hand kind (``builtin``, or ``mano`` from
        ``mano_dir``) on the pipeline's device, for ``sides`` (default: the sides the
        checkpoint generates); each side loaded once and kept."""
        from hoflow.hands import load_hand

        for s in sides or self.hands:
            if s not in self._refine_hands:
                self._refine_hands[s] = load_hand(self.hand_kind, side=s,
                                                  mano_dir=self.mano_dir).to(self.device)
        return self._refine_hands

    def refine(self, seqs: list[Sequence], refine=True, seed: int | None = 0,
               progress=None) -> list:
        """Refine decoded sequences (:func:`hoflow.refine.refine_sequences`, batched over
        frames, and over samples on a GPU; on a CPU each sample on its own, ``cpu_workers``
        side by side) -> one
        :class:`~hoflow.refine.RefineResult` per sequence (``.sequence``: the refined copy,
        its ``metadata["refine"]`` the settings and energy summary; ``.energies_before`` /
        ``.energies_after``; ``.seconds``). ``refine``: True | RefineConfig | dict (as in
        :meth:`generate_many`; False is refused: raw sequences need no call); ``seed``:
        recorded in the summary (the refinement draws no random numbers); ``progress(done,
        total)``: after each optimiser step. Adds the time to ``last_stats.refine_seconds``."""
        from hoflow.refine import refine_sequences

        cfg = refine_config(refine)
        if cfg is None:
            raise InputError("refine", None, "True, a RefineConfig or a dict of its settings "
                             "(raw output: generate_many(refine=False))", got=refine)
        seqs = list(seqs)
        hands = self.refine_hands(sorted({side for s in seqs for side in s.hands}))
        t0 = time.perf_counter()
        with torch.enable_grad():
            out = refine_sequences(seqs, hands, cfg, device=self.device,
                                   generator_seed=seed, progress=progress)
        self.last_stats.refine_seconds += time.perf_counter() - t0
        return out

    @torch.no_grad()
    def predict_hands(self, requests: list[tuple[str, object]], hands=None) -> list[dict]:
        """The hand set :meth:`generate_many` gives each (prompt, mesh) request, without
        sampling: per request ``{"right": p_r, "left": p_l, "source": ..., "hands": (sides)}``
        (the ``metadata["hand_presence"]`` of its samples plus the decoded sides)."""
        hands = hands_option(hands)
        objs = [self.prepare_object(m) for _, m in requests]
        e_text = get_text_encoder(self.cfg.text_encoder).encode([t for t, _ in requests])
        e_bps = torch.from_numpy(bps_encode(np.stack([o.points for o in objs])))
        probs, sets, source = self._hand_sets(e_text, e_bps, hands)
        return [{**p, "source": source, "hands": tuple(h)} for p, h in zip(probs, sets)]

    @torch.no_grad()
    def _sample_raw(self, requests, num_samples, seed, iterations, plan, frames,
                    hands, progress, max_batch) -> list[list[Sequence]]:
        """:meth:`generate_many` without refinement (the settings checked already)."""
        t0 = time.perf_counter()
        c = self.cfg
        L = c.num_tokens if frames is None else _tokens_for(frames, c.num_tokens)
        objs = [self.prepare_object(m) for _, m in requests]
        texts = [t for t, _ in requests]
        e_text = get_text_encoder(c.text_encoder).encode(texts)
        e_bps = torch.from_numpy(bps_encode(np.stack([o.points for o in objs])))
        rows = [(r, k) for r in range(len(requests)) for k in range(num_samples)]
        chunks = [rows[i:i + max(1, max_batch)] for i in range(0, len(rows), max(1, max_batch))]
        sampler = self.sampler(plan.precision)
        done_chunks = [0]

        def tick(done, total):  # one bar over every chunk's iterations
            if progress is not None:
                progress(done_chunks[0] * total + done, len(chunks) * total)
        parts, head_rows = [], 0
        for chunk in chunks:
            noise, orders = [], []
            for r, k in chunk:
                g = torch.Generator().manual_seed(seed + 1000 * r + k)
                noise.append(torch.randn(L, c.token_dim, generator=g))
                orders.append(torch.argsort(torch.rand(L, generator=g)))
            idx = torch.tensor([r for r, _ in chunk])
            dev = self.device
            out = sampler.sample(
                e_text[idx].to(dev), e_bps[idx].to(dev),
                iterations=iterations or c.iterations, cfg=plan.cfg,
                solver=plan.solver, steps=plan.steps, distilled=plan.distilled,
                noise=torch.stack(noise), orders=torch.stack(orders), num_tokens=L,
                progress=tick)
            parts.append(out.tokens.float())
            head_rows += out.head_rows
            done_chunks[0] += 1
        tokens = torch.cat(parts) * self.std + self.mean
        probs, sets, source = self._hand_sets(e_text, e_bps, hands)
        # pose tokens (R1) decode without the VAE even when the run kept one (``--vae`` given)
        vae = None if c.variant == "pose" else self.vae
        if self.hand_presence == "predicted":
            pres = torch.tensor([[s in sets[r] for s in SIDES] for r, _ in rows])
            dec = decode_motion(tokens, vae, presence=pres.to(tokens.device))
        else:   # fixed hands: the decoding of earlier versions, bit for bit
            dec = decode_motion(tokens, vae, tuple(hands or self.hands))
        results: list[list[Sequence]] = [[] for _ in requests]
        for i, (r, k) in enumerate(rows):
            hp = {}
            for side in SIDES:
                if side in dec and side in sets[r]:
                    d = dec[side]
                    hp[side] = HandParams(d["global_orient"][i].cpu().numpy(),
                                          d["hand_pose"][i].cpu().numpy(),
                                          d["transl"][i].cpu().numpy(),
                                          hand_model=self.hand_kind)
            results[r].append(Sequence(
                fps=self.fps, text=texts[r], object=objs[r],
                object_pose=dec["object_pose"][i].cpu().numpy().astype(np.float32), hands=hp,
                metadata={"generator": "hoflow", "checkpoint": self.source, "seed": seed,
                          "sample": k, "up_axis": "z",
                          "sampler": plan.metadata(iterations or c.iterations),
                          "hand_presence": {**probs[r], "source": source},
                          "refine": False}))
        self.last_stats = GenerationStats(time.perf_counter() - t0, len(rows), head_rows)
        return results

    def _hand_sets(self, e_text, e_bps, hands) -> tuple[list[dict], list[tuple], str]:
        """Per request: {side: probability} (the presence head's sigmoid, or 1 / 0 for fixed
        hands), the sides to decode, and the decision's source ('user' | 'predicted' |
        'fixed'), for e_text (R, T), e_bps (R, bps_dim) and the normalised ``hands``."""
        R = e_text.shape[0]
        if self.hand_presence == "predicted":
            p = torch.sigmoid(self.flow.hand_presence(e_text.to(self.device),
                                                      e_bps.to(self.device))).float().cpu()
            probs = [{s: round(float(p[r, j]), 4) for j, s in enumerate(SIDES)}
                     for r in range(R)]
            auto = [tuple(s for j, s in enumerate(SIDES) if p[r, j] > 0.5)
                    or (SIDES[int(p[r].argmax())],) for r in range(R)]
        else:
            probs = [{s: float(s in self.hands) for s in SIDES}] * R
            auto = [self.hands] * R
        if hands is not None:
            return probs, [hands] * R, "user"
        return probs, auto, "predicted" if self.hand_presence == "predicted" else "fixed"


def _tokens_for(frames: int, max_tokens: int) -> int:
    if frames % 4 or not 4 <= frames <= 4 * max_tokens:
        raise InputError("--frames", None, f"a multiple of 4 between 4 and {4 * max_tokens}",
                         got=frames)
    return frames // 4
