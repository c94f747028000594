"""The few-step flow head (issue 19): the teacher's grid solutions, the jumps and the
distillation loss against an analytically solvable guided field; the sampler's flow-map path
against the ODE path; and the sampler choice."""

import math

import pytest
import torch

from hoflow.config import get_flow_config
from hoflow.config.few_step import FewStepConfig
from hoflow.errors import InputError
from hoflow.models.flow.few_step import FewStepHead, jump
from hoflow.models.flow.mar import FlowModel
from hoflow.pipeline.sampler_plan import plan_sampler
from hoflow.sampling.ode import integrate
from hoflow.sampling.sampler import FastSampler, sample_tokens
from hoflow.training.distill import TeacherRows, distill_loss, guided_velocity, solve_on_grid


class LinearHead:
    """v(x, τ | h) = -a(h) x with a = h[:, :1]: conditional rows a = 1, unconditional a = 0,
    so the guided field at weight w is v = -w x and x(τ) = x0 exp(-w τ)."""

    def velocity(self, x, tau, cond):
        return -cond[:, :1] * x


def _rows(n=64, D=3, C=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    hc = torch.ones(n, C)
    hu = torch.zeros(n, C)
    return hc, hu, torch.randn(n, D, generator=g)


def test_teacher_grid_states_follow_the_closed_form():
    w = 1.5
    hc, hu, x0 = _rows()
    fs = FewStepConfig(cfg=w, grid_steps=(1, 2, 4), teacher_steps=64)
    states = solve_on_grid(guided_velocity(LinearHead(), hc, hu, w), x0, fs)
    assert states.shape == (64, 5, 3)
    z = w / 64                                   # Heun on x' = -w x: x <- x (1 - z + z^2/2)
    for j in range(5):
        heun = x0 * (1 - z + z * z / 2) ** (16 * j)
        torch.testing.assert_close(states[:, j], heun, atol=1e-5, rtol=1e-5)
        exact = x0 * math.exp(-w * j / 4)
        torch.testing.assert_close(states[:, j], exact, atol=0, rtol=2e-4)


def test_jumps_with_the_exact_average_velocity_land_on_the_solution():
    w = 2.0
    x0 = torch.randn(10, 4)

    def u(x, tau, d):   # (x(τ + d) - x(τ)) / d of x' = -w x
        return x * (torch.exp(-w * d) - 1)[:, None] / d[:, None]
    for steps in (1, 2, 4):
        torch.testing.assert_close(jump(u, x0, steps), x0 * math.exp(-w), atol=1e-6, rtol=0)


def test_the_student_starts_as_the_teacher_and_learns_the_flow_map():
    torch.manual_seed(0)
    w, D, C = 1.5, 3, 2
    fs = FewStepConfig(cfg=w, grid_steps=(1, 2), steps=1, teacher_steps=32)
    from hoflow.models.flow.head import FlowHead

    teacher = FlowHead(D, C, 32, 2, time_embed=16)
    student = FewStepHead.from_teacher(teacher)
    x, c, t = torch.randn(8, D), torch.randn(8, C), torch.rand(8)
    torch.testing.assert_close(student.average_velocity(x, t, torch.full((8,), 0.5), c),
                               teacher.velocity(x, t, c))     # zero-initialised step input
    hc, hu, x0 = _rows(n=512, D=D, C=C, seed=1)
    rows = TeacherRows({"cond": hc, "states": solve_on_grid(
        guided_velocity(LinearHead(), hc, hu, w), x0, fs)})
    opt = torch.optim.Adam(student.parameters(), lr=3e-3)
    for _ in range(300):
        loss, _ = distill_loss(student, rows.__getitems__(torch.randint(512, (128,)).tolist()),
                               fs.grid_steps)
        opt.zero_grad()
        loss.backward()
        opt.step()
    xt = torch.randn(256, D)
    exact = xt * math.exp(-w)
    with torch.no_grad():
        one = student.sample(xt, torch.ones(256, C), steps=1)
        two = student.sample(xt, torch.ones(256, C), steps=2)
    err1, err2 = (one - exact).pow(2).mean(), (two - exact).pow(2).mean()
    euler = (xt * (1 - w) - exact).pow(2).mean()        # one step of the exact velocity
    assert err1 < 0.02 * euler and err2 < 0.02 * euler, (err1, err2, euler)


def _tiny():
    torch.manual_seed(0)
    cfg = get_flow_config("tiny")
    m = FlowModel(cfg).eval()
    for p in m.parameters():
        p.data.normal_(0, 0.05)
    g = torch.Generator().manual_seed(1)
    B, L, D = 3, cfg.num_tokens, cfg.token_dim
    kw = dict(noise=torch.randn(B, L, D, generator=g),
              orders=torch.stack([torch.randperm(L, generator=g) for _ in range(B)]))
    return m, torch.randn(B, cfg.text_dim, generator=g), torch.rand(B, 4096, generator=g), kw


def test_flow_map_path_equals_the_ode_path_for_the_same_map():
    m, e_t, e_b, kw = _tiny()

    def ode_map(x0, h, steps):     # the head's own conditional flow, solved finely
        return integrate(lambda x, t: m.head.velocity(x, t, h), x0, steps=32).x
    ode = sample_tokens(m, e_t, e_b, cfg=1.0, steps=32, solver="heun", **kw)
    mapped = sample_tokens(m, e_t, e_b, cfg=3.0, steps=1, flow_map=ode_map, **kw)
    torch.testing.assert_close(mapped.tokens, ode.tokens, atol=1e-6, rtol=0)
    assert mapped.head_rows == 3 * m.cfg.num_tokens      # one student row per token
    s = FewStepHead.from_teacher(m.head)
    for p in s.step_mlp.parameters():
        p.data.normal_(0, 0.05)
    fast = FastSampler(m, precision="fp32", few_step=s)
    a = fast.sample(e_t, e_b, distilled=True, steps=2, **kw).tokens
    b = sample_tokens(m, e_t, e_b, steps=2, flow_map=lambda x, h, k: s.sample(x, h, k), **kw)
    torch.testing.assert_close(a.tokens if hasattr(a, "tokens") else a, b.tokens, atol=1e-5,
                               rtol=0)
    with pytest.raises(InputError, match="few-step head"):
        FastSampler(m, precision="fp32").sample(e_t, e_b, distilled=True, **kw)


def test_sampler_plan_uses_the_few_step_head_only_where_it_applies(monkeypatch):
    monkeypatch.setenv("HOFLOW_PRECISION", "fp32")
    cfg = get_flow_config("tiny")
    fs = {"config": FewStepConfig(cfg=cfg.cfg, grid_steps=(1, 2), steps=2).to_dict()}
    p = plan_sampler(cfg, fs)
    assert (p.distilled, p.solver, p.steps, p.precision) == (True, "distilled", 2, "fp32")
    assert plan_sampler(cfg, fs, solver="distilled", steps=1).steps == 1
    for kw in ({"solver": "heun"}, {"steps": 8}, {"cfg": 3.0}):
        q = plan_sampler(cfg, fs, **kw)
        assert not q.distilled and q.solver in ("heun", cfg.solver), kw
    assert not plan_sampler(cfg, None).distilled
    assert plan_sampler(cfg, fs, bf16=True).precision == "bf16"
    with pytest.raises(InputError, match="--cfg"):
        plan_sampler(cfg, fs, solver="distilled", cfg=3.0)
    with pytest.raises(InputError, match="--ode-steps"):
        plan_sampler(cfg, fs, solver="distilled", steps=3)
    with pytest.raises(InputError, match="no few-step head"):
        plan_sampler(cfg, None, solver="distilled")
    meta = p.metadata(18)
    assert meta["solver"] == "distilled" and meta["precision"] == "fp32"


@pytest.mark.parametrize("bad", [{"grid_steps": [1, 3], "teacher_steps": 8},
                                 {"steps": 4, "grid_steps": [1, 2]},
                                 {"teacher_solver": "rk4"}, {"rows": 0}])
def test_few_step_config_refuses_bad_values(bad):
    with pytest.raises(InputError):
        FewStepConfig.from_dict(bad)
