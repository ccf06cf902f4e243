"""Fused pinhole + Brown-Conrady projection with an analytic backward (the hot path).

Same maths as :func:`torchcam3d.cameras.distortion.brown_conrady_distort` applied to
``(x/z, y/z)``, with that module's formulas (``_bc_radial``, ``_bc_apply``,
``_bc_radial_slope2``) and few full-size passes (``addcmul`` chains, no ``(..., 2, 2)``
Jacobians, no stacking of intermediate vectors) and a hand-written backward that reuses the
forward's intermediates.  The backward is the exact derivative of the returned pixels at valid
points; invalid points (``z <= 0`` or ``r^2 >= r2_max``) receive zero gradient.  Double
backward is not supported (``once_differentiable``); second-order users should use
:mod:`torchcam3d.cameras.jacobians`.  With
``torchcam3d.set_backend("compiled")`` the same forward and backward code is
compiled (branch-free), and the backward recomputes the intermediates instead of storing them.
"""

from __future__ import annotations

import torch

from ._kernels import compiled_kernels_enabled, maybe_compiled
from .distortion import _bc_apply, _bc_coeffs, _bc_radial, _bc_radial_slope2, _sum_to_shape

__all__ = ["fused_pinhole_project"]


def _dot_to_shape(a: torch.Tensor, b: torch.Tensor | None, shape: torch.Size) -> torch.Tensor:
    """``sum(a * b)`` reduced to ``shape`` (``b=None``: ``sum(a)``), one pass when possible.

    For ``(..., P)`` operands reduced to ``(..., 1)`` this is a batched dot product (BLAS),
    which avoids materialising ``a * b``.
    """
    if b is None:
        return _sum_to_shape(a, shape)
    if a.shape == b.shape and a.dim() >= 1 and tuple(shape) == tuple(a.shape[:-1]) + (1,):
        return torch.einsum("...p,...p->...", a, b).unsqueeze(-1)
    return _sum_to_shape(a * b, shape)


def _all_in_range(r2: torch.Tensor, r2max: torch.Tensor) -> bool:
    """``(r2 < r2max).all()`` in one reduction when ``r2max`` is per camera (last dim 1)."""
    if r2max.dim() == 0 or (r2max.shape[-1] == 1 and r2.dim() == r2max.dim()):
        return bool((r2.amax(-1, keepdim=True) < r2max).all())
    return bool((r2 < r2max).all())


def _forward_impl(points_cam, intrinsics, coeffs, r2max, branchless: bool):
    """Pixels, validity and the intermediates the backward needs.

    Eager (``branchless=False``): one reduction tests whether every point is in front / in
    range, and the masking passes are skipped when they are (the common case).
    ``branchless=True`` (for ``torch.compile``) always takes the masked path.
    """
    x, y, z = points_cam.unbind(-1)
    return forward_planes(x, y, z, intrinsics, coeffs, r2max, branchless)


def forward_planes(x, y, z, intrinsics, coeffs, r2max, branchless: bool, out=None, in_front=None):
    """:func:`_forward_impl` on the coordinates ``x, y, z (...)`` given separately (contiguous
    planes in the no-grad path of the camera modules, :mod:`._planar`); ``out``: a
    ``(..., 2)`` tensor the eager path writes the pixels into; ``in_front``: whether every
    ``z > 0``, when the caller knows it."""
    if in_front is None:
        in_front = True if branchless else bool(z.amin() > 0) if z.numel() else True
    if branchless or not in_front:
        valid = z > 0
        z_safe = torch.where(valid, z, torch.ones((), dtype=z.dtype, device=z.device))
    else:  # every point in front: a memset instead of a comparison pass
        valid = torch.ones(z.shape, dtype=torch.bool, device=z.device)
        z_safe = z
    xn, yn = x / z_safe, y / z_safe
    fx, fy, cx, cy = intrinsics.unbind(-1)
    if coeffs is None:
        xd, yd = xn, yn
        r2 = radial = den = None
    else:
        k1, k2, p1, p2, k3, k4, k5, k6 = _bc_coeffs(coeffs)
        xs, ys = xn, yn
        r2 = (xs * xs).addcmul_(ys, ys)
        all_in = False if branchless else _all_in_range(r2, r2max)
        if not all_in:  # safe inputs where the polynomial is not used (may overflow there)
            in_range = r2 < r2max
            valid = valid & in_range
            zero = torch.zeros((), dtype=xn.dtype, device=xn.device)
            xs, ys = torch.where(in_range, xn, zero), torch.where(in_range, yn, zero)
            r2 = (xs * xs).addcmul_(ys, ys)
        radial, den = _bc_radial(r2, k1, k2, k3, k4, k5, k6)
        xd, yd = _bc_apply(xs, ys, r2, radial, p1, p2)
        if not all_in:
            xd = torch.where(in_range, xd, xn)
            yd = torch.where(in_range, yd, yn)
        xn, yn = xs, ys
    if branchless:
        pixels = torch.stack((torch.addcmul(cx, xd, fx), torch.addcmul(cy, yd, fy)), dim=-1)
    else:  # write both channels in place: no stacking pass
        pixels = torch.empty(*xd.shape, 2, dtype=xd.dtype, device=xd.device) if out is None else out
        torch.addcmul(cx, xd, fx, out=pixels[..., 0])
        torch.addcmul(cy, yd, fy, out=pixels[..., 1])
    return pixels, valid, (z_safe, xn, yn, r2, radial, den, xd, yd)


