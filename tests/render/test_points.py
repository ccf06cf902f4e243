"""render_points: EWA projection, compositing against the reference, gradients, edge cases."""

from __future__ import annotations

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.cameras import PinholeCamera
from torchcam3d.render import (
    ProjectedGaussians,
    _points_composite,
    project_gaussians,
    render_points,
)
from torchcam3d.render._reference import composite_gaussians_reference
from torchcam3d.render.points import _rasterize_gaussians

H, W = 7, 8


def _splats(dtype, n=1, p=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    m = torch.rand(n, p, 2, generator=g, dtype=dtype) * torch.tensor([W, H], dtype=dtype)
    A = torch.randn(n, p, 2, 2, generator=g, dtype=dtype)
    cov = A @ A.transpose(-1, -2) + 0.8 * torch.eye(2, dtype=dtype)
    inv = torch.linalg.inv(cov)
    conics = torch.stack((inv[..., 0, 0], inv[..., 0, 1], inv[..., 1, 1]), -1)
    depth = torch.rand(n, p, generator=g, dtype=dtype) + 1
    valid = torch.ones(n, p, dtype=torch.bool)
    valid[0, 1] = False
    ext = 3 * torch.stack((cov[..., 0, 0], cov[..., 1, 1]), -1).sqrt()
    radii = torch.where(valid[..., None], ext, 0.0)
    colors = torch.rand(n, p, 3, generator=g, dtype=dtype)
    opac = torch.rand(n, p, generator=g, dtype=dtype) * 0.9 + 0.1
    leaves = [t.requires_grad_() for t in (m, conics, depth, colors, opac)]
    return leaves, valid, radii


@pytest.mark.parametrize(("chunk", "p", "n", "threshold", "max_alpha", "slab"), [
    (1 << 22, 5, 1, 1 / 255, 0.99, 32),
    (9, 5, 1, 1 / 255, 0.99, 32),  # one tile per step
    (300, 24, 2, 1 / 255, 0.99, 32),  # two cameras, lists of different lengths
    (1 << 22, 12, 1, 1 / 255, 0.5, 32),  # clamped alphas pass no gradient
    (1 << 22, 12, 1, 0.0, 0.99, 32),  # no threshold: zero opacities count as kept
    (70, 16, 2, 1 / 255, 0.99, 4),  # lists in several slabs, one tile per step, two cameras
    (1 << 22, 12, 1, 1 / 255, 0.5, 4),  # several slabs with clamped alphas
])
def test_compositing_matches_reference(dtype, chunk, p, n, threshold, max_alpha, slab,
                                       monkeypatch):
    monkeypatch.setattr(_points_composite, "SLAB", slab)
    (m, con, dep, col, op), valid, radii = _splats(dtype, n=n, p=p)
    if threshold == 0:
        with torch.no_grad():
            op[0, :3] = 0.0
    proj = ProjectedGaussians(m, con, radii, dep, valid)
    fast = _rasterize_gaussians(proj, col, op, H, W, 0.25, threshold, max_alpha, chunk)
    ref = composite_gaussians_reference(m, con, dep, valid, col, op, height=H, width=W,
                                        background=0.25, alpha_threshold=threshold,
                                        max_alpha=max_alpha)
    tol = 1e-5 if dtype == torch.float64 else 1e-4
    for a, b in zip(fast, ref, strict=True):
        assert torch.allclose(a, b, atol=tol, rtol=tol)
    assert float(ref[1].detach().max()) > min(0.5, max_alpha)
    g = torch.Generator().manual_seed(2)
    cot = [torch.randn(r.shape, generator=g, dtype=dtype) for r in ref]
    leaves = (m, con, dep, col, op)
    ga = torch.autograd.grad(sum((a * c).sum() for a, c in zip(fast, cot, strict=True)), leaves)
    gb = torch.autograd.grad(sum((b * c).sum() for b, c in zip(ref, cot, strict=True)), leaves)
    for a, b in zip(ga, gb, strict=True):
        rel = float((a - b).abs().max() / b.abs().max())
        assert rel < (1e-4 if dtype == torch.float64 else 1e-3)


def _terminated_reference(m, con, dep, valid, col, op, t_min, background):
    """Loop reference of 3DGS's early termination: a pixel's list ends at the first splat
    that would bring its transmittance below ``t_min`` (that splat is not composited)."""
    N, P, C = col.shape
    imgs, alphas, depths = [], [], []
    for n in range(N):
        order = sorted((float(dep[n, s].detach()), s) for s in range(P) if bool(valid[n, s]))
        for i in range(H):
            for j in range(W):
                T, c, z = col.new_ones(()), col.new_zeros(C), col.new_zeros(())
                for _, s in order:
                    d = torch.stack((j + 0.5 - m[n, s, 0], i + 0.5 - m[n, s, 1]))
                    a, b, cc = con[n, s]
                    maha = a * d[0] ** 2 + 2 * b * d[0] * d[1] + cc * d[1] ** 2
                    alpha = torch.clamp(op[n, s] * torch.exp(-0.5 * maha), max=0.99)
                    if float(maha.detach()) > 9.0 or float(alpha.detach()) < 1 / 255:
                        continue
                    if float((T * (1 - alpha)).detach()) < t_min:
                        break
                    c, z, T = c + T * alpha * col[n, s], z + T * alpha * dep[n, s], T * (1 - alpha)
                imgs.append(c + T * background)
                alphas.append(1 - T)
                depths.append(z / (1 - T) if float(T.detach()) < 1 else 0 * z)
    img = torch.stack(imgs).reshape(N, H, W, C).permute(0, 3, 1, 2)
    return img, torch.stack(alphas).reshape(N, H, W), torch.stack(depths).reshape(N, H, W)


def test_early_termination_matches_reference(dtype, monkeypatch):
    monkeypatch.setattr(_points_composite, "SLAB", 4)  # several slabs
    chunk = 70  # one tile per step
    (m, con, dep, col, op), valid, radii = _splats(dtype, n=1, p=16, seed=4)
    proj = ProjectedGaussians(m, con, radii, dep, valid)
    t_min = 0.05
    fast = _rasterize_gaussians(proj, col, op, H, W, 0.25, 1 / 255, 0.99, chunk,
                                min_transmittance=t_min)
    ref = _terminated_reference(m, con, dep, valid, col, op, t_min, 0.25)
    full = _rasterize_gaussians(proj, col, op, H, W, 0.25, 1 / 255, 0.99, chunk)
    tol = 1e-5 if dtype == torch.float64 else 1e-4
    for a, b in zip(fast, ref, strict=True):
        assert torch.allclose(a, b, atol=tol, rtol=tol)
    # the lists did end early: T_final >= t_min everywhere, and some pixels changed
    assert float(ref[1].detach().max()) <= 1 - t_min + tol
    assert float((fast[1] - full[1]).detach().abs().max()) > 1e-3
    g = torch.Generator().manual_seed(5)
    cot = [torch.randn(r.shape, generator=g, dtype=dtype) for r in ref]
    leaves = (m, con, dep, col, op)
    loss = sum((a * c).sum() for a, c in zip(fast, cot, strict=True))
    ga = torch.autograd.grad(loss, leaves, retain_graph=True)
    gb = torch.autograd.grad(sum((b * c).sum() for b, c in zip(ref, cot, strict=True)), leaves)
    for a, b in zip(ga, gb, strict=True):
        assert float((a - b).abs().max() / b.abs().max()) < (1e-4 if dtype == torch.float64
                                                               else 1e-3)
    # the saved state survives a second backward through the same graph
    for a, b in zip(torch.autograd.grad(loss, leaves), ga, strict=True):
        assert torch.equal(a, b)


def test_disks_match_reference(dtype):
    (m, con, dep, col, op), valid, radii = _splats(dtype, p=12)
    proj = ProjectedGaussians(m, con, radii, dep, valid)
    fast = _rasterize_gaussians(proj, col, op, H, W, 0.25, 1 / 255, 0.99, 1 << 22, kernel="disk")
    ref = composite_gaussians_reference(m, con, dep, valid, col, op, height=H, width=W,
                                        background=0.25, kernel="disk")
    for a, b in zip(fast, ref, strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-5)
    # hard edges: alpha takes only values of the form 1 - prod(1 - opacity)
    assert float(ref[1].detach().max()) > 0.5
    g = torch.Generator().manual_seed(3)
    cot = [torch.randn(r.shape, generator=g, dtype=dtype) for r in ref]
    leaves = (m, con, dep, col, op)
    ga = torch.autograd.grad(sum((a * c).sum() for a, c in zip(fast, cot, strict=True)), leaves,
                             allow_unused=True)
    gb = torch.autograd.grad(sum((b * c).sum() for b, c in zip(ref, cot, strict=True)), leaves,
                             allow_unused=True)
    for a, b in zip(ga[2:], gb[2:], strict=True):  # depth, colours, opacities
        assert float((a - b).abs().max() / b.abs().max()) < 1e-4
    assert float(ga[0].abs().max()) == 0 and float(ga[1].abs().max()) == 0


def test_disk_kernel_covers_exactly_the_projected_disk():
    K = torch.tensor([[20.0, 0, 8.0], [0, 20.0, 8.0], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=torch.float64), height=16, width=16)
    pts = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    out = render_points(cam, pts, torch.ones(1, 1, dtype=torch.float64), radius=0.5,
                        opacities=torch.full((1,), 0.8, dtype=torch.float64), kernel="disk",
                        dilation=0.0)
    # screen radius 20 * 0.5 / 2 = 5 px around (8, 8): pixel centres within 5 px are covered
    j = torch.arange(16, dtype=torch.float64) + 0.5
    inside = (j[None, :] - 8) ** 2 + (j[:, None] - 8) ** 2 <= 25
    assert torch.equal(out.alpha[0] > 0, inside)
    assert torch.allclose(out.alpha[0][inside], torch.tensor(0.8, dtype=torch.float64))


def _cam(dtype=torch.float64, **kw):
    return PinholeCamera.look_at([0.0, 0.0, -3.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], fov=40.0,
                                 height=12, width=14, dtype=dtype, **kw)


def test_ewa_covariance_uses_the_projection_jacobian():
    cam = _cam(distortion=torch.tensor([0.1, -0.05, 0.01, 0.02, 0.0], dtype=torch.float64))
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(1, 4, 3, generator=g, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 3.0], dtype=torch.float64)
    A = torch.randn(1, 4, 3, 3, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2)
    proj = project_gaussians(cam, pts, cov, znear=0.01, dilation=0.3)
    for i in range(4):
        J = torch.autograd.functional.jacobian(lambda x: cam.project_cam(x[None, None])[0, 0], pts[0, i])
        c2 = J @ cov[0, i] @ J.T + 0.3 * torch.eye(2, dtype=torch.float64)
        inv = torch.linalg.inv(c2)
        assert torch.allclose(proj.conics[0, i], torch.stack((inv[0, 0], inv[0, 1], inv[1, 1])), rtol=1e-9)
        assert torch.allclose(proj.means2d[0, i], cam.project_cam(pts[:, i:i + 1])[0, 0])


