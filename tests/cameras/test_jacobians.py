"""Analytic projection Jacobians equal autograd's."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import FisheyeCamera, OrthographicCamera, PinholeCamera
from torchcam3d.cameras.jacobians import (
    fisheye_project_jacobians,
    orthographic_project_jacobians,
    pinhole_project_jacobians,
)
from torchcam3d.cameras.projection import fisheye_project, orthographic_project, pinhole_project
from torchcam3d.lie import se3_exp

from ._helpers import BC5, BC8, KB4, points_in_front, random_K, random_poses

jac = torch.autograd.functional.jacobian


def _points(generator, p=6):
    z = 1.5 + torch.rand(p, 1, generator=generator, dtype=torch.float64)
    xy = 0.5 * (2 * torch.rand(p, 2, generator=generator, dtype=torch.float64) - 1) * z
    pts = torch.cat((xy, z), -1)
    pts[0, :2] = 0  # the optical axis exactly
    pts[1, :2] = 1e-9  # just off it
    return pts


MODELS = [
    ("pinhole", None, pinhole_project, pinhole_project_jacobians),
    ("bc4", BC5[:4], pinhole_project, pinhole_project_jacobians),
    ("bc5", BC5, pinhole_project, pinhole_project_jacobians),
    ("bc8", BC8, pinhole_project, pinhole_project_jacobians),
    ("kb4", KB4, fisheye_project, fisheye_project_jacobians),
]


@pytest.mark.parametrize("name,dist,proj,proj_jac", MODELS)
def test_point_intrinsic_distortion_jacobians(name, dist, proj, proj_jac, generator):
    pts = _points(generator)
    intr = torch.tensor([420.0, 380.0, 321.0, 239.5], dtype=torch.float64)
    d = None if dist is None else torch.tensor(dist, dtype=torch.float64)
    J = proj_jac(pts, intr, d)
    pixels, _, valid = proj(pts, intr, d)
    assert valid.all() and J.valid.all()
    torch.testing.assert_close(J.pixels, pixels, atol=1e-12, rtol=0)
    for i in range(pts.shape[0]):
        Jp = jac(lambda p, i=i: proj(p, intr, d)[0], pts[i])
        torch.testing.assert_close(J.d_points_cam[i], Jp, atol=1e-9, rtol=1e-9)
        Ji = jac(lambda k, i=i: proj(pts[i], k, d)[0], intr)
        torch.testing.assert_close(J.d_intrinsics[i], Ji, atol=1e-9, rtol=1e-9)
        if d is not None:
            Jd = jac(lambda c, i=i: proj(pts[i], intr, c)[0], d)
            torch.testing.assert_close(J.d_distortion[i], Jd, atol=1e-9, rtol=1e-9)


def test_orthographic_jacobians(generator):
    pts = _points(generator)
    intr = torch.tensor([10.0, 12.0, 3.0, 4.0], dtype=torch.float64)
    J = orthographic_project_jacobians(pts, intr)
    for i in range(pts.shape[0]):
        torch.testing.assert_close(J.d_points_cam[i], jac(lambda p: orthographic_project(p, intr)[0], pts[i]))
        torch.testing.assert_close(J.d_intrinsics[i], jac(lambda k, i=i: orthographic_project(pts[i], k)[0], intr))


@pytest.mark.parametrize("kind,dist", [("pinhole", BC8), ("fisheye", KB4), ("ortho", None)])
def test_camera_pose_and_world_point_jacobians(kind, dist, generator):
    """d_pose is the left-perturbation Jacobian, equal to d/d delta at delta = 0."""
    T = random_poses(2, generator)
    K = random_K(2, generator)
    cls = {"pinhole": PinholeCamera, "fisheye": FisheyeCamera, "ortho": OrthographicCamera}[kind]
    d = None if dist is None else torch.tensor(dist, dtype=torch.float64)
    cam = cls(K=K, cam_from_world=T, height=48, width=64, distortion=d)
    pts = points_in_front(T, 3, generator)
    J = cam.project_jacobians(pts)
    assert J.valid.all()
    R, t = T[:, :3, :3], T[:, None, :3, 3]

    def project_with(xi, points):
        Tn = se3_exp(xi) @ T
        pc = points @ Tn[:, :3, :3].transpose(-1, -2) + Tn[:, None, :3, 3]
        return cam.project_cam(pc)

    xi0 = torch.zeros(2, 6, dtype=torch.float64)
    Jx = jac(lambda xi: project_with(xi, pts), xi0)  # (N, P, 2, N, 6)
    Jw = jac(lambda p: project_with(xi0, p), pts)  # (N, P, 2, N, P, 3)
    for n in range(2):
        torch.testing.assert_close(J.d_pose[n], Jx[n, :, :, n], atol=1e-8, rtol=1e-8)
        for p in range(3):
            torch.testing.assert_close(J.d_points_world[n, p], Jw[n, p, :, n, p], atol=1e-8, rtol=1e-8)
    torch.testing.assert_close(J.depth, (pts @ R.transpose(-1, -2) + t)[..., 2])


def test_invalid_rows_are_zero():
    pts = torch.tensor([[0.1, 0.2, -1.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    intr = torch.tensor([100.0, 100.0, 5.0, 5.0], dtype=torch.float64)
    J = pinhole_project_jacobians(pts, intr, torch.tensor(BC5, dtype=torch.float64))
    assert not J.valid.any()
    assert (J.d_points_cam == 0).all() and (J.d_intrinsics == 0).all() and (J.d_distortion == 0).all()
    assert torch.isfinite(J.pixels).all()