def _compiled_forward(points_cam, intrinsics, coeffs, r2max):
    pixels, valid, _ = _forward_impl(points_cam, intrinsics, coeffs, r2max, branchless=True)
    return pixels, valid


def _backward_impl(points_cam, intrinsics, coeffs, inter, valid, g_pixels, needs, branchless):
    """Gradients w.r.t. ``(points_cam, intrinsics, coeffs)`` (``None`` where not needed)."""
    z_safe, xn, yn, r2, radial, den, xd, yd = inter
    need_p, need_i, need_k = needs
    gu, gv = g_pixels.unbind(-1)
    masked = branchless or not bool(valid.all())
    zero = torch.zeros((), dtype=gu.dtype, device=gu.device)
    if masked:  # zero gradient, safe intermediates where invalid
        gu, gv = torch.where(valid, gu, zero), torch.where(valid, gv, zero)
        xn, yn = torch.where(valid, xn, zero), torch.where(valid, yn, zero)
        xd, yd = torch.where(valid, xd, zero), torch.where(valid, yd, zero)
    fx, fy, _, _ = intrinsics.unbind(-1)
    g_intr = g_points = g_coeffs = None
    if need_i:
        shape = intrinsics.shape[:-1]
        g_intr = torch.stack(
            (
                _dot_to_shape(gu.contiguous(), xd, shape),
                _dot_to_shape(gv.contiguous(), yd, shape),
                _sum_to_shape(gu, shape),
                _sum_to_shape(gv, shape),
            ),
            dim=-1,
        )
    if not (need_p or need_k):
        return g_points, g_intr, g_coeffs
    gxd, gyd = gu * fx, gv * fy
    if coeffs is None:
        gxn, gyn = gxd, gyd
    else:
        gxn, gyn, g_coeffs = _distortion_backward(gxd, gyd, xn, yn, r2, radial, den, coeffs, need_k)
    if need_p:
        inv_z = z_safe.reciprocal()
        if masked:
            inv_z = torch.where(valid, inv_z, zero)
        gz = (gxn * xn).addcmul_(gyn, yn).mul_(inv_z).neg_()
        g_points = torch.stack((gxn * inv_z, gyn * inv_z, gz), dim=-1)
        g_points = _sum_to_shape(g_points, points_cam.shape)
    return g_points, g_intr, g_coeffs


def _compiled_backward(points_cam, intrinsics, coeffs, r2max, g_pixels, needs):
    """Recompute the intermediates inside the fused kernel instead of storing them."""
    _, valid, inter = _forward_impl(points_cam, intrinsics, coeffs, r2max, branchless=True)
    return _backward_impl(points_cam, intrinsics, coeffs, inter, valid, g_pixels, needs, True)


