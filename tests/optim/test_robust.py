"""Tests for torchcam3d.optim.robust: values, derivative consistency, validation."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.optim.robust import (
    ROBUST_KINDS,
    CauchyLoss,
    HuberLoss,
    L2Loss,
    TukeyLoss,
    get_loss,
    robust_rho,
    robust_weights,
)


@pytest.mark.parametrize("kind", ROBUST_KINDS)
def test_weight_is_derivative_of_rho(kind):
    s = torch.linspace(0.01, 20.0, 57, dtype=torch.float64).requires_grad_(True)
    loss = get_loss(kind, 1.7)
    (g,) = torch.autograd.grad(loss.rho(s).sum(), s)
    torch.testing.assert_close(g, loss.weight(s.detach()), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", ROBUST_KINDS)
def test_small_residuals_are_least_squares(kind):
    s = torch.tensor([0.0, 1e-8, 1e-6], dtype=torch.float64)
    loss = get_loss(kind, 3.0)
    torch.testing.assert_close(loss.rho(s), s, rtol=1e-6, atol=1e-14)
    torch.testing.assert_close(
        loss.weight(torch.zeros(1, dtype=torch.float64)), torch.ones(1, dtype=torch.float64)
    )


def test_known_values(dtype):
    s = torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=dtype)
    torch.testing.assert_close(
        HuberLoss(1.0).rho(s), torch.tensor([0.0, 1.0, 3.0, 5.0], dtype=dtype)
    )
    torch.testing.assert_close(CauchyLoss(1.0).weight(s), 1 / (1 + s))
    torch.testing.assert_close(
        TukeyLoss(2.0).weight(s), torch.tensor([1.0, 0.5625, 0.0, 0.0], dtype=dtype)
    )
    torch.testing.assert_close(TukeyLoss(2.0).rho(s)[2:], torch.full((2,), 4.0 / 3.0, dtype=dtype))
    torch.testing.assert_close(L2Loss().rho(s), s)
    assert robust_weights(s, "huber", 1.0).dtype == dtype


def test_redescending_and_monotone():
    s = torch.linspace(0, 100, 1001, dtype=torch.float64)
    for kind in ROBUST_KINDS:
        w = robust_weights(s, kind, 2.0)
        assert bool((w[1:] <= w[:-1] + 1e-15).all()), kind
        assert bool((robust_rho(s, kind, 2.0).diff() >= -1e-12).all()), kind
    assert float(robust_weights(s, "tukey", 2.0)[-1]) == 0.0


def test_huber_gradient_finite_at_zero_and_threshold():
    s = torch.tensor([0.0, 1.0, 1.0 + 1e-9, 5.0], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(HuberLoss(1.0).rho(s).sum(), s)
    assert bool(torch.isfinite(g).all())
    (g2,) = torch.autograd.grad(HuberLoss(1.0).weight(s).sum(), s)
    assert bool(torch.isfinite(g2).all())


def test_get_loss_passthrough_and_none():
    loss = CauchyLoss(0.5)
    assert get_loss(loss) is loss
    assert isinstance(get_loss(None), L2Loss)
    assert isinstance(get_loss("HUBER", 2.0), HuberLoss)


def test_unknown_kind_raises():
    with pytest.raises(ValueError, match="unknown robust loss"):
        get_loss("bisquare")


@pytest.mark.parametrize("scale", [0.0, -1.0, float("inf"), float("nan")])
def test_bad_scale_raises(scale):
    with pytest.raises(ValueError, match="scale must be positive"):
        get_loss("huber", scale)
    with pytest.raises(ValueError, match="scale must be positive"):
        HuberLoss(scale)


def test_non_tensor_and_integer_input_raise():
    with pytest.raises(TypeError, match="residual_sq must be a torch.Tensor"):
        robust_weights([1.0, 2.0], "huber")
    with pytest.raises(TypeError, match="floating-point"):
        robust_weights(torch.tensor([1, 2]), "cauchy")
