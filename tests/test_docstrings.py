"""Every public function and class (and every public method / property a class defines) in the
listed modules has a real docstring. Add a module to MODULES once its docs are complete."""

from __future__ import annotations

import importlib
import inspect

import pytest

MODULES = [
    "hoflow.rotations",
    "hoflow.geometry.mesh",
    "hoflow.hands.mirror",
    "hoflow.hands.base", "hoflow.hands.builtin", "hoflow.hands.lbs",
    "hoflow.geometry.bps", "hoflow.geometry.distance",
    "hoflow.metrics.contact", "hoflow.metrics.recon", "hoflow.metrics.diversity",
    "hoflow.config", "hoflow.models.features", "hoflow.models.vae.pointnet2",
    "hoflow.models.vae", "hoflow.models.vae.model", "hoflow.models.vae.temporal",
    "hoflow.models.vae.losses", "hoflow.config.flow", "hoflow.models.flow.conditioning",
    "hoflow.models", "hoflow.models.codec", "hoflow.models.flow",
    "hoflow.config.strict", "hoflow.config.vae", "hoflow.config.train", "hoflow.utils.device",
    "hoflow.models.flow.masking", "hoflow.models.flow.head", "hoflow.models.flow.mar",
    "hoflow.sampling.schedule", "hoflow.sampling.ode", "hoflow.sampling.sampler",
    "hoflow.sampling.fused_head", "hoflow.sampling", "hoflow.models.flow.few_step",
    "hoflow.config.few_step", "hoflow.training.distill", "hoflow.pipeline.sampler_plan",
    "hoflow.training.loop", "hoflow.training.rng", "hoflow.checkpoints",
    "hoflow.training.optim",
    "hoflow.training.distributed", "hoflow.training.augment", "hoflow.training.vae",
    "hoflow.training.flow", "hoflow.training.pose_tokens", "hoflow.training.hand_items",
    "hoflow.pipeline.core", "hoflow.data.preprocess",
    "hoflow.viz.html", "hoflow.viz.video", "hoflow.viz.export", "hoflow.utils.io",
    "hoflow.synth.objects", "hoflow.synth.grasp", "hoflow.synth.grasp_hand",
    "hoflow.synth.gates", "hoflow.synth.trajectory",
    "hoflow.synth.prompts", "hoflow.synth.generate", "hoflow.training.bundle",
    "hoflow.pipeline.outputs", "hoflow.data.pairs", "hoflow.data.prepare", "hoflow.data.inspect",
    "hoflow.metrics.volume", "hoflow.metrics.protocols",
    "hoflow.metrics.evaluate",
    "hoflow.errors", "hoflow.utils.checks", "hoflow.utils.pool", "hoflow.data.motion_file",
    "hoflow.data.user_mesh", "hoflow.commands._prompts", "hoflow.training.runs",
    "hoflow.geometry.repair", "hoflow.geometry.orient", "hoflow.geometry.solid",
    "hoflow.metrics.decimate", "hoflow.geometry.lattice",
    "hoflow.geometry.contact", "hoflow.hands.mano_files", "hoflow.hands.mano_arrays",
    "hoflow.hands.builtin_skeleton", "hoflow.hands.builtin_mesh", "hoflow.hands",
    "hoflow.data.sequence", "hoflow.data.store", "hoflow.data.store.format",
    "hoflow.data.store.reader", "hoflow.data.store.records", "hoflow.data.store.writer",
    "hoflow.data.store.files", "hoflow.synth", "hoflow.viz",
    "hoflow.synth.objects_large", "hoflow.synth.bimanual", "hoflow.synth.twohand",
    "hoflow.synth.build", "hoflow.synth.build_two", "hoflow.synth.slots", "hoflow.metrics.hand_hand",
    "hoflow.refine", "hoflow.refine.core", "hoflow.refine.batch", "hoflow.refine.energy",
    "hoflow.refine.rig", "hoflow.refine.sdf", "hoflow.refine.select", "hoflow.refine.optim",
    "hoflow.config.refine", "hoflow.hands.regions",
]


def _public_names(module) -> list[str]:
    """``__all__`` when given, else the public names defined in the module itself."""
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n, obj in vars(module).items()
                 if not n.startswith("_") and getattr(obj, "__module__", None) == module.__name__]
    return list(names)


def _has_doc(obj, name: str) -> bool:
    doc = obj.__doc__ if not isinstance(obj, property) else (obj.fget.__doc__ if obj.fget else None)
    if not doc or not doc.strip():
        return False
    # @dataclass fills a missing class docstring with its signature, e.g. "Mesh(vertices, ...)".
    return not (inspect.isclass(obj) and doc.startswith(f"{name}("))


def _undocumented(module) -> list[str]:
    missing = []
    for name in _public_names(module):
        obj = getattr(module, name)
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue  # constants document themselves with a comment at their definition
        if not _has_doc(obj, name):
            missing.append(name)
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if (inspect.isfunction(member) or isinstance(member, property)) \
                        and not _has_doc(member, attr):
                    missing.append(f"{name}.{attr}")
    return missing


@pytest.mark.parametrize("module_name", MODULES)
def test_public_api_has_docstrings(module_name):
    module = importlib.import_module(module_name)
    assert module.__doc__ and module.__doc__.strip(), f"{module_name} has no module docstring"
    missing = _undocumented(module)
    assert not missing, f"{module_name}: no docstring on {', '.join(missing)}"


def test_checker_catches_missing_docstrings():
    """The checker itself must fail on an undocumented function, class, method and dataclass."""
    import dataclasses
    import types

    fake = types.ModuleType("fake_mod")

    def documented():
        """Has one."""

    def bare():
        pass

    class Bare:
        def method(self):
            pass

    @dataclasses.dataclass
    class Data:
        x: int = 0

    for obj in (documented, bare, Bare, Data):
        obj.__module__ = "fake_mod"
        setattr(fake, obj.__name__, obj)
    assert sorted(_undocumented(fake)) == ["Bare", "Bare.method", "Data", "bare"]
