"""SL(3): BARF generator order, exp determinant, log round trip, implicit-function gradients."""

from __future__ import annotations

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.lie import sl3_act, sl3_exp, sl3_hat, sl3_log, sl3_vee

from ._helpers import BATCH_SHAPES

F64 = torch.float64


def test_generator_order_is_barfs():
    """BARF (warp.py, lie.sl3_to_SL3): [[h5, h3, h1], [h4, -h5-h6, h2], [h7, h8, h6]]."""
    expected = {
        0: (0, 2), 1: (1, 2), 2: (0, 1), 3: (1, 0), 6: (2, 0), 7: (2, 1),
    }
    for k in range(8):
        h = torch.zeros(8, dtype=F64)
        h[k] = 1.0
        A = sl3_hat(h)
        if k in expected:
            ref = torch.zeros(3, 3, dtype=F64)
            ref[expected[k]] = 1.0
            assert torch.equal(A, ref), k
    torch.testing.assert_close(sl3_hat(torch.eye(8, dtype=F64)[4]), torch.diag(torch.tensor([1.0, -1, 0], dtype=F64)))
    torch.testing.assert_close(sl3_hat(torch.eye(8, dtype=F64)[5]), torch.diag(torch.tensor([0.0, -1, 1], dtype=F64)))


def test_exp_has_unit_determinant_and_matches_series():
    g = torch.Generator().manual_seed(0)
    h = torch.randn(20, 8, generator=g, dtype=F64) * 0.5
    H = sl3_exp(h)
    torch.testing.assert_close(torch.linalg.det(H), torch.ones(20, dtype=F64))
    A = sl3_hat(h)
    series = torch.eye(3, dtype=F64) + A
    term = A
    for k in range(2, 30):
        term = term @ A / k
        series = series + term
    torch.testing.assert_close(H, series, atol=1e-12, rtol=0)


def test_translation_generator_moves_points():
    H = sl3_exp(torch.tensor([0.2, -0.3, 0, 0, 0, 0, 0, 0], dtype=F64))
    p = H @ torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    torch.testing.assert_close(p[:2] / p[2], torch.tensor([0.2, -0.3], dtype=F64))


def test_vee_inverts_hat_and_projects_trace():
    g = torch.Generator().manual_seed(1)
    h = torch.randn(10, 8, generator=g, dtype=F64)
    torch.testing.assert_close(sl3_vee(sl3_hat(h)), h, atol=1e-15, rtol=0)
    A = sl3_hat(h) + 0.7 * torch.eye(3, dtype=F64)
    torch.testing.assert_close(sl3_vee(A), h)


def test_log_round_trips():
    g = torch.Generator().manual_seed(2)
    h = torch.randn(30, 8, generator=g, dtype=F64) * 0.4
    h[0] = 0
    h[1] = 1e-9 * h[2]
    torch.testing.assert_close(sl3_log(sl3_exp(h)), h, atol=1e-12, rtol=0)
    H = sl3_exp(h)
    torch.testing.assert_close(sl3_exp(sl3_log(H)), H, atol=1e-12, rtol=0)


def test_log_accepts_any_positive_scale_and_defective_matrices():
    h = torch.tensor([0.1, -0.2, 0.05, 0.02, 0.1, -0.1, 0.01, 0.03], dtype=F64)
    torch.testing.assert_close(sl3_log(3.7 * sl3_exp(h)), h, atol=1e-12, rtol=0)
    shear = torch.tensor([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64)
    torch.testing.assert_close(sl3_exp(sl3_log(shear)), shear, atol=1e-12, rtol=0)


def test_gradcheck():
    g = torch.Generator().manual_seed(3)
    h = torch.randn(2, 8, generator=g, dtype=F64) * 0.3
    h[0] = 0.0  # the identity
    assert torch.autograd.gradcheck(sl3_exp, (h.clone().requires_grad_(True),))
    H = (2.0 * sl3_exp(h)).requires_grad_(True)  # any positive scale
    assert torch.autograd.gradcheck(sl3_log, (H,))


def test_log_gradient_inverts_exp_jacobian():
    h = torch.tensor([0.1, -0.2, 0.05, 0.02, 0.1, -0.1, 0.01, 0.03], dtype=F64)
    J_exp = torch.autograd.functional.jacobian(sl3_exp, h).reshape(9, 8)
    J_log = torch.autograd.functional.jacobian(sl3_log, sl3_exp(h)).reshape(8, 9)
    torch.testing.assert_close(J_log @ J_exp, torch.eye(8, dtype=F64), atol=1e-10, rtol=0)


@pytest.mark.parametrize("shape", BATCH_SHAPES, ids=str)
def test_shapes_broadcast(shape, dtype):
    h = torch.randn(*shape, 8, dtype=dtype, generator=torch.Generator().manual_seed(4)) * 0.2
    H = sl3_exp(h)
    assert H.shape == (*shape, 3, 3) and H.dtype == dtype
    back = sl3_log(H)
    assert back.shape == (*shape, 8)
    tol = 1e-12 if dtype == F64 else 1e-6
    torch.testing.assert_close(back, sl3_log(H.double()).to(dtype), atol=tol, rtol=0)


def test_act_matches_homogeneous_product_and_composes():
    g = torch.Generator().manual_seed(3)
    H1 = sl3_exp(torch.randn(4, 8, dtype=F64, generator=g) * 0.3)  # (4, 3, 3)
    H2 = sl3_exp(torch.randn(4, 8, dtype=F64, generator=g) * 0.3)
    x = torch.randn(4, 7, 2, dtype=F64, generator=g)
    hom = torch.cat((x, torch.ones_like(x[..., :1])), -1) @ H1.transpose(-1, -2)
    torch.testing.assert_close(sl3_act(H1, x), hom[..., :2] / hom[..., 2:], atol=1e-14, rtol=0)
    # a group action: H2 (H1 x) = (H2 H1) x, and the matrix scale does not matter
    torch.testing.assert_close(sl3_act(H2, sl3_act(H1, x)), sl3_act(H2 @ H1, x))
    torch.testing.assert_close(sl3_act(2.5 * H1, x), sl3_act(H1, x))
    # one matrix broadcasts over a batch of point sets
    assert sl3_act(H1[0], x).shape == (4, 7, 2)
    H = H1[:1].clone().requires_grad_(True)
    xg = x[:1].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(sl3_act, (H, xg))


def test_float32_matches_float64():
    h = torch.randn(50, 8, dtype=F64, generator=torch.Generator().manual_seed(5)) * 0.3
    assert (sl3_exp(h.float()).double() - sl3_exp(h)).abs().max() < 1e-6
    H = sl3_exp(h)
    assert (sl3_log(H.float()).double() - sl3_log(H)).abs().max() < 1e-6


def test_validation_errors():
    with pytest.raises(ShapeError, match=r"h must have shape \(\.\.\., 8\)"):
        sl3_exp(torch.zeros(6))
    with pytest.raises(ShapeError, match=r"A must have shape"):
        sl3_vee(torch.zeros(4, 4))
    with pytest.raises(ShapeError, match=r"H must have shape"):
        sl3_act(torch.eye(2), torch.zeros(5, 2))
    with pytest.raises(ShapeError, match=r"points must have shape"):
        sl3_act(torch.eye(3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="positive determinant"):
        sl3_log(-torch.eye(3))
    with pytest.raises(ValueError, match="non-finite"):
        sl3_log(torch.full((3, 3), float("nan")))
