"""Triangulation: DLT, midpoint, LM refinement, masks, OpenCV agreement, gradients."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras import PinholeCamera
from torchcam3d.geometry.camera_matrix import camera_matrix, project_points
from torchcam3d.geometry.triangulation import triangulate

from .conftest import random_rotation

cv2 = pytest.importorskip("cv2")
F64 = torch.float64


def _rig(V=4, N=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[700.0, 0, 320], [0, 690, 240], [0, 0, 1]], dtype=F64)
    Ts = []
    for v in range(V):
        T = torch.eye(4, dtype=F64)
        T[:3, :3] = random_rotation(g, 0.1)
        T[:3, 3] = torch.tensor([-0.5 * v, 0.1 * v, 0.0], dtype=F64)
        Ts.append(T)
    T = torch.stack(Ts)
    X = torch.rand(N, 3, generator=g, dtype=F64) * 2 - 1 + torch.tensor([0.0, 0.0, 6.0], dtype=F64)
    P = camera_matrix(K, T)
    x = torch.stack([project_points(P[v], X)[0] for v in range(V)])
    return P, x, X, K, T, g


@pytest.mark.parametrize("method", ["dlt", "midpoint"])
def test_noise_free_recovers_truth_and_matches_opencv(method):
    P, x, X, *_ = _rig(V=2)
    res = triangulate(P, x, method=method)
    assert float(((res.points_world - X).norm(dim=-1) / X.norm(dim=-1)).max()) < 1e-8
    Xh = cv2.triangulatePoints(P[0].numpy(), P[1].numpy(), x[0].T.numpy(), x[1].T.numpy())
    Xcv = torch.from_numpy((Xh[:3] / Xh[3:]).T)
    assert float(((res.points_world - Xcv).norm(dim=-1) / X.norm(dim=-1)).max()) < 1e-8
    assert bool(res.valid.all()) and float(res.rms) < 1e-8


def test_masks_and_many_views():
    P, x, X, *_ = _rig(V=5)
    valid = torch.ones(5, 50, dtype=torch.bool)
    valid[:3, :10] = False  # points 0..9 seen by views 3, 4 only
    valid[1:, 10] = False  # point 10 seen once: invalid
    x = x.clone()
    x[~valid] = float("nan")  # unobserved entries may hold anything, NaN included
    res = triangulate(P, x, valid=valid)
    keep = torch.ones(50, dtype=torch.bool)
    keep[10] = False
    assert not bool(res.valid[10]) and bool(res.valid[keep].all())
    torch.testing.assert_close(res.points_world[keep], X[keep], atol=1e-8, rtol=0)
    assert bool(torch.isnan(res.errors[~valid]).all())


def test_refinement_reduces_reprojection_error():
    P, x, X, _, _, g = _rig(V=3)
    xn = x + 1.0 * torch.randn(x.shape, generator=g, dtype=F64)
    lin = triangulate(P, xn)
    ref = triangulate(P, xn, refine=True)
    assert float(ref.rms) < float(lin.rms)
    mid = triangulate(P, xn, method="midpoint", refine=True)
    torch.testing.assert_close(mid.points_world, ref.points_world, atol=1e-6, rtol=0)


def test_camera_module_input_with_distortion():
    P, x, X, K, T, _ = _rig(V=2, N=10)
    dist = torch.tensor([-0.1, 0.01, 0.0, 0.0, 0.0], dtype=F64)
    cams = PinholeCamera(
        K=K.expand(2, 3, 3), cam_from_world=T, height=480, width=640, distortion=dist.expand(2, 5)
    )
    pix, _ = cams.project(X)
    res = triangulate(cams, pix)
    torch.testing.assert_close(res.points_world, X, atol=1e-8, rtol=0)


def _gauss_newton(P, x, X, steps=3):
    """Undamped Gauss-Newton on every point's reprojection error from ``X`` (values only).

    From a nearly optimal start it converges quadratically, to round-off: no cost comparisons,
    whose resolution limits when an LM run can tell it has converged.
    """

    def residual(Xi, xi):  # (3,), (V, 2) -> (2V,)
        uvw = P[:, :, :3] @ Xi + P[:, :, 3]
        return (uvw[:, :2] / uvw[:, 2:] - xi).reshape(-1)

    xs, X = x.detach().transpose(0, 1), X.detach()  # (N, V, 2), (N, 3)
    for _ in range(steps):
        r = torch.func.vmap(residual)(X, xs)
        J = torch.func.vmap(torch.func.jacrev(residual))(X, xs)  # (N, 2V, 3)
        X = X - torch.linalg.lstsq(J, r.unsqueeze(-1)).solution.squeeze(-1)
    return X


def test_gradcheck_dlt_and_refined():
    P, x, X, _, _, g = _rig(V=3, N=3)
    xn = (x + 0.3 * torch.randn(x.shape, generator=g, dtype=F64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: triangulate(P, p).points_world, (xn,))
    # Zero residual: the implicit gradient of the refined point is exact there.  The LM stops
    # on its step and cost tests with the point up to ~5e-12 from the optimum of the perturbed
    # pixels, which central differences with eps = 1e-6 turn into errors of ~2.5e-6.  So the
    # values are those of a fully converged solve (Gauss-Newton polish to round-off) and the
    # gradient is triangulate's own; the finite differences are then good to ~5e-9.
    x0 = x.clone().requires_grad_(True)

    def refined(p):
        Xr = triangulate(P, p, refine=True).points_world
        return _gauss_newton(P, p, Xr) + (Xr - Xr.detach())

    with torch.no_grad():
        Xr = triangulate(P, x0, refine=True).points_world
    torch.testing.assert_close(Xr, _gauss_newton(P, x0, Xr), atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(refined, (x0,), atol=1e-7, rtol=0)


def test_validation():
    P, x, *_ = _rig(V=2, N=5)
    with pytest.raises(ValueError, match="at least 2 views"):
        triangulate(P[:1], x[:1])
    with pytest.raises(ShapeError, match="pixels must have shape"):
        triangulate(P, x[:, :, :1])
    with pytest.raises(ShapeError, match="valid must have shape"):
        triangulate(P, x, valid=torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="method must be"):
        triangulate(P, x, method="optimal")
    bad = x.clone()
    bad[0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="non-finite"):
        triangulate(P, bad)
    with pytest.raises(TypeError, match="camera matrices or a camera module"):
        triangulate([P[0], P[1]], x)
    with pytest.raises(ValueError, match="dtype"):
        triangulate(P, x.float())
