"""``pose_pivot``: the pose residual's rotation turns about a point instead of the origin."""

from __future__ import annotations

import pytest
import torch

from torchcam3d.cameras import PinholeCamera, compose_pose_delta, concat_cameras
from torchcam3d.lie import se3_exp, se3_inverse

from ._helpers import points_in_front, random_K, random_poses


def _translation(p):
    S = torch.eye(4, dtype=torch.float64)
    S[:3, 3] = torch.as_tensor(p, dtype=torch.float64)
    return S


def _delta(generator, n, scale=0.3):
    return scale * torch.randn(n, 6, generator=generator, dtype=torch.float64)


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_pivot_conjugates_the_exponential(generator, frame):
    T = random_poses(3, generator)
    d = _delta(generator, 3)
    p = (0.3, -0.2, 2.0)
    S = _translation(p)
    E = S @ se3_exp(d) @ se3_inverse(S)
    want = T @ E if frame == "world" else E @ T
    got = compose_pose_delta(T, d, frame, p)
    torch.testing.assert_close(got, want, atol=1e-12, rtol=0)
    assert not torch.allclose(got, compose_pose_delta(T, d, frame))


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_zero_pivot_is_the_plain_residual_bit_for_bit(generator, frame):
    T = random_poses(2, generator)
    d = _delta(generator, 2)
    assert torch.equal(compose_pose_delta(T, d, frame, (0.0, 0.0, 0.0)),
                       compose_pose_delta(T, d, frame))
    assert torch.equal(compose_pose_delta(T, d, frame, None), compose_pose_delta(T, d, frame))


def test_a_pure_rotation_orbits_the_pivot(generator):
    # world frame, identity start: the camera keeps its distance to the pivot and the pivot
    # stays on its optical axis (the same pixel)
    p = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    d = torch.zeros(4, 6, dtype=torch.float64)
    d[:, 3:] = 0.2 * torch.randn(4, 3, generator=generator, dtype=torch.float64)
    T = compose_pose_delta(torch.eye(4, dtype=torch.float64).expand(4, 4, 4), d, "world", p)
    centres = -(T[:, :3, :3].transpose(1, 2) @ T[:, :3, 3:]).squeeze(-1)
    torch.testing.assert_close((centres - p).norm(dim=-1), torch.full((4,), 2.0,
                               dtype=torch.float64), atol=1e-12, rtol=0)
    pivot_cam = (T[:, :3, :3] @ p + T[:, :3, 3])
    torch.testing.assert_close(pivot_cam[:, :2], torch.zeros(4, 2, dtype=torch.float64),
                               atol=1e-12, rtol=0)
    assert float(centres.norm(dim=-1).min()) > 0.05  # the centres did move


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_pivot_gradcheck(generator, frame):
    T = random_poses(2, generator)
    pts = points_in_front(T, 5, generator)
    homog = torch.cat((pts, torch.ones_like(pts[..., :1])), -1).transpose(-1, -2)

    def f(delta):
        return compose_pose_delta(T, delta, frame, (0.1, 0.4, -1.5))[:, :3] @ homog

    d = _delta(generator, 2, 0.1).requires_grad_()
    assert torch.autograd.gradcheck(f, (d,))
    assert torch.autograd.gradcheck(f, (torch.zeros_like(d).requires_grad_(),))


def _camera(generator, pivot, n=3):
    K = random_K(n, generator)
    T = random_poses(n, generator)
    return PinholeCamera(K=K, cam_from_world=T, height=48, width=64, pose_frame="world",
                         pose_pivot=pivot, learn_pose=True)


def test_module_pivot_survives_indexing_concat_and_state_dict(generator):
    cam = _camera(generator, (0.0, 0.0, 2.0))
    with torch.no_grad():
        cam.delta.copy_(_delta(generator, 3))
    T_now = cam.cam_from_world.detach()
    torch.testing.assert_close(
        T_now, compose_pose_delta(cam.init_cam_from_world, cam.delta.detach(), "world",
                                  (0.0, 0.0, 2.0)), atol=0, rtol=0)
    for other, rows in ((cam[1:], [1, 2]), (concat_cameras([cam[:1], cam[1:]]), [0, 1, 2])):
        assert other.pose_pivot == (0.0, 0.0, 2.0)
        torch.testing.assert_close(other.cam_from_world, T_now[rows], atol=1e-12, rtol=0)
    fresh = _camera(generator, (0.0, 0.0, 2.0))
    fresh.load_state_dict(cam.state_dict())
    assert torch.equal(fresh.cam_from_world, cam.cam_from_world)
    assert "pose_pivot=[0.0, 0.0, 2.0]" in repr(cam)
    other = _camera(generator, None)
    assert "pose_pivot" not in repr(other)
    with pytest.raises(ValueError, match="pose_pivot"):
        other.load_state_dict(cam.state_dict())
    with pytest.raises(ValueError, match="pose_pivot"):
        concat_cameras([cam, other])


def test_state_dict_without_pivot_loads_as_the_origin(generator):
    cam = _camera(generator, None)
    state = cam.state_dict()
    key = next(k for k in state if k.endswith("_extra_state"))
    del state[key]["pose_pivot"]
    cam.load_state_dict(state)
    pivoted = _camera(generator, (1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="pose_pivot"):
        pivoted.load_state_dict(state)


@pytest.mark.parametrize("bad", [(0.0, 1.0), (0.0, float("nan"), 1.0), "abc", 3.0])
def test_bad_pivot_raises(generator, bad):
    with pytest.raises(ValueError, match="pose_pivot must be 3"):
        _camera(generator, bad)
    with pytest.raises(ValueError, match="pivot must be 3"):
        compose_pose_delta(torch.eye(4), torch.zeros(6), "world", bad)


@pytest.mark.parametrize("frame", ["camera", "world"])
@pytest.mark.parametrize("pivot", [(0.0, 0.0, 0.0), (0.3, -0.2, 2.0)])
def test_pose_delta_reaching_inverts_compose_pose_delta(generator, frame, pivot):
    from torchcam3d.cameras.base import _pose_delta_reaching

    T = random_poses(3, generator)
    d = _delta(generator, 3)
    target = compose_pose_delta(T, d, frame, pivot)
    torch.testing.assert_close(_pose_delta_reaching(T, target, frame, pivot), d,
                               atol=1e-10, rtol=0)