def _gaussians(dtype, p=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = (torch.randn(p, 3, generator=g, dtype=dtype) * 0.4).requires_grad_()
    col = torch.rand(p, 3, generator=g, dtype=dtype).requires_grad_()
    scales = (torch.rand(p, 3, generator=g, dtype=dtype) * 0.2 + 0.1).requires_grad_()
    rot = torch.randn(p, 4, generator=g, dtype=dtype).requires_grad_()
    op = (torch.rand(p, generator=g, dtype=dtype) * 0.8 + 0.1).requires_grad_()
    return pts, col, scales, rot, op


def test_gradcheck_float64_through_projection():
    cam = _cam()
    leaves = _gaussians(torch.float64)

    def f(pts, col, scales, rot, op):
        out = render_points(cam, pts, col, scales=scales, rotations=rot, opacities=op, background=0.1)
        return out.image, out.alpha, out.depth

    assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-5, fast_mode=True)


def test_gradients_reach_camera_parameters():
    cam = _cam(learn_pose=True, learn_intrinsics=True, learn_distortion=True,
               distortion=torch.zeros(5, dtype=torch.float64))
    pts, col, *_ = _gaussians(torch.float64)
    out = render_points(cam, pts, col, radius=0.15)
    (out.image.sum() + out.depth.sum()).backward()
    for p in cam.parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all()
    assert cam.delta.grad.abs().sum() > 0 and cam.dlog_focal.grad.abs().sum() > 0


