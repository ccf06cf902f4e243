"""Levenberg-Marquardt behaviour that mutation testing showed the other tests leave open.

The single-problem loop (``B = 1``) and the batched loop must both recover from rejected steps:
Rosenbrock's valley from the classic start (-1.2, 1) rejects its first steps, and a damping
update that shrinks ``mu`` after a rejection (instead of growing it) stalls at the start cost.
"""

import pytest
import torch

from torchcam3d.optim import LMConfig, levenberg_marquardt


def _rosenbrock(p):
    x, y = p[:, 0], p[:, 1]
    return torch.stack((10.0 * (y - x * x), 1.0 - x), dim=1)


def _rosenbrock_jacobian(p):
    x = p[:, 0]
    J = torch.zeros(p.shape[0], 2, 2, dtype=p.dtype)
    J[:, 0, 0] = -20.0 * x
    J[:, 0, 1] = 10.0
    J[:, 1, 0] = -1.0
    return [J]


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("analytic", [False, True])
def test_rosenbrock_from_classic_start_reaches_the_minimum(batch, analytic):
    p0 = torch.tensor([[-1.2, 1.0]] * batch, dtype=torch.float64)
    res = levenberg_marquardt(
        _rosenbrock, [p0], jacobian_fn=_rosenbrock_jacobian if analytic else None,
        config=LMConfig(implicit_grad=False),
    )
    rep = res.report
    assert float(rep.initial_cost.max()) == pytest.approx(12.1, rel=1e-12)
    assert float(rep.final_cost.max()) < 1e-20
    assert torch.allclose(res.params[0], torch.ones(batch, 2, dtype=torch.float64), atol=1e-10)
    assert bool(rep.converged.all())
    assert rep.iterations < 60
    costs = torch.stack([c.reshape(-1)[0] for c in rep.cost_history])
    # the first trial steps are rejected (the cost repeats), and the loop still gets out
    assert float(costs[1]) == float(costs[0])
    assert float(costs[-1]) < 1e-20
    # the cost never increases
    assert bool((costs[1:] <= costs[:-1]).all())


def test_rosenbrock_single_and_batched_loops_agree():
    p0 = torch.tensor([[-1.2, 1.0]], dtype=torch.float64)
    one = levenberg_marquardt(_rosenbrock, [p0], config=LMConfig(implicit_grad=False))
    many = levenberg_marquardt(_rosenbrock, [p0.repeat(2, 1)], config=LMConfig(implicit_grad=False))
    assert one.report.iterations == many.report.iterations
    h1 = torch.stack([c[0] for c in one.report.cost_history])
    h2 = torch.stack([c[0] for c in many.report.cost_history])
    assert torch.allclose(h1, h2, rtol=1e-9, atol=1e-30)


def test_rejections_grow_the_damping_until_a_step_is_accepted():
    # A tiny initial damping makes the first Gauss-Newton step overshoot badly (cost up),
    # so the loop must raise mu until a step lowers the cost.
    p0 = torch.tensor([[-1.2, 1.0]], dtype=torch.float64)
    res = levenberg_marquardt(
        _rosenbrock, [p0], config=LMConfig(tau=1e-12, max_iterations=200, implicit_grad=False)
    )
    costs = [float(c[0]) for c in res.report.cost_history]
    assert costs[1] == costs[0]  # rejected
    assert min(costs) < 1e-20
    assert bool(res.report.converged.all())


def test_gauss_newton_accepts_every_step():
    # method="gn": no damping and no acceptance test, so a cost increase is kept
    p0 = torch.tensor([[-1.2, 1.0]], dtype=torch.float64)
    res = levenberg_marquardt(
        _rosenbrock, [p0], config=LMConfig(method="gn", max_iterations=1, implicit_grad=False)
    )
    # one undamped Gauss-Newton step from (-1.2, 1): x = 1, y = x0^2 + 2 x0 (x - x0) = -3.84
    assert torch.allclose(res.params[0], torch.tensor([[1.0, -3.84]], dtype=torch.float64), atol=1e-12)
    assert float(res.report.final_cost[0]) == pytest.approx(0.5 * (10 * (-3.84 - 1)) ** 2, rel=1e-12)


