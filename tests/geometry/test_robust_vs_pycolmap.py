"""Accuracy of the robust estimators against pycolmap's LO-RANSAC on fresh synthetic scenes
(2000 correspondences, 50 % outliers, 1 px noise, 3 px threshold, the same confidence and
iteration cap), scored against the ground truth.  Accuracy only: no timing."""

from __future__ import annotations

import math
import statistics

import pytest
import torch

from torchcam3d.geometry import (
    apply_homography,
    find_fundamental,
    find_homography,
    sampson_distance,
    solve_pnp,
)
from torchcam3d.lie import so3_exp

from .conftest import pnp_scene

pycolmap = pytest.importorskip("pycolmap")

F64 = torch.float64
N, THRESHOLD = 2000, 3.0
SEEDS = range(1000, 1008)  # not the benchmark's seeds


def _outliers(x, g):
    out = torch.rand(x.shape[0], generator=g) < 0.5
    x = x.clone()
    x[out] = torch.rand(int(out.sum()), 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0],
                                                                                  dtype=F64)
    return x, ~out


def _options(confidence, cap, seed):
    return pycolmap.RANSACOptions(max_error=THRESHOLD, confidence=confidence, min_num_trials=0,
                                  max_num_trials=cap, random_seed=seed)


def _homography_case(seed):
    g = torch.Generator().manual_seed(seed)
    x1 = torch.rand(N, 2, generator=g, dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)
    H = torch.eye(3, dtype=F64) + 0.05 * torch.randn(3, 3, generator=g, dtype=F64)
    H[2, :2] = 2e-4 * torch.randn(2, generator=g, dtype=F64)
    H[:2, 2] = 20 * torch.randn(2, generator=g, dtype=F64)
    H[2, 2] = 1.0
    x2, inl = _outliers(apply_homography(H, x1) + torch.randn(N, 2, generator=g, dtype=F64), g)
    ours = find_homography(x1, x2, method="ransac", threshold=THRESHOLD,
                           generator=torch.Generator().manual_seed(seed)).H
    theirs = torch.from_numpy(pycolmap.estimate_homography_matrix(
        x1.numpy(), x2.numpy(), _options(0.995, 2000, seed))["H"])

    def err(Hest):  # mean transfer distance to the true homography over the true inliers
        return float((apply_homography(Hest, x1[inl]) - apply_homography(H, x1[inl]))
                     .norm(dim=-1).mean())

    return err(ours), err(theirs)


def _two_view(seed):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(N, 3, generator=g, dtype=F64) * torch.tensor([4.0, 3.0, 4.0], dtype=F64)
    X = X + torch.tensor([-2.0, -1.5, 4.0], dtype=F64)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    T1, T2 = torch.eye(4, dtype=F64), torch.eye(4, dtype=F64)
    T2[:3, :3] = so3_exp(0.1 * torch.randn(3, generator=g, dtype=F64))
    T2[:3, 3] = torch.tensor([-1.0, 0.2, 0.1], dtype=F64) + 0.2 * torch.randn(
        3, generator=g, dtype=F64)

    def proj(T):
        uv = (X @ T[:3, :3].T + T[:3, 3]) @ K.T
        return uv[:, :2] / uv[:, 2:]

    return proj(T1), proj(T2), g


def _fundamental_case(seed):
    c1, c2, g = _two_view(seed)
    x1 = c1 + torch.randn(N, 2, generator=g, dtype=F64)
    x2, inl = _outliers(c2 + torch.randn(N, 2, generator=g, dtype=F64), g)
    ours = find_fundamental(x1, x2, method="ransac", threshold=THRESHOLD,
                            generator=torch.Generator().manual_seed(seed)).F
    theirs = torch.from_numpy(pycolmap.estimate_fundamental_matrix(
        x1.numpy(), x2.numpy(), _options(0.99, 2000, seed))["F"])

    def err(F):  # RMS Sampson distance of the noise-free true inlier correspondences
        return float(sampson_distance(F, c1[inl], c2[inl]).pow(2).mean().sqrt())

    return err(ours), err(theirs)


def _pnp_case(seed):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]], dtype=F64)
    X, x, T = pnp_scene(g, K, torch.tensor([0.2, -0.1, 5.0], dtype=F64), N)
    x, _ = _outliers(x, g)
    ours = solve_pnp(X, x, K, method="ransac", threshold=THRESHOLD,
                     generator=torch.Generator().manual_seed(seed)).cam_from_world
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480,
                          params=[800.0, 780.0, 320.0, 240.0])
    opt = pycolmap.AbsolutePoseEstimationOptions()
    opt.ransac = _options(0.99, 1000, seed)
    theirs = torch.eye(4, dtype=F64)
    theirs[:3] = torch.from_numpy(pycolmap.estimate_absolute_pose(
        x.numpy(), X.numpy(), cam, opt)["cam_from_world"].matrix())

    def err(Test):  # rotation error, degrees
        c = (float((Test[:3, :3] @ T[:3, :3].T).trace()) - 1) / 2
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    return err(ours), err(theirs)


@pytest.mark.parametrize("case", [_homography_case, _fundamental_case, _pnp_case],
                         ids=["homography", "fundamental", "pnp"])
def test_at_least_as_accurate_as_pycolmap(case):
    ours, theirs = zip(*(case(s) for s in SEEDS), strict=True)
    # the mean and the median over the scenes, and no scene far worse than pycolmap's
    assert statistics.mean(ours) <= statistics.mean(theirs), (ours, theirs)
    assert statistics.median(ours) <= statistics.median(theirs), (ours, theirs)
    assert all(o <= 3 * t + 0.05 for o, t in zip(ours, theirs, strict=True)), (ours, theirs)
