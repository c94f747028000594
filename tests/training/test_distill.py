"""``hoflow train distill`` end to end on the tiny preset: teacher rows, a resumable student
run, the generator with its few-step head, and the pipeline using it by default."""

import numpy as np
import pytest
import torch

from _tiny_store import tiny_train_config, write_tiny_store  # noqa: E402
from hoflow.config.few_step import FewStepConfig
from hoflow.errors import OutputExistsError

FS = FewStepConfig(grid_steps=(1, 2), steps=1, teacher_steps=4, rows=48, rows_per_sequence=4)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny store, a 2-step VAE, a 3-step flow generator and a 4-step distillation."""
    from hoflow.training.distill import train_distill
    from hoflow.training.flow import train_flow
    from hoflow.training.vae import encode_store, load_vae, train_vae

    root = tmp_path_factory.mktemp("distill")
    data = write_tiny_store(root / "store")
    train_vae(data, root / "vae", "tiny", train=tiny_train_config(), progress=False)
    encode_store(load_vae(root / "vae" / "last.pt"), data, progress=False)
    train_flow(data, root / "vae" / "last.pt", root / "flow", "tiny",
               train=tiny_train_config(3), progress=False)
    t = train_distill(root / "flow" / "last.pt", data, root / "distill",
                      train=tiny_train_config(4, batch_size=16), few_step=FS, progress=False)
    return root, t


def test_rows_are_the_teachers_guided_solutions(runs):
    from hoflow.checkpoints import GeneratorCheckpoint
    from hoflow.models.flow.mar import FlowModel
    from hoflow.sampling.ode import integrate

    root, _ = runs
    rows = torch.load(root / "distill" / "rows.pt", weights_only=True)
    assert rows["cond"].shape[0] == FS.rows and rows["states"].shape[1] == 3   # tau 0, .5, 1
    ck = GeneratorCheckpoint.from_file(root / "flow" / "last.pt")
    flow = FlowModel(ck.flow_config).eval()
    flow.load_state_dict(ck.flow_weights)
    # the end state is the Heun solution from the row's noise; the conditional-only field
    # (w = 1) would land elsewhere, so the guidance is in the targets
    x0, x1 = rows["states"][:, 0], rows["states"][:, 2]
    assert torch.isfinite(x1).all() and not torch.allclose(x0, x1)
    cond_only = integrate(lambda x, t: flow.head.velocity(x, t, rows["cond"]), x0,
                          steps=FS.teacher_steps).x
    assert not torch.allclose(cond_only, x1, atol=1e-6)


def test_pipeline_uses_the_few_step_head_by_default(runs):
    from hoflow.pipeline import Pipeline

    root, t = runs
    assert t.state.step == 4
    pipe = Pipeline.from_pretrained(root / "distill" / "generator.pt", device="cpu")
    box = (np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]], float),
           np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))
    fast = pipe.generate("lift the box", box, num_samples=1, seed=0, refine=False)[0]
    meta = fast.metadata["sampler"]
    assert (meta["solver"], meta["steps"], meta["precision"]) == ("distilled", 1, "fp32")
    ode = pipe.generate("lift the box", box, num_samples=1, seed=0, refine=False,
                        solver="heun")[0]
    assert ode.metadata["sampler"]["solver"] == "heun"
    assert not np.allclose(fast.object_pose, ode.object_pose)   # two heads, two results
    # the teacher alone (the flow run) has no few-step head: the ODE head
    teacher = Pipeline.from_pretrained(root / "flow" / "last.pt", device="cpu")
    plain = teacher.generate("lift the box", box, num_samples=1, seed=0, refine=False)[0]
    np.testing.assert_array_equal(plain.object_pose, ode.object_pose)


def test_generator_half_bundle_keeps_the_head_and_a_new_run_refuses_to_overwrite(runs, tmp_path):
    from hoflow.checkpoints import GeneratorCheckpoint
    from hoflow.training.distill import train_distill

    root, _ = runs
    ck = GeneratorCheckpoint.from_file(root / "distill" / "generator.pt")
    assert FewStepConfig.from_dict(ck.few_step["config"]) == FS
    ck.save(tmp_path / "half.pt", half=True)
    back = GeneratorCheckpoint.from_file(tmp_path / "half.pt")
    assert back.few_step["weights"].keys() == ck.few_step["weights"].keys()
    with pytest.raises(OutputExistsError):
        train_distill(root / "flow" / "last.pt", root / "store", root / "distill",
                      train=tiny_train_config(4, batch_size=16), few_step=FS, progress=False)


def test_interrupted_distillation_resumes_bit_exactly(runs, monkeypatch):
    from hoflow.training.distill import train_distill
    from hoflow.training.loop import Trainer

    root, full = runs
    args = (root / "flow" / "last.pt", root / "store", root / "resumed")
    cfg = tiny_train_config(4, batch_size=16, ckpt_every=2)
    real_step = Trainer.train_step

    def interrupted(self, step):   # Ctrl-C during step 3 (the last checkpoint is step 2)
        if step == 3:
            raise KeyboardInterrupt
        return real_step(self, step)
    monkeypatch.setattr(Trainer, "train_step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_distill(*args, train=cfg, few_step=FS, progress=False)
    monkeypatch.setattr(Trainer, "train_step", real_step)
    t = train_distill(*args, train=cfg, few_step=FS, resume=True, progress=False)
    assert t.state.step == 4
    ref = train_distill(*args[:2], root / "again", train=cfg, few_step=FS, progress=False)
    for k, v in ref.model.state_dict().items():
        torch.testing.assert_close(t.model.state_dict()[k], v, atol=0, rtol=0, msg=k)
    # the student did train: its zero-initialised step input is no longer zero
    assert ref.model.step_mlp[2].weight.abs().max() > 0


def test_cli_help_and_bad_options(capsys):
    from hoflow.cli import main

    with pytest.raises(SystemExit):
        main(["train", "distill", "--help"])
    assert "hoflow train distill --checkpoint small" in capsys.readouterr().out
    assert main(["train", "distill", "--checkpoint", "small", "--data", "nowhere", "--out",
                 "/tmp/x", "--set", "grid_steps=[1,3]"]) == 2
    assert "teacher_steps" in capsys.readouterr().err
