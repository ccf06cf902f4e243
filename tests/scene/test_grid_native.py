"""The native feature-grid kernels (torchcam3d/_csrc/feature_grid.c) are the PyTorch formulas.

``FeatureGrid`` samples its 3D levels through :func:`sample_grid3`: on the default backend a C
kernel with hand-written gradients, with ``set_backend("eager")`` ``F.grid_sample`` (border
padding, corners aligned). The kernel is compared with it in value and in both gradients,
over both precisions, both memory layouts, odd and size-1 axes, points outside the box, on
its faces and at infinity; its gradients pass gradcheck; split over threads it gives the
one-thread result.
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

import torchcam3d as tc
from torchcam3d import _native
from torchcam3d.scene import FeatureGrid, GridField, _grid_kernels
from torchcam3d.scene._grid_kernels import sample_grid3

pytestmark = [pytest.mark.skipif(_native.load("feature_grid") is None,
                                reason="native kernel unavailable (no C compiler)"),
              pytest.mark.usefixtures("native_backend")]


def _reference(grid, coords):
    f = F.grid_sample(grid, coords.view(1, 1, 1, -1, 3), mode="bilinear",
                      padding_mode="border", align_corners=True)
    return f.reshape(grid.shape[1], -1).t()


def _coords(n, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(n, 3, generator=g, dtype=dtype) * 2.6 - 1.3  # a tenth outside each face
    special = torch.tensor([[1.0, -1.0, 0.0], [-1.0, 1.0, 1.0], [0.0, 0.0, 0.0],
                            [float("inf"), 0.2, -float("inf")], [1.0, 1.0, 1.0]], dtype=dtype)
    return torch.cat((special, c))


def _values_and_grads(fn, grid, coords, grad_out):
    grid = grid.detach().requires_grad_()
    coords = coords.detach().requires_grad_()
    out = fn(grid, coords)
    gg, gc = torch.autograd.grad(out, (grid, coords), grad_out)
    return out.detach(), gg, gc


def _native_ran(monkeypatch, kernel=_grid_kernels._NativeGrid3):
    """A list that each call of the native autograd function ``kernel`` appends to."""
    calls = []
    real = kernel.apply
    monkeypatch.setattr(kernel, "apply", staticmethod(lambda *a: calls.append(1) or real(*a)))
    return calls


def _random_grid(shape, dtype, channels_last, g):
    grid = torch.randn(1, *shape, generator=g, dtype=dtype)
    return grid.contiguous(memory_format=torch.channels_last_3d) if channels_last else grid


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 2e-5), (torch.float64, 1e-12)])
@pytest.mark.parametrize("shape", [(3, 5, 6, 7), (2, 1, 4, 3), (4, 2, 2, 2), (1, 1, 1, 1)])
@pytest.mark.parametrize("channels_last", [False, True])
def test_kernel_is_grid_sample(dtype, tol, shape, channels_last, monkeypatch):
    g = torch.Generator().manual_seed(1)
    grid = _random_grid(shape, dtype, channels_last, g)
    coords = _coords(500, dtype)
    if min(shape[1:]) == 1:  # PyTorch forms inf * 0 = NaN on a size-1 axis; the kernel ignores it
        coords[3] = torch.tensor([0.7, 0.2, -0.4], dtype=dtype)
    grad_out = torch.randn(coords.shape[0], shape[0], generator=g, dtype=dtype)
    calls = _native_ran(monkeypatch)
    out, gg, gc = _values_and_grads(sample_grid3, grid, coords, grad_out)
    assert calls
    ref, rg, rc = _values_and_grads(_reference, grid, coords, grad_out)
    assert out.shape == ref.shape and out.dtype == dtype
    scale = 1 + float(grid.abs().max()) * max(shape[1:])
    torch.testing.assert_close(out, ref, rtol=0, atol=tol)
    torch.testing.assert_close(gg, rg, rtol=0, atol=tol * coords.shape[0] ** 0.5)
    torch.testing.assert_close(gc, rc, rtol=0, atol=tol * scale)
    assert gg.shape == grid.shape
    assert torch.isfinite(gc).all()
    if min(shape[1:]) > 1:
        assert (gc[3, [0, 2]] == 0).all()  # infinite: clamped


def test_gradcheck_float64():
    g = torch.Generator().manual_seed(2)
    grid = torch.randn(1, 2, 3, 4, 5, generator=g, dtype=torch.float64, requires_grad=True)
    coords = (torch.rand(40, 3, generator=g, dtype=torch.float64) * 1.8 - 0.9).requires_grad_()
    assert torch.autograd.gradcheck(sample_grid3, (grid, coords), eps=1e-6, atol=1e-7)


def test_nan_coordinate_gives_nan_and_no_gradient():
    grid = torch.randn(1, 2, 3, 3, 3, dtype=torch.float64, requires_grad=True)
    coords = torch.tensor([[0.1, float("nan"), 0.3], [0.2, 0.1, -0.5]], dtype=torch.float64,
                          requires_grad=True)
    out = sample_grid3(grid, coords)
    assert torch.isnan(out[0]).all() and torch.isfinite(out[1]).all()
    gg, gc = torch.autograd.grad(out[1].sum() + out[0].nan_to_num().sum(), (grid, coords))
    assert (gc[0] == 0).all() and torch.isfinite(gg).all()


def test_threads_split_the_points():
    g = torch.Generator().manual_seed(3)
    grid = torch.randn(1, 4, 9, 9, 9, generator=g).contiguous(
        memory_format=torch.channels_last_3d)
    coords = _coords(3 * _grid_kernels._MIN_POINTS_PER_THREAD, torch.float32, seed=4)
    grad_out = torch.randn(coords.shape[0], 4, generator=g)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = _values_and_grads(sample_grid3, grid, coords, grad_out)
        torch.set_num_threads(2)
        assert _grid_kernels._threads(coords.shape[0]) == 2
        two = _values_and_grads(sample_grid3, grid, coords, grad_out)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one[0], two[0]) and torch.equal(one[2], two[2])
    torch.testing.assert_close(one[1], two[1], rtol=1e-5, atol=1e-5)  # sums in another order


def test_only_the_requested_gradient():
    grid = torch.randn(1, 2, 4, 4, 4, requires_grad=True)
    coords = _coords(50, torch.float32)
    (gg,) = torch.autograd.grad(sample_grid3(grid, coords).sum(), (grid,))
    (ref,) = torch.autograd.grad(_reference(grid, coords).sum(), (grid,))
    torch.testing.assert_close(gg, ref, rtol=0, atol=1e-5)
    c = coords.clone().requires_grad_()
    (gc,) = torch.autograd.grad(sample_grid3(grid.detach(), c).sum(), (c,))
    (rc,) = torch.autograd.grad(_reference(grid.detach(), c).sum(), (c,))
    torch.testing.assert_close(gc, rc, rtol=0, atol=1e-4)


def test_eager_backend_and_other_dtypes_use_grid_sample(monkeypatch):
    calls = _native_ran(monkeypatch)
    grid = torch.randn(1, 2, 4, 4, 4)
    coords = _coords(20, torch.float32)
    with tc.set_backend("eager"):
        out = sample_grid3(grid, coords)
    torch.testing.assert_close(out, _reference(grid, coords))
    half = sample_grid3(grid.to(torch.bfloat16), coords.to(torch.bfloat16))
    assert half.dtype == torch.bfloat16 and not calls


def test_feature_grid_native_equals_eager():
    torch.manual_seed(5)
    field = GridField(resolutions=[4, 8], features=3, hidden=8, coarse_to_fine=None)
    assert field.grid.grids[0].is_contiguous(memory_format=torch.channels_last_3d)
    x = torch.rand(300, 3) * 3 - 1.5
    d = torch.nn.functional.normalize(torch.randn(300, 3), dim=-1)

    def run():
        field.zero_grad()
        xx = x.clone().requires_grad_()
        rgb, density = field(xx, d)
        ((rgb ** 2).sum() + density.sum()).backward()
        return rgb.detach(), density.detach(), xx.grad, [g.grad.clone() for g in field.grid.grids]

    native = run()
    with tc.set_backend("eager"):
        eager = run()
    for a, b in zip(native[:3], eager[:3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    for a, b in zip(native[3], eager[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_feature_grid_2d_unchanged():
    grid = FeatureGrid(2, [4, 8], features=2, bounds=(-1.0, 1.0))
    assert grid.grids[0].is_contiguous()
    assert grid(torch.zeros(5, 2)).shape == (5, 4)


def test_state_dict_round_trip_keeps_values(tmp_path):
    a = FeatureGrid(3, [4, 6], features=2)
    torch.save(a.state_dict(), tmp_path / "g.pt")
    b = FeatureGrid(3, [4, 6], features=2)
    b.load_state_dict(torch.load(tmp_path / "g.pt"))
    x = torch.rand(30, 3)
    torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)
    contiguous = {k: v.contiguous() for k, v in a.state_dict().items()}
    b.load_state_dict(contiguous)  # a state dict saved before the channels-last layout
    torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)
    assert b.grids[0].is_contiguous(memory_format=torch.channels_last_3d)


def _tv_reference(grid):
    total = grid.sum() * 0  # a graph even with no pairs
    for axis in range(2, grid.dim()):
        if grid.shape[axis] > 1:
            total = total + grid.diff(dim=axis).square().mean()
    return total


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-6), (torch.float64, 1e-14)])
@pytest.mark.parametrize("shape", [(3, 5, 6, 7), (2, 1, 4, 3), (4, 2, 2, 2), (1, 1, 1, 1)])
@pytest.mark.parametrize("channels_last", [False, True])
def test_total_variation_kernel_is_the_formula(dtype, tol, shape, channels_last, monkeypatch):
    grid = _random_grid(shape, dtype, channels_last, torch.Generator().manual_seed(6))
    calls = _native_ran(monkeypatch, _grid_kernels._NativeTV)
    a = grid.clone().requires_grad_()
    value = _grid_kernels.grid_total_variation(a)
    (ga,) = torch.autograd.grad(3.0 * value, (a,))
    assert calls and value.dtype == dtype and value.dim() == 0
    b = grid.clone().requires_grad_()
    ref = _tv_reference(b)
    (gb,) = torch.autograd.grad(3.0 * ref, (b,))
    torch.testing.assert_close(value, ref.detach(), rtol=tol, atol=tol)
    torch.testing.assert_close(ga, gb, rtol=0, atol=tol * 10)


def test_total_variation_gradcheck_and_eager():
    g = torch.Generator().manual_seed(7)
    grid = torch.randn(1, 2, 3, 4, 5, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(_grid_kernels.grid_total_variation, (grid,))
    with tc.set_backend("eager"):
        eager = _grid_kernels.grid_total_variation(grid)
    torch.testing.assert_close(_grid_kernels.grid_total_variation(grid), eager, rtol=1e-14,
                               atol=0)
    field = FeatureGrid(3, [3, 5], features=2)
    with tc.set_backend("eager"):
        slow = field.total_variation()
    torch.testing.assert_close(field.total_variation(), slow, rtol=1e-6, atol=0)


def test_bad_shapes_are_reported_by_grid_sample():
    with pytest.raises(RuntimeError):
        sample_grid3(torch.zeros(1, 2, 3, 3), torch.zeros(4, 3))  # a 2D grid
    with pytest.raises(RuntimeError):
        sample_grid3(torch.zeros(1, 2, 3, 3, 3), torch.zeros(4, 2))  # 2D coordinates
