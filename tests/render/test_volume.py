import math

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.render.volume import composite, render_rays, sample_along_rays


def _slab_field(z0, z1, sigma, color):
    """Density ``sigma`` and constant colour for z in [z0, z1], empty elsewhere."""
    def field(points, directions):
        inside = (points[..., 2] >= z0) & (points[..., 2] <= z1)
        density = torch.where(inside, torch.full_like(points[..., 2], sigma),
                              torch.zeros_like(points[..., 2]))
        rgb = torch.tensor(color, dtype=points.dtype).expand(*points.shape[:-1], 3)
        return rgb, density
    return field


def test_render_rays_matches_hand_computed_quadrature(dtype):
    # 4 bins of width 1 on [0, 4]; centres 0.5, 1.5, 2.5, 3.5. Density 2 only in bin 2.
    field = _slab_field(2.0, 3.0, 2.0, [0.2, 0.4, 0.6])
    o = torch.zeros(1, 3, dtype=dtype)
    d = torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype)
    out = render_rays(field, o, d, near=0.0, far=4.0, num_samples=4, stratified=False,
                      background=1.0)
    alpha = 1 - math.exp(-2.0)
    torch.testing.assert_close(out.weights[0], torch.tensor([0, 0, alpha, 0], dtype=dtype))
    torch.testing.assert_close(out.opacity[0], torch.tensor(alpha, dtype=dtype))
    expected = alpha * torch.tensor([0.2, 0.4, 0.6], dtype=dtype) + (1 - alpha)
    torch.testing.assert_close(out.color[0], expected)
    torch.testing.assert_close(out.depth[0], torch.tensor(2.5 * alpha, dtype=dtype))


def test_composite_transmittance_two_bins():
    t = torch.tensor([[0.5, 1.5]])
    density = torch.tensor([[1.0, 3.0]])
    rgb = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]])
    out = composite(rgb, density, t, 0.0, 2.0, None)
    a0, a1 = 1 - math.exp(-1.0), 1 - math.exp(-3.0)
    torch.testing.assert_close(out.weights, torch.tensor([[a0, (1 - a0) * a1]]))
    torch.testing.assert_close(out.color, torch.tensor([[a0, (1 - a0) * a1, 0.0]]))


def test_stratified_samples_stay_in_their_bins():
    g = torch.Generator().manual_seed(0)
    t = sample_along_rays((100,), 2.0, 6.0, 8, stratified=True, dtype=torch.float64,
                          device=torch.device("cpu"), generator=g)
    bins = ((t - 2.0) / 0.5).floor()
    assert torch.equal(bins, torch.arange(8, dtype=torch.float64).expand(100, 8))


def test_importance_samples_are_sorted_and_concentrate_on_the_surface():
    field = _slab_field(3.0, 3.5, 50.0, [1.0, 1.0, 1.0])
    g = torch.Generator().manual_seed(0)
    o, d = torch.zeros(16, 3), torch.tensor([[0.0, 0.0, 1.0]]).expand(16, 3)
    out = render_rays(field, o, d, near=2.0, far=6.0, num_samples=16, importance_samples=32,
                      generator=g)
    assert out.t.shape == (16, 48) and torch.all(out.t[:, 1:] >= out.t[:, :-1])
    fine = ((out.t > 2.75) & (out.t < 3.75)).sum(-1)
    assert torch.all(fine >= 20)


def test_render_rays_gradients_reach_origins():
    field = _slab_field(2.0, 3.0, 2.0, [0.2, 0.4, 0.6])

    def smooth(points, directions):
        rgb, _ = field(points, directions)
        return rgb, torch.exp(-(points[..., 2] - 2.5).square() * 4) * 3
    o = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    d = torch.tensor([[0.0, 0.0, 1.0]] * 2, dtype=torch.float64)
    out = render_rays(smooth, o, d, near=0.0, far=4.0, num_samples=64, stratified=False)
    out.depth.sum().backward()
    assert torch.all(torch.isfinite(o.grad)) and o.grad[:, 2].abs().min() > 0


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(near=3.0, far=2.0), ValueError, "near < far"),
    (dict(num_samples=0), ValueError, "num_samples"),
])
def test_render_rays_rejects_bad_ranges(kwargs, err, match):
    args = dict(near=2.0, far=6.0, num_samples=4) | kwargs
    with pytest.raises(err, match=match):
        render_rays(_slab_field(0, 1, 1, [1, 1, 1]), torch.zeros(1, 3), torch.ones(1, 3), **args)


def test_render_rays_rejects_mismatched_rays():
    with pytest.raises(ShapeError, match="same shape"):
        render_rays(_slab_field(0, 1, 1, [1, 1, 1]), torch.zeros(2, 3), torch.ones(1, 3),
                    near=0.0, far=1.0, num_samples=2)


