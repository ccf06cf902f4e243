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


def project(K, cam_from_world, X):
    pc = X @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    uv = pc @ K.T
    return uv[:, :2] / uv[:, 2:]
