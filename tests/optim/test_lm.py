"""Tests for the batched Levenberg-Marquardt / Gauss-Newton solver."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.lie import se3_apply, se3_exp, so3_exp, so3_log
from torchcam3d.optim import LMConfig, levenberg_marquardt

F64 = torch.float64


def _exp_problem(B=4, n=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 2, n, dtype=F64)
    truth = torch.stack(
        [1 + torch.rand(B, generator=g, dtype=F64), -torch.rand(B, generator=g, dtype=F64) - 0.5],
        -1,
    )
    y = truth[:, :1] * torch.exp(truth[:, 1:] * t)

    def fn(p):
        return p[:, :1] * torch.exp(p[:, 1:] * t) - y

    return fn, truth, t, y


def test_batched_curve_fit_recovers_truth():
    fn, truth, _, _ = _exp_problem()
    x0 = torch.tensor([[1.0, 0.0]], dtype=F64).expand(4, 2).clone()
    res = levenberg_marquardt(fn, [x0])
    torch.testing.assert_close(res.params[0], truth, rtol=1e-9, atol=1e-9)
    assert bool(res.report.converged.all())
    hist = torch.stack(res.report.cost_history)
    assert bool((hist[1:] <= hist[:-1] + 1e-15).all())  # LM never increases the cost
    assert res.report.iterations >= 1 and res.report.final_cost.max() < 1e-20


def test_gauss_newton_method():
    fn, truth, _, _ = _exp_problem(B=2)
    x0 = truth + 0.05
    res = levenberg_marquardt(fn, [x0], config=LMConfig(method="gn", max_iterations=20))
    torch.testing.assert_close(res.params[0], truth, rtol=1e-9, atol=1e-9)


def test_analytic_jacobian_matches_autograd():
    fn, truth, t, _ = _exp_problem(B=3)

    def jac(p):
        e = torch.exp(p[:, 1:] * t)
        return [torch.stack([e, p[:, :1] * t * e], -1)]

    x0 = torch.tensor([[1.0, 0.0]], dtype=F64).expand(3, 2).clone()
    a = levenberg_marquardt(fn, [x0], jacobian_fn=jac)
    b = levenberg_marquardt(fn, [x0])
    torch.testing.assert_close(a.params[0], b.params[0], rtol=1e-10, atol=1e-12)
    assert a.report.iterations == b.report.iterations


def test_so3_block_rotation_alignment():
    g = torch.Generator().manual_seed(1)
    B, n = 5, 10
    R_true = so3_exp(torch.randn(B, 3, generator=g, dtype=F64))
    x = torch.randn(B, n, 3, generator=g, dtype=F64)
    y = x @ R_true.transpose(-1, -2)

    def fn(R):
        return (x @ R.transpose(-1, -2) - y).reshape(B, -1)

    R0 = torch.eye(3, dtype=F64).expand(B, 3, 3).clone()
    res = levenberg_marquardt(fn, [R0], manifolds=["so3"])
    R = res.params[0]
    torch.testing.assert_close(R, R_true, rtol=0, atol=1e-10)
    torch.testing.assert_close(
        R @ R.transpose(-1, -2), torch.eye(3, dtype=F64).expand(B, 3, 3), atol=1e-12, rtol=0
    )


def test_se3_block_and_fixed_block():
    g = torch.Generator().manual_seed(2)
    B, n = 3, 12
    T_true = se3_exp(0.3 * torch.randn(B, 6, generator=g, dtype=F64))
    pts = torch.randn(B, n, 3, generator=g, dtype=F64)
    scale_true = torch.full((B, 1), 2.0, dtype=F64)
    obs = scale_true[:, :, None] * se3_apply(T_true[:, None], pts)

    def fn(T, s):
        return (s[:, :, None] * se3_apply(T[:, None], pts) - obs).reshape(B, -1)

    T0 = torch.eye(4, dtype=F64).expand(B, 4, 4).clone()
    res = levenberg_marquardt(
        fn, [T0, scale_true.clone()], manifolds=["se3", "euclidean"], fixed=[1]
    )
    torch.testing.assert_close(res.params[0], T_true, rtol=0, atol=1e-9)
    assert torch.equal(res.params[1], scale_true)


def test_robust_loss_rejects_outliers():
    g = torch.Generator().manual_seed(3)
    n = 60
    xs = torch.linspace(-1, 1, n, dtype=F64)
    y = 3 * xs + 1 + 0.01 * torch.randn(n, generator=g, dtype=F64)
    y[::6] += 5.0  # 10 gross outliers

    def fn(p):
        return p[:, :1] * xs + p[:, 1:] - y

    x0 = torch.zeros(1, 2, dtype=F64)
    plain = levenberg_marquardt(fn, [x0]).params[0][0]
    for kind in ("huber", "cauchy"):
        robust = levenberg_marquardt(fn, [x0], config=LMConfig(loss=kind, loss_scale=0.05)).params[
            0
        ][0]
        assert abs(float(robust[0]) - 3) < 0.03 and abs(float(robust[1]) - 1) < 0.03, kind
    # Tukey is redescending: start from the robust estimate.
    tukey = levenberg_marquardt(
        fn, [torch.tensor([[2.9, 1.2]], dtype=F64)], config=LMConfig(loss="tukey", loss_scale=0.1)
    ).params[0][0]
    assert abs(float(tukey[0]) - 3) < 0.01 and abs(float(tukey[1]) - 1) < 0.01
    assert abs(float(plain[1]) - 1) > 0.5  # least squares is dragged by outliers


def test_residual_blocks_for_robust_loss():
    g = torch.Generator().manual_seed(4)
    target = torch.randn(1, 20, 2, generator=g, dtype=F64)
    target[0, :3] += 50

    def fn(c):
        return (target - c[:, None, :]).reshape(1, -1)

    res = levenberg_marquardt(
        fn, [torch.zeros(1, 2, dtype=F64)], config=LMConfig(loss="cauchy", loss_scale=1.0, block=2)
    )
    clean_mean = target[0, 3:].mean(0)
    assert float((res.params[0][0] - clean_mean).norm()) < 0.5


def test_implicit_gradient_gradcheck():
    t = torch.linspace(0, 1, 8, dtype=F64)

    def solve(a, b):
        y = a * torch.exp(b * t)

        def fn(p):
            return p[:, :1] * torch.exp(p[:, 1:] * t) - y

        return levenberg_marquardt(fn, [torch.tensor([[1.0, 0.0]], dtype=F64)]).params[0]

    a = torch.tensor(1.7, dtype=F64, requires_grad=True)
    b = torch.tensor(-0.8, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(solve, (a, b), atol=1e-6)


def test_implicit_gradient_so3():
    x = torch.randn(1, 6, 3, dtype=F64, generator=torch.Generator().manual_seed(5))

    def solve(w):
        y = x @ so3_exp(w).transpose(-1, -2)

        def fn(R):
            return (x @ R.transpose(-1, -2) - y).reshape(1, -1)

        R = levenberg_marquardt(fn, [torch.eye(3, dtype=F64)[None]], manifolds=["so3"]).params[0]
        return so3_log(R)

    w = torch.tensor([[0.3, -0.2, 0.5]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(solve, (w,), atol=1e-6)


def test_max_iterations_reason():
    fn, _, _, _ = _exp_problem(B=1)
    res = levenberg_marquardt(
        fn, [torch.tensor([[1.0, 0.0]], dtype=F64)], config=LMConfig(max_iterations=1)
    )
    assert res.report.reason == "max_iterations" and not bool(res.report.converged.any())


def test_all_blocks_fixed():
    fn, truth, _, _ = _exp_problem(B=1)
    res = levenberg_marquardt(fn, [truth], fixed=[0])
    assert res.report.reason == "no_parameters"


def test_validation_errors():
    fn, truth, _, _ = _exp_problem(B=2)
    with pytest.raises(TypeError, match="sequence of tensors"):
        levenberg_marquardt(fn, truth)
    with pytest.raises(ValueError, match="at least one"):
        levenberg_marquardt(fn, [])
    with pytest.raises(ValueError, match="batch size"):
        levenberg_marquardt(fn, [truth, torch.zeros(3, 1, dtype=F64)])
    with pytest.raises(ValueError, match="manifolds\\[0\\]"):
        levenberg_marquardt(fn, [truth], manifolds=["sl3"])
    with pytest.raises(ValueError, match="'so3' must have shape"):
        levenberg_marquardt(fn, [truth], manifolds=["so3"])
    with pytest.raises(ValueError, match="non-finite values"):
        levenberg_marquardt(fn, [truth * float("nan")])
    with pytest.raises(ValueError, match="out of range"):
        levenberg_marquardt(fn, [truth], fixed=[3])
    with pytest.raises(ValueError, match="must return \\(B, M\\)"):
        levenberg_marquardt(lambda p: p[0], [truth])
    with pytest.raises(ValueError, match="method must be"):
        LMConfig(method="dogleg")
    with pytest.raises(ValueError, match="multiple of the residual block"):
        levenberg_marquardt(fn, [truth], config=LMConfig(block=2, loss="huber"))
    with pytest.raises(ValueError, match="non-finite residuals"):
        levenberg_marquardt(lambda p: p * float("inf"), [truth])


def test_single_problem_path_matches_batched_path():
    # B = 1 runs the host-bookkeeping loop, B > 1 the tensor loop: same iterates
    fn, truth, t, y = _exp_problem(B=2, seed=3)
    x0 = torch.tensor([[1.0, 0.0], [1.0, 0.0]], dtype=F64)
    both = levenberg_marquardt(fn, [x0], config=LMConfig(max_iterations=6, ftol=0, xtol=0))

    def fn0(p):
        return p[:, :1] * torch.exp(p[:, 1:] * t) - y[:1]

    one = levenberg_marquardt(fn0, [x0[:1]], config=LMConfig(max_iterations=6, ftol=0, xtol=0))
    torch.testing.assert_close(one.params[0][0], both.params[0][0], rtol=1e-12, atol=1e-12)
    hist_one = torch.stack(one.report.cost_history)[:, 0]
    hist_both = torch.stack(both.report.cost_history)[:, 0]
    torch.testing.assert_close(hist_one, hist_both, rtol=1e-12, atol=1e-30)
    assert one.report.iterations == both.report.iterations


def test_normal_equations_fn_gives_the_jacobian_solution():
    fn, truth, t, _ = _exp_problem(B=3, seed=4)

    def jac(p):
        e = torch.exp(p[:, 1:] * t)
        return [torch.stack([e, p[:, :1] * t * e], -1)]

    calls = []

    def normal(p, r, w):
        calls.append(1)
        J = jac(p)[0]
        return J.transpose(-1, -2) @ J, (J.transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)

    x0 = torch.tensor([[1.0, 0.0]], dtype=F64).expand(3, 2).clone()
    ref = levenberg_marquardt(fn, [x0], jacobian_fn=jac)
    res = levenberg_marquardt(fn, [x0], jacobian_fn=jac, normal_equations_fn=normal)
    assert calls
    torch.testing.assert_close(res.params[0], ref.params[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(res.params[0], truth, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("manifold", ["so3", "se3"])
def test_values_only_retraction_matches_retract(manifold):
    from torchcam3d.optim.lm import _retract_values, retract

    g = torch.Generator().manual_seed(5)
    n = 3 if manifold == "so3" else 6
    base = (so3_exp if manifold == "so3" else se3_exp)(torch.randn(4, 2, n, generator=g, dtype=F64))
    delta = torch.randn(4, 2 * n, generator=g, dtype=F64)
    torch.testing.assert_close(
        _retract_values(base, delta, manifold), retract(base, delta, manifold), rtol=0, atol=1e-13
    )
