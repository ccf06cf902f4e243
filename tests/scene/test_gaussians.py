"""GaussianCloud: shapes, constraints, initialisation, rendering gradients; visual hull."""

from __future__ import annotations

import pytest
import torch

from torchcam3d._checks import ShapeError
from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import quaternion_to_matrix
from torchcam3d.scene.gaussians import GaussianCloud, carve_visual_hull, foreground_masks


def _cloud(p=6, dtype=torch.float64, generator=None):
    g = generator or torch.Generator().manual_seed(0)
    means = 0.3 * torch.randn(p, 3, generator=g, dtype=dtype)
    scales = 0.05 + 0.1 * torch.rand(p, 3, generator=g, dtype=dtype)
    colors = torch.rand(p, 3, generator=g, dtype=dtype).clamp(0.05, 0.95)
    opac = torch.rand(p, generator=g, dtype=dtype).clamp(0.05, 0.95)
    rot = torch.randn(p, 4, generator=g, dtype=dtype)
    return GaussianCloud(means, scales, colors, opac, rot), (means, scales, colors, opac, rot)


def _camera(dtype=torch.float64, size=12):
    return PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=30.0,
                                 height=size, width=size).to(dtype)


def test_parameters_reproduce_inputs(dtype):
    cloud, (means, scales, colors, opac, rot) = _cloud(dtype=dtype)
    tol = dict(rtol=1e-5, atol=1e-6)
    assert len(cloud) == 6
    torch.testing.assert_close(cloud.means.detach(), means)
    torch.testing.assert_close(cloud.scales.detach(), scales, **tol)
    torch.testing.assert_close(cloud.colors.detach(), colors, **tol)
    torch.testing.assert_close(cloud.opacities.detach(), opac, **tol)
    R = quaternion_to_matrix(cloud.rotations.detach())
    R0 = quaternion_to_matrix(rot / rot.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(R, R0, **tol)
    assert all(p.dtype == dtype for p in cloud.parameters())


def test_constraints_hold_for_any_raw_values(generator):
    cloud, _ = _cloud()
    with torch.no_grad():
        for p in cloud.parameters():
            p.copy_(30 * torch.randn(p.shape, generator=generator, dtype=p.dtype))
    assert bool((cloud.scales > 0).all())
    assert bool(((cloud.opacities >= 0) & (cloud.opacities <= 1)).all())
    assert bool(((cloud.colors >= 0) & (cloud.colors <= 1)).all())
    torch.testing.assert_close(cloud.rotations.norm(dim=-1), torch.ones(6, dtype=torch.float64))


def test_scalar_scale_and_opacity_broadcast():
    cloud = GaussianCloud(torch.zeros(4, 3), 0.2, torch.full((4, 3), 0.5), 0.25)
    torch.testing.assert_close(cloud.scales, torch.full((4, 3), 0.2))
    torch.testing.assert_close(cloud.opacities, torch.full((4,), 0.25))
    torch.testing.assert_close(cloud.rotations, torch.tensor([[1.0, 0, 0, 0]]).expand(4, 4))


def test_random_init_in_bounds(generator):
    cloud = GaussianCloud.random(500, (-0.5, 1.5), scale=0.1, opacity=0.2, generator=generator)
    m = cloud.means.detach()
    assert m.shape == (500, 3)
    assert bool((m >= -0.5).all() and (m <= 1.5).all())
    assert float(m.std()) > 0.4  # spread over the box, not collapsed
    torch.testing.assert_close(cloud.opacities.detach(), torch.full((500,), 0.2))


def test_from_points_jitter_bounded(generator):
    pts = torch.randn(50, 3, generator=generator)
    cloud = GaussianCloud.from_points(pts, torch.rand(50, 3, generator=generator), scale=0.1,
                                      jitter=0.05, generator=generator)
    d = (cloud.means.detach() - pts).abs()
    assert float(d.max()) <= 0.05 and float(d.max()) > 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(means=torch.zeros(4, 2)), "means must have shape"),
    (dict(colors=torch.zeros(3, 3)), "colors must have shape"),
    (dict(scales=torch.ones(4, 2)), "scales must have shape"),
    (dict(opacities=torch.ones(5)), "opacities must have shape"),
    (dict(rotations=torch.ones(4, 3)), "rotations must have shape"),
])
def test_shape_errors(kwargs, match):
    args = dict(means=torch.zeros(4, 3), scales=0.1, colors=torch.full((4, 3), 0.5),
                opacities=0.5, rotations=None)
    args.update(kwargs)
    with pytest.raises(ShapeError, match=match):
        GaussianCloud(**args)


