"""The one Levenberg-Marquardt loop (torchcam3d.optim._loop) and the rules it shares with the
batched loop of levenberg_marquardt."""

import math

import pytest
import torch

from torchcam3d.optim import LMConfig, levenberg_marquardt
from torchcam3d.optim._loop import (
    DenseSystem,
    Trial,
    accepts,
    dense_trial,
    lm_loop,
    model_decrease,
    nielsen_damping,
    solve_damped_dense,
)

DT = torch.float64


def _rosenbrock(p):
    return torch.stack([10 * (p[:, 1] - p[:, 0] ** 2), 1 - p[:, 0]], -1)


def test_single_problem_reaches_rosenbrock_minimum():
    res = levenberg_marquardt(_rosenbrock, [torch.tensor([[-1.2, 1.0]], dtype=DT)],
                              config=LMConfig(max_iterations=200))
    assert float(res.report.final_cost[0]) < 1e-20
    torch.testing.assert_close(res.params[0], torch.ones(1, 2, dtype=DT), atol=1e-9, rtol=0)


def test_batched_and_single_loops_apply_the_same_rules():
    # the same problems solved one at a time (host loop) and as a batch (tensor loop): same
    # iterates, iteration counts and stop reasons
    starts = torch.tensor([[-1.2, 1.0], [2.0, -1.5], [0.5, 3.0]], dtype=DT)
    cfg = LMConfig(max_iterations=60, ftol=1e-14, xtol=1e-14, gtol=1e-14)
    batch = levenberg_marquardt(_rosenbrock, [starts], config=cfg)
    for b in range(starts.shape[0]):
        one = levenberg_marquardt(_rosenbrock, [starts[b : b + 1]], config=cfg)
        torch.testing.assert_close(one.params[0][0], batch.params[0][b], atol=1e-12, rtol=0)
        assert one.report.reasons[0] == batch.report.reasons[b]
        hist_one = torch.stack(one.report.cost_history)[:, 0]
        hist_b = torch.stack(batch.report.cost_history)[: hist_one.shape[0], b]
        torch.testing.assert_close(hist_one, hist_b, atol=1e-12, rtol=1e-10)


def test_gauss_newton_mode_takes_every_finite_step():
    # y = exp(a t) from a = 0: undamped steps, the cost history is that of Gauss-Newton
    t = torch.linspace(0, 1, 10, dtype=DT)
    y = torch.exp(0.7 * t)

    def fn(p):
        return torch.exp(p[:, :1] * t) - y

    gn = levenberg_marquardt(fn, [torch.zeros(1, 1, dtype=DT)], config=LMConfig(method="gn"))
    assert abs(float(gn.params[0]) - 0.7) < 1e-10
    a = 0.0  # Gauss-Newton by hand
    for _ in range(3):
        r = torch.exp(a * t) - y
        J = t * torch.exp(a * t)
        a -= float(J @ r / (J @ J))
    hist = [float(c[0]) for c in gn.report.cost_history]
    assert hist[3] == pytest.approx(0.5 * float(((torch.exp(a * t) - y) ** 2).sum()), rel=1e-9)


def _quadratic_problem(target=2.0):
    """f(x) = 0.5 (x - target)^2 as linearize / trial on host floats."""

    def linearize(x):
        return x - target  # J = 1, r = x - target

    def trial(x, r, mu):
        s = -r / (1 + mu)
        x1 = x + s
        return Trial(x1, 0.5 * (x1 - target) ** 2, 0.5 * r * r - 0.5 * (r + s) ** 2)

    return linearize, trial


def test_loop_stop_reasons():
    linearize, trial = _quadratic_problem()
    # the gradient test at the start
    out = lm_loop(2.0, 0.0, linearize, trial, max_iterations=10, tau=1e-3, ftol=1e-12, gtol=1e-9,
                  gradient=abs)
    assert (out.reason, out.iterations) == ("gradient", 0)
    # converges, then the relative decrease test stops it
    out = lm_loop(0.0, 2.0, linearize, trial, max_iterations=50, tau=1e-3, ftol=1e-12)
    assert out.reason == "cost" and abs(out.state - 2.0) < 1e-6
    assert out.accepted == out.iterations
    # the iteration cap
    out = lm_loop(0.0, 2.0, linearize, trial, max_iterations=1, tau=1e-3, ftol=0.0)
    assert (out.reason, out.iterations, len(out.costs)) == ("max_iterations", 1, 1)

    # no step lowers the cost: the damping grows by Nielsen's rule until max_damping
    def uphill(x, r, mu):
        return Trial(x + 1.0, 10.0, 1.0)

    mus = []
    out = lm_loop(0.0, 2.0, linearize, uphill, max_iterations=100, tau=1.0, ftol=1e-12,
                  max_damping=1e6, callback=lambda it, c, mu, acc: mus.append(mu))
    assert out.reason == "damping" and out.accepted == 0 and out.state == 0.0
    assert mus[:4] == [2.0, 8.0, 64.0, 1024.0]  # mu *= nu, nu *= 2

    # a step within the step tolerance stops the loop without being taken
    def tiny(x, r, mu):
        return Trial(x, math.inf, 0.0, small=True)

    out = lm_loop(0.0, 2.0, linearize, tiny, max_iterations=10, tau=1.0, ftol=0.0)
    assert (out.reason, out.iterations, out.state) == ("step", 1, 0.0)

    # a rejected step that raises the cost by no more than `rounding`: converged
    def flat(x, r, mu):
        return Trial(x + 1e-9, 2.0 * (1 + 1e-13), 1e-12)

    out = lm_loop(0.0, 2.0, linearize, flat, max_iterations=10, tau=1.0, ftol=0.0, rounding=1e-12)
    assert (out.reason, out.iterations) == ("cost", 1)
    out = lm_loop(0.0, 2.0, linearize, flat, max_iterations=10, tau=1.0, ftol=0.0)
    assert (out.reason, out.iterations) == ("max_iterations", 10)


