"""Distortion models: undistortion accuracy, validity masks, implicit-function gradients."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.autograd import gradcheck

from torchcam3d.cameras.distortion import (
    brown_conrady_distort,
    brown_conrady_max_radius2,
    brown_conrady_undistort,
    kannala_brandt_distort,
    kannala_brandt_undistort,
)

from ._helpers import BC5, BC8, KB4

F64 = torch.float64


@pytest.mark.parametrize("coeffs", [BC5[:4], BC5, BC8])
def test_undistort_converges_to_1e10_px(coeffs, generator):
    k = torch.tensor(coeffs, dtype=F64)
    xy = 0.8 * (2 * torch.rand(2000, 2, generator=generator, dtype=F64) - 1)
    xy_u, valid = brown_conrady_undistort(brown_conrady_distort(xy, k), k)
    assert valid.all()
    focal = 1000.0  # px: 1e-10 px is 1e-13 in normalised units
    assert (xy_u - xy).abs().max() * focal < 1e-10


def test_undistort_flags_points_past_the_fold():
    k = torch.tensor([-0.5, 0.0, 0.0, 0.0], dtype=F64)  # x (1 - 0.5 r^2): folds at r^2 = 2/3
    r_fold = math.sqrt(2 / 3)
    rd_max = r_fold * (1 - 0.5 * r_fold**2)
    xy_d = torch.tensor([[0.9 * rd_max, 0.0], [0.0, 0.5 * rd_max], [1.2 * rd_max, 0.0], [0.7, 0.7]], dtype=F64)
    xy, valid = brown_conrady_undistort(xy_d, k)
    assert valid.tolist() == [True, True, False, False]
    torch.testing.assert_close(brown_conrady_distort(xy[:2], k), xy_d[:2])
    assert torch.equal(xy[2:], xy_d[2:])  # documented: invalid entries hold the input
    assert float(brown_conrady_max_radius2(k)) <= 2 / 3


def test_invalid_entries_get_zero_gradient():
    k = torch.tensor([-0.5, 0.0, 0.0, 0.0], dtype=F64, requires_grad=True)
    xy_d = torch.tensor([[0.2, 0.1], [0.7, 0.7]], dtype=F64, requires_grad=True)
    xy, valid = brown_conrady_undistort(xy_d, k)
    xy.sum().backward()
    assert valid.tolist() == [True, False]
    assert (xy_d.grad[1] == 0).all() and (xy_d.grad[0] != 0).any()
    assert torch.isfinite(k.grad).all()


@pytest.mark.parametrize("coeffs", [BC5[:4], BC5, BC8])
def test_gradcheck_brown_conrady_undistort(coeffs, generator):
    k = torch.tensor(coeffs, dtype=F64, requires_grad=True)
    xy_d = (0.6 * (2 * torch.rand(5, 2, generator=generator, dtype=F64) - 1)).requires_grad_()
    with torch.no_grad():
        xy_d[0] = 0  # the principal point exactly
    assert gradcheck(lambda a, c: brown_conrady_undistort(a, c)[0], (xy_d, k), eps=1e-6, atol=1e-7)


def test_gradcheck_brown_conrady_undistort_batched_coefficients(generator):
    k = torch.tensor([BC5, [0.02, 0.01, 0.0, 0.001, 0.0]], dtype=F64).unsqueeze(1).requires_grad_()  # (2, 1, 5)
    xy_d = (0.4 * torch.rand(2, 3, 2, generator=generator, dtype=F64)).requires_grad_()
    assert gradcheck(lambda a, c: brown_conrady_undistort(a, c)[0], (xy_d, k), eps=1e-6, atol=1e-7)


def test_gradcheck_kannala_brandt(generator):
    k = torch.tensor(KB4, dtype=F64, requires_grad=True)
    pts = torch.cat((torch.rand(4, 2, generator=generator, dtype=F64), torch.ones(4, 1, dtype=F64)), -1)
    pts[0, :2] = 0
    pts.requires_grad_()
    assert gradcheck(lambda p, c: kannala_brandt_distort(p, c)[0], (pts, k), eps=1e-6, atol=1e-7)
    xy_d = kannala_brandt_distort(pts.detach(), k.detach())[0].requires_grad_()
    assert gradcheck(lambda a, c: kannala_brandt_undistort(a, c)[0], (xy_d, k), eps=1e-6, atol=1e-7)


def test_implicit_gradient_equals_inverse_jacobian():
    """d undistort / d x_d equals the inverse of d distort / d x at the solution."""
    k = torch.tensor(BC8, dtype=F64)
    xy = torch.tensor([0.31, -0.22], dtype=F64)
    J_fwd = torch.autograd.functional.jacobian(lambda p: brown_conrady_distort(p, k), xy)
    xy_d = brown_conrady_distort(xy, k)
    J_inv = torch.autograd.functional.jacobian(lambda p: brown_conrady_undistort(p, k)[0], xy_d)
    torch.testing.assert_close(J_inv @ J_fwd, torch.eye(2, dtype=F64), atol=1e-12, rtol=0)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-0.7, 0.7),
    y=st.floats(-0.7, 0.7),
    k1=st.floats(-0.2, 0.2),
    k2=st.floats(-0.05, 0.05),
    p1=st.floats(-0.005, 0.005),
    p2=st.floats(-0.005, 0.005),
)
def test_property_undistort_inverts_distort(x, y, k1, k2, p1, p2):
    k = torch.tensor([k1, k2, p1, p2, 0.0], dtype=F64)
    xy = torch.tensor([[x, y]], dtype=F64)
    xy_u, valid = brown_conrady_undistort(brown_conrady_distort(xy, k), k)
    if valid.all():
        torch.testing.assert_close(xy_u, xy, atol=1e-12, rtol=0)
    else:  # only allowed past the fold of the radial profile
        assert float((xy**2).sum()) >= 0.9 * float(brown_conrady_max_radius2(k))


@settings(max_examples=30, deadline=None)
@given(theta=st.floats(0.0, 1.5), phi=st.floats(-math.pi, math.pi))
def test_property_fisheye_round_trip(theta, phi):
    k = torch.tensor(KB4, dtype=F64)
    p = torch.tensor([[math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]], dtype=F64)
    xy_d, valid = kannala_brandt_distort(p, k)
    assert valid.all()
    xy, v = kannala_brandt_undistort(xy_d, k)
    assert v.all()
    torch.testing.assert_close(xy * p[:, 2:], p[:, :2], atol=1e-9 * (1 + math.tan(theta)) ** 2, rtol=0)


def test_float32_undistort_accuracy(generator):
    k = torch.tensor(BC5, dtype=torch.float32)
    xy = 0.6 * (2 * torch.rand(1000, 2, generator=generator) - 1)
    xy_u, valid = brown_conrady_undistort(brown_conrady_distort(xy, k), k)
    assert valid.all()
    assert (xy_u - xy).abs().max() < 1e-6


def test_undistort_pixels_inverts_projection(generator):
    from torchcam3d.cameras.projection import pinhole_project, undistort_pixels

    intr = torch.tensor([500.0, 480.0, 320.5, 240.5], dtype=F64)
    k = torch.tensor(BC8, dtype=F64)
    pts = torch.cat((0.5 * (2 * torch.rand(50, 2, generator=generator, dtype=F64) - 1), torch.ones(50, 1, dtype=F64)), -1)
    distorted, _, _ = pinhole_project(pts, intr, k)
    ideal, _, _ = pinhole_project(pts, intr, None)
    out, valid = undistort_pixels(distorted, intr, k)
    assert valid.all()
    torch.testing.assert_close(out, ideal, atol=1e-10, rtol=0)


def test_max_radius2_cache_follows_the_values():
    # brown_conrady_max_radius2 is cached by value on the CPU: the same values give the
    # uncached result, changed values (in place included) a new one, and a caller writing to
    # the result does not change later results
    from torchcam3d.cameras.distortion import _max_radius2

    k = torch.tensor([[-0.5, 0.0, 0.0, 0.0], [0.1, -0.05, 1e-3, 2e-3]], dtype=torch.float64)
    first = brown_conrady_max_radius2(k)
    assert torch.equal(first, _max_radius2(k, 1e4, 1024))
    first.zero_()
    assert torch.equal(brown_conrady_max_radius2(k), _max_radius2(k, 1e4, 1024))
    k[0, 0] = -0.2
    assert torch.equal(brown_conrady_max_radius2(k), _max_radius2(k, 1e4, 1024))
    assert float(brown_conrady_max_radius2(k)[0]) > float(_max_radius2(
        torch.tensor([-0.5, 0.0, 0.0, 0.0], dtype=torch.float64), 1e4, 1024))
    assert torch.equal(brown_conrady_max_radius2(k, samples=64), _max_radius2(k, 1e4, 64))
    k32 = k.float()
    assert brown_conrady_max_radius2(k32).dtype == torch.float32
    assert torch.equal(brown_conrady_max_radius2(k32), _max_radius2(k32, 1e4, 1024))
