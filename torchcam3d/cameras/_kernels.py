"""Elementwise kernels of the hot paths, written for few memory passes, optionally compiled.

The kernels are plain functions of tensors (no Python branches on data), so the same code runs
eagerly (``addcmul`` chains, in-place updates of fresh temporaries) or through
:func:`torch.compile`, which fuses each kernel into one loop over the points.  Compilation is
*opt-in* (``torchcam3d.set_backend("compiled")``, :mod:`torchcam3d._backend`, or the
environment variable ``TORCHCAM3D_COMPILE=1``): it needs a C++ compiler and costs tens of
seconds on first use (cached on disk by PyTorch afterwards); results agree with the eager
kernels to rounding.
"""

from __future__ import annotations

import torch

from .._backend import get_backend
from ._bc import _bc_apply, _bc_forward, _bc_radial

__all__ = [
    "compiled_kernels_enabled",
    "bc_newton",
    "bc_undistort",
    "bc_distort_jacobian",
]

#: Newton steps of the compiled kernels (after one fixed-point step from the distorted point).
COMPILED_NEWTON_STEPS = 4

_COMPILED: dict = {}  # function -> its torch.compile-d version


def compiled_kernels_enabled() -> bool:
    """Whether the backend is ``"compiled"`` (:func:`torchcam3d.set_backend`)."""
    return get_backend() == "compiled"


def maybe_compiled(fn, parallel: bool = False):
    """``torch.compile(fn, dynamic=True)`` when enabled (cached per function), else ``fn``.

    ``parallel``: always emit an OpenMP loop over the outer dimension (Inductor's
    ``cpp.dynamic_threads``). Without it, a kernel whose first sizes are small is compiled
    single-threaded for every later size too; with it, the thread count is read at run time.
    """
    if not compiled_kernels_enabled():
        return fn
    cache = _COMPILED
    if fn not in cache:
        options = {"cpp.dynamic_threads": True} if parallel else None
        cache[fn] = torch.compile(fn, dynamic=True, options=options)
    return cache[fn]


def bc_distort_jacobian(x, y, xd, yd, c):
    """Residuals ``distort(x, y) - (xd, yd)`` and the symmetric Jacobian ``(a, b, d)``.

    ``c = (k1, k2, p1, p2, k3, k4, k5, k6)`` with ``None`` for absent coefficients; all
    broadcast with ``x``.  The formula is :func:`torchcam3d.cameras._bc._bc_forward`.
    """
    return _bc_forward(x, y, c, True, target=(xd, yd))


def _newton_step(x, y, ex, ey, a, b, d):
    det = (a * d).addcmul_(b, b, value=-1)
    x = x - (d * ex).addcmul_(b, ey, value=-1).div_(det)
    y = y - (a * ey).addcmul_(b, ex, value=-1).div_(det)
    return x, y


def _finish(x, y, xd, yd, ex, ey, a, b, d, r2max, tol_valid: float, max_residual=None):
    """Validity (converged, det > 0, inside the monotonic radius) and safe outputs.

    ``max_residual``: the largest ``|ex|, |ey|`` when the caller knows it; at most
    ``tol_valid`` every point has converged and, when every determinant is positive and every
    radius in range too (two reductions), the masking passes are skipped (same result).
    """
    det = (a * d).addcmul_(b, b, value=-1)
    r2 = (x * x).addcmul_(y, y)
    if max_residual is not None and max_residual <= tol_valid and bool(det.amin() > 0):
        if _all_below(r2, r2max):
            return x, y, torch.ones(x.shape, dtype=torch.bool, device=x.device)
    scale = torch.maximum(xd.abs(), yd.abs()).add_(1).mul_(tol_valid)
    converged = torch.maximum(ex.abs(), ey.abs()) <= scale  # false for NaN / inf residuals
    valid = converged & (det > 0) & (r2 < r2max)
    return torch.where(valid, x, xd), torch.where(valid, y, yd), valid


def _all_below(r2: torch.Tensor, r2max) -> bool:
    """``(r2 < r2max).all()``, one reduction over the last dim when ``r2max`` is per row."""
    if not isinstance(r2max, torch.Tensor):
        return bool(r2.amax() < r2max)
    if r2max.dim() == 0 or (r2max.shape[-1] == 1 and r2.dim() == r2max.dim()):
        return bool((r2.amax(-1, keepdim=True) < r2max).all())
    return bool((r2 < r2max).all())


def _max_abs(ex: torch.Tensor, ey: torch.Tensor) -> float:
    """``max(|ex|, |ey|)`` over all entries in two ``aminmax`` reductions (NaN if any is NaN)."""
    (lo_x, hi_x), (lo_y, hi_y) = torch.aminmax(ex), torch.aminmax(ey)
    return float(torch.stack((-lo_x, hi_x, -lo_y, hi_y)).amax())


def bc_newton(
    xd, yd, c, r2max, max_iterations: int, tol: float, tol_valid: float, *,
    start=None, polish: bool = False, scale: float | None = None,
):
    """Solve ``distort(x, y) = (xd, yd)`` by Newton's method; returns ``x, y, valid``.

    Eager, from ``start`` (default: the distorted point); stops as soon as every residual is
    below ``tol scale`` with ``scale = 1 + max |x_d|`` (computed unless given); the compiled
    path is :func:`bc_undistort`.  ``polish``: one more Newton step from the converged
    iterate with its residual and Jacobian (no new evaluation), which takes the solution from
    the stopping tolerance to rounding; the validity test uses the residual before that step
    (conservative).  ``valid``: residual below ``tol_valid (1 + |x_d|)``, positive Jacobian
    determinant and ``r^2 < r2max``; invalid entries hold ``(xd, yd)``.
    """
    if xd.numel() == 0:
        return xd, yd, torch.ones_like(xd, dtype=torch.bool)
    if scale is None:
        scale = 1 + max(float(xd.abs().amax()), float(yd.abs().amax()))
    x, y = (xd, yd) if start is None else start
    residual = None
    for _ in range(max_iterations + 1):
        ex, ey, a, b, d = bc_distort_jacobian(x, y, xd, yd, c)
        residual = _max_abs(ex, ey)
        if residual <= tol * scale:
            if polish:
                x, y = _newton_step(x, y, ex, ey, a, b, d)
            break
        if _ == max_iterations:
            break
        x, y = _newton_step(x, y, ex, ey, a, b, d)
    return _finish(x, y, xd, yd, ex, ey, a, b, d, r2max, tol_valid, residual)


