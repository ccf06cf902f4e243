"""PyTorch3D ``PerspectiveCameras`` conversion.

PyTorch3D is not installed in the test environment, so ``_p3d_pixels`` below re-implements the
projection from PyTorch3D's documentation (docs/notes/cameras.md and the ``CamerasBase``
docstring), independently of torchcam3d's converter:

* world -> view with row vectors: ``X_view = X_world @ R + T``; view axes +X left, +Y up,
  +Z into the scene;
* perspective projection in NDC: ``x_ndc = fx * X / Z + px`` (same for y);
* screen-space parameters convert to NDC as ``fx_ndc = fx_screen * 2 / s``,
  ``px_ndc = -(px_screen - W / 2) * 2 / s`` with ``s = min(W, H)``;
* NDC: (+1, +1) is the top-left corner for square images, the shorter side spans [-1, 1];
  screen: (0, 0) is the top-left corner of the top-left pixel and (W, H) the bottom-right
  corner of the bottom-right pixel.
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchcam3d import ShapeError
from torchcam3d.cameras import OrthographicCamera, PinholeCamera
from torchcam3d.cameras.conventions import (
    K_from_pytorch3d,
    K_to_pytorch3d,
    cam_from_world_to_pytorch3d,
    pytorch3d_to_cam_from_world,
)
from torchcam3d.cameras.interop import (
    from_pytorch3d,
    to_pytorch3d,
)
from torchcam3d.lie import se3_from_rt, so3_exp


def _p3d_pixels(points_world, R, T, focal, principal, image_size, in_ndc, orthographic=False):
    """Screen coordinates of PyTorch3D's documented projection (see the module docstring).

    ``OrthographicCameras`` drop the perspective divide: ``x_ndc = fx * X + px``.
    """
    H, W = (float(v) for v in image_size)
    s = min(H, W)
    X = points_world @ R + T[:, None, :]  # (N, P, 3) view coordinates, row vectors
    if not in_ndc:
        focal = focal * 2.0 / s
        principal = -(principal - torch.tensor([W / 2.0, H / 2.0], dtype=principal.dtype)) * 2.0 / s
    xy = X[..., :2] if orthographic else X[..., :2] / X[..., 2:]
    ndc = focal[:, None, :] * xy + principal[:, None, :]
    # NDC -> screen: x_ndc = +1 at the left edge (shorter side), -1 at the right; same for y.
    u = W / 2.0 - ndc[..., 0] * s / 2.0
    v = H / 2.0 - ndc[..., 1] * s / 2.0
    return torch.stack((u, v), dim=-1)


def _camera(generator, n=3, height=48, width=80):
    omega = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    t = torch.randn(n, 3, generator=generator, dtype=torch.float64) * 0.2
    t[:, 2] += 5.0
    K = torch.tensor([[70.0, 0, 37.3], [0, 65.0, 26.1], [0, 0, 1]], dtype=torch.float64)
    return PinholeCamera(K=K.expand(n, 3, 3), cam_from_world=se3_from_rt(so3_exp(omega), t),
                         height=height, width=width)


@pytest.mark.parametrize("in_ndc", [True, False])
@pytest.mark.parametrize("size", [(48, 80), (80, 48), (64, 64)])
def test_to_pytorch3d_projects_to_same_pixels(in_ndc, size, generator):
    cam = _camera(generator, height=size[0], width=size[1])
    points = torch.rand(25, 3, generator=generator, dtype=torch.float64) - 0.5
    p3d = to_pytorch3d(cam, in_ndc=in_ndc)
    assert p3d["image_size"].tolist() == [list(size)] * 3
    ref = _p3d_pixels(points, p3d["R"], p3d["T"], p3d["focal_length"], p3d["principal_point"],
                      size, in_ndc)
    ours, _ = cam.project(points)
    torch.testing.assert_close(ours, ref, rtol=0, atol=1e-9)


def test_pytorch3d_view_axes(generator):
    """A point right of and below the optical axis (OpenCV +x, +y) is at view -X, -Y."""
    R, T = cam_from_world_to_pytorch3d(torch.eye(4, dtype=torch.float64))
    view = torch.tensor([[0.3, 0.2, 2.0]], dtype=torch.float64) @ R + T
    torch.testing.assert_close(view, torch.tensor([[-0.3, -0.2, 2.0]], dtype=torch.float64))


def test_pytorch3d_image_centre_is_ndc_origin():
    K = torch.tensor([[50.0, 0, 40], [0, 50.0, 24], [0, 0, 1]], dtype=torch.float64)
    focal, principal = K_to_pytorch3d(K, height=48, width=80, in_ndc=True)
    torch.testing.assert_close(principal, torch.zeros(2, dtype=torch.float64))
    torch.testing.assert_close(focal, torch.tensor([50.0 / 24, 50.0 / 24], dtype=torch.float64))


@pytest.mark.parametrize("in_ndc", [True, False])
def test_pytorch3d_round_trip(in_ndc, generator):
    cam = _camera(generator)
    back = from_pytorch3d(**to_pytorch3d(cam, in_ndc=in_ndc), in_ndc=in_ndc)
    assert (back.height, back.width) == (cam.height, cam.width)
    torch.testing.assert_close(back.K, cam.K, rtol=0, atol=1e-12)
    assert torch.equal(back.cam_from_world, cam.cam_from_world)  # sign flips only: exact


def test_pytorch3d_pose_round_trip_exact(generator):
    R = so3_exp(torch.randn(4, 3, generator=generator, dtype=torch.float64))
    T = torch.randn(4, 3, generator=generator, dtype=torch.float64)
    R2, T2 = cam_from_world_to_pytorch3d(pytorch3d_to_cam_from_world(R, T))
    assert torch.equal(R2, R) and torch.equal(T2, T)


def test_K_from_pytorch3d_single_focal():
    K = K_from_pytorch3d(torch.tensor([[2.0]]), torch.zeros(1, 2), height=40, width=100)
    assert K[0, 0, 0] == K[0, 1, 1] == 40.0


def test_from_pytorch3d_rejects_mixed_image_sizes(generator):
    p3d = to_pytorch3d(_camera(generator, n=2))
    p3d["image_size"] = torch.tensor([[48, 80], [80, 48]])
    with pytest.raises(ValueError, match="share one image_size"):
        from_pytorch3d(**p3d)


def test_from_pytorch3d_rejects_bad_principal_point_shape(generator):
    p3d = to_pytorch3d(_camera(generator, n=2))
    p3d["principal_point"] = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(ShapeError, match="principal_point"):
        from_pytorch3d(**p3d)


def test_to_pytorch3d_rejects_distortion():
    K = torch.tensor([[50.0, 0, 40], [0, 50.0, 24], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, height=48, width=80,
                        distortion=torch.tensor([0.1, 0, 0, 0, 0], dtype=torch.float64))
    with pytest.raises(ValueError, match="no lens distortion"):
        to_pytorch3d(cam)


def test_from_pytorch3d_1d_focal_is_per_camera(generator):
    """PyTorch3D reads a 1-D focal_length as one focal length per camera, even for N = 2."""
    p3d = to_pytorch3d(_camera(generator, n=2))
    p3d["focal_length"] = torch.tensor([2.0, 3.0], dtype=torch.float64)
    cam = from_pytorch3d(**p3d)
    assert cam.fx.tolist() == [48.0, 72.0] and cam.fy.tolist() == [48.0, 72.0]


def test_from_pytorch3d_shared_intrinsics_broadcast(generator):
    p3d = to_pytorch3d(_camera(generator, n=3))
    p3d["focal_length"], p3d["principal_point"] = p3d["focal_length"][:1], p3d["principal_point"][:1]
    assert len(from_pytorch3d(**p3d)) == 3
    p3d["focal_length"] = torch.ones(2, 2, dtype=torch.float64)
    with pytest.raises(ShapeError, match="intrinsics have 2 cameras but R, T have 3"):
        from_pytorch3d(**p3d)


def test_to_pytorch3d_is_differentiable(generator):
    cam = _camera(generator)
    cam.set_learnable(pose=True, intrinsics=True)
    p3d = to_pytorch3d(cam)
    (p3d["focal_length"].sum() + p3d["T"].sum()).backward()
    assert cam.dlog_focal.grad.abs().sum() > 0 and cam.delta.grad.abs().sum() > 0


def test_pytorch3d_follows_device_and_dtype(device, dtype):
    K = torch.tensor([[70.0, 0, 37.3], [0, 65.0, 26.1], [0, 0, 1]], dtype=dtype, device=device)
    cam = PinholeCamera(K=K, height=48, width=80)
    p3d = to_pytorch3d(cam)
    assert p3d["R"].device.type == device.type and p3d["focal_length"].dtype == dtype
    back = from_pytorch3d(**p3d)
    assert back.device.type == device.type and back.dtype == dtype


@settings(max_examples=30, deadline=None)
@given(height=st.integers(1, 3000), width=st.integers(1, 3000), fx=st.floats(1, 5000),
       aspect=st.floats(0.5, 2.0), u=st.floats(-0.5, 1.5), v=st.floats(-0.5, 1.5),
       in_ndc=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_property_pytorch3d_round_trip_and_projection(height, width, fx, aspect, u, v, in_ndc, seed):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[fx, 0, u * width], [0, fx * aspect, v * height], [0, 0, 1]],
                     dtype=torch.float64)
    omega = torch.randn(1, 3, generator=g, dtype=torch.float64)
    T = se3_from_rt(so3_exp(omega), torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64))
    cam = PinholeCamera(K=K, cam_from_world=T, height=height, width=width)
    p3d = to_pytorch3d(cam, in_ndc=in_ndc)
    back = from_pytorch3d(**p3d, in_ndc=in_ndc)
    torch.testing.assert_close(back.K, cam.K, rtol=1e-13, atol=1e-9)
    points = torch.rand(8, 3, generator=g, dtype=torch.float64) - 0.5
    ref = _p3d_pixels(points, p3d["R"], p3d["T"], p3d["focal_length"], p3d["principal_point"],
                      (height, width), in_ndc)
    torch.testing.assert_close(cam.project(points)[0], ref, rtol=1e-12, atol=1e-7)


@pytest.mark.parametrize("in_ndc", [True, False])
def test_orthographic_to_pytorch3d(in_ndc, generator):
    omega = torch.randn(2, 3, generator=generator, dtype=torch.float64)
    T = se3_from_rt(so3_exp(omega), torch.tensor([[0.1, 0.2, 5.0]] * 2, dtype=torch.float64))
    K = torch.tensor([[12.0, 0, 37.3], [0, 11.0, 26.1], [0, 0, 1]], dtype=torch.float64)
    cam = OrthographicCamera(K=K, cam_from_world=T, height=48, width=80)
    p3d = to_pytorch3d(cam, in_ndc=in_ndc)
    points = torch.rand(10, 3, generator=generator, dtype=torch.float64) - 0.5
    ref = _p3d_pixels(points, p3d["R"], p3d["T"], p3d["focal_length"], p3d["principal_point"],
                      (48, 80), in_ndc, orthographic=True)
    torch.testing.assert_close(cam.project(points)[0], ref, rtol=0, atol=1e-9)
    back = from_pytorch3d(**p3d, in_ndc=in_ndc, orthographic=True)
    assert isinstance(back, OrthographicCamera)
    torch.testing.assert_close(back.K, cam.K, rtol=0, atol=1e-12)
