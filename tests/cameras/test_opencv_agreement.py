"""Live float64 agreement with OpenCV (skipped where cv2 is not installed).

OpenCV puts integer pixel coordinates at pixel centres; torchcam3d puts them at the top-left
corner, so ``cx = cx_cv + 0.5`` and ``cy = cy_cv + 0.5`` (documented in docs/cameras.md).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcam3d.cameras.distortion import brown_conrady_undistort, kannala_brandt_undistort
from torchcam3d.cameras.jacobians import (
    pinhole_project_jacobians,
    pose_jacobian_from_point_jacobian,
)
from torchcam3d.cameras.projection import fisheye_project, pinhole_project
from torchcam3d.lie import so3_exp

cv2 = pytest.importorskip("cv2")

DIST = {
    "none": np.zeros(0),
    "bc4": np.array([0.1, -0.05, 0.002, -0.001]),
    "bc5": np.array([0.1, -0.05, 0.002, -0.001, 0.01]),
    "rational8": np.array([0.2, -0.1, 0.0015, -0.002, 0.02, 0.1, -0.03, 0.01]),
}


def _setup(seed: int, p: int = 200):
    rng = np.random.default_rng(seed)
    K_cv = np.array([[rng.uniform(300, 900), 0, rng.uniform(300, 340)], [0, rng.uniform(300, 900), rng.uniform(220, 260)], [0, 0, 1]])
    rvec = rng.normal(size=3) * 0.5
    tvec = rng.normal(size=3) * 0.3
    R = so3_exp(torch.from_numpy(rvec)).numpy()
    z = rng.uniform(2, 5, size=(p, 1))
    xy = rng.uniform(-0.45, 0.45, size=(p, 2)) * z
    points_cam = np.concatenate([xy, z], 1)
    points_world = (points_cam - tvec) @ R  # R^T (p - t)
    return K_cv, rvec, tvec, points_world, points_cam


def _intrinsics(K_cv):
    return torch.tensor([K_cv[0, 0], K_cv[1, 1], K_cv[0, 2] + 0.5, K_cv[1, 2] + 0.5], dtype=torch.float64)


@pytest.mark.parametrize("name", list(DIST))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_project_points_matches_opencv(name, seed):
    K_cv, rvec, tvec, pw, pc = _setup(seed)
    dist = DIST[name]
    ref, _ = cv2.projectPoints(pw, rvec, tvec, K_cv, dist)
    d = torch.from_numpy(dist) if dist.size else None
    # cv2 rotates with its own Rodrigues; use our camera-frame points from the same R
    R = so3_exp(torch.from_numpy(rvec))
    points_cam = torch.from_numpy(pw) @ R.T + torch.from_numpy(tvec)
    pixels, depth, valid = pinhole_project(points_cam, _intrinsics(K_cv), d)
    assert valid.all()
    ref = torch.from_numpy(ref[:, 0, :]) + 0.5
    assert (pixels - ref).abs().max() < 1e-9


@pytest.mark.parametrize("name", ["bc4", "bc5", "rational8"])
def test_undistort_points_matches_opencv(name):
    K_cv, rvec, tvec, pw, pc = _setup(3)
    dist = DIST[name]
    pixels_cv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), K_cv, dist)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    ref = cv2.undistortPoints(pixels_cv, K_cv, dist, criteria=crit)[:, 0, :]
    xy_d = (torch.from_numpy(pixels_cv[:, 0, :]) - torch.from_numpy(K_cv[:2, 2])) / torch.from_numpy(np.diag(K_cv)[:2])
    xy, valid = brown_conrady_undistort(xy_d, torch.from_numpy(dist))
    assert valid.all()
    truth = torch.from_numpy(pc[:, :2] / pc[:, 2:])
    # compare where OpenCV's fixed-point iteration converged (to the ground truth)
    cv_ok = torch.from_numpy(np.abs(ref - truth.numpy()).max(1) < 1e-11)
    assert cv_ok.float().mean() > 0.9
    assert (xy - torch.from_numpy(ref))[cv_ok].abs().max() < 1e-8
    assert (xy - truth).abs().max() < 1e-12


def test_fisheye_project_points_matches_opencv():
    K = np.array([[280.0, 0, 320.3], [0, 285.0, 239.1], [0, 0, 1]])
    D = np.array([0.05, -0.01, 0.002, -0.0005])
    for seed in range(3):
        _, rvec, tvec, pw, _ = _setup(seed)
        pw = pw * np.array([2.0, 2.0, 1.0])  # wider angles
        ref, _ = cv2.fisheye.projectPoints(pw[None], rvec, tvec, K, D)
        R = so3_exp(torch.from_numpy(rvec))
        points_cam = torch.from_numpy(pw) @ R.T + torch.from_numpy(tvec)
        pixels, _, valid = fisheye_project(points_cam, _intrinsics(K), torch.from_numpy(D))
        mask = valid & (points_cam[:, 2] > 0)
        assert mask.all()
        assert (pixels - (torch.from_numpy(ref[0]) + 0.5)).abs().max() < 1e-9


def test_fisheye_undistort_points_matches_opencv():
    K = np.array([[280.0, 0, 320.3], [0, 285.0, 239.1], [0, 0, 1]])
    D = np.array([0.05, -0.01, 0.002, -0.0005])
    _, _, _, _, pc = _setup(4)
    pc = pc * np.array([2.5, 2.5, 1.0])
    pixels, _ = cv2.fisheye.projectPoints(pc[None], np.zeros(3), np.zeros(3), K, D)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    ref = cv2.fisheye.undistortPoints(pixels, K, D, criteria=crit)[0]
    xy_d = (torch.from_numpy(pixels[0]) - torch.from_numpy(K[:2, 2])) / torch.from_numpy(np.diag(K)[:2])
    xy, valid = kannala_brandt_undistort(xy_d, torch.from_numpy(D))
    assert valid.all()
    assert (xy - torch.from_numpy(ref)).abs().max() < 1e-8
    assert (xy - torch.from_numpy(pc[:, :2] / pc[:, 2:])).abs().max() < 1e-12


def _rel(a, b):
    return (a - b).abs().max() / b.abs().max()


@pytest.mark.parametrize("name", ["none", "bc5", "rational8"])
def test_jacobians_match_opencv(name):
    K_cv, rvec, tvec, pw, _ = _setup(7, p=50)
    dist = DIST[name]
    _, J_cv = cv2.projectPoints(pw, rvec, tvec, K_cv, dist)
    J_cv = torch.from_numpy(J_cv).reshape(50, 2, -1)  # rows u, v interleaved per point
    D = dist.size
    rvec_t = torch.from_numpy(rvec)
    R = so3_exp(rvec_t)
    points_world = torch.from_numpy(pw)
    points_cam = points_world @ R.T + torch.from_numpy(tvec)
    J = pinhole_project_jacobians(points_cam, _intrinsics(K_cv), torch.from_numpy(dist) if D else None)
    assert J.valid.all()
    # translation: d p_cam / d t = I
    assert _rel(J.d_points_cam, J_cv[..., 3:6]) < 1e-6
    assert _rel(J.d_intrinsics, J_cv[..., 6:10]) < 1e-6
    if D:
        assert _rel(J.d_distortion, J_cv[..., 10:10 + D]) < 1e-6
    # rotation block (Rodrigues vector): chain our point Jacobian with d p_cam / d rvec
    dpc_dr = torch.autograd.functional.jacobian(lambda r: points_world @ so3_exp(r).T, rvec_t)  # (P, 3, 3)
    assert _rel(J.d_points_cam @ dpc_dr, J_cv[..., 0:3]) < 1e-6
    # left-perturbation pose Jacobian: translation part equals the t block
    J_pose = pose_jacobian_from_point_jacobian(J.d_points_cam, points_cam)
    assert _rel(J_pose[..., :3], J_cv[..., 3:6]) < 1e-6