def test_points_behind_camera_are_dropped_with_finite_gradients():
    cam = _cam()
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -3.0], [0.1, 0.0, -5.0]], dtype=torch.float64,
                       requires_grad=True)  # in front, at the camera centre, behind
    col = torch.ones(3, 3, dtype=torch.float64, requires_grad=True)
    out = render_points(cam, pts, col, radius=0.2)
    only_first = render_points(cam, pts[:1], col[:1], radius=0.2)
    assert torch.allclose(out.image, only_first.image)
    (out.image.sum() + out.alpha.sum() + out.depth.sum()).backward()
    assert torch.isfinite(pts.grad).all() and torch.isfinite(col.grad).all()
    assert pts.grad[1:].abs().sum() == 0


def test_nothing_visible_gives_background_and_a_graph():
    cam = _cam()
    pts = torch.tensor([[0.0, 0.0, -5.0]], dtype=torch.float64, requires_grad=True)  # behind
    col = torch.ones(1, 3, dtype=torch.float64, requires_grad=True)
    out = render_points(cam, pts, col, radius=0.1, background=0.5)
    assert torch.equal(out.image, torch.full_like(out.image, 0.5)) and out.alpha.sum() == 0
    (out.image.sum() + out.alpha.sum()).backward()  # a training step on an empty view works
    assert col.grad is not None and col.grad.abs().sum() == 0