def test_given_uniform_numbers_reproduce_the_generator_draws():
    # Pre-drawn numbers in render_rays' order give the same rendering as drawing inside.
    field = lambda p, d: (torch.sigmoid(p), 2.0 * torch.exp(-p.square().sum(-1)))  # noqa: E731
    origins = torch.tensor([[0.0, 0.0, -3.0]]).repeat(5, 1).double()
    dirs = torch.nn.functional.normalize(torch.randn(5, 3, dtype=torch.float64) * 0.1
                                         + torch.tensor([0.0, 0.0, 1.0]), dim=-1)
    kw = dict(near=1.0, far=5.0, num_samples=8, importance_samples=4)
    a = render_rays(field, origins, dirs, generator=torch.Generator().manual_seed(1), **kw)
    g = torch.Generator().manual_seed(1)
    strat = torch.rand(5, 8, dtype=torch.float64, generator=g)
    imp = torch.rand(5, 4, dtype=torch.float64, generator=g)
    b = render_rays(field, origins, dirs, stratified_uniform=strat, importance_uniform=imp, **kw)
    assert torch.equal(a.t, b.t) and torch.equal(a.color, b.color)
    with pytest.raises(ShapeError, match="uniform has shape"):
        render_rays(field, origins, dirs, stratified_uniform=strat[:, :3], **kw)
    with pytest.raises(ShapeError, match="importance_uniform has shape"):
        render_rays(field, origins, dirs, stratified_uniform=strat, importance_uniform=imp[:2],
                    **kw)


# ---------------------------------------------------------------- disparity spacing (LLFF)


def _wall(z0: float, color=(0.2, 0.5, 0.8)):
    """An opaque wall at depth z0 (world z) of one colour."""
    c = torch.tensor(color)

    def field(p, d):
        density = torch.where(p[..., 2] > z0, torch.full_like(p[..., 2], 1e4),
                              torch.zeros_like(p[..., 2]))
        return c.to(p.dtype).expand(*p.shape[:-1], 3), density

    return field


@pytest.mark.parametrize("far", [10.0, float("inf")])
def test_disparity_spacing_sees_a_wall_at_its_depth(far):
    o = torch.zeros(4, 3, dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, 1.0]] * 4, dtype=torch.float64)
    out = render_rays(_wall(3.0), o, d, near=1.0, far=far, num_samples=256, stratified=False,
                      background=0.0, spacing="disparity")
    torch.testing.assert_close(out.color, torch.tensor([[0.2, 0.5, 0.8]] * 4, dtype=torch.float64))
    # bin centres are uniform in disparity: the first sample beyond the wall is within one
    # disparity bin of 1/3
    bin_disparity = (1.0 - 1.0 / far) / 256
    assert abs(1.0 / out.depth[0].item() - 1.0 / 3.0) < bin_disparity
    assert bool((out.t[..., 1:] > out.t[..., :-1]).all())  # distances increase


def test_disparity_spacing_empty_field_shows_the_background():
    o, d = torch.zeros(2, 3), torch.tensor([[0.0, 0.6, 0.8]] * 2)
    empty = lambda p, dirs: (torch.zeros_like(p), torch.zeros(p.shape[:-1]))
    out = render_rays(empty, o, d, near=1.0, far=float("inf"), num_samples=16, stratified=True,
                      background=0.25, spacing="disparity", generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(out.color, torch.full((2, 3), 0.25))
    assert bool(torch.isfinite(out.t).all())


def test_disparity_spacing_float32_samples_at_the_far_end_stay_finite():
    """Stratified draws that round s to 1 in float32 must not reach depth inf (NaN gradients)."""
    o = torch.zeros(3, 3, requires_grad=True)
    d = torch.tensor([[0.1, 0.0, 1.0]] * 3)
    d = (d / d.norm(dim=-1, keepdim=True)).requires_grad_()
    u = torch.full((3, 8), 1.0 - 2.0 ** -24)  # the largest float32 below 1
    field = lambda p, dirs: (torch.sigmoid(p), (p[..., 0] / p[..., 2]).square())
    out = render_rays(field, o, d, near=1.0, far=float("inf"), num_samples=8, stratified=True,
                      stratified_uniform=u, spacing="disparity")
    (out.color.sum() + out.depth.sum()).backward()
    assert bool(torch.isfinite(out.t).all()) and bool(torch.isfinite(d.grad).all())
    assert bool(torch.isfinite(o.grad).all())


def test_disparity_gradcheck():
    o = torch.tensor([[0.05, -0.02, 0.0]], dtype=torch.float64, requires_grad=True)
    d = torch.tensor([[0.1, -0.05, 1.0]], dtype=torch.float64)
    d = (d / d.norm()).requires_grad_()
    field = lambda p, dirs: (torch.sigmoid(p), 3.0 * torch.exp(-(p[..., 2] - 2.0).square()))

    def f(o_, d_):
        return render_rays(field, o_, d_, near=1.0, far=float("inf"), num_samples=32,
                           stratified=False, spacing="disparity").color

    assert torch.autograd.gradcheck(f, (o, d))


@pytest.mark.parametrize("kwargs, match", [
    (dict(near=1.0, far=float("inf")), "far finite with linear"),
    (dict(near=0.0, far=2.0, spacing="disparity"), "needs near > 0"),
    (dict(near=1.0, far=2.0, spacing="log"), "spacing must be"),
])
def test_disparity_spacing_bad_ranges(kwargs, match):
    field = lambda p, dirs: (torch.zeros_like(p), torch.zeros(p.shape[:-1]))
    with pytest.raises(ValueError, match=match):
        render_rays(field, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]), num_samples=4,
                    **kwargs)