def test_batched_and_single_loops_report_the_same_iterations_on_a_linear_problem():
    # r = a t + b - y is linear: the loop lands on the minimum, and the gradient test at the
    # next linearisation ends it; the batched loop must count the iterations the same way
    t = torch.linspace(-1, 1, 7, dtype=torch.float64)
    y = 0.5 * t - 0.25 + 0.01 * torch.sin(3 * t)
    cfg = LMConfig(tau=1e-12, xtol=0.0, ftol=0.0, implicit_grad=False)
    out = {}
    for B in (1, 2):
        res = levenberg_marquardt(lambda p: p[:, :1] * t + p[:, 1:] - y, [torch.zeros(B, 2, dtype=torch.float64)],
                                  config=cfg)
        assert res.report.reasons == ["gradient"] * B
        out[B] = (res.report.iterations, len(res.report.cost_history))
    assert out[1] == out[2] == (2, 3)


def test_step_tolerance_stops_batched_and_single_loops_alike():
    # r = x - c with a small c: the first step (about c) is below xtol (|x| + xtol) = 0.01
    c = torch.tensor([[0.005], [0.004]], dtype=torch.float64)
    for B in (1, 2):
        fn = lambda p, c=c[:B]: p - c
        res = levenberg_marquardt(fn, [torch.zeros(B, 1, dtype=torch.float64)],
                                  config=LMConfig(xtol=0.1, gtol=0.0, ftol=0.0,
                                                  implicit_grad=False))
        assert res.report.reasons == ["step"] * B
        assert res.report.iterations == 1


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_batched_loop_equals_the_single_problem_loop(loss):
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 12, dtype=torch.float64)
    y = 2.0 * torch.exp(-1.5 * t) + 0.01 * torch.randn(2, 12, generator=g, dtype=torch.float64)
    y[:, 3] += torch.tensor([1.5, -2.0], dtype=torch.float64)  # one outlier per problem
    cfg = LMConfig(loss=loss, loss_scale=0.05, implicit_grad=False)
    p0 = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    both = levenberg_marquardt(lambda p: p[:, :1] * torch.exp(p[:, 1:] * t) - y, [p0.repeat(2, 1)],
                               config=cfg)
    for b in range(2):
        one = levenberg_marquardt(lambda p, b=b: p[:, :1] * torch.exp(p[:, 1:] * t) - y[b],
                                  [p0], config=cfg)
        assert torch.allclose(both.params[0][b], one.params[0][0], rtol=1e-9, atol=1e-12)
        assert float(both.report.final_cost[b]) == pytest.approx(
            float(one.report.final_cost[0]), rel=1e-9)
    # the outlier is down-weighted: the fit stays near the clean curve
    assert torch.allclose(both.params[0], torch.tensor([[2.0, -1.5]] * 2, dtype=torch.float64),
                          atol=0.05)


def test_rotation_problems_solved_twice_in_one_process():
    # the so3 tangent basis is cached per (dtype, device) after the first solve
    from torchcam3d.lie import so3_exp

    target = so3_exp(torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64))
    v = torch.eye(3, dtype=torch.float64)
    for _ in range(2):
        R0 = torch.eye(3, dtype=torch.float64)[None]
        res = levenberg_marquardt(lambda R: (R @ v - target @ v).reshape(1, -1), [R0],
                                  manifolds=["so3"], config=LMConfig(implicit_grad=False))
        assert torch.allclose(res.params[0][0], target, atol=1e-10)


def test_zero_initial_damping_is_rejected():
    with pytest.raises(ValueError, match="LMConfig.tau"):
        LMConfig(tau=0.0)


def test_every_block_fixed_reports_no_parameters():
    p = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    res = levenberg_marquardt(lambda q: q - 1.0, [p], fixed=[0])
    assert res.report.reasons == ["no_parameters"]
    assert res.report.reason == "no_parameters"
    assert bool(res.report.converged.all())
    assert float(res.report.final_cost[0]) == pytest.approx(0.5)
