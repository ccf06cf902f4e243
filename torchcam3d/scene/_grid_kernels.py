"""Trilinear lookup and total variation of one 3D feature grid: :func:`F.grid_sample` (border
padding, ``align_corners=True``) and the mean squared neighbour differences in PyTorch, or, on
the ``"native"`` backend for CPU float32 / float64 tensors, the C kernels
``torchcam3d/_csrc/feature_grid.c`` with the same formulas and hand-written gradients.

PyTorch's CPU ``grid_sampler_3d`` backward runs its single grid on one thread and was most of
a training step of the LLFF refinement (about 25 ms of fwd+bwd per 64^3 level at 32k points
against a few ms for the kernel); the kernel's backward splits the points over
:func:`torch.get_num_threads` threads, each with its own gradient buffer.  The total
variation by autograd (three ``diff``, ``square``, ``mean`` and their backward per level) took
about 30 ms a step on the same grids, the kernel's one pass a few.
"""

from __future__ import annotations

import ctypes

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from .. import _native
from .._backend import get_backend

__all__ = ["sample_grid3", "grid_total_variation"]

#: Points per thread below which the kernel runs on the calling thread only (a thread costs
#: a gradient buffer of the grid's size to clear and add).
_MIN_POINTS_PER_THREAD = 1 << 14


def sample_grid3(grid: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """``grid (1, C, D, H, W)``, ``coords (P, 3)`` in ``[-1, 1]`` (``x`` along ``W``) ->
    ``(P, C)`` trilinear features, border padding, corners aligned.

    Differentiable in the grid and the coordinates (first order on the native kernel).

    Examples:
        >>> grid = torch.arange(8.0).reshape(1, 1, 2, 2, 2)
        >>> sample_grid3(grid, torch.tensor([[0.0, 0.0, 0.0], [1.0, -1.0, -1.0]]))
        tensor([[3.5000],
                [1.0000]])
    """
    lib = None
    if (grid.dim() == 5 and coords.dim() == 2 and coords.shape[1] == 3
            and coords.device == grid.device and coords.dtype == grid.dtype):
        lib = _kernels(grid)
    if lib is None:  # F.grid_sample (which also reports bad shapes)
        f = F.grid_sample(grid, coords.view(1, 1, 1, -1, 3), mode="bilinear",
                          padding_mode="border", align_corners=True)
        return f.reshape(grid.shape[1], -1).t()
    return _NativeGrid3.apply(grid, coords, lib)


def grid_total_variation(grid: torch.Tensor) -> torch.Tensor:
    """``grid (1, C, ...)`` -> 0-dim: the sum over its spatial axes of the mean squared
    difference of neighbouring cells (over all pairs and channels); the native kernel for 3D
    CPU float32 / float64 grids.

    Examples:
        >>> grid = torch.tensor([0.0, 1.0, 3.0]).reshape(1, 1, 1, 1, 3)
        >>> grid_total_variation(grid)  # ((1 - 0)^2 + (3 - 1)^2) / 2
        tensor(2.5000)
    """
    lib = _kernels(grid) if grid.dim() == 5 else None
    if lib is None:
        total = grid.new_zeros(())
        for axis in range(2, grid.dim()):
            if grid.shape[axis] > 1:
                total = total + grid.diff(dim=axis).square().mean()
        return total
    return _NativeTV.apply(grid, lib)


def _kernels(grid: torch.Tensor):
    """The native library for ``grid``, or ``None`` (another backend, device or dtype, or no
    kernel)."""
    if (get_backend() == "native" and grid.device.type == "cpu"
            and grid.dtype in (torch.float32, torch.float64)):
        return _native.load("feature_grid")
    return None


def _dense(grid: torch.Tensor) -> torch.Tensor:
    """The grid as stored when its memory is dense in the standard or the channels-last order
    (the kernel reads its strides; a gradient buffer ``zeros_like`` it has the same), else a
    contiguous copy."""
    if grid.is_contiguous() or grid.is_contiguous(memory_format=torch.channels_last_3d):
        return grid
    return grid.contiguous()


def _strides(grid: torch.Tensor):
    """The element strides of the channel, depth, height and width axes, for the kernel."""
    return (ctypes.c_int64 * 4)(*grid.stride()[1:])


def _threads(points: int) -> int:
    return max(1, min(torch.get_num_threads(), points // _MIN_POINTS_PER_THREAD))


class _NativeGrid3(torch.autograd.Function):
    @staticmethod
    def forward(ctx, grid, coords, lib):
        g, c = _dense(grid.detach()), coords.detach().contiguous()
        C, D, H, W = g.shape[1:]
        P = c.shape[0]
        out = torch.empty(P, C, dtype=g.dtype)
        fn = _native.typed(lib, "torchcam3d_grid3_forward", g.dtype)
        args = (g.data_ptr(), C, D, H, W, _strides(g), c.data_ptr())
        _native.parallel_ranges(lambda p0, p1: fn(*args, p0, p1, out.data_ptr()), P,
                                _threads(P))
        ctx.save_for_backward(g, c)
        ctx.lib = lib
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        g, c = ctx.saved_tensors
        want_grid, want_coords = ctx.needs_input_grad[:2]
        C, D, H, W = g.shape[1:]
        P = c.shape[0]
        go = grad_out.contiguous().to(g.dtype)
        lib = ctx.lib
        fn = _native.typed(lib, "torchcam3d_grid3_backward", g.dtype)
        grad_coords = torch.empty_like(c) if want_coords else None
        gc = None if grad_coords is None else grad_coords.data_ptr()
        args = (g.data_ptr(), C, D, H, W, _strides(g), c.data_ptr())

        def run(p0, p1):  # each range into its own gradient buffer
            buf = torch.zeros_like(g) if want_grid else None
            fn(*args, p0, p1, go.data_ptr(), None if buf is None else buf.data_ptr(), gc)
            return buf

        buffers = _native.parallel_ranges(run, P, _threads(P))
        grad_grid = None
        if want_grid:
            grad_grid = buffers[0]
            for extra in buffers[1:]:
                grad_grid.add_(extra)
        return grad_grid, grad_coords, None


class _NativeTV(torch.autograd.Function):
    """The total variation and its gradient in one pass (the gradient is kept for backward,
    one grid-sized buffer)."""

    @staticmethod
    def forward(ctx, grid, lib):
        g = _dense(grid.detach())
        C, D, H, W = g.shape[1:]
        grad = torch.empty_like(g)  # every cell written
        value = ctypes.c_double()
        fn = _native.typed(lib, "torchcam3d_grid3_tv", g.dtype)
        fn(g.data_ptr(), C, D, H, W, _strides(g), grad.data_ptr(), ctypes.byref(value))
        ctx.save_for_backward(grad)
        return torch.tensor(value.value, dtype=g.dtype)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        (grad,) = ctx.saved_tensors
        return grad * grad_out.to(grad.dtype), None
