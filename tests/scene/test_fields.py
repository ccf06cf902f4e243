import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.scene.fields import FeatureGrid, GridField, NDCField, NeuralField
from torchcam3d.scene.image_fields import ImageGridField, ImageMLP


def test_feature_grid_reproduces_linear_functions(dtype):
    # Trilinear interpolation is exact for affine functions of the coordinates.
    grid = FeatureGrid(3, [5], features=1, bounds=(-1.0, 1.0), coarse_to_fine=None).to(dtype)
    r = torch.linspace(-1, 1, 5, dtype=dtype)
    Z, Y, X = torch.meshgrid(r, r, r, indexing="ij")  # grid_sample: depth=z, height=y, width=x
    with torch.no_grad():
        grid.grids[0].copy_((2 * X + 3 * Y - Z + 0.5)[None, None])
    x = torch.rand(50, 3, dtype=dtype) * 2 - 1
    expected = 2 * x[:, 0] + 3 * x[:, 1] - x[:, 2] + 0.5
    torch.testing.assert_close(grid(x)[:, 0], expected)


def test_feature_grid_levels_follow_c2f_schedule():
    grid = FeatureGrid(2, [4, 8, 16], features=2, bounds=(-1.0, 1.0), coarse_to_fine=(0.0, 0.4))
    grid.set_progress(0.0)
    torch.testing.assert_close(grid.level_weights(), torch.tensor([1.0, 0.0, 0.0]))
    x = torch.rand(10, 2, requires_grad=True)
    feats = grid(x)
    assert torch.all(feats[:, 2:] == 0)
    feats.sum().backward()
    assert grid.grids[1].grad is None or torch.all(grid.grids[1].grad == 0)
    grid.set_progress(1.0)
    torch.testing.assert_close(grid.level_weights(), torch.ones(3))


@pytest.mark.parametrize("kwargs, match", [
    (dict(dim=4, resolutions=[4]), "dim"),
    (dict(dim=3, resolutions=[]), "resolutions"),
    (dict(dim=3, resolutions=[4], bounds=(1.0, -1.0)), "bounds"),
])
def test_feature_grid_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FeatureGrid(**kwargs)


def test_feature_grid_rejects_wrong_input():
    with pytest.raises(ShapeError, match="x must have shape"):
        FeatureGrid(3, [4])(torch.zeros(3, 2))


def test_neural_field_barf_architecture():
    field = NeuralField()
    assert len(field.layers) == 8
    assert field.layers[0].in_features == 63 and field.layers[4].in_features == 256 + 63
    assert field.layers[-1].out_features == 257
    assert field.rgb_head[0].in_features == 256 + 27
    rgb, density = field(torch.randn(4, 3), torch.nn.functional.normalize(torch.randn(4, 3)))
    assert rgb.shape == (4, 3) and density.shape == (4,) and torch.all(density >= 0)


def test_image_fields_shapes():
    assert ImageMLP().mlp[0].in_features == 34
    assert ImageGridField(resolutions=[4, 8])(torch.zeros(2, 7, 2)).shape == (2, 7, 3)


def test_grid_field_skips_empty_space_and_outside_points():
    field = GridField(resolutions=[4, 8], features=2, hidden=8, bounds=(-1.0, 1.0),
                      occupancy_resolution=4, occupancy_threshold=1e9)
    assert field.update_occupancy() == 0.0
    pts = torch.randn(20, 3)
    rgb, density = field(pts, torch.zeros_like(pts))
    assert torch.all(density == 0)
    field.occupancy.fill_(True)
    _, density = field(torch.tensor([[0.0, 0, 0], [5.0, 0, 0]]), torch.zeros(2, 3))
    assert density[0] > 0 and density[1] == 0


def test_ndc_field_maps_the_reference_frustum_onto_the_cube():
    from torchcam3d.cameras import PinholeCamera
    from torchcam3d.scene import NDCField

    fx, fy, W, H, near = 40.0, 30.0, 64, 48, 1.5
    seen = []
    inner = lambda p, d: (seen.append(p) or torch.zeros_like(p), torch.zeros(p.shape[:-1]))
    field = NDCField(type("F", (torch.nn.Module,), {"forward": lambda self, p, d: inner(p, d)})(),
                     fx, fy, W, H, near)
    K = torch.tensor([[fx, 0, W / 2], [0, fy, H / 2], [0, 0, 1]], dtype=torch.float64)
    cam = PinholeCamera(K=K, height=H, width=W)
    corners = torch.tensor([[0.0, 0.0], [W, 0.0], [0.0, H], [W, H]], dtype=torch.float64)
    o, d = (x.reshape(-1, 3) for x in cam.rays(corners))
    for depth, z_ndc in ((near, -1.0), (1e12, 1.0)):
        p = o + d * (depth / d[:, 2:])
        q = field.ndc(p)
        torch.testing.assert_close(q[:, :2].abs(), torch.ones(4, 2, dtype=torch.float64))
        torch.testing.assert_close(q[:, 2], torch.full((4,), z_ndc, dtype=torch.float64))
    behind = field.ndc(torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, 0.5]]))
    assert bool((behind.abs() >= 1e3).all())  # outside any grid: zero density
    field(torch.ones(2, 3), torch.ones(2, 3))
    assert seen and seen[-1].shape == (2, 3)
    with pytest.raises(ValueError, match="positive"):
        NDCField(torch.nn.Identity(), 0.0, fy, W, H, near)


def test_total_variation_is_the_mean_squared_neighbour_difference_per_axis_and_level():
    grid = FeatureGrid(3, [3, 4], features=2, bounds=(-1.0, 1.0)).double()
    want = 0.0
    for g in grid.grids:
        a = g.detach()[0]  # (C, D, H, W)
        for axis in (1, 2, 3):
            want += float((a.narrow(axis, 1, a.shape[axis] - 1)
                           - a.narrow(axis, 0, a.shape[axis] - 1)).square().mean())
    assert float(grid.total_variation().detach()) == pytest.approx(want, rel=1e-12)
    # a grid linear along one axis: every difference along it is the slope, 0 across
    flat = FeatureGrid(2, [5], features=1, bounds=(-1.0, 1.0)).double()
    with torch.no_grad():
        flat.grids[0].copy_(0.25 * torch.arange(5.0).reshape(1, 1, 1, 5).expand(1, 1, 5, 5))
    assert float(flat.total_variation().detach()) == pytest.approx(0.0625, rel=1e-12)


def test_total_variation_gradient_and_wrappers():
    grid = FeatureGrid(3, [3, 5], features=2, bounds=(-1.0, 1.0), coarse_to_fine=None).double()
    grid.total_variation().backward()
    for g in grid.grids:  # d/dv mean((v[i+1] - v[i])^2) written out with narrow, per axis
        v = g.detach().clone().requires_grad_()
        ref = sum((v.narrow(a, 1, v.shape[a] - 1) - v.narrow(a, 0, v.shape[a] - 1)
                   ).square().mean() for a in (2, 3, 4))
        want = torch.autograd.grad(ref, v)[0]
        torch.testing.assert_close(g.grad, want, atol=1e-15, rtol=1e-12)
        assert float(g.grad.abs().max()) > 0
    field = GridField(resolutions=[4, 8], features=2, hidden=8)
    assert torch.equal(field.total_variation(), field.grid.total_variation())
    ndc = NDCField(field, 50.0, 50.0, 64, 48, 1.0)
    assert torch.equal(ndc.total_variation(), field.total_variation())