def test_point_exactly_on_a_pixel_centre_has_finite_gradients():
    K = torch.tensor([[10.0, 0, 5.5], [0, 10.0, 5.5], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, cam_from_world=torch.eye(4, dtype=torch.float64), height=11, width=11)
    pts = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]], dtype=torch.float64, requires_grad=True)
    out = render_points(cam, pts, torch.ones(2, 1, dtype=torch.float64), radius=0.05)
    assert float(out.alpha.detach()[0, 5, 5]) > 0.9  # the projection (5.5, 5.5) is the pixel centre
    (out.image.sum() + out.alpha.sum() + out.depth.sum()).backward()
    assert torch.isfinite(pts.grad).all()


def test_isotropic_radius_equals_scales_with_identity_rotation():
    cam = _cam()
    pts, col, *_ = _gaussians(torch.float64)
    a = render_points(cam, pts, col, radius=0.2)
    b = render_points(cam, pts, col, scales=torch.full((4, 3), 0.2, dtype=torch.float64),
                      rotations=torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64).expand(4, 4))
    for x, y in zip(a, b, strict=True):
        assert torch.allclose(x, y, atol=1e-12)


def test_validation_errors():
    cam = _cam()
    pts, col, scales, rot, op = (t.detach() for t in _gaussians(torch.float64))
    with pytest.raises(ShapeError, match="points"):
        render_points(cam, pts[:, :2], col, radius=0.1)
    with pytest.raises(ShapeError, match="colors"):
        render_points(cam, pts, col[:2], radius=0.1)
    with pytest.raises(ValueError, match="exactly one"):
        render_points(cam, pts, col)
    with pytest.raises(ValueError, match="rotations"):
        render_points(cam, pts, col, scales=scales)
    with pytest.raises(ShapeError, match="opacities"):
        render_points(cam, pts, col, radius=0.1, opacities=op[:2])
    with pytest.raises(ValueError, match="radius"):
        render_points(cam, pts, col, radius=-1.0)
    with pytest.raises(ValueError, match="non-finite"):
        render_points(cam, pts * float("nan"), col, radius=0.1)
    with pytest.raises(ValueError, match="kernel"):
        render_points(cam, pts, col, radius=0.1, kernel="square")
    with pytest.raises(ValueError, match="chunk_size"):
        render_points(cam, pts, col, radius=0.1, chunk_size=0)
    with pytest.raises(ValueError, match="min_transmittance"):
        render_points(cam, pts, col, radius=0.1, min_transmittance=1.0)
