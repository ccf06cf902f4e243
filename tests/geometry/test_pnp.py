"""PnP: EPnP / DLT / planar initialisation, LM refinement, RANSAC, OpenCV agreement."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras.distortion import brown_conrady_distort
from torchcam3d.geometry.pnp import (
    _gauss_newton_pose,
    _refine_pose_lm,
    epnp,
    reprojection_errors,
    solve_pnp,
)

from .conftest import random_rotation

cv2 = pytest.importorskip("cv2")
F64 = torch.float64
K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)


def _scene(n=100, planar=False, seed=0, noise=0.0, outliers=0.0):
    g = torch.Generator().manual_seed(seed)
    T = torch.eye(4, dtype=F64)
    T[:3, :3] = random_rotation(g, 0.5)
    T[:3, 3] = torch.tensor([0.2, -0.1, 5.0], dtype=F64)
    X = torch.rand(n, 3, generator=g, dtype=F64) * 2 - 1
    if planar:
        X[:, 2] = 0
    Xc = X @ T[:3, :3].T + T[:3, 3]
    x = Xc[:, :2] / Xc[:, 2:] * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    x = x + noise * torch.randn(x.shape, generator=g, dtype=F64)
    out = torch.rand(n, generator=g) < outliers
    x[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(
        [640.0, 480.0], dtype=F64
    )
    return X, x, T, ~out


def _to_T(rvec, tvec):
    R, _ = cv2.Rodrigues(rvec)
    T = torch.eye(4, dtype=F64)
    T[:3, :3], T[:3, 3] = torch.from_numpy(R), torch.from_numpy(tvec).flatten()
    return T


def _rel(T, T_true):
    return float((T - T_true).norm() / T_true.norm())


@pytest.mark.parametrize("init", ["epnp", "dlt"])
def test_noise_free_recovers_truth(init):
    X, x, T, _ = _scene()
    res = solve_pnp(X, x, K, init=init, refine=False)
    assert _rel(res.cam_from_world, T) < 1e-8
    assert _rel(solve_pnp(X, x, K, init=init).cam_from_world, T) < 1e-8
    ok, rv, tv = cv2.solvePnP(X.numpy(), x.numpy(), K.numpy(), None, flags=cv2.SOLVEPNP_EPNP)
    assert _rel(_to_T(rv, tv), T) < 1e-6  # the reference agrees


@pytest.mark.parametrize("init", ["homography", "epnp"])
def test_planar_target(init):
    X, x, T, _ = _scene(planar=True)
    assert _rel(solve_pnp(X, x, K, init=init).cam_from_world, T) < 1e-8


def test_epnp_batched():
    scenes = [_scene(n=6, seed=s) for s in range(4)]
    X = torch.stack([s[0] for s in scenes])
    x = torch.stack([s[1] for s in scenes])
    T = epnp(X, x, K)
    for i, s in enumerate(scenes):
        assert _rel(T[i], s[2]) < 1e-8


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_vs_opencv(seed):
    X, x, T, inl = _scene(n=500, noise=1.0, outliers=0.3, seed=seed)
    res = solve_pnp(
        X, x, K, method="ransac", threshold=4.0, generator=torch.Generator().manual_seed(0)
    )
    assert float((res.inliers & inl).sum() / inl.sum()) >= 0.99
    ok, rv, tv, _ = cv2.solvePnPRansac(
        X.numpy(),
        x.numpy(),
        K.numpy(),
        None,
        reprojectionError=4.0,
        confidence=0.99,
        iterationsCount=1000,
    )
    ours = reprojection_errors(K, res.cam_from_world, X[inl], x[inl]).mean()
    theirs = reprojection_errors(K, _to_T(rv, tv), X[inl], x[inl]).mean()
    assert float(ours) <= float(theirs) * (1 + 1e-6)
    again = solve_pnp(
        X, x, K, method="ransac", threshold=4.0, generator=torch.Generator().manual_seed(0)
    )
    assert torch.equal(again.cam_from_world, res.cam_from_world)


def test_ransac_float32_and_explicit_epnp_samples():
    X, x, T, inl = _scene(n=300, noise=1.0, outliers=0.3, seed=4)
    r32 = solve_pnp(
        X.float(), x.float(), K.float(), method="ransac", generator=torch.Generator().manual_seed(0)
    )
    assert r32.cam_from_world.dtype == torch.float32
    assert float((r32.inliers & inl).sum() / inl.sum()) >= 0.99
    assert float((r32.cam_from_world.double() - T).abs().max()) < 0.05
    # init="epnp" keeps 5-point EPnP samples; both end at the same refined pose
    r64 = solve_pnp(X, x, K, method="ransac", generator=torch.Generator().manual_seed(0))
    re = solve_pnp(
        X, x, K, method="ransac", init="epnp", generator=torch.Generator().manual_seed(0)
    )
    assert torch.equal(re.inliers, r64.inliers)
    assert _rel(re.cam_from_world, r64.cam_from_world) < 1e-9


def test_ransac_pose_is_differentiable_in_the_inlier_pixels():
    X, x, T, inl = _scene(n=120, noise=0.5, outliers=0.2, seed=8)
    xg = x.clone().requires_grad_(True)
    res = solve_pnp(X, xg, K, method="ransac", generator=torch.Generator().manual_seed(0))
    res.cam_from_world[:3, 3].sum().backward()
    g = xg.grad.norm(dim=-1)
    assert bool(torch.isfinite(g).all()) and float(g[res.inliers].max()) > 0
    assert float(g[~res.inliers].abs().max()) == 0.0


def test_gauss_newton_matches_general_lm():
    X, x, T, _ = _scene(n=80, noise=1.0, seed=7)
    T0 = T.clone()
    T0[:3, 3] += torch.tensor([0.05, -0.03, 0.2], dtype=F64)  # a start LM must walk from
    Xh = torch.cat([X, torch.ones_like(X[:, :1])], -1).T
    fast, steps = _gauss_newton_pose(T0, Xh, x.T, K, 30)
    ref = _refine_pose_lm(T0, X, x, K, 100)
    assert 1 < steps < 30
    assert _rel(fast, ref) < 1e-9


def test_refinement_matches_opencv_iterative_with_noise():
    X, x, T, _ = _scene(n=60, noise=0.5, seed=3)
    res = solve_pnp(X, x, K)
    ok, rv, tv = cv2.solvePnP(X.numpy(), x.numpy(), K.numpy(), None, flags=cv2.SOLVEPNP_ITERATIVE)
    ours = reprojection_errors(K, res.cam_from_world, X, x).sum()
    theirs = reprojection_errors(K, _to_T(rv, tv), X, x).sum()
    assert float(ours) <= float(theirs) * (1 + 1e-9)


def test_distortion_is_removed():
    X, x, T, _ = _scene(n=40)
    dist = torch.tensor([-0.2, 0.05, 1e-3, -1e-3, 0.0], dtype=F64)
    xy = (x - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]])
    xd = brown_conrady_distort(xy, dist) * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    res = solve_pnp(X, xd, K, distortion=dist)
    assert _rel(res.cam_from_world, T) < 1e-8


def test_gradcheck_epnp_and_refined():
    X, x, T, _ = _scene(n=6, noise=0.3, seed=5)
    xg = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: epnp(X, p, K), (xg,), atol=1e-5)
    X0, x0, _, _ = _scene(n=8, seed=6)
    x0 = x0.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: solve_pnp(X0, p, K).cam_from_world, (x0,), atol=1e-6)


def test_validation():
    X, x, _, _ = _scene(n=10)
    with pytest.raises(ValueError, match="at least 4"):
        solve_pnp(X[:3], x[:3], K)
    with pytest.raises(ShapeError, match="pixels must have shape"):
        solve_pnp(X, x[:9], K)
    with pytest.raises(ShapeError, match="K must have shape"):
        solve_pnp(X, x, K[:2])
    with pytest.raises(ValueError, match="init must be"):
        solve_pnp(X, x, K, init="p3p")
    with pytest.raises(ValueError, match="method must be"):
        solve_pnp(X, x, K, method="lmeds")
    with pytest.raises(ValueError, match="non-finite"):
        solve_pnp(X * float("nan"), x, K)
    Xp, xp, _, _ = _scene(n=10, planar=True)
    with pytest.raises(ValueError, match="non-coplanar"):
        solve_pnp(Xp, xp, K, init="dlt")
    line = torch.linspace(0, 1, 10, dtype=F64)[:, None] * torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    with pytest.raises(ValueError, match="collinear"):
        solve_pnp(line, x, K)
    with pytest.raises(ValueError, match="needs coplanar"):
        solve_pnp(X, x, K, init="homography")
