"""PinholeCamera: construction, exact reproduction, round trips, batching, state_dict."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import PinholeCamera, concat_cameras

from ._helpers import BC5, BC8, points_in_front, random_K, random_poses


def _camera(generator, n=3, dist=None, dtype=torch.float64, **kw):
    K = random_K(n, generator, dtype)
    T = random_poses(n, generator, dtype)
    d = None if dist is None else torch.tensor(dist, dtype=dtype)
    return PinholeCamera(K=K, cam_from_world=T, height=48, width=64, distortion=d, **kw), K, T


@pytest.mark.parametrize("learn", [False, True])
def test_fresh_module_reproduces_inputs_bitwise(generator, learn):
    cam, K, T = _camera(generator, dist=BC8, learn_pose=learn, learn_intrinsics=learn, learn_distortion=learn)
    assert torch.equal(cam.K, K)
    assert torch.equal(cam.cam_from_world, T)
    assert torch.equal(cam.distortion, torch.tensor(BC8, dtype=torch.float64).expand(3, 8))
    assert torch.equal(cam.fx, K[:, 0, 0]) and torch.equal(cam.cy, K[:, 1, 2])


@pytest.mark.parametrize("dist", [None, BC5, BC8])
@pytest.mark.parametrize("size", [(48, 64), (64, 64)])
def test_round_trip_project_unproject(generator, dist, size, dtype):
    h, w = size
    K = random_K(2, generator, dtype, height=h, width=w)
    T = random_poses(2, generator, dtype)
    d = None if dist is None else torch.tensor(dist, dtype=dtype)
    cam = PinholeCamera(K=K, cam_from_world=T, height=h, width=w, distortion=d)
    pts = points_in_front(T, 50, generator)
    pixels, depth, valid = cam.project(pts, return_valid=True)
    assert valid.all()
    back, bvalid = cam.unproject(pixels, depth, return_valid=True)
    assert bvalid.all()
    tol = 1e-11 if dtype == torch.float64 else 2e-4
    torch.testing.assert_close(back, pts, atol=tol, rtol=0)
    # and pixels -> points -> pixels
    uv = torch.rand(2, 40, 2, generator=generator, dtype=dtype) * torch.tensor([w, h], dtype=dtype)
    z = 1 + torch.rand(2, 40, generator=generator, dtype=dtype)
    uv2, z2 = cam.project(cam.unproject(uv, z))
    torch.testing.assert_close(uv2, uv, atol=1e-9 if dtype == torch.float64 else 5e-3, rtol=0)
    torch.testing.assert_close(z2, z, atol=1e-12 if dtype == torch.float64 else 1e-5, rtol=0)


def test_unbatched_inputs_and_shared_points(generator):
    K = random_K(1, generator)[0]
    T = random_poses(1, generator)[0]
    cam = PinholeCamera(K=K, cam_from_world=T, height=48, width=64)
    assert len(cam) == 1
    pts = points_in_front(T[None], 10, generator)[0]  # (P, 3)
    pixels, depth = cam.project(pts)
    assert pixels.shape == (1, 10, 2) and depth.shape == (1, 10)
    torch.testing.assert_close(cam.unproject(pixels[0], depth[0])[0], pts, atol=1e-12, rtol=0)


def test_project_matches_projection_matrix_without_distortion(generator):
    cam, K, T = _camera(generator)
    pts = points_in_front(T, 20, generator)
    pixels, depth = cam.project(pts)
    h = torch.cat((pts, torch.ones_like(pts[..., :1])), -1) @ cam.projection_matrix.transpose(-1, -2)
    torch.testing.assert_close(pixels, h[..., :2] / h[..., 2:], atol=1e-10, rtol=0)
    torch.testing.assert_close(depth, h[..., 2], atol=1e-12, rtol=0)


def test_centers_and_world_from_cam(generator):
    cam, K, T = _camera(generator)
    torch.testing.assert_close(cam.world_from_cam @ T, torch.eye(4, dtype=T.dtype).expand(3, 4, 4), atol=1e-14, rtol=0)
    torch.testing.assert_close(cam.project(cam.centers[:, None, :])[1], torch.zeros(3, 1, dtype=T.dtype), atol=1e-12, rtol=0)


def test_rays_pass_through_projected_pixels(generator):
    cam, K, T = _camera(generator, dist=BC5)
    origins, dirs = cam.rays()
    assert origins.shape == dirs.shape == (3, 48, 64, 3)
    torch.testing.assert_close(dirs.norm(dim=-1), torch.ones(3, 48, 64, dtype=T.dtype))
    pts = origins + 2.5 * dirs  # points along each ray project back to the pixel centre
    pixels, _ = cam.project(pts.reshape(3, -1, 3))
    torch.testing.assert_close(pixels.reshape(3, 48, 64, 2), cam.pixel_centers().expand(3, 48, 64, 2), atol=1e-9, rtol=0)
    torch.testing.assert_close(origins, cam.centers[:, None, None, :].expand_as(origins))


def test_pixel_centre_convention(generator):
    cam, *_ = _camera(generator, n=1)
    centres = cam.pixel_centers()
    assert centres[0, 0].tolist() == [0.5, 0.5]
    assert centres[2, 5].tolist() == [5.5, 2.5]


def test_indexing_slicing_and_concat(generator):
    cam, K, T = _camera(generator, n=4, dist=BC5)
    assert len(cam[0]) == 1 and len(cam[1:3]) == 2 and len(cam[[0, 3]]) == 2
    assert torch.equal(cam[2].K[0], K[2]) and torch.equal(cam[-1].cam_from_world[0], T[3])
    both = concat_cameras([cam[0:1], cam[1:4]])
    assert torch.equal(both.K, K) and torch.equal(both.cam_from_world, T)
    assert torch.equal(concat_cameras([cam, cam]).distortion, torch.cat([cam.distortion] * 2))
    with pytest.raises(IndexError, match="out of range"):
        cam[4]


def test_indexing_keeps_gradients_to_parent(generator):
    cam, K, T = _camera(generator, n=3, learn_pose=True, learn_intrinsics=True)
    pts = points_in_front(T, 5, generator)
    cam[1].project(pts[1:2])[0].sum().backward()
    g = cam.delta.grad
    assert g[1].abs().sum() > 0 and g[0].abs().sum() == 0 and g[2].abs().sum() == 0
    assert cam.dlog_focal.grad[1].abs().sum() > 0


def test_detach_is_independent(generator):
    cam, K, T = _camera(generator, n=2, learn_pose=True)
    copy = cam.detach()
    assert copy.learn_pose and not copy.init_cam_from_world.requires_grad
    assert torch.equal(copy.cam_from_world, cam.cam_from_world)


def test_state_dict_round_trip(generator):
    cam, K, T = _camera(generator, dist=BC5, learn_pose=True, learn_intrinsics=True, learn_distortion=True)
    with torch.no_grad():
        cam.delta.normal_(generator=generator)
        cam.dlog_focal.fill_(0.1)
        cam.ddistortion.fill_(0.01)
    other, *_ = _camera(torch.Generator().manual_seed(5), dist=BC5)
    other.load_state_dict(cam.state_dict())
    assert torch.equal(other.K, cam.K) and torch.equal(other.cam_from_world, cam.cam_from_world)
    assert torch.equal(other.distortion, cam.distortion)


def test_state_dict_rejects_other_image_size(generator):
    cam, K, T = _camera(generator)
    other = PinholeCamera(K=K, cam_from_world=T, height=50, width=64)
    with pytest.raises(ValueError, match="state_dict is for a camera"):
        other.load_state_dict(cam.state_dict())


def test_learnable_switches(generator):
    cam, *_ = _camera(generator, dist=BC5, learn_intrinsics=True)
    assert not cam.delta.requires_grad and cam.dlog_focal.requires_grad and cam.dprincipal.requires_grad
    assert not cam.ddistortion.requires_grad
    cam.set_learnable(pose=True, distortion=True)
    assert cam.learn_pose and cam.learn_distortion and cam.learn_intrinsics
    names = {n for n, p in cam.named_parameters() if p.requires_grad}
    assert names == {"delta", "dlog_focal", "dprincipal", "ddistortion"}


def test_shared_focal_keeps_ratio(generator):
    cam, K, T = _camera(generator, shared_focal=True, learn_intrinsics=True)
    assert cam.dlog_focal.shape == (3, 1)
    with torch.no_grad():
        cam.dlog_focal.fill_(0.2)
    torch.testing.assert_close(cam.fx / cam.fy, K[:, 0, 0] / K[:, 1, 1])


def test_to_dtype_moves_buffers_and_parameters(generator):
    cam, *_ = _camera(generator, dist=BC5, learn_pose=True)
    cam32 = cam.to(torch.float32)
    assert cam32.K.dtype == torch.float32 and cam32.delta.dtype == torch.float32
    assert cam32.distortion.dtype == torch.float32 and cam32.delta.requires_grad


def test_repr_is_readable(generator):
    cam, *_ = _camera(generator, dist=BC5, learn_pose=True)
    r = repr(cam)
    for piece in ("PinholeCamera", "N=3", "height=48", "width=64", "float64", "cpu", "brown_conrady(5)", "pose"):
        assert piece in r


def test_fov_and_from_fov():
    cam = PinholeCamera.from_fov(torch.tensor([60.0, 90.0], dtype=torch.float64), height=48, width=64)
    torch.testing.assert_close(cam.fov_y, torch.tensor([60.0, 90.0], dtype=torch.float64))
    assert torch.equal(cam.cx, torch.full((2,), 32.0, dtype=torch.float64))
    expected_x = 2 * torch.rad2deg(torch.atan(32 / cam.fx))
    torch.testing.assert_close(cam.fov_x, expected_x)
