"""The fast Brown-Conrady code paths agree with the plain formulas of cameras/_reference.py."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import _kernels
from torchcam3d.cameras import _reference as ref
from torchcam3d.cameras._fused import fused_pinhole_project
from torchcam3d.cameras.distortion import (
    _bc_coeffs,
    brown_conrady_distort,
    brown_conrady_jacobian,
)

from ._helpers import BC5, BC8

F64 = torch.float64
COEFFS = {"bc4": BC5[:4], "bc5": BC5, "bc8": BC8}


@pytest.fixture(params=sorted(COEFFS))
def coeffs(request):
    return torch.tensor(COEFFS[request.param], dtype=F64)


def _points(generator, n=400):
    return 0.6 * (2 * torch.rand(n, 2, generator=generator, dtype=F64) - 1)


def test_public_distortion_and_jacobian_match_reference(coeffs, generator):
    xy = _points(generator)
    torch.testing.assert_close(brown_conrady_distort(xy, coeffs), ref.brown_conrady_distort(xy, coeffs),
                               atol=1e-15, rtol=0)
    J_xy, _ = brown_conrady_jacobian(xy, coeffs)
    torch.testing.assert_close(J_xy, ref.brown_conrady_jacobian(xy, coeffs), atol=1e-14, rtol=0)
    # the hand-written reference Jacobian is the derivative of the reference distortion
    J_auto = torch.func.vmap(torch.func.jacrev(lambda p: ref.brown_conrady_distort(p, coeffs)))(xy)
    torch.testing.assert_close(ref.brown_conrady_jacobian(xy, coeffs), J_auto, atol=1e-14, rtol=0)


def test_newton_kernel_residuals_and_jacobian_match_reference(coeffs, generator):
    xy, target = _points(generator), _points(generator)
    ex, ey, a, b, d = _kernels.bc_distort_jacobian(xy[:, 0], xy[:, 1], target[:, 0], target[:, 1],
                                                   _bc_coeffs(coeffs))
    torch.testing.assert_close(torch.stack((ex, ey), -1), ref.brown_conrady_distort(xy, coeffs) - target,
                               atol=1e-15, rtol=0)
    J = torch.stack((torch.stack((a, b), -1), torch.stack((b, d), -1)), -2)
    torch.testing.assert_close(J, ref.brown_conrady_jacobian(xy, coeffs), atol=1e-14, rtol=0)


@pytest.mark.parametrize("with_distortion", [True, False])
def test_fused_projection_and_gradients_match_reference(coeffs, generator, with_distortion):
    xy = _points(generator, 2 * 300).reshape(2, 300, 2)
    z = 1 + torch.rand(2, 300, 1, generator=generator, dtype=F64)
    pts = torch.cat((xy * z, z), -1)
    intr = torch.tensor([[[500.0, 480.0, 320.0, 240.0]], [[450.0, 470.0, 300.0, 250.0]]], dtype=F64)
    k = coeffs.expand(2, 1, -1).clone() if with_distortion else None
    g = torch.randn(2, 300, 2, generator=generator, dtype=F64)
    grads = []
    for project in (lambda p, i, c: fused_pinhole_project(p, i, c, torch.full((2, 1), 4.0, dtype=F64))[0],
                    ref.pinhole_project):
        inputs = [t.clone().requires_grad_() for t in (pts, intr) + ((k,) if k is not None else ())]
        uv = project(*inputs, *(() if k is not None else (None,)))
        grads.append((uv, *torch.autograd.grad(uv, inputs, g)))
    for fast, slow in zip(*grads, strict=True):
        torch.testing.assert_close(fast, slow, atol=1e-10, rtol=1e-12)
