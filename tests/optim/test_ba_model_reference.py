"""Bundle adjustment's projection model agrees with the plain formulas of cameras/_reference.py."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import _reference as ref
from torchcam3d.optim._ba_model import reprojection_jacobians

F64 = torch.float64
BC8 = (0.12, -0.04, 0.0012, -0.0008, 0.01, 0.05, -0.01, 0.004)


@pytest.mark.parametrize("D", [0, 2, 4, 5, 6, 8])
def test_pixels_and_point_jacobian_match_reference(D):
    gen = torch.Generator().manual_seed(3)
    M = 200
    R = torch.eye(3, dtype=F64).expand(M, 3, 3)
    z = 1 + torch.rand(M, 1, generator=gen, dtype=F64)
    X = torch.cat((0.6 * (2 * torch.rand(M, 2, generator=gen, dtype=F64) - 1) * z, z), -1)
    K = torch.tensor([500.0, 480.0, 320.0, 240.0], dtype=F64).expand(M, 4)
    k = torch.tensor(BC8[:D], dtype=F64).expand(M, D) if D else None
    out = reprojection_jacobians(R, torch.zeros(M, 3, dtype=F64), X, K, k)
    k8 = None if k is None else torch.cat((k, torch.zeros(M, 8 - D, dtype=F64)), -1)
    torch.testing.assert_close(out["pixels"], ref.pinhole_project(X, K, k8), atol=1e-10, rtol=0)
    J = torch.func.vmap(torch.func.jacrev(lambda p, i, c: ref.pinhole_project(p, i, c)))(
        X, K, k8) if k8 is not None else torch.func.vmap(
        torch.func.jacrev(lambda p, i: ref.pinhole_project(p, i, None)))(X, K)
    torch.testing.assert_close(out["point"], J, atol=1e-9, rtol=1e-12)
