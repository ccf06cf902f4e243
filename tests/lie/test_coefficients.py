"""Series/closed-form coefficients against mpmath at 50 digits, on both sides of the switch."""

from __future__ import annotations

import math

import mpmath
import pytest
import torch

from torchcam3d._numerics import series_threshold
from torchcam3d.lie._coefficients import coefficient

mpmath.mp.dps = 50


def _reference(name: str, t: mpmath.mpf) -> mpmath.mpf:
    A = mpmath.sin(t) / t
    B = (1 - mpmath.cos(t)) / t**2
    C = (t - mpmath.sin(t)) / t**3
    return {
        "A": A,
        "B": B,
        "C": C,
        "D": (1 - (t / 2) * mpmath.cot(t / 2)) / t**2,
        "dA": (C - B) / 2,
        "dB": (A - 2 * B) / (2 * t**2),
        "dC": (B - 3 * C) / (2 * t**2),
        "E": (t**2 + 2 * mpmath.cos(t) - 2) / (2 * t**4),
        "Hc": mpmath.cos(t / 2),
        "Hs": mpmath.sin(t / 2) / t,
    }[name]


NAMES = ["A", "B", "C", "D", "dA", "dB", "dC", "E", "Hc", "Hs"]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
def test_coefficient_matches_mpmath_around_threshold(name, dtype):
    thr = series_threshold(dtype)
    theta2 = [thr * f for f in (1e-6, 0.5, 0.999, 1.001, 2.0)] + [0.3, 0.999, 1.001, 4.0, 9.0]
    got = coefficient(name, torch.tensor(theta2, dtype=dtype))
    ref = torch.tensor(
        [float(_reference(name, mpmath.sqrt(mpmath.mpf(x)))) for x in theta2], dtype=torch.float64
    )
    # float32: the closed forms above t^2 = 1 lose about one digit (module docstring)
    tol = 1e-14 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(got.double(), ref, rtol=tol, atol=0.0)


@pytest.mark.parametrize("name", NAMES)
def test_coefficient_at_zero_is_exact_limit_with_finite_gradient(name):
    x = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    c = coefficient(name, x)
    with mpmath.workdps(120):
        limit = float(_reference(name, mpmath.mpf("1e-20")))
    assert float(c) == pytest.approx(limit, rel=1e-15)
    (g,) = torch.autograd.grad(c.sum(), x)
    assert torch.isfinite(g).all()


@pytest.mark.parametrize("name", NAMES)
def test_coefficient_gradcheck_both_sides_of_threshold(name):
    thr = series_threshold(torch.float64)
    pts = [0.0, thr * 0.9, thr * 1.1, 0.5, 0.99, 1.01, math.pi**2 - 1e-3]
    x = torch.tensor(pts, dtype=torch.float64)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: coefficient(name, v), (x,))