@pytest.mark.parametrize("kwargs, match", [
    (dict(scales=-0.1), "scales"),
    (dict(means=torch.tensor([[0.0, float("nan"), 0]]).expand(4, 3)), "means"),
    (dict(rotations=torch.zeros(4, 4)), "non-zero"),
])
def test_value_errors(kwargs, match):
    args = dict(means=torch.zeros(4, 3), scales=0.1, colors=torch.full((4, 3), 0.5),
                opacities=0.5, rotations=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        GaussianCloud(**args)


def test_random_validation():
    with pytest.raises(ValueError, match="num must be"):
        GaussianCloud.random(0, (0.0, 1.0), scale=0.1)
    with pytest.raises(ValueError, match="lo < hi"):
        GaussianCloud.random(3, (1.0, 1.0), scale=0.1)
    with pytest.raises(ShapeError, match="points must have shape"):
        GaussianCloud.from_points(torch.zeros(3, 2), torch.zeros(3, 3), scale=0.1)


def test_render_matches_render_points():
    from torchcam3d.render import render_points

    cloud, _ = _cloud()
    cam = _camera()
    out = cloud(cam, background=1.0)
    ref = render_points(cam, cloud.means, cloud.colors, scales=cloud.scales,
                        rotations=cloud.rotations, opacities=cloud.opacities, background=1.0)
    torch.testing.assert_close(out.image, ref.image)
    assert out.image.shape == (1, 3, 12, 12)


def test_gradcheck_raw_parameters_through_renderer():
    """The parametrisation (exp, sigmoid, quaternion normalisation) has correct gradients."""
    cloud, _ = _cloud(p=3)
    cam = _camera(size=8)
    names = [n for n, _ in cloud.named_parameters()]

    def f(*params):
        state = dict(zip(names, params, strict=True))
        return torch.func.functional_call(cloud, state, (cam,), {"background": 0.5}).image

    params = tuple(p.detach().clone().requires_grad_() for p in cloud.parameters())
    assert torch.autograd.gradcheck(f, params, eps=1e-6, atol=1e-5)


def test_foreground_masks():
    img = torch.ones(2, 3, 4, 5)
    img[0, 1, 2, 3] = 0.5
    m = foreground_masks(img, 1.0)
    assert m.shape == (2, 4, 5) and int(m.sum()) == 1 and bool(m[0, 2, 3])
    with pytest.raises(ShapeError, match="images must have shape"):
        foreground_masks(torch.ones(3, 4, 5))


def test_visual_hull_of_a_sphere_from_rendered_masks():
    """Carving the masks of a rendered ball recovers points inside (and near) the ball."""
    cams = [PinholeCamera.look_at(eye, [0.0, 0, 0], up, fov=40.0, height=24, width=24)
            for eye, up in (([0.0, 0, -3], [0.0, -1, 0]), ([3.0, 0, 0], [0.0, -1, 0]),
                            ([0.0, -3, 0], [0.0, 0, 1]))]
    K = torch.stack([c.K[0] for c in cams])
    T = torch.stack([c.cam_from_world[0] for c in cams])
    cam = PinholeCamera(K=K, cam_from_world=T, height=24, width=24)
    _, direction = cam.rays()
    origin = cam.centers[:, None, None, :]
    # ray-sphere (radius 0.5) hit test per pixel
    b = (origin * direction).sum(-1)
    c = origin.square().sum(-1) - 0.25
    masks = b * b - c > 0
    images = torch.where(masks[:, None], 0.2, 1.0).expand(3, 3, 24, 24).clone()
    points, colors = carve_visual_hull(cam, masks, images, bounds=(-1.0, 1.0), resolution=20)
    r = points.norm(dim=-1)
    assert float(r.max()) < 0.5 * 1.6  # a hull of three views is larger than the ball
    assert points.shape[0] > 100
    torch.testing.assert_close(colors, torch.full_like(colors, 0.2))
    inside = torch.tensor([[0.0, 0, 0]])
    assert bool((points - inside).norm(dim=-1).min() < 0.1)


def test_visual_hull_validation():
    cam = _camera(size=8)
    masks = torch.ones(1, 8, 8, dtype=torch.bool)
    with pytest.raises(ShapeError, match="masks must have shape"):
        carve_visual_hull(cam, masks[:, :4], torch.ones(1, 3, 8, 8), bounds=(-1.0, 1.0),
                          resolution=4)
    with pytest.raises(ValueError, match="min_fraction"):
        carve_visual_hull(cam, masks, torch.ones(1, 3, 8, 8), bounds=(-1.0, 1.0),
                          resolution=4, min_fraction=0.0)
    with pytest.raises(ValueError, match="kept no voxel"):
        carve_visual_hull(cam, ~masks, torch.ones(1, 3, 8, 8), bounds=(-1.0, 1.0),
                          resolution=4)


def test_split_doubles_and_keeps_attributes(generator):
    cloud, _ = _cloud(p=200)
    child = cloud.split(generator, shrink=2.0)
    assert len(child) == 400
    torch.testing.assert_close(child.scales[:200], cloud.scales / 2)
    torch.testing.assert_close(child.colors[200:], cloud.colors)
    torch.testing.assert_close(child.opacity_logits[:200], cloud.opacity_logits)
    # children are drawn from the parent's Gaussian: offsets in the parent frame ~ N(0, s^2)
    R = quaternion_to_matrix(cloud.rotations).detach()
    for half in (child.means[:200], child.means[200:]):
        local = ((half - cloud.means).unsqueeze(-2) @ R).squeeze(-2) / cloud.scales
        assert abs(float(local.detach().std()) - 1.0) < 0.15
    with pytest.raises(ValueError, match="shrink"):
        cloud.split(shrink=0.0)


def test_from_state_dict_round_trip():
    cloud, _ = _cloud(p=7)
    copy = GaussianCloud.from_state_dict(cloud.state_dict())
    for (n, a), (_, b) in zip(cloud.named_parameters(), copy.named_parameters(), strict=True):
        torch.testing.assert_close(a, b, msg=n)
