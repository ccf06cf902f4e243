"""Barycentrics, depth and edge distances of selected (pixel, face) pairs, with an analytic
backward (:class:`PairFragments`).

The forward is the arithmetic the rasteriser always used (bitwise the same values); the
backward is derived by hand, so autograd records one node instead of a few dozen over the
``M`` selected pairs and keeps a handful of ``(M,)`` rows instead of every intermediate.
First-order reverse mode only (no double backward, no forward-mode AD).

Per pair, with ``a = v_{i+1}``, ``c = v_{i+2}``, ``e = c - a``, ``r = p - a`` and the doubled
area ``A``: ``b_i = (e x r) / A``; the squared distance to edge ``i`` is ``|a + t_i e - p|^2``
with ``t_i = clamp(r.e / e.e, 0, 1)``; ``d2 = min_i``. ``t_i`` minimises that distance on the
segment, so its own derivative does not enter the gradient (it is exactly zero in the
interior, and the clamp blocks it outside). Ties in the minimum split the gradient in half,
as ``torch.minimum`` does.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from ..cameras._kernels import compiled_kernels_enabled
from ._mesh_fused import pair_backward, pair_forward
from ._mesh_pair import _backward, _forward, _min_weights  # noqa: F401 - the pair arithmetic


class PairFragments(torch.autograd.Function):
    """``(vx, vy, vz)`` ``(3, M)`` pair vertices, ``(px, py)`` ``(M,)`` pixel centres ->
    ``bary (M, 3)``, ``depth``, ``dist``, ``dist2`` ``(M,)``."""

    @staticmethod
    def forward(ctx, vx, vy, vz, px, py, perspective_correct):
        ctx.perspective_correct = perspective_correct
        ctx.compiled = compiled_kernels_enabled()
        if ctx.compiled:  # one fused loop; the backward recomputes the intermediates
            ctx.save_for_backward(vx, vy, vz, px, py)
            return pair_forward(vx, vy, vz, px, py, perspective_correct)
        out, saved = _forward(vx, vy, vz, px, py, perspective_correct)
        ctx.save_for_backward(vx, vy, vz, px, py, out[0], out[1], *saved)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, g_bary, g_depth, g_dist, g_dist2):
        if ctx.compiled:
            gx, gy, gz = pair_backward(*ctx.saved_tensors, g_bary, g_depth, g_dist, g_dist2,
                                       ctx.perspective_correct)
        else:
            gx, gy, gz = _backward(*ctx.saved_tensors, g_bary, g_depth, g_dist, g_dist2,
                                   ctx.perspective_correct)
        return gx, gy, gz, None, None, None
