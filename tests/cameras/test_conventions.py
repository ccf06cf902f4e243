"""OpenCV, Blender/NeRF and kornia conventions: live agreement and lossless round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchcam3d import ShapeError
from torchcam3d.cameras import FisheyeCamera, OrthographicCamera, PinholeCamera
from torchcam3d.cameras.conventions import (
    K_from_opencv,
    K_to_opencv,
    blender_to_cam_from_world,
    cam_from_world_to_blender,
    cam_from_world_to_llff,
    focal_from_fov,
    fov_from_focal,
    llff_to_cam_from_world,
)
from torchcam3d.cameras.interop import (
    from_blender,
    from_kornia,
    from_opencv,
    to_blender,
    to_kornia,
    to_opencv,
)
from torchcam3d.lie import se3_from_rt, so3_exp


def _random_pose(n: int, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    omega = torch.randn(n, 3, generator=generator, dtype=dtype)
    t = torch.randn(n, 3, generator=generator, dtype=dtype) * 0.3
    t[:, 2] += 4.0
    return se3_from_rt(so3_exp(omega), t)


def _points(n: int, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    return (torch.rand(n, 3, generator=generator, dtype=dtype) - 0.5) * 2.0


def _K_cv(dtype=torch.float64) -> torch.Tensor:
    return torch.tensor([[520.0, 0, 319.5], [0, 515.0, 241.25], [0, 0, 1]], dtype=dtype)


# ----------------------------------------------------------------------------- principal point


def test_K_from_opencv_shifts_half_pixel_exactly(dtype):
    K = _K_cv(dtype)
    ours = K_from_opencv(K)
    assert ours[0, 2] == K[0, 2] + 0.5 and ours[1, 2] == K[1, 2] + 0.5
    assert torch.equal(K_to_opencv(ours), K)
    assert ours.dtype == dtype


def test_K_from_opencv_rejects_bad_last_row():
    K = _K_cv()
    K[2, 2] = 2.0
    with pytest.raises(ValueError, match="last row"):
        K_from_opencv(K)


def test_K_from_opencv_rejects_wrong_shape():
    with pytest.raises(ShapeError, match="K_opencv"):
        K_from_opencv(torch.eye(4))


# ----------------------------------------------------------------------------- OpenCV


@pytest.mark.parametrize("n_coeffs", [0, 4, 5, 8])
def test_from_opencv_matches_cv2_project_points(n_coeffs, generator):
    cv2 = pytest.importorskip("cv2")
    dist = np.array([-0.21, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.003])[:n_coeffs]
    K = _K_cv().numpy()
    rvec = np.array([0.2, -0.1, 0.3])
    tvec = np.array([0.1, -0.2, 4.0])
    cam = from_opencv(K, dist, rvec, tvec, height=480, width=640)
    pts = _points(50, generator)
    ref, _ = cv2.projectPoints(pts.numpy(), rvec, tvec, K, dist)
    pixels, _ = cam.project(pts)
    np.testing.assert_allclose(pixels[0].numpy() - 0.5, ref[:, 0], rtol=0, atol=1e-9)


def test_from_opencv_fisheye_matches_cv2_fisheye(generator):
    cv2 = pytest.importorskip("cv2")
    K = _K_cv().numpy()
    D = np.array([0.05, -0.01, 0.002, -0.0005])
    rvec, tvec = np.array([0.1, 0.2, -0.1]), np.array([0.0, 0.1, 3.0])
    cam = from_opencv(K, D, rvec, tvec, height=480, width=640, fisheye=True)
    assert isinstance(cam, FisheyeCamera)
    pts = _points(40, generator)
    ref, _ = cv2.fisheye.projectPoints(pts.numpy()[None], rvec, tvec, K, D)
    pixels, _ = cam.project(pts)
    np.testing.assert_allclose(pixels[0].numpy() - 0.5, ref[0], rtol=0, atol=1e-9)


def test_to_opencv_feeds_cv2_project_points(generator):
    cv2 = pytest.importorskip("cv2")
    K = K_from_opencv(_K_cv()).expand(3, 3, 3)
    cam = PinholeCamera(K=K, cam_from_world=_random_pose(3, generator), height=480, width=640,
                        distortion=torch.tensor([0.1, -0.02, 0.001, 0.002, 0.003], dtype=torch.float64))
    K_cv, dist, rvec, t = to_opencv(cam, rodrigues=True)
    pts = _points(30, generator)
    ours, _ = cam.project(pts)
    for i in range(3):
        ref, _ = cv2.projectPoints(pts.numpy(), rvec[i].numpy(), t[i].numpy(), K_cv[i].numpy(),
                                   dist[i].numpy())
        np.testing.assert_allclose(ours[i].numpy() - 0.5, ref[:, 0], rtol=0, atol=1e-9)


def test_opencv_round_trip_is_exact_for_matrices(generator):
    T = _random_pose(4, generator)
    K = K_from_opencv(_K_cv())
    dist = torch.randn(4, 8, generator=generator, dtype=torch.float64) * 1e-2
    cam = PinholeCamera(K=K, cam_from_world=T, height=480, width=640, distortion=dist)
    K_cv, d, R, t = to_opencv(cam)
    back = from_opencv(K_cv, d, R, t, height=480, width=640)
    assert torch.equal(back.K, cam.K)
    assert torch.equal(back.cam_from_world, cam.cam_from_world)
    assert torch.equal(back.distortion, cam.distortion)


def test_opencv_round_trip_undistorted_keeps_none():
    cam = PinholeCamera(K=K_from_opencv(_K_cv()), height=480, width=640)
    K_cv, d, R, t = to_opencv(cam)
    assert d.shape == (1, 0)
    assert from_opencv(K_cv, d, R, t, height=480, width=640).distortion is None


def test_opencv_round_trip_rodrigues(generator):
    T = _random_pose(5, generator)
    cam = PinholeCamera(K=K_from_opencv(_K_cv()), cam_from_world=T, height=480, width=640)
    K_cv, d, rvec, t = to_opencv(cam, rodrigues=True)
    assert rvec.shape == (5, 3)
    back = from_opencv(K_cv, None, rvec, t, height=480, width=640)
    torch.testing.assert_close(back.cam_from_world, T, rtol=0, atol=1e-12)


def test_opencv_fisheye_round_trip(generator):
    cam = FisheyeCamera(K=K_from_opencv(_K_cv()), cam_from_world=_random_pose(2, generator),
                        height=480, width=640, distortion=torch.tensor([0.1, 0.01, -0.002, 1e-4], dtype=torch.float64))
    K_cv, d, R, t = to_opencv(cam)
    back = from_opencv(K_cv, d, R, t, height=480, width=640, fisheye=True)
    assert isinstance(back, FisheyeCamera)
    assert torch.equal(back.distortion, cam.distortion) and torch.equal(back.K, cam.K)


def test_from_opencv_accepts_opencv_column_shapes():
    rvec = np.array([[0.1], [0.2], [0.3]])
    tvec = np.array([[0.0], [0.0], [2.0]])
    dist = np.zeros((5, 1))
    cam = from_opencv(_K_cv().numpy(), dist, rvec, tvec, height=480, width=640)
    torch.testing.assert_close(cam.cam_from_world[0, :3, :3], so3_exp(torch.tensor([0.1, 0.2, 0.3],
                                                                                 dtype=torch.float64)))
    assert cam.cam_from_world[0, 2, 3] == 2.0


def test_from_opencv_three_rodrigues_vectors_as_n31(generator):
    rvecs = torch.randn(3, 3, 1, generator=generator, dtype=torch.float64)
    cam = from_opencv(_K_cv(), None, rvecs, torch.zeros(3, 3, dtype=torch.float64), height=4,
                      width=4)
    torch.testing.assert_close(cam.cam_from_world[:, :3, :3], so3_exp(rvecs[..., 0]))


def test_from_opencv_keeps_float32(dtype):
    cam = from_opencv(_K_cv(dtype), None, torch.eye(3, dtype=dtype), torch.zeros(3, dtype=dtype),
                      height=480, width=640)
    assert cam.dtype == dtype


def test_from_opencv_forwards_camera_kwargs():
    cam = from_opencv(_K_cv(), None, torch.eye(3, dtype=torch.float64),
                      torch.zeros(3, dtype=torch.float64), height=480, width=640, learn_pose=True)
    assert cam.learn_pose


def test_from_opencv_rejects_wrong_rotation_shape():
    with pytest.raises(ShapeError, match="Rodrigues"):
        from_opencv(_K_cv(), None, torch.zeros(2, 2, dtype=torch.float64),
                    torch.zeros(3, dtype=torch.float64), height=4, width=4)


def test_from_opencv_rejects_wrong_distortion_count():
    with pytest.raises(ShapeError, match="dist_coeffs must have 4 or 5 or 8"):
        from_opencv(_K_cv(), torch.zeros(6, dtype=torch.float64), torch.eye(3, dtype=torch.float64),
                    torch.zeros(3, dtype=torch.float64), height=4, width=4)


def test_from_opencv_fisheye_needs_four_coefficients():
    with pytest.raises(ShapeError, match="dist_coeffs must have 4 coefficients"):
        from_opencv(_K_cv(), torch.zeros(5, dtype=torch.float64), torch.eye(3, dtype=torch.float64),
                    torch.zeros(3, dtype=torch.float64), height=4, width=4, fisheye=True)


def test_from_opencv_rejects_mismatched_batch(generator):
    with pytest.raises(ShapeError, match="K has 2 cameras"):
        from_opencv(_K_cv().expand(2, 3, 3), None, torch.zeros(3, 3, 1, dtype=torch.float64),
                    torch.zeros(3, 3, dtype=torch.float64), height=4, width=4)


def test_from_opencv_rejects_mixed_dtypes():
    with pytest.raises(ValueError, match="never casts"):
        from_opencv(_K_cv(), None, torch.eye(3, dtype=torch.float32),
                    torch.zeros(3, dtype=torch.float64), height=4, width=4)


def test_from_opencv_rejects_non_finite():
    t = torch.tensor([0.0, float("nan"), 1.0], dtype=torch.float64)
    with pytest.raises(ValueError, match="t contains non-finite"):
        from_opencv(_K_cv(), None, torch.eye(3, dtype=torch.float64), t, height=4, width=4)


def test_to_opencv_rejects_orthographic():
    cam = OrthographicCamera(K=K_from_opencv(_K_cv()), height=480, width=640)
    with pytest.raises(TypeError, match="PinholeCamera or FisheyeCamera"):
        to_opencv(cam)


# ----------------------------------------------------------------------------- Blender / NeRF


def test_blender_axes_flip(generator):
    """A point straight ahead of a Blender camera (its -z) has positive OpenCV depth."""
    world_from_cam_gl = _random_pose(1, generator)[0]
    ahead_gl = torch.tensor([0.1, 0.2, -3.0, 1.0], dtype=torch.float64)  # +y up, looks at -z
    point_world = world_from_cam_gl @ ahead_gl
    x_cam = blender_to_cam_from_world(world_from_cam_gl) @ point_world
    torch.testing.assert_close(x_cam[:3], torch.tensor([0.1, -0.2, 3.0], dtype=torch.float64))


def test_blender_pose_round_trip(generator):
    T = _random_pose(6, generator)
    back = blender_to_cam_from_world(cam_from_world_to_blender(T))
    torch.testing.assert_close(back, T, rtol=0, atol=1e-14)


def test_blender_rejects_non_rigid():
    T = torch.eye(4, dtype=torch.float64)
    T[0, 0] = 2.0
    with pytest.raises(ValueError, match="not a rigid transform"):
        blender_to_cam_from_world(T)


# ----------------------------------------------------------------------------- LLFF


def test_llff_axes(generator):
    """LLFF columns are (down, right, back): a point 3 units in front of an LLFF camera (its
    -back), 0.2 down and 0.1 right has OpenCV camera coordinates (0.1, 0.2, 3)."""
    world_from_cam_llff = _random_pose(1, generator)[0]
    in_front = torch.tensor([0.2, 0.1, -3.0, 1.0], dtype=torch.float64)  # (down, right, back)
    point_world = world_from_cam_llff @ in_front
    x_cam = llff_to_cam_from_world(world_from_cam_llff) @ point_world
    torch.testing.assert_close(x_cam[:3], torch.tensor([0.1, 0.2, 3.0], dtype=torch.float64))


def test_llff_round_trip(generator):
    T = _random_pose(6, generator)
    llff = cam_from_world_to_llff(T)
    assert llff.shape == (6, 3, 4)
    torch.testing.assert_close(llff_to_cam_from_world(llff), T, rtol=0, atol=1e-14)
    world_from_cam_llff = _random_pose(5, generator)
    torch.testing.assert_close(cam_from_world_to_llff(llff_to_cam_from_world(world_from_cam_llff)),
                               world_from_cam_llff[:, :3], rtol=0, atol=1e-14)


def test_llff_3x4_and_4x4_agree(generator):
    T = _random_pose(3, generator)
    assert torch.equal(llff_to_cam_from_world(T), llff_to_cam_from_world(T[:, :3]))


def test_llff_matches_nerf_load_llff_reorder_to_opengl(generator):
    """NeRF's load_llff turns LLFF's [down, right, back] columns into OpenGL's [right, up, back]
    by [x, y, z] -> [y, -x, z]; going on through the Blender convention must land on the same
    OpenCV camera as the direct LLFF conversion."""
    world_from_cam_llff = _random_pose(7, generator)
    c = world_from_cam_llff
    world_from_cam_gl = torch.stack((c[..., 1], -c[..., 0], c[..., 2], c[..., 3]), dim=-1)
    torch.testing.assert_close(llff_to_cam_from_world(c), blender_to_cam_from_world(world_from_cam_gl),
                               rtol=0, atol=0)
    # and back: cam_from_world_to_llff undoes the reorder of the OpenGL pose
    back = cam_from_world_to_blender(llff_to_cam_from_world(c))
    torch.testing.assert_close(back, world_from_cam_gl, rtol=0, atol=1e-14)


def test_llff_is_not_the_opengl_convention(generator):
    """Reading LLFF columns as if they were OpenGL's rolls the camera by 90 degrees: a control
    that the reorder matters (the optical axis agrees, the image axes do not)."""
    c = _random_pose(1, generator)[0]
    direct, as_gl = llff_to_cam_from_world(c), blender_to_cam_from_world(c)
    torch.testing.assert_close(direct[2], as_gl[2], rtol=0, atol=1e-14)  # same optical axis
    assert (direct[:2, :3] - as_gl[:2, :3]).abs().max() > 0.5


def test_llff_rejects_bad_poses():
    T = torch.eye(4, dtype=torch.float64)[:3]
    bad = T.clone()
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match=r"world_from_cam_llff\[0\] is not a rigid transform"):
        llff_to_cam_from_world(bad)
    mirror = T.clone()
    mirror[0, 0] = -1.0
    with pytest.raises(ValueError, match="reflection"):
        llff_to_cam_from_world(mirror)
    with pytest.raises(ShapeError):
        llff_to_cam_from_world(torch.eye(3, dtype=torch.float64))
    with pytest.raises(TypeError, match="floating-point"):
        llff_to_cam_from_world(torch.eye(4, dtype=torch.int64))


def test_from_blender_intrinsics_and_projection(generator):
    angle = 0.6911112070083618
    world_from_cam_gl = _random_pose(3, generator)
    cam = from_blender(world_from_cam_gl, camera_angle_x=angle, height=60, width=80)
    f = 40.0 / math.tan(angle / 2)
    torch.testing.assert_close(cam.fx, torch.full((3,), f, dtype=torch.float64))
    assert torch.equal(cam.fx, cam.fy)
    assert torch.all(cam.cx == 40.0) and torch.all(cam.cy == 30.0)
    # a point on the Blender camera's -z axis lands on the image centre
    point = (world_from_cam_gl @ torch.tensor([0.0, 0.0, -2.0, 1.0], dtype=torch.float64))[:, :3]
    pixels, depth = cam.project(point[:, None])
    torch.testing.assert_close(pixels[:, 0], torch.tensor([[40.0, 30.0]] * 3, dtype=torch.float64))
    torch.testing.assert_close(depth[:, 0], torch.full((3,), 2.0, dtype=torch.float64))


def test_blender_round_trip_through_camera(generator):
    world_from_cam_gl = cam_from_world_to_blender(_random_pose(4, generator))
    cam = from_blender(world_from_cam_gl, camera_angle_x=0.8, height=30, width=50)
    T_back, angle = to_blender(cam)
    torch.testing.assert_close(T_back, world_from_cam_gl, rtol=0, atol=1e-14)
    torch.testing.assert_close(angle, torch.full((4,), 0.8, dtype=torch.float64), rtol=0, atol=1e-15)


def test_to_blender_refuses_lossy_conversion():
    K = torch.tensor([[100.0, 0, 50], [0, 101.0, 40], [0, 0, 1]], dtype=torch.float64)
    with pytest.raises(ValueError, match="fx != fy"):
        to_blender(PinholeCamera(K=K, height=80, width=100))
    K[1, 1] = 100.0
    K[0, 2] = 49.0
    with pytest.raises(ValueError, match="principal point"):
        to_blender(PinholeCamera(K=K, height=80, width=100))
    K[0, 2] = 50.0
    cam = PinholeCamera(K=K, height=80, width=100, distortion=torch.tensor([0.1, 0, 0, 0, 0.0],
                                                                          dtype=torch.float64))
    with pytest.raises(ValueError, match="distortion"):
        to_blender(cam)


def test_focal_fov_inverse(dtype):
    fov = torch.tensor([0.3, 1.0, 2.5], dtype=dtype)
    back = fov_from_focal(focal_from_fov(fov, 640), 640)
    torch.testing.assert_close(back, fov)


def test_focal_from_fov_rejects_out_of_range():
    with pytest.raises(ValueError, match=r"\(0, pi\)"):
        focal_from_fov(math.pi, 100)


@settings(max_examples=25, deadline=None)
@given(fx=st.floats(10, 2000), ratio=st.floats(0.5, 2.0), cx=st.floats(-50, 700),
       cy=st.floats(-50, 500), seed=st.integers(0, 2**31 - 1))
def test_property_opencv_round_trip(fx, ratio, cx, cy, seed):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[fx, 0, cx], [0, fx * ratio, cy], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, cam_from_world=_random_pose(2, g), height=480, width=640)
    back = from_opencv(*to_opencv(cam), height=480, width=640)
    torch.testing.assert_close(back.K, cam.K, rtol=0, atol=1e-12)
    assert torch.equal(back.cam_from_world, cam.cam_from_world)


# ----------------------------------------------------------------------------- kornia


def test_to_kornia_matches_kornia_projection(generator):
    pytest.importorskip("kornia")
    K = K_from_opencv(_K_cv()).expand(3, 3, 3)
    cam = PinholeCamera(K=K, cam_from_world=_random_pose(3, generator), height=480, width=640)
    kcam = to_kornia(cam)
    pts = _points(20, generator)
    ref = kcam.project(pts.expand(3, -1, -1))
    ours, _ = cam.project(pts)
    torch.testing.assert_close(ours - 0.5, ref, rtol=0, atol=1e-9)


def test_from_kornia_matches_kornia_projection(generator):
    kornia = pytest.importorskip("kornia")
    intrinsics = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    intrinsics[:, :3, :3] = _K_cv()
    extrinsics = _random_pose(2, generator)
    h = torch.full((2,), 480.0, dtype=torch.float64)
    w = torch.full((2,), 640.0, dtype=torch.float64)
    kcam = kornia.geometry.camera.PinholeCamera(intrinsics, extrinsics, h, w)
    cam = from_kornia(kcam)
    pts = _points(20, generator)
    torch.testing.assert_close(cam.project(pts)[0] - 0.5, kcam.project(pts.expand(2, -1, -1)),
                               rtol=0, atol=1e-9)
    back = to_kornia(cam)
    assert torch.equal(back.intrinsics, intrinsics) and torch.equal(back.extrinsics, extrinsics)


def test_from_kornia_rejects_mixed_image_sizes(generator):
    kornia = pytest.importorskip("kornia")
    intrinsics = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    intrinsics[:, :3, :3] = _K_cv()
    kcam = kornia.geometry.camera.PinholeCamera(
        intrinsics, _random_pose(2, generator), torch.tensor([480.0, 240.0], dtype=torch.float64),
        torch.full((2,), 640.0, dtype=torch.float64))
    with pytest.raises(ValueError, match="share one image size"):
        from_kornia(kcam)


def test_to_kornia_rejects_distortion():
    pytest.importorskip("kornia")
    cam = PinholeCamera(K=K_from_opencv(_K_cv()), height=480, width=640,
                        distortion=torch.tensor([0.1, 0, 0, 0], dtype=torch.float64))
    with pytest.raises(ValueError, match="no lens distortion"):
        to_kornia(cam)


def test_from_opencv_broadcasts_shared_pose_and_shared_K(generator):
    K = K_to_opencv(torch.tensor([[[100.0, 0, 50], [0, 100, 40], [0, 0, 1]],
                                  [[200.0, 0, 50], [0, 200, 40], [0, 0, 1]]], dtype=torch.float64))
    cam = from_opencv(K, None, torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64),
                      height=80, width=100)
    assert len(cam) == 2 and cam.fx.tolist() == [100.0, 200.0]
    rvecs = torch.randn(4, 3, generator=generator, dtype=torch.float64)
    cam = from_opencv(_K_cv(), torch.zeros(5, dtype=torch.float64), rvecs,
                      torch.zeros(4, 3, dtype=torch.float64), height=480, width=640)
    assert len(cam) == 4 and cam.distortion.shape == (4, 5)


def test_from_blender_per_camera_angle(generator):
    T = cam_from_world_to_blender(_random_pose(2, generator))
    cam = from_blender(T, camera_angle_x=torch.tensor([0.5, 1.0], dtype=torch.float64), height=10,
                       width=20)
    torch.testing.assert_close(cam.fx, 10.0 / torch.tan(torch.tensor([0.25, 0.5],
                                                                      dtype=torch.float64)))


def test_converters_follow_device_and_dtype(device, dtype):
    K = torch.tensor([[520.0, 0, 319.5], [0, 515.0, 241.25], [0, 0, 1]], dtype=dtype, device=device)
    R = torch.eye(3, dtype=dtype, device=device)
    t = torch.tensor([0.0, 0.0, 1.0], dtype=dtype, device=device)
    cam = from_opencv(K, None, R, t, height=480, width=640)
    assert cam.device.type == device.type and cam.dtype == dtype
    K_cv, dist, R2, t2 = to_opencv(cam)
    assert K_cv.device.type == device.type and dist.dtype == dtype
    T_gl, angle = to_blender(from_blender(torch.eye(4, dtype=dtype, device=device),
                                          camera_angle_x=0.7, height=48, width=64))
    assert T_gl.device.type == device.type and angle.dtype == dtype


def test_to_opencv_is_differentiable():
    cam = PinholeCamera(K=K_from_opencv(_K_cv()), height=480, width=640,
                        distortion=torch.zeros(5, dtype=torch.float64), learn_intrinsics=True,
                        learn_distortion=True)
    K_cv, dist, R, t = to_opencv(cam)
    (K_cv.sum() + dist.sum()).backward()
    assert cam.dlog_focal.grad.abs().sum() > 0 and cam.ddistortion.grad.abs().sum() > 0


def test_camera_method_delegates_to_converter():
    cam = PinholeCamera(K=K_from_opencv(_K_cv()), height=480, width=640)
    if not hasattr(cam, "to_opencv"):
        pytest.skip("PinholeCamera.to_opencv not wired")
    for a, b in zip(cam.to_opencv(), to_opencv(cam), strict=True):
        assert torch.equal(a, b)


def test_from_blender_rejects_mixed_dtype_angle():
    with pytest.raises(ValueError, match="camera_angle_x has dtype torch.float32"):
        from_blender(torch.eye(4, dtype=torch.float64), camera_angle_x=torch.tensor(0.5),
                     height=4, width=4)


def test_from_blender_rejects_batched_batch():
    with pytest.raises(ShapeError, match=r"\(4, 4\) or \(N, 4, 4\)"):
        from_blender(torch.eye(4).expand(2, 3, 4, 4), camera_angle_x=0.5, height=4, width=4)


def _frozen_cases():
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "data" / "cameras" / "opencv_reference.json"
    doc = json.loads(path.read_text())
    return doc, doc["cases"]


@pytest.mark.parametrize("case", _frozen_cases()[1], ids=lambda c: c["name"])
def test_from_opencv_matches_frozen_opencv_reference(case):
    """OpenCV's projections frozen by tests/data/cameras/make_opencv_reference.py (no cv2 needed)."""
    doc, _ = _frozen_cases()
    as64 = lambda x: torch.tensor(x, dtype=torch.float64)
    cam = from_opencv(as64(case["K"]), as64(case["dist"]), as64(case["rvec"]), as64(case["tvec"]),
                      height=doc["height"], width=doc["width"], fisheye=case["fisheye"])
    pixels, _ = cam.project(as64(case["points"]))
    torch.testing.assert_close(pixels[0] - 0.5, as64(case["pixels"]), rtol=0, atol=1e-9)


def test_camera_converters_live_in_interop_only():
    from torchcam3d import cameras
    from torchcam3d.cameras import conventions, interop

    for name in interop.__all__:  # one home (no re-export from the layer below)
        assert getattr(cameras, name) is getattr(interop, name)
        assert not hasattr(conventions, name)
