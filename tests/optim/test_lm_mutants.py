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
