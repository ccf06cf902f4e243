"""gradcheck through project / unproject / rays w.r.t. points, pose delta, intrinsics, distortion."""

from __future__ import annotations

import pytest
import torch
from torch.autograd import gradcheck

from torchcam3d.cameras import FisheyeCamera, OrthographicCamera, PinholeCamera

from ._helpers import BC5, BC8, KB4, points_in_front, random_K, random_poses

CASES = [("pinhole", None), ("pinhole", BC5), ("pinhole", BC8), ("fisheye", KB4), ("ortho", None)]


def _make(kind, dist, generator, n=2):
    K = random_K(n, generator)
    T = random_poses(n, generator)
    d = None if dist is None else torch.tensor(dist, dtype=torch.float64)
    cls = {"pinhole": PinholeCamera, "fisheye": FisheyeCamera, "ortho": OrthographicCamera}[kind]
    return cls(K=K, cam_from_world=T, height=48, width=64, distortion=d, learn_pose=True, learn_intrinsics=True, learn_distortion=d is not None), T


def _with_params(cam, fn):
    """Wrap ``fn(cam)`` as a function of the camera's learnable residuals (for gradcheck)."""
    names = [n for n, p in cam.named_parameters() if p.requires_grad]

    def f(*values):
        params = dict(zip(names, values, strict=True))
        saved = {n: getattr(cam, n) for n in names}
        try:
            for n, v in params.items():
                cam._parameters[n] = v
            return fn(cam)
        finally:
            for n, v in saved.items():
                cam._parameters[n] = v

    inputs = tuple((0.01 * torch.randn_like(p)).requires_grad_() for n, p in cam.named_parameters() if p.requires_grad)
    return f, inputs


@pytest.mark.parametrize("kind,dist", CASES)
def test_gradcheck_project_wrt_parameters(kind, dist, generator):
    cam, T = _make(kind, dist, generator)
    pts = points_in_front(T, 4, generator)
    f, inputs = _with_params(cam, lambda c: c.project(pts)[0])
    assert gradcheck(f, inputs, eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind,dist", CASES)
def test_gradcheck_project_wrt_points(kind, dist, generator):
    cam, T = _make(kind, dist, generator)
    pts = points_in_front(T, 4, generator).requires_grad_()
    assert gradcheck(lambda p: cam.project(p)[0], (pts,), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind,dist", CASES)
def test_gradcheck_unproject(kind, dist, generator):
    cam, T = _make(kind, dist, generator, n=1)
    uv = (torch.tensor([20.0, 10.0], dtype=torch.float64) + 20 * torch.rand(1, 4, 2, generator=generator, dtype=torch.float64)).requires_grad_()
    z = (1 + torch.rand(1, 4, generator=generator, dtype=torch.float64)).requires_grad_()
    assert gradcheck(lambda a, b: cam.unproject(a, b), (uv, z), eps=1e-6, atol=1e-6)
    f, inputs = _with_params(cam, lambda c: c.unproject(uv.detach(), z.detach()))
    assert gradcheck(f, inputs, eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind,dist", CASES)
def test_gradcheck_rays(kind, dist, generator):
    cam, T = _make(kind, dist, generator, n=1)
    uv = (torch.tensor([20.0, 10.0], dtype=torch.float64) + 20 * torch.rand(1, 3, 2, generator=generator, dtype=torch.float64)).requires_grad_()
    assert gradcheck(lambda a: torch.cat(cam.rays(a), -1), (uv,), eps=1e-6, atol=1e-6)
    f, inputs = _with_params(cam, lambda c: torch.cat(c.rays(uv.detach()), -1))
    assert gradcheck(f, inputs, eps=1e-6, atol=1e-6)


def test_gradcheck_on_the_optical_axis(generator):
    """theta = 0 / r = 0 exactly: series branches keep gradients exact."""
    for kind, dist in CASES:
        cam, T = _make(kind, dist, generator, n=1)
        K = cam.K[0]
        pts_cam = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64, requires_grad=True)
        assert gradcheck(cam.project_cam, (pts_cam,), eps=1e-6, atol=1e-6)
        uv = torch.stack((K[0, 2], K[1, 2]))[None].detach().clone().requires_grad_()
        assert gradcheck(lambda a, c=cam: c.rays(a)[1], (uv,), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind,dist", CASES)
def test_no_nan_behind_camera_or_at_zero_depth(kind, dist, generator):
    cam, T = _make(kind, dist, generator)
    pts_cam = torch.tensor([[0.3, -0.2, 0.0], [0.0, 0.0, 0.0], [0.1, 0.2, -1.0], [0.0, 0.0, -3.0], [1e30, 1.0, 1e-30]], dtype=torch.float64)
    pts_cam = pts_cam.expand(2, -1, -1).clone().requires_grad_()
    pixels, valid = cam.project_cam(pts_cam, return_valid=True)
    assert not valid[:, :4].any()
    assert torch.isfinite(pixels).all()
    pixels.sum().backward()
    assert torch.isfinite(pts_cam.grad).all()
    for p in cam.parameters():
        if p.grad is not None:
            assert torch.isfinite(p.grad).all()


@pytest.mark.parametrize("batch", [(), (1,), (3, 1, 2, 1)])
def test_functional_projection_broadcasts_over_batch_shapes(batch, generator):
    from torchcam3d.cameras.projection import fisheye_project, pinhole_project

    pts = torch.cat((0.3 * torch.randn(*batch, 2, generator=generator, dtype=torch.float64), 2 + torch.rand(*batch, 1, generator=generator, dtype=torch.float64)), -1)
    pts.requires_grad_()
    intr = torch.tensor([100.0, 90.0, 30.0, 20.0], dtype=torch.float64, requires_grad=True)
    k = torch.tensor(BC8, dtype=torch.float64, requires_grad=True)
    assert pinhole_project(pts, intr, k)[0].shape == (*batch, 2)
    assert gradcheck(lambda p, i, c: pinhole_project(p, i, c)[0], (pts, intr, k), eps=1e-6, atol=1e-6)
    kb = torch.tensor(KB4, dtype=torch.float64, requires_grad=True)
    assert gradcheck(lambda p, i, c: fisheye_project(p, i, c)[0], (pts, intr, kb), eps=1e-6, atol=1e-6)
