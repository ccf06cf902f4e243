"""Shared scene generators for the geometry tests (float64, fixed seeds)."""

from __future__ import annotations

import pytest
import torch

F64 = torch.float64


def random_rotation(g, scale=0.3):
    from torchcam3d.lie import so3_exp

    return so3_exp(scale * torch.randn(3, generator=g, dtype=F64))


@pytest.fixture
def two_view_scene():
    """Random 3D points seen by two cameras with a generic relative motion."""
    g = torch.Generator().manual_seed(42)
    n = 200
    X = torch.rand(n, 3, generator=g, dtype=F64) * torch.tensor([4.0, 3.0, 4.0], dtype=F64)
    X = X + torch.tensor([-2.0, -1.5, 4.0], dtype=F64)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T1 = torch.eye(4, dtype=F64)
    T2 = torch.eye(4, dtype=F64)
    T2[:3, :3] = random_rotation(g, 0.15)
    T2[:3, 3] = torch.tensor([-1.0, 0.2, 0.1], dtype=F64)
    return X, K, T1, T2, g


def pnp_scene(g, K, t, n, noise=1.0):
    """``(X (n, 3), x (n, 2), cam_from_world (4, 4))``: points in the box ``[-1, 1]^3`` seen
    by a camera rotated by :func:`random_rotation` (scale 0.3) and translated by ``t``, their
    pixels (intrinsics ``K``) with Gaussian noise of std ``noise``; outliers are the caller's."""
    T = torch.eye(4, dtype=F64)
    T[:3, :3] = random_rotation(g, 0.3)
    T[:3, 3] = t
    X = torch.rand(n, 3, generator=g, dtype=F64) * 2 - 1
    Xc = X @ T[:3, :3].T + T[:3, 3]
    x = Xc[:, :2] / Xc[:, 2:] * K.diagonal()[:2] + K[:2, 2]
    return X, x + noise * torch.randn(n, 2, generator=g, dtype=F64), T


def project(K, cam_from_world, X):
    pc = X @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    uv = pc @ K.T
    return uv[:, :2] / uv[:, 2:]
