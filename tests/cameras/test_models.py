"""Fisheye and orthographic cameras: round trips, rays; look_at placement conventions."""

from __future__ import annotations

import math

import pytest
import torch

from torchcam3d.cameras import (
    FisheyeCamera,
    OrthographicCamera,
    PinholeCamera,
    look_at_view_transform,
)

from ._helpers import KB4, points_in_front, random_K, random_poses


@pytest.mark.parametrize("size", [(48, 64), (64, 64)])
@pytest.mark.parametrize("batched", [True, False])
def test_fisheye_round_trips(size, batched, generator, dtype):
    h, w = size
    n = 2 if batched else 1
    K = random_K(n, generator, dtype, height=h, width=w)
    T = random_poses(n, generator, dtype)
    d = torch.tensor(KB4, dtype=dtype)
    cam = FisheyeCamera(K=K if batched else K[0], cam_from_world=T if batched else T[0], height=h, width=w, distortion=d)
    pts = points_in_front(T, 30, generator, spread=1.5)  # up to ~56 degrees off-axis
    pixels, depth, valid = cam.project(pts, return_valid=True)
    assert valid.all()
    tol = 1e-10 if dtype == torch.float64 else 5e-4
    torch.testing.assert_close(cam.unproject(pixels, depth), pts, atol=tol, rtol=0)
    uv = torch.rand(n, 20, 2, generator=generator, dtype=dtype) * torch.tensor([w, h], dtype=dtype)
    z = 1 + torch.rand(n, 20, generator=generator, dtype=dtype)
    back, v = cam.unproject(uv, z, return_valid=True)
    assert v.all()
    torch.testing.assert_close(cam.project(back)[0], uv, atol=1e-9 if dtype == torch.float64 else 5e-3, rtol=0)


def test_fisheye_rays_beyond_90_degrees():
    K = torch.tensor([[60.0, 0, 100], [0, 60.0, 100], [0, 0, 1]], dtype=torch.float64)
    cam = FisheyeCamera(K=K, height=200, width=200, distortion=torch.zeros(4, dtype=torch.float64))
    # equidistant: radius 60 * theta; theta = 100 degrees -> u = 100 + 60 * 1.745
    theta = math.radians(100)
    uv = torch.tensor([[100 + 60 * theta, 100.0]], dtype=torch.float64)
    _, dirs, valid = cam.rays(uv, return_valid=True)
    assert valid.all()
    torch.testing.assert_close(dirs[0, 0], torch.tensor([math.sin(theta), 0, math.cos(theta)], dtype=torch.float64))
    _, v = cam.unproject(uv, torch.ones(1, dtype=torch.float64), return_valid=True)
    assert not v.any()  # no point with positive z-depth on that ray


def test_fisheye_fold_is_flagged():
    """k1 strongly negative: theta_d stops increasing; pixels past the fold are invalid."""
    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]], dtype=torch.float64)
    d = torch.tensor([-0.3, 0.0, 0.0, 0.0], dtype=torch.float64)  # d theta_d/d theta = 1 - 0.9 t^2
    cam = FisheyeCamera(K=K, height=100, width=100, distortion=d)
    t_max = 1 / math.sqrt(0.9)
    td_max = t_max * (1 - 0.3 * t_max**2)
    uv = torch.tensor([[50 + 100 * 0.9 * td_max, 50.0], [50 + 100 * 1.05 * td_max, 50.0]], dtype=torch.float64)
    pts, valid = cam.unproject(uv, torch.ones(2, dtype=torch.float64), return_valid=True)
    assert valid.tolist() == [[True, False]]
    assert torch.isfinite(pts).all()
    pts_far = torch.tensor([[math.tan(1.2 * t_max), 0.0, 1.0]], dtype=torch.float64)
    assert not cam.project(pts_far, return_valid=True)[2].any()


def test_orthographic_round_trip_and_parallel_rays(generator):
    T = random_poses(2, generator)
    cam = OrthographicCamera.from_scale(torch.tensor([10.0, 20.0], dtype=torch.float64), height=30, width=40, cam_from_world=T)
    pts = points_in_front(T, 10, generator)
    pixels, depth = cam.project(pts)
    torch.testing.assert_close(cam.unproject(pixels, depth), pts, atol=1e-12, rtol=0)
    origins, dirs = cam.rays()
    assert origins.shape == (2, 30, 40, 3)
    # every direction equals the camera's +z axis in world coordinates (third row of R)
    torch.testing.assert_close(dirs, T[:, None, None, 2, :3].expand_as(dirs))
    # origins lie on the image plane z_cam = 0 and project back to their pixel centres
    uv, z = cam.project(origins.reshape(2, -1, 3))
    torch.testing.assert_close(z, torch.zeros_like(z), atol=1e-12, rtol=0)
    torch.testing.assert_close(uv.reshape(2, 30, 40, 2), cam.pixel_centers().expand(2, 30, 40, 2))


def test_orthographic_K_maps_camera_xy_to_pixels():
    cam = OrthographicCamera.from_scale(4.0, height=10, width=20)
    assert cam.project_cam(torch.tensor([[1.0, -0.5, 7.0]])).tolist() == [[[14.0, 3.0]]]


def test_look_at_up_appears_up_and_target_centred():
    cam = PinholeCamera.look_at([3.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], fov=50.0, height=40, width=60, dtype=torch.float64)
    uv, z = cam.project(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]], dtype=torch.float64))
    torch.testing.assert_close(uv[0, 0], torch.tensor([30.0, 20.0], dtype=torch.float64))
    assert uv[0, 1, 1] < uv[0, 0, 1]  # a point above the target is higher in the image
    torch.testing.assert_close(uv[0, 1, 0], uv[0, 0, 0])  # and straight above it
    assert z[0, 0] > 0
    torch.testing.assert_close(cam.fov_y, torch.tensor([50.0], dtype=torch.float64))


def test_look_at_view_transform_matches_pytorch3d_eye_formula():
    dist, elev, azim = torch.tensor([2.0, 3.0]), torch.tensor([30.0, -10.0]), torch.tensor([45.0, 200.0])
    T = look_at_view_transform(dist.double(), elev.double(), azim.double(), at=(0.1, 0.2, 0.3))
    e, a = torch.deg2rad(elev.double()), torch.deg2rad(azim.double())
    eye = torch.stack((dist * torch.cos(e) * torch.sin(a), dist * torch.sin(e), dist * torch.cos(e) * torch.cos(a)), -1)
    eye = eye + torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    cam = PinholeCamera.from_fov(60.0, height=10, width=10, cam_from_world=T)
    torch.testing.assert_close(cam.centers, eye)
    uv, _ = cam.project(torch.tensor([[0.1, 0.2, 0.3]], dtype=torch.float64))
    torch.testing.assert_close(uv, torch.full((2, 1, 2), 5.0, dtype=torch.float64))
    # world +y (PyTorch3D's default up) points up in the image
    uv_up, _ = cam.project(torch.tensor([[0.1, 0.5, 0.3]], dtype=torch.float64))
    assert (uv_up[:, 0, 1] < 5.0).all()


def test_look_at_view_transform_radians():
    Td = look_at_view_transform(2.0, 20.0, 30.0, dtype=torch.float64)
    Tr = look_at_view_transform(2.0, math.radians(20.0), math.radians(30.0), degrees=False, dtype=torch.float64)
    torch.testing.assert_close(Td, Tr)
