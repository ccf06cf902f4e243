"""RANSAC paths the other tests leave open (mutation-testing survivors): PnP with DLT and
homography minimal samples, the homography's local optimisation without refinement, and the
degenerate-points message."""

import pytest
import torch

from torchcam3d.geometry import find_homography, solve_pnp
from torchcam3d.lie import so3_exp

DT = torch.float64
K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=DT)


def _pnp_scene(planar, n=40, outliers=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = (torch.rand(n, 3, generator=g, dtype=DT) - 0.5) * 2
    if planar:
        X[:, 2] = 0
    R = so3_exp(torch.tensor([0.2, -0.3, 0.1], dtype=DT))
    t = torch.tensor([0.1, -0.2, 5.0], dtype=DT)
    Xc = X @ R.T + t
    x = (Xc / Xc[:, 2:]) @ K.T
    x = x[:, :2].clone()
    x[:outliers] += 60 + 40 * torch.rand(outliers, 2, generator=g, dtype=DT)
    T = torch.eye(4, dtype=DT)
    T[:3, :3], T[:3, 3] = R, t
    return X, x, T, outliers


@pytest.mark.parametrize("init, planar", [("dlt", False), ("homography", True)])
def test_ransac_pnp_with_dlt_or_homography_samples(init, planar):
    X, x, T, m = _pnp_scene(planar)
    res = solve_pnp(X, x, K, init=init, method="ransac", threshold=2.0,
                    generator=torch.Generator().manual_seed(1))
    assert torch.allclose(res.cam_from_world, T, atol=1e-8)
    assert res.inliers.tolist() == [False] * m + [True] * (X.shape[0] - m)
    assert float(res.rms) < 1e-6


def _homography_scene(seed=0, n=80, outliers=16, noise=0.7):
    g = torch.Generator().manual_seed(seed)
    H = torch.tensor([[1.1, 0.05, 12.0], [-0.03, 0.95, -7.0], [2e-4, -1e-4, 1.0]], dtype=DT)
    p1 = torch.rand(n, 2, generator=g, dtype=DT) * 400
    q = torch.cat((p1, torch.ones(n, 1, dtype=DT)), 1) @ H.T
    p2 = q[:, :2] / q[:, 2:] + noise * torch.randn(n, 2, generator=g, dtype=DT)
    p2[:outliers] += 50 + 50 * torch.rand(outliers, 2, generator=g, dtype=DT)
    return p1, p2, H, outliers


def test_ransac_homography_without_refinement_reselects_the_inliers():
    p1, p2, H, m = _homography_scene()
    res = find_homography(p1, p2, method="ransac", threshold=2.5, refine=False,
                          generator=torch.Generator().manual_seed(0))
    # the fit maps the image region like the true homography, to within a pixel (noise 0.7)
    grid = torch.cartesian_prod(torch.linspace(0, 400, 5, dtype=DT),
                                torch.linspace(0, 400, 5, dtype=DT))
    gh = torch.cat((grid, torch.ones(25, 1, dtype=DT)), 1)
    a, b = gh @ res.H.T, gh @ H.T
    assert float((a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).norm(dim=-1).max()) < 1.0
    inl = res.inliers
    assert not bool(inl[:m].any())
    assert int(inl[m:].sum()) >= int(0.95 * (p1.shape[0] - m))
    # the reported inliers are the points within the threshold of the returned homography
    q = torch.cat((p1, torch.ones(p1.shape[0], 1, dtype=DT)), 1) @ res.H.T
    err = (q[:, :2] / q[:, 2:] - p2).norm(dim=-1)
    assert bool((err[inl] <= 2.5 * 1.5).all())


def test_homography_from_three_collinear_of_four_points_says_so():
    p1 = torch.tensor([[0.0, 0], [1, 1], [2, 2], [0, 3]], dtype=DT)
    p2 = torch.tensor([[0.0, 0], [1, 1.1], [2, 2.3], [0.2, 3]], dtype=DT)
    with pytest.raises(ValueError, match="collinear"):
        find_homography(p1, p2)
