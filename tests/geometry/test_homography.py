"""Homography estimation, construction, decomposition and warping."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.geometry._common import to_homogeneous
from torchcam3d.geometry.homography import (
    _gauss_newton_h,
    _refine_lm,
    apply_homography,
    decompose_homography,
    filter_homography_solutions,
    find_homography,
    homography_dlt,
    homography_from_plane,
    homography_transfer_error,
    warp_image,
)
from torchcam3d.geometry.primitives import mkgrid

from ._mvtb import S_INV, K_mvtb, S, normalise_last, project, rotx, roty, se3, trans

cv2 = pytest.importorskip("cv2")
F64 = torch.float64
H_TRUE = torch.tensor([[1.1, 0.05, 20.0], [-0.03, 0.95, 10.0], [2e-4, 1e-4, 1.0]], dtype=F64)


def _scene(n=400, outliers=0.3, noise=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    x1 = torch.rand(n, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    x2 = apply_homography(H_TRUE, x1) + noise * torch.randn(n, 2, generator=g, dtype=F64)
    out = torch.rand(n, generator=g) < outliers
    x2[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor(
        [640.0, 480.0], dtype=F64
    )
    return x1, x2, ~out


def test_noise_free_recovers_truth_like_opencv():
    x1, x2, _ = _scene(50, 0.0, 0.0)
    ours = find_homography(x1, x2).H
    cv, _ = cv2.findHomography(x1.numpy(), x2.numpy(), 0)
    rel = (ours - H_TRUE).norm() / H_TRUE.norm()
    assert float(rel) < 1e-8
    assert float((torch.from_numpy(cv) - H_TRUE).norm() / H_TRUE.norm()) < 1e-5  # reference sanity


@pytest.mark.parametrize("method,cv_method", [("ransac", "RANSAC"), ("lmeds", "LMEDS")])
def test_robust_with_noise_and_outliers_vs_opencv(method, cv_method):
    # 1 px Gaussian noise per coordinate: the error norm is Rayleigh(1), P(> 4 px) = exp(-8),
    # so a 4 px threshold keeps > 99.9 % of the inliers (3 px would lose 1.1 % by design).
    x1, x2, inl = _scene()
    res = find_homography(
        x1, x2, method=method, threshold=4.0, generator=torch.Generator().manual_seed(1)
    )
    found = (res.inliers & inl).sum() / inl.sum()
    assert float(found) >= 0.99
    Hcv, _ = cv2.findHomography(x1.numpy(), x2.numpy(), getattr(cv2, cv_method), 4.0)
    ours = homography_transfer_error(res.H, x1[inl], x2[inl]).mean()
    theirs = homography_transfer_error(torch.from_numpy(Hcv), x1[inl], x2[inl]).mean()
    assert float(ours) <= float(theirs) * (1 + 1e-6)
    assert res.iterations > 0 and res.H[2, 2] == 1


def test_gauss_newton_matches_general_lm():
    x1, x2, _ = _scene(60, 0.0, 1.0, seed=5)
    H0 = H_TRUE * (1 + 1e-3 * torch.randn(3, 3, generator=torch.Generator().manual_seed(0)))
    fast = _gauss_newton_h(H0, to_homogeneous(x1).T, x2.T, 30)
    ref = _refine_lm(H0, x1, x2, 100)
    assert float((fast - ref).norm() / ref.norm()) < 1e-8 and fast[2, 2] == 1
    cost = homography_transfer_error(fast, x1, x2).sum()
    assert float(cost) <= float(homography_transfer_error(ref, x1, x2).sum()) * (1 + 1e-12)


def test_ransac_homography_is_differentiable_in_the_inlier_pixels():
    x1, x2, _ = _scene(100, 0.2, 0.5, seed=6)
    x2g = x2.clone().requires_grad_(True)
    res = find_homography(x1, x2g, method="ransac", generator=torch.Generator().manual_seed(0))
    res.H[:2, 2].sum().backward()
    g = x2g.grad.norm(dim=-1)
    assert bool(torch.isfinite(g).all()) and float(g[res.inliers].max()) > 0
    assert float(g[~res.inliers].abs().max()) == 0.0


def test_ransac_is_reproducible_with_generator():
    x1, x2, _ = _scene(seed=3)
    a = find_homography(x1, x2, method="ransac", generator=torch.Generator().manual_seed(7))
    b = find_homography(x1, x2, method="ransac", generator=torch.Generator().manual_seed(7))
    assert torch.equal(a.H, b.H) and torch.equal(a.inliers, b.inliers)


def test_batched_dlt():
    x1, x2, _ = _scene(20, 0.0, 0.0)
    H2 = H_TRUE.clone()
    H2[0, 2] = -5.0
    X1 = torch.stack([x1, x1])
    X2 = torch.stack([x2, apply_homography(H2, x1)])
    H = homography_dlt(X1, X2)
    torch.testing.assert_close(H, torch.stack([H_TRUE, H2]), rtol=1e-9, atol=1e-9)


def test_mvtb_points2H_example():
    # MVTB CentralCamera.points2H example: camera poses are world_from_cam in MVTB; pixels are
    # shifted by +0.5 into our convention and H_mvtb = S^-1 H_ours S.
    K = K_mvtb(0.002, 10e-6, (500, 500))
    T1 = trans(-0.1) @ se3(roty(0.4))
    T2 = trans(0.1) @ se3(roty(-0.4))
    P = mkgrid(3, 1.0, world_from_object=trans(z=1) @ se3(rotx(0.1)) @ se3(roty(0.2)))
    res = find_homography(project(K, T1, P), project(K, T2, P))
    H_mvtb = torch.tensor(
        [[-0.4187, -0.0004, 397.7657], [-0.6981, 0.3738, 309.4588], [-0.0014, -0.0, 1.0]], dtype=F64
    )
    back = normalise_last(S_INV @ res.H @ S)
    torch.testing.assert_close(back, H_mvtb, atol=6e-5, rtol=1e-4)
    assert float(res.errors.max()) < 4.838106817677405e-05  # MVTB's residual, ours is exact


def test_mvtb_decomposeH_example_and_opencv():
    K = K_mvtb(0.002, 10e-6, (500, 500))
    T1 = trans(-0.1) @ se3(roty(0.4))
    T2 = trans(0.1) @ se3(roty(-0.4))
    P = mkgrid(3, 1.0, world_from_object=trans(z=1) @ se3(rotx(0.1)) @ se3(roty(0.2)))
    H = find_homography(project(K, T1, P), project(K, T2, P)).H
    dec = decompose_homography(H, K)
    normals_mvtb = torch.tensor(
        [
            [0.1968, 0.0978, -0.9756],
            [-0.1968, -0.0978, 0.9756],
            [-0.9552, -0.01, -0.2958],
            [0.9552, 0.01, 0.2958],
        ],
        dtype=F64,
    )
    torch.testing.assert_close(dec.normals, normals_mvtb, atol=1e-4, rtol=0)
    # MVTB prints the inverse motions: t = -R^T t_ours, rotation angles 45.8 and 34.4 degrees
    t_inv = -(dec.rotations.transpose(-1, -2) @ dec.translations.unsqueeze(-1)).squeeze(-1)
    expect = torch.tensor([[0.185, 0, 0.0783], [0.0197, 0.0192, -0.199]], dtype=F64)
    for e in expect:
        assert float((t_inv.abs() - e.abs()).norm(dim=-1).min()) < 1e-3
    angles = torch.rad2deg(
        torch.arccos(((dec.rotations.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    )
    torch.testing.assert_close(
        angles, torch.tensor([45.8, 45.8, 34.4, 34.4], dtype=F64), atol=0.05, rtol=0
    )
    # Same four solutions, same order, as cv2.decomposeHomographyMat
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H.numpy(), K.numpy())
    for i in range(4):
        torch.testing.assert_close(dec.rotations[i], torch.from_numpy(Rs[i]), atol=1e-9, rtol=0)
        torch.testing.assert_close(
            dec.translations[i], torch.from_numpy(ts[i]).flatten(), atol=1e-9, rtol=0
        )
        torch.testing.assert_close(
            dec.normals[i], torch.from_numpy(ns[i]).flatten(), atol=1e-9, rtol=0
        )
    p1, p2 = project(K, T1, P), project(K, T2, P)
    valid = filter_homography_solutions(dec, p1, K, p2)
    n1 = cv2.undistortPoints(p1.numpy()[:, None], K.numpy(), None).astype("float32")
    n2 = cv2.undistortPoints(p2.numpy()[:, None], K.numpy(), None).astype("float32")
    idx = cv2.filterHomographyDecompByVisibleRefpoints(Rs, ns, n1, n2)
    expect = torch.zeros(4, dtype=torch.bool)
    if idx is not None:
        expect[torch.from_numpy(idx.ravel()).long()] = True
    assert torch.equal(valid, expect) and int(valid.sum()) >= 1


def test_homography_from_plane_maps_plane_points():
    # MVTB CentralCamera.H example: camera at the origin, motion SE3.Tx(0.2), plane n=(0,1,1),
    # d=5.  MVTB prints the identity because its code forms t . n (an inner product, zero
    # here) where H = R + t n^T / d needs the outer product; we check the correct homography
    # against actual projections of points on that plane instead.
    K = K_mvtb(0.008, 10e-6, (500, 500))
    world_from_cam2 = trans(0.2)
    cam2_from_cam1 = torch.linalg.inv(world_from_cam2)
    n = torch.tensor([0.0, 1.0, 1.0], dtype=F64)
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(10, 2, generator=g, dtype=F64) - 0.5
    X = torch.stack([xy[:, 0], xy[:, 1], 5.0 - xy[:, 1]], -1)  # y + z = 5
    H = homography_from_plane(K, cam2_from_cam1, n, 5.0)
    p1 = project(K, torch.eye(4, dtype=F64), X)
    p2 = project(K, world_from_cam2, X)
    torch.testing.assert_close(apply_homography(H, p1), p2, atol=1e-9, rtol=0)
    assert not torch.allclose(H, torch.eye(3, dtype=F64))


def test_decompose_recovers_plane_and_motion():
    K = torch.tensor([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]], dtype=F64)
    T = se3(rotx(0.1) @ roty(-0.2), (0.3, -0.1, 0.05))
    n = torch.tensor([0.1, -0.2, 1.0], dtype=F64)
    n = n / n.norm()
    H = homography_from_plane(K, T, n, 2.0)
    dec = decompose_homography(7.0 * H, K)
    errs = [
        float((R - T[:3, :3]).norm() + (t - T[:3, 3] / 2.0).norm() + (nn - n).norm())
        for R, t, nn in zip(dec.rotations, dec.translations, dec.normals, strict=True)
    ]
    assert min(errs) < 1e-9


def test_warp_image_convention():
    # A translation by (2, 1) pixels moves pixel (row 3, col 4) to (row 4, col 6) exactly.
    img = torch.zeros(1, 1, 10, 12, dtype=F64)
    img[0, 0, 3, 4] = 1.0
    H = torch.tensor([[1.0, 0, 2], [0, 1, 1], [0, 0, 1]], dtype=F64)
    out = warp_image(img, H[None], height=10, width=12)
    assert float(out[0, 0, 4, 6]) == pytest.approx(1.0)
    # A scaling about the origin: centre of pixel (0,0) at (0.5, 0.5) maps to (1, 1), the corner
    # shared by pixels (0,0)..(1,1) in our convention (kornia's convention would give (1,1) centre).
    img = torch.arange(16, dtype=F64).reshape(1, 1, 4, 4)
    Hs = torch.diag(torch.tensor([2.0, 2.0, 1.0], dtype=F64))
    out = warp_image(img, Hs[None], height=8, width=8, mode="nearest")
    assert torch.equal(out[0, 0, :2, :2], torch.zeros(2, 2, dtype=F64))
    assert float(out[0, 0, 2, 2]) == 5.0


def test_warp_matches_opencv_in_our_convention():
    # A smooth image: OpenCV quantises sample positions to 1/32 px, which would dominate on noise.
    yy, xx = torch.meshgrid(torch.arange(40, dtype=F64), torch.arange(50, dtype=F64), indexing="ij")
    img = (0.5 + 0.25 * torch.sin(xx / 5) + 0.25 * torch.cos(yy / 7))[None, None]
    H = torch.tensor([[1.02, 0.03, 1.5], [-0.02, 0.98, 2.0], [1e-4, 0, 1]], dtype=F64)
    ours = warp_image(img, H[None], height=40, width=50)[0, 0]
    Hk = S_INV @ H @ S  # to OpenCV pixel-centre coordinates
    cv = cv2.warpPerspective(img[0, 0].numpy(), Hk.numpy(), (50, 40), flags=cv2.INTER_LINEAR)
    torch.testing.assert_close(
        ours[5:-5, 5:-5], torch.from_numpy(cv)[5:-5, 5:-5], atol=2e-3, rtol=0
    )


def test_gradcheck_dlt():
    x1, x2, _ = _scene(6, 0.0, 0.5, seed=5)
    x1 = (x1 / 100).requires_grad_(True)
    x2 = (x2 / 100).requires_grad_(True)
    assert torch.autograd.gradcheck(homography_dlt, (x1, x2))


def test_gradcheck_refined():
    # zero-residual data: the implicit (Gauss-Newton) gradient of the LM solution is exact there
    x1, x2, _ = _scene(8, 0.0, 0.0, seed=6)
    x1, x2 = x1 / 100, (x2 / 100).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda b: find_homography(x1, b).H, (x2,), atol=1e-5)


def test_validation():
    x1, x2, _ = _scene(10, 0.0, 0.0)
    with pytest.raises(ValueError, match="at least 4"):
        find_homography(x1[:3], x2[:3])
    with pytest.raises(ShapeError, match="same shape"):
        find_homography(x1, x2[:9])
    with pytest.raises(ShapeError, match="points1 must have shape"):
        find_homography(x1[:, :1], x2)
    bad = x1.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        find_homography(bad, x2)
    line = torch.stack([torch.arange(6, dtype=F64), 2 * torch.arange(6, dtype=F64)], -1)
    with pytest.raises(ValueError, match="collinear"):
        find_homography(line, line + 1)
    with pytest.raises(ValueError, match="method must be"):
        find_homography(x1, x2, method="prosac")
    with pytest.raises(ValueError, match="threshold must be positive"):
        find_homography(x1, x2, method="ransac", threshold=0.0)
    with pytest.raises(ValueError, match="confidence"):
        find_homography(x1, x2, method="ransac", confidence=1.0)
    with pytest.raises(ValueError, match="nonzero"):
        homography_from_plane(
            torch.eye(3, dtype=F64), torch.eye(4, dtype=F64), torch.zeros(3, dtype=F64), 1.0
        )
    with pytest.raises(ShapeError, match="H must have shape"):
        decompose_homography(torch.eye(4, dtype=F64), torch.eye(3, dtype=F64))
    with pytest.raises(ShapeError, match="image must have shape"):
        warp_image(torch.zeros(4, 4, dtype=F64), torch.eye(3, dtype=F64), height=4, width=4)
