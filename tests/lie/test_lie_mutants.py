"""Lie-group argument checks that mutation testing found untested."""

import pytest
import torch

from torchcam3d.lie import se3_from_rt


def test_se3_from_rt_names_a_translation_of_another_dtype():
    R = torch.eye(3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"t has dtype torch.float32 but R has dtype torch.float64"):
        se3_from_rt(R, torch.zeros(3, dtype=torch.float32))


def test_se3_from_rt_values():
    R = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    t = torch.tensor([1.0, 2, 3], dtype=torch.float64)
    T = se3_from_rt(R, t)
    assert torch.equal(T[:3, :3], R) and torch.equal(T[:3, 3], t)
    assert torch.equal(T[3], torch.tensor([0.0, 0, 0, 1], dtype=torch.float64))


def test_series_table_is_the_exact_taylor_coefficients():
    # _SERIES is built once at import; rebuild it to check the construction itself
    from math import factorial

    from torchcam3d.lie._coefficients import _SERIES, _series_table

    table = _series_table(6)
    assert table["A"] == tuple((-1) ** k / factorial(2 * k + 1) for k in range(6))  # sin t / t
    assert table["B"] == tuple((-1) ** k / factorial(2 * k + 2) for k in range(6))  # (1-cos)/t^2
    assert table["C"] == tuple((-1) ** k / factorial(2 * k + 3) for k in range(6))
    assert table["D"][:3] == pytest.approx((1 / 12, 1 / 720, 1 / 30240), rel=1e-15)
    assert table["dA"][0] == pytest.approx(-1 / 6, rel=1e-15)
    assert table["E"][0] == pytest.approx(1 / 24, rel=1e-15)
    for name, coeffs in table.items():
        assert _SERIES[name][:6] == coeffs