def _fixed_point_start(xd, yd, c):
    """One fixed-point step ``x = (x_d - tangential(x_d)) / radial(x_d)`` (cheap, close start)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    r2 = xd * xd + yd * yd
    radial, _ = _bc_radial(r2, k1, k2, k3, k4, k5, k6)
    tx, ty = _bc_apply(xd, yd, r2, torch.zeros_like(r2), p1, p2)  # radial 0: tangential terms
    return (xd - tx) / radial, (yd - ty) / radial


def _undistort_fused(xy, k1, k2, p1, p2, k3, k4, k5, k6, r2max, iterations: int, tol_valid: float):
    """Compiled path: ``(..., 2)`` in, ``(..., 2)`` out, float64 arithmetic inside (registers)."""
    return _undistort_pixels_fused(
        xy, None, None, None, None, k1, k2, p1, p2, k3, k4, k5, k6, r2max, iterations, tol_valid
    )


def _undistort_pixels_fused(
    uv, fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, r2max, iterations: int, tol_valid: float
):
    """Fused undistortion; with intrinsics, pixels in and pixels out (ideal pinhole)."""
    wide = torch.float64 if uv.dtype in (torch.float32, torch.float16, torch.bfloat16) else uv.dtype

    def up(t):
        return None if t is None else t.to(wide)

    cw = tuple(up(k) for k in (k1, k2, p1, p2, k3, k4, k5, k6))
    xd, yd = uv[..., 0].to(wide), uv[..., 1].to(wide)
    if fx is not None:
        xd, yd = (xd - up(cx)) / up(fx), (yd - up(cy)) / up(fy)
    x, y, valid = undistort_planes(xd, yd, uv.dtype, cw, up(r2max), iterations, tol_valid)
    if fx is not None:
        x, y = x * up(fx) + up(cx), y * up(fy) + up(cy)
    return torch.stack((x, y), dim=-1).to(uv.dtype), valid


def narrow_start(xd, yd, narrow, cw, steps: int):
    """The fixed-point start and ``steps`` Newton steps in the precision ``narrow`` from the
    wide planes ``xd, yd`` (``cw``: the wide coefficients); returns wide ``x, y``."""
    cn = tuple(None if k is None else k.to(narrow) for k in cw)
    xdn, ydn = xd.to(narrow), yd.to(narrow)
    x, y = _fixed_point_start(xdn, ydn, cn)
    for _ in range(steps):
        ex, ey, a, b, d = bc_distort_jacobian(x, y, xdn, ydn, cn)
        x, y = _newton_step(x, y, ex, ey, a, b, d)
    return x.to(xd.dtype), y.to(xd.dtype)


def undistort_planes(xd, yd, narrow, cw, r2max, iterations: int, tol_valid: float):
    """The compiled kernels' fixed-step undistortion of wide (float64 for lower precision
    input) planes ``xd, yd``: one fixed-point step and ``iterations - 1`` Newton steps in the
    input precision ``narrow``, the last Newton step and the validity test in the wide one.
    Returns wide ``x, y`` and ``valid``; ``cw``: the wide coefficients."""
    x, y = narrow_start(xd, yd, narrow, cw, iterations - 1)
    ex, ey, a, b, d = bc_distort_jacobian(x, y, xd, yd, cw)
    x, y = _newton_step(x, y, ex, ey, a, b, d)
    ex, ey, a, b, d = bc_distort_jacobian(x, y, xd, yd, cw)
    return _finish(x, y, xd, yd, ex, ey, a, b, d, r2max, tol_valid)


def undistort_pixels_compiled(uv, intrinsics, c, r2max, iterations: int, tol_valid: float):
    """Compiled pixel -> ideal-pixel undistortion (no autograd; see :func:`bc_undistort`)."""
    fn = maybe_compiled(_undistort_pixels_fused)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    return fn(uv, fx, fy, cx, cy, *c, r2max, iterations, tol_valid)


def bc_undistort(xy, c, r2max, max_iterations: int, tol: float, tol_valid: float):
    """``(..., 2)`` distorted -> ``(..., 2)`` undistorted and ``valid`` (see :func:`bc_newton`).

    The compiled path (the compiled backend) runs one fixed-point step and then
    ``COMPILED_NEWTON_STEPS`` Newton steps in one fused loop: all but the last in the input
    precision, the last one and the validity test in float64 (for lower precision inputs),
    rounding once at the end; points that have
    not converged by then fail the validity test (they are flagged, never returned silently).
    """
    if compiled_kernels_enabled():
        fn = maybe_compiled(_undistort_fused)
        return fn(xy, *c, r2max, min(max_iterations, COMPILED_NEWTON_STEPS), tol_valid)
    x, y, valid = bc_newton(
        xy[..., 0].contiguous(), xy[..., 1].contiguous(), c, r2max, max_iterations, tol, tol_valid
    )
    return torch.stack((x, y), dim=-1), valid
