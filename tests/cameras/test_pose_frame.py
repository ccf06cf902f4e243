"""The two frames of the pose residual: ``pose_frame="camera"`` (left) and ``"world"`` (right)."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras import (
    FisheyeCamera,
    OrthographicCamera,
    PinholeCamera,
    compose_pose_delta,
    concat_cameras,
)
from torchcam3d.lie import se3_adjoint, se3_exp
from torchcam3d.optim import bundle_adjust

from ._helpers import points_in_front, random_K, random_poses


def _camera(generator, n=3, frame="world", **kw):
    K = random_K(n, generator)
    T = random_poses(n, generator)
    cam = PinholeCamera(K=K, cam_from_world=T, height=48, width=64, pose_frame=frame, **kw)
    return cam, T


def _set_delta(cam, generator, scale=0.3):
    with torch.no_grad():
        cam.delta.copy_(scale * torch.randn(cam.delta.shape, generator=generator,
                                            dtype=cam.delta.dtype))
    return cam.delta.detach().clone()


@pytest.mark.parametrize("cls", [PinholeCamera, OrthographicCamera, FisheyeCamera])
def test_world_frame_multiplies_on_the_right(generator, cls):
    K = random_K(2, generator)
    T = random_poses(2, generator)
    dist = torch.tensor([0.1, -0.02, 0.003, 0.0], dtype=torch.float64) if cls is FisheyeCamera \
        else None
    cam = cls(K=K, cam_from_world=T, height=48, width=64, distortion=dist, pose_frame="world",
              learn_pose=True)
    assert torch.equal(cam.cam_from_world, T)  # a fresh module reproduces its inputs
    d = _set_delta(cam, generator)
    assert torch.equal(cam.cam_from_world, T @ se3_exp(d))
    left = cls(K=K, cam_from_world=T, height=48, width=64, distortion=dist)
    with torch.no_grad():
        left.delta.copy_(d)
    assert torch.equal(left.cam_from_world, se3_exp(d) @ T)
    assert not torch.allclose(left.cam_from_world, cam.cam_from_world)


def test_both_frames_reach_the_same_cameras(generator):
    # T exp(d_w) = exp(Ad_T d_w) T: the world-frame residual d_w is the camera-frame Ad_T d_w
    cam_w, T = _camera(generator)
    d_w = _set_delta(cam_w, generator)
    cam_c = PinholeCamera(K=cam_w.K.detach(), cam_from_world=T, height=48, width=64)
    with torch.no_grad():
        cam_c.delta.copy_((se3_adjoint(T) @ d_w.unsqueeze(-1)).squeeze(-1))
    torch.testing.assert_close(cam_c.cam_from_world, cam_w.cam_from_world, atol=1e-12, rtol=0)
    pts = points_in_front(T, 20, generator)
    torch.testing.assert_close(cam_c.project(pts)[0], cam_w.project(pts)[0], atol=1e-9, rtol=0)


def test_world_frame_gradcheck(generator):
    cam, T = _camera(generator, n=2, learn_pose=True)
    _set_delta(cam, generator, 0.1)
    pts = points_in_front(T, 5, generator)

    def f(delta):
        return compose_pose_delta(cam.init_cam_from_world, delta, "world")[:, :3] @ torch.cat(
            (pts, torch.ones_like(pts[..., :1])), -1).transpose(-1, -2)

    d = cam.delta.detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(f, (d,))
    assert torch.autograd.gradcheck(f, (torch.zeros_like(d).requires_grad_(),))


def test_jacobian_of_the_world_residual_is_the_left_one_times_the_adjoint(generator):
    cam, T = _camera(generator, n=2, learn_pose=True)
    pts = points_in_front(T, 4, generator)
    J = cam.project_jacobians(pts)  # w.r.t. the left perturbation
    want = J.d_pose @ se3_adjoint(T)[:, None]  # (N, P, 2, 6)

    def pixels(delta):
        return PinholeCamera(K=cam.K.detach(), cam_from_world=T @ se3_exp(delta), height=48,
                             width=64).project(pts)[0]

    auto = torch.autograd.functional.jacobian(pixels, torch.zeros(2, 6, dtype=torch.float64))
    auto = torch.stack([auto[n, :, :, n] for n in range(2)])  # (N, P, 2, 6)
    torch.testing.assert_close(auto, want, atol=1e-8, rtol=1e-8)


def test_pose_frame_survives_indexing_detach_concat_and_state_dict(generator):
    cam, T = _camera(generator, learn_pose=True)
    _set_delta(cam, generator)
    T_now = cam.cam_from_world.detach()
    for other, rows in ((cam[1:], [1, 2]), (cam[0], [0]), (cam.detach(), [0, 1, 2]),
                        (concat_cameras([cam[:1], cam[1:]]), [0, 1, 2])):
        assert other.pose_frame == "world"
        torch.testing.assert_close(other.cam_from_world, T_now[rows], atol=1e-12, rtol=0)
    state = cam.state_dict()
    fresh, _ = _camera(generator, learn_pose=True)
    fresh.load_state_dict(state)
    assert torch.equal(fresh.cam_from_world, cam.cam_from_world)
    assert "pose_frame=world" in repr(cam)
    assert "pose_frame" not in repr(PinholeCamera(K=cam.K.detach(), height=48, width=64))


def test_state_dict_of_the_other_frame_is_rejected(generator):
    cam, _ = _camera(generator)
    left = PinholeCamera(K=cam.K.detach(), cam_from_world=cam.cam_from_world.detach(),
                         height=48, width=64)
    with pytest.raises(ValueError, match="pose_frame"):
        left.load_state_dict(cam.state_dict())


def test_state_dict_without_pose_frame_loads_as_camera_frame(generator):
    # state dicts written before pose_frame existed carry no such key
    cam, _ = _camera(generator, frame="camera")
    state = cam.state_dict()
    key = next(k for k in state if k.endswith("_extra_state"))
    del state[key]["pose_frame"]
    cam.load_state_dict(state)
    world, _ = _camera(generator)
    with pytest.raises(ValueError, match="pose_frame"):
        world.load_state_dict(state)


def test_concat_rejects_mixed_frames(generator):
    cam, T = _camera(generator)
    left = PinholeCamera(K=cam.K.detach(), cam_from_world=T, height=48, width=64)
    with pytest.raises(ValueError, match="pose_frame"):
        concat_cameras([cam, left])


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_compose_pose_delta_rejects_bad_shapes(frame):
    with pytest.raises(ShapeError, match="init_cam_from_world"):
        compose_pose_delta(torch.eye(3), torch.zeros(6), frame)
    with pytest.raises(ShapeError, match=r"\(\.\.\., 6\)"):
        compose_pose_delta(torch.eye(4), torch.zeros(5), frame)


@pytest.mark.parametrize("bad", ["left", "", None])
def test_unknown_pose_frame_raises(generator, bad):
    with pytest.raises(ValueError, match="pose_frame must be 'camera' or 'world'"):
        _camera(generator, frame=bad)
    with pytest.raises(ValueError, match="frame must be 'camera' or 'world'"):
        compose_pose_delta(torch.eye(4), torch.zeros(6), bad)


def test_bundle_adjust_keeps_the_pose_frame(generator):
    cam, T = _camera(generator, n=2)
    pts = points_in_front(T, 30, generator)[0]  # (P, 3), in front of both cameras
    pixels = cam.project(pts)[0].detach()  # (N, P, 2)
    ci = torch.arange(2).repeat_interleave(30)
    pi = torch.arange(30).repeat(2)
    result = bundle_adjust(cam, pts, ci, pi, pixels.reshape(-1, 2), max_iterations=2)
    assert result.cameras.pose_frame == "world"
    torch.testing.assert_close(result.cameras.cam_from_world, T, atol=1e-9, rtol=0)


@pytest.mark.parametrize("frame", ["camera", "world"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_zero_delta_without_gradient_is_the_initial_pose_bit_for_bit(generator, frame, dtype):
    """The shortcut for a zero residual (no se3_exp) gives what the product gives, returns a
    copy, and is not taken when the residual needs a gradient or is not zero."""
    T0 = random_poses(3, generator, dtype)
    zero = torch.zeros(3, 6, dtype=dtype)
    full = T0 @ se3_exp(zero) if frame == "world" else se3_exp(zero) @ T0
    with torch.no_grad():
        short = compose_pose_delta(T0, zero, frame)
    assert torch.equal(short, full) and short.data_ptr() != T0.data_ptr()
    learnable = zero.clone().requires_grad_()
    out = compose_pose_delta(T0, learnable, frame)
    assert out.requires_grad and torch.equal(out.detach(), full)
    out.sum().backward()
    assert learnable.grad is not None and bool(learnable.grad.abs().sum() > 0)
    small = torch.zeros(3, 6, dtype=dtype)
    small[1, 4] = 1e-3
    with torch.no_grad():
        moved = compose_pose_delta(T0, small, frame)
    assert bool((moved[1] != T0[1]).any())
