"""Analytic bundle-adjustment Jacobians against autograd (torch.autograd.functional.jacobian)."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.lie import se3_exp
from torchcam3d.optim._ba_model import DISTORTION_NAMES, reprojection_jacobians


def _reference_pixels(T, X, fx, fy, cx, cy, dist):
    """Plain projection written independently of the analytic code (one observation)."""
    P = T[:3, :3] @ X + T[:3, 3]
    x, y = P[0] / P[2], P[1] / P[2]
    d = torch.cat((dist, dist.new_zeros(8 - dist.numel())))
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    r2 = x**2 + y**2
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x**2)
    yd = y * radial + p1 * (r2 + 2 * y**2) + 2 * p2 * x * y
    return torch.stack((fx * xd + cx, fy * yd + cy))


def _random_observation(generator, D):
    g = generator
    T = se3_exp(0.3 * torch.randn(6, generator=g, dtype=torch.float64))
    X = torch.randn(3, generator=g, dtype=torch.float64) * 0.3
    X = T[:3, :3].T @ (torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64) + X - T[:3, 3])
    intr = torch.tensor([500.0, 480.0, 320.0, 240.0], dtype=torch.float64)
    dist = 0.05 * torch.randn(D, generator=g, dtype=torch.float64)
    return T, X, intr, dist


@pytest.mark.parametrize("D", [0, 4, 5, 8])
def test_pose_and_point_jacobians_match_autograd(generator, D):
    T, X, intr, dist = _random_observation(generator, D)
    out = reprojection_jacobians(T[None, :3, :3], T[None, :3, 3], X[None], intr[None],
                                 dist[None] if D else None)
    fx, fy, cx, cy = intr
    J_pose = torch.autograd.functional.jacobian(
        lambda xi: _reference_pixels(se3_exp(xi) @ T, X, fx, fy, cx, cy, dist),
        torch.zeros(6, dtype=torch.float64))
    J_point = torch.autograd.functional.jacobian(
        lambda Y: _reference_pixels(T, Y, fx, fy, cx, cy, dist), X)
    torch.testing.assert_close(out["pixels"][0], _reference_pixels(T, X, fx, fy, cx, cy, dist))
    torch.testing.assert_close(out["pose"][0], J_pose, rtol=1e-10, atol=1e-9)
    torch.testing.assert_close(out["point"][0], J_point, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("D", [4, 5, 8])
def test_intrinsic_jacobians_match_autograd(generator, D):
    T, X, intr, dist = _random_observation(generator, D)
    names = ("focal", "fx", "fy", "cx", "cy") + DISTORTION_NAMES[:D]
    out = reprojection_jacobians(T[None, :3, :3], T[None, :3, 3], X[None], intr[None], dist[None],
                                 names)

    def f(theta):
        fx = intr[0] * torch.exp(theta[0] + theta[1])
        fy = intr[1] * torch.exp(theta[0] + theta[2])
        return _reference_pixels(T, X, fx, fy, intr[2] + theta[3], intr[3] + theta[4],
                                 dist + theta[5:])

    J = torch.autograd.functional.jacobian(f, torch.zeros(len(names), dtype=torch.float64))
    torch.testing.assert_close(out["intrinsics"][0], J, rtol=1e-10, atol=1e-9)


def test_jacobians_keep_dtype(dtype, device, generator):
    T, X, intr, dist = _random_observation(generator, 5)
    args = [a.to(dtype=dtype, device=device) for a in (T[None, :3, :3], T[None, :3, 3], X[None],
                                                        intr[None], dist[None])]
    out = reprojection_jacobians(*args, ("focal", "k1"))
    assert out["valid"].dtype == torch.bool
    assert all(v.dtype == dtype and v.device.type == device.type
               for k, v in out.items() if k != "valid")


def test_distortion_rows_with_known_zeros_match_the_full_tensor():
    """Rows given as a list with None for zero coefficients (bundle adjustment leaves out
    coefficients that are zero and not optimised) give the same pixels and Jacobians."""
    from torchcam3d.optim._ba_model import project_observations

    g = torch.Generator().manual_seed(5)
    M = 40
    R = torch.linalg.qr(torch.randn(M, 3, 3, generator=g, dtype=torch.float64))[0]
    R = R * torch.linalg.det(R)[:, None, None]
    X = torch.randn(3, M, generator=g, dtype=torch.float64)
    t = torch.tensor([[0.0], [0.0], [4.0]], dtype=torch.float64).expand(3, M)
    K = torch.tensor([[500.0], [480.0], [320.0], [240.0]], dtype=torch.float64).expand(4, M)
    for present in ((0, 1), (0, 1, 4), (2, 3), (0, 5, 6)):  # k1 k2 / + k3 / p1 p2 / k1 k4 k5
        dist = torch.zeros(8, M, dtype=torch.float64)
        for j in present:
            dist[j] = 0.05 * (j + 1) * torch.rand(M, generator=g, dtype=torch.float64)
        rows = [dist[j] if j in present else None for j in range(max(present) + 1)]
        names = ("focal", "k1", "p2")
        full = project_observations(R.reshape(M, 9).T, t, X, K, dist, names)
        short = project_observations(R.reshape(M, 9).T, t, X, K, rows, names)
        for key in ("pixels", "camera", "point"):
            torch.testing.assert_close(short[key], full[key], rtol=1e-13, atol=1e-12)