class _FusedPinhole(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points_cam, intrinsics, coeffs, r2max):
        ctx.compiled = compiled_kernels_enabled() and _compilable(points_cam, intrinsics, coeffs)
        if ctx.compiled:
            pixels, valid = maybe_compiled(_compiled_forward)(points_cam, intrinsics, coeffs, r2max)
            if any(ctx.needs_input_grad):
                ctx.save_for_backward(points_cam, intrinsics, coeffs, r2max)
        else:
            pixels, valid, inter = _forward_impl(points_cam, intrinsics, coeffs, r2max, False)
            if any(ctx.needs_input_grad):
                ctx.save_for_backward(points_cam, intrinsics, coeffs, valid, *inter)
        ctx.mark_non_differentiable(valid)
        return pixels, valid

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_pixels, _g_valid):
        needs = tuple(ctx.needs_input_grad[:3])
        if ctx.compiled:
            points_cam, intrinsics, coeffs, r2max = ctx.saved_tensors
            grads = maybe_compiled(_compiled_backward)(
                points_cam, intrinsics, coeffs, r2max, g_pixels.contiguous(), needs
            )
        else:
            points_cam, intrinsics, coeffs, valid, *inter = ctx.saved_tensors
            grads = _backward_impl(
                points_cam, intrinsics, coeffs, inter, valid, g_pixels, needs, False
            )
        return (*grads, None)


def _compilable(points_cam, intrinsics, coeffs) -> bool:
    """The compiled kernels reduce parameter gradients over the last point dim only."""
    for t in (intrinsics, coeffs):
        if t is not None and t.dim() > 1 and t.shape[-2] != 1:
            return False
    return points_cam.dim() >= 2


def _distortion_backward(gxd, gyd, xn, yn, r2, radial, den, coeffs, need_k):
    """Pull ``(g x_d, g y_d)`` back to ``(g x_n, g y_n)`` and the coefficients."""
    k1, k2, p1, p2, k3, k4, k5, k6 = _bc_coeffs(coeffs)
    D = coeffs.shape[-1]
    dr2 = _bc_radial_slope2(r2, radial, den, k1, k2, k3, k4, k5, k6)  # 2 d radial / d r2
    s = (gxd * xn).addcmul_(gyd, yn)  # g . (x, y)
    c = (gxd * yn).addcmul_(gyd, xn)
    w = dr2.mul_(s)
    # J^T g with J = [[radial + 2xx dr + 2p1 y + 6p2 x, 2xy dr + 2p1 x + 2p2 y],
    #                 [2xy dr + 2p1 x + 2p2 y, radial + 2yy dr + 6p1 y + 2p2 x]]
    gxn = (gxd * radial).addcmul_(xn, w).addcmul_(c, 2 * p1)
    gxn.addcmul_(torch.add(2 * s, gxd * xn, alpha=4), p2)
    gyn = (gyd * radial).addcmul_(yn, w).addcmul_(c, 2 * p2)
    gyn.addcmul_(torch.add(2 * s, gyd * yn, alpha=4), p1)
    g_coeffs = None
    if need_k:
        shape = coeffs.shape[:-1]
        s_den = s if den is None else s / den
        cols = [_dot_to_shape(s_den, r2, shape)]
        sr = s_den * r2
        cols.append(_dot_to_shape(sr, r2, shape))
        # p1: g . (2xy, r2 + 2yy) = 2 y s + r2 g_y ; p2: g . (r2 + 2xx, 2xy) = 2 x s + r2 g_x
        cols.append(2 * _dot_to_shape(yn, s, shape) + _dot_to_shape(r2, gyd, shape))
        cols.append(2 * _dot_to_shape(xn, s, shape) + _dot_to_shape(r2, gxd, shape))
        sr2 = sr * r2 if D >= 5 else None
        if D >= 5:
            cols.append(_dot_to_shape(sr2, r2, shape))
        if D == 8:
            t = -(sr * radial)
            cols.append(_sum_to_shape(t, shape))
            cols.append(_dot_to_shape(t, r2, shape))
            cols.append(_dot_to_shape(t * r2, r2, shape))
        g_coeffs = torch.stack(cols, dim=-1)
    return gxn, gyn, g_coeffs


def fused_pinhole_project(
    points_cam: torch.Tensor,
    intrinsics: torch.Tensor,
    coeffs: torch.Tensor | None,
    r2max: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels ``(..., 2)`` and ``valid`` ``(...)``; see the module docstring.

    ``intrinsics (..., 4)``, ``coeffs (..., D)`` and ``r2max (...)`` broadcast with the points'
    batch dims (pass them with singleton point dims, e.g. ``(N, 1, 4)``).
    """
    return _FusedPinhole.apply(points_cam, intrinsics, coeffs, r2max)