def test_rejected_steps_raise_the_damping_and_accepted_ones_lower_it():
    # from a start where the undamped step overshoots, the loop must back off and still converge
    def fn(p):  # r = atan(x): Newton / Gauss-Newton diverges from |x| > 1.39
        return torch.atan(p)

    res = levenberg_marquardt(fn, [torch.tensor([[3.0]], dtype=DT)], config=LMConfig(tau=1e-8))
    assert abs(float(res.params[0])) < 1e-8
    hist = [float(c[0]) for c in res.report.cost_history]
    assert all(b <= a for a, b in zip(hist, hist[1:], strict=False))  # never accepts an ascent


def test_accepts_and_nielsen_rules():
    assert accepts(1.0, 2.0, True, 0.0)
    assert not accepts(1.0, 2.0, False, 0.0)  # non-finite cost
    assert not accepts(-1e-12, 1.0, True, 0.0)  # the cost went up
    assert not accepts(1e-4, 1.0, True, 1e-3)  # too little of the predicted decrease
    assert accepts(0.0, 1.0, True, 0.0)  # model descends, cost unchanged
    assert not accepts(0.0, 0.0, True, 0.0)  # neither descends
    assert accepts(-5.0, 1.0, True, None)  # Gauss-Newton: every finite step
    dec = torch.tensor([1.0, -1.0, 1e-4])
    pred = torch.tensor([2.0, 1.0, 1.0])
    assert accepts(dec, pred, torch.tensor([True, True, True]), 1e-3).tolist() == [
        True, False, False]
    # tensors and floats give the same damping
    for gain in (0.0, 0.25, 0.5, 1.0, 2.0):
        mu_f, nu_f = nielsen_damping(0.5, 4.0, True, gain)
        mu_t, nu_t = nielsen_damping(torch.tensor([0.5]), torch.tensor([4.0]),
                                     torch.tensor([True]), torch.tensor([gain]),
                                     torch.tensor([True]))
        assert mu_t.item() == pytest.approx(mu_f) and nu_t.item() == nu_f
    assert nielsen_damping(0.5, 4.0, False, 0.0) == (2.0, 8.0)


def test_dense_trial_predicted_decrease_is_the_models():
    g = torch.Generator().manual_seed(3)
    J = torch.randn(12, 5, generator=g, dtype=DT)
    r = torch.randn(12, generator=g, dtype=DT)
    A, grad = J.T @ J, J.T @ r
    lin = DenseSystem.of(A, grad)
    for mu in (0.0, 1e-3, 0.7, 50.0):
        t = dense_trial(None, lin, mu, lambda st, d, s: (s, 0.0))
        s = t.state
        # the step solves the damped system, and the predicted decrease is the quadratic
        # model's (0.5 |r|^2 - 0.5 |r + J s|^2)
        torch.testing.assert_close(s, solve_damped_dense(A, grad, mu, lin.scale), atol=1e-12,
                                   rtol=0)
        direct = 0.5 * float(r @ r) - 0.5 * float((r + J @ s) @ (r + J @ s))
        assert t.predicted == pytest.approx(direct, rel=1e-9)
        assert float(model_decrease(A, grad, s)) == pytest.approx(direct, rel=1e-9)
    # a singular damped system has no step
    assert dense_trial(None, DenseSystem.of(torch.zeros(3, 3, dtype=DT), torch.ones(3, dtype=DT)),
                       0.0, lambda st, d, s: (s, 0.0)) is None
    # the step tolerance
    t = dense_trial(None, lin, 1e12, lambda st, d, s: (s, 0.0), step_tolerance=1e-6)
    assert t.small
