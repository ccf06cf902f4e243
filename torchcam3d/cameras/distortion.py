"""Lens distortion models on normalised camera coordinates (plain tensors).

Two models, both with OpenCV's coefficient order and meaning (docs/conventions.md):

* **Brown-Conrady** ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` (``cv2.projectPoints``; with 8
  coefficients the rational model, ``k4..k6`` in the denominator, as ``CALIB_RATIONAL_MODEL``)::

      r2 = x^2 + y^2
      radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
      x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
      y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

* **Kannala-Brandt / OpenCV fisheye** ``(k1, k2, k3, k4)`` (``cv2.fisheye``)::

      theta = atan2(sqrt(x^2 + y^2), z)           (angle from the optical axis)
      theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
      (x_d, y_d) = theta_d (x, y) / sqrt(x^2 + y^2)

Undistortion solves ``distort(x) = x_d`` by Newton's method (2x2 for Brown-Conrady, scalar
in ``theta`` for the fisheye) with a fixed maximum number of iterations and an early exit once
every residual is below ``64 eps (1 + |x_d|)``.  Gradients of the solution are *exact* by the
implicit function theorem (a custom :class:`torch.autograd.Function`): with ``J = d distort/dx``
at the solution, ``dx/dx_d = J^-1`` and ``dx/dk = -J^-1 d distort/dk``; the iterations are not
unrolled.

Validity.  A solution is *valid* when Newton converged (residual below ``256 eps (1 + |x_d|)``),
the Jacobian determinant is positive there, and its radius lies inside the monotonic range of the
radial profile (``r < r_max``, see :func:`brown_conrady_max_radius2`, or ``theta < theta_max``,
see :func:`kannala_brandt_max_theta`).  Outside that region the distortion folds over and has no
unique inverse.  Invalid entries hold the input coordinates ``x_d`` unchanged (finite, but
meaningless as undistorted coordinates) and receive zero gradient; always check the mask.
"""

from __future__ import annotations

import functools

import torch

from .._checks import ShapeError, broadcast_batch, check_floating, check_shape
from .._numerics import safe_where_small
from ._bc import (  # noqa: F401 - the formulas, also imported from here
    BROWN_CONRADY_SIZES,
    _bc_apply,
    _bc_coeffs,
    _bc_forward,
    _bc_point_jacobian,
    _bc_polynomial,
    _bc_polynomial_slope2,
    _bc_radial,
    _bc_radial_slope2,
)
from ._kernels import bc_undistort

__all__ = [
    "brown_conrady_distort",
    "brown_conrady_jacobian",
    "brown_conrady_undistort",
    "brown_conrady_max_radius2",
    "kannala_brandt_distort",
    "kannala_brandt_undistort",
    "kannala_brandt_unproject_directions",
    "kannala_brandt_max_theta",
    "BROWN_CONRADY_SIZES",
]



def brown_conrady_distort(xy: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
    """Apply Brown-Conrady distortion to normalised coordinates.

    Args:
        xy: undistorted normalised camera coordinates ``(..., 2)`` (``x/z, y/z``, unitless).
        coeffs: ``(..., D)`` with ``D`` in ``(4, 5, 8)``, OpenCV order
            ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``; batch dims broadcast with ``xy``'s.

    Returns:
        Distorted normalised coordinates ``(..., 2)``.

    Examples:
        >>> k = torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0])
        >>> brown_conrady_distort(torch.tensor([[0.5, 0.0]]), k)
        tensor([[0.5125, 0.0000]])
    """
    check_shape(xy, ("...", 2), "xy")
    check_floating(xy, "xy")
    c = _bc_coeffs(coeffs)
    xd, yd = _bc_forward(xy[..., 0], xy[..., 1], c, with_jacobian=False)
    return torch.stack((xd, yd), dim=-1)


def brown_conrady_jacobian(
    xy: torch.Tensor, coeffs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Jacobians of :func:`brown_conrady_distort` w.r.t. the point and the coefficients.

    Args:
        xy: undistorted normalised coordinates ``(..., 2)``.
        coeffs: ``(..., D)`` Brown-Conrady coefficients, ``D`` in ``(4, 5, 8)``.

    Returns:
        ``(J_xy, J_k)``: ``d(x_d, y_d)/d(x, y)`` ``(..., 2, 2)`` and
        ``d(x_d, y_d)/d coeffs`` ``(..., 2, D)`` in the coefficients' order.

    Examples:
        >>> J_xy, J_k = brown_conrady_jacobian(torch.zeros(2), torch.zeros(5))
        >>> J_xy
        tensor([[1., 0.],
                [0., 1.]])
    """
    check_shape(xy, ("...", 2), "xy")
    c = _bc_coeffs(coeffs)
    x, y = xy[..., 0], xy[..., 1]
    xd, yd, a, b, d = _bc_forward(x, y, c, with_jacobian=True)
    J_xy = torch.stack((a, b, b, d), dim=-1).unflatten(-1, (2, 2))
    return J_xy, _bc_coeff_jacobian(x, y, c, coeffs.shape[-1])


def _bc_coeff_jacobian(x, y, c, D: int) -> torch.Tensor:
    """``d(x_d, y_d)/d coeffs`` as ``(..., 2, D)``."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    r4 = r2 * r2
    num = _bc_polynomial(r2, k1, k2, k3)
    den = None if k4 is None else _bc_polynomial(r2, k4, k5, k6)
    inv_den = 1 / den if den is not None else torch.ones_like(r2)
    cols_x = [x * r2 * inv_den, x * r4 * inv_den, 2 * xy, r2 + 2 * xx]
    cols_y = [y * r2 * inv_den, y * r4 * inv_den, r2 + 2 * yy, 2 * xy]
    if D >= 5:
        r6 = r4 * r2
        cols_x.append(x * r6 * inv_den)
        cols_y.append(y * r6 * inv_den)
    if D == 8:
        radial_over_den = num * inv_den * inv_den  # d radial / d den = -num / den^2
        for rp in (r2, r4, r4 * r2):
            cols_x.append(-x * rp * radial_over_den)
            cols_y.append(-y * rp * radial_over_den)
    cols_x = torch.broadcast_tensors(*cols_x)
    cols_y = torch.broadcast_tensors(*cols_y)
    return torch.stack((torch.stack(cols_x, -1), torch.stack(cols_y, -1)), dim=-2)


def brown_conrady_max_radius2(
    coeffs: torch.Tensor, *, r2_limit: float = 1e4, samples: int = 1024
) -> torch.Tensor:
    """Largest squared radius ``r2_max`` below which the radial profile is monotonic.

    The radial map ``g(r) = r radial(r^2)`` is invertible on ``[0, r_max)`` where ``g'(r) > 0``
    (and the rational denominator stays positive).  ``r2_max`` is found on a geometric grid of
    ``samples`` values of ``r2`` in ``[1e-6, r2_limit]`` and is the last grid value before the
    first failure (so it is conservative by at most one grid step, about 2 %), and
    ``r2_limit`` if the profile is monotonic on the whole grid (``r2 = 1e4`` is 89.4 degrees
    off-axis; beyond it the polynomial is not trusted and would overflow in float32).
    Tangential terms are not part of this test; the Jacobian determinant check at each solution
    covers them.

    Args:
        coeffs: ``(..., D)`` Brown-Conrady coefficients.

    Returns:
        ``(...)`` squared normalised radius (unitless).

    Examples:
        >>> brown_conrady_max_radius2(torch.tensor([-0.5, 0.0, 0.0, 0.0]))  # 1 - 1.5 r2 > 0
        tensor(0.6550)
    """
    if (coeffs.device.type == "cpu" and coeffs.dtype in (torch.float32, torch.float64)
            and coeffs.numel() <= _R2MAX_CACHE_NUMEL) and not (
            _is_compiling() or torch.jit.is_tracing()):
        # a pure function of a few values, called by every no-gradient projection: cached
        # by value (the same bytes, dtype and shape give the same result)
        c = coeffs.detach().contiguous()
        key = (c.numpy().tobytes(), c.dtype, tuple(c.shape), float(r2_limit), int(samples))
        return _max_radius2_cached(*key).clone()
    return _max_radius2(coeffs, r2_limit, samples)


def _is_compiling() -> bool:
    fn = getattr(torch.compiler, "is_compiling", None)  # torch >= 2.3
    return bool(fn()) if fn is not None else False


#: Coefficient tensors up to this many values are cached by :func:`brown_conrady_max_radius2`.
_R2MAX_CACHE_NUMEL = 1024


@functools.lru_cache(maxsize=256)
def _max_radius2_cached(data: bytes, dtype, shape, r2_limit, samples) -> torch.Tensor:
    coeffs = torch.frombuffer(bytearray(data), dtype=dtype).reshape(shape)
    return _max_radius2(coeffs, r2_limit, samples)


def _max_radius2(coeffs: torch.Tensor, r2_limit: float, samples: int) -> torch.Tensor:
    c = _bc_coeffs(coeffs)
    k1, k2, _, _, k3, k4, k5, k6 = c
    grid = torch.logspace(
        -6,
        float(torch.log10(torch.tensor(r2_limit))),
        samples,
        dtype=coeffs.dtype,
        device=coeffs.device,
    )
    s = grid.reshape((1,) * (coeffs.dim() - 1) + (samples,))
    ex = [None if k is None else k.detach().unsqueeze(-1) for k in (k1, k2, k3, k4, k5, k6)]
    e1, e2, e3, e4, e5, e6 = ex
    num, dnum2 = _bc_polynomial(s, e1, e2, e3), _bc_polynomial_slope2(s, e1, e2, e3)
    if e4 is None:
        ok = num + s * dnum2 > 0  # g'(r) = radial + 2 r2 radial'
    else:
        # g'(r) den^2 = num den + 2 r2 (num' den - num den'), and den > 0.
        den, dden2 = _bc_polynomial(s, e4, e5, e6), _bc_polynomial_slope2(s, e4, e5, e6)
        ok = (num * den + s * (dnum2 * den - num * dden2) > 0) & (den > 0)
    first_bad = torch.where(~ok, torch.arange(samples, device=coeffs.device), samples).amin(-1)
    prev = (first_bad - 1).clamp(min=0)
    r2max = torch.where(first_bad == 0, torch.zeros_like(grid[0]), grid[prev])
    return torch.where(first_bad >= samples, grid[-1], r2max)


def _tolerances(x: torch.Tensor) -> tuple[float, float]:
    eps = torch.finfo(x.dtype).eps
    return 64 * eps, 256 * eps


class _BrownConradyUndistort(torch.autograd.Function):
    """Newton solve with implicit-function-theorem backward (see module docstring)."""

    @staticmethod
    def forward(ctx, xy_distorted, coeffs, max_iterations):
        c = _bc_coeffs(coeffs)
        tol, tol_valid = _tolerances(xy_distorted)
        r2max = brown_conrady_max_radius2(coeffs)
        xy, valid = bc_undistort(xy_distorted, c, r2max, max_iterations, tol, tol_valid)
        ctx.save_for_backward(xy, coeffs, valid)
        ctx.mark_non_differentiable(valid)
        return xy, valid

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_xy, _gvalid):
        xy, coeffs, valid = ctx.saved_tensors
        x, y = xy.unbind(-1)
        c = _bc_coeffs(coeffs)
        _, _, a, b, d = _bc_forward(x, y, c, with_jacobian=True)
        det = torch.where(valid, a * d - b * b, torch.ones_like(a))
        zero = torch.zeros((), dtype=g_xy.dtype, device=g_xy.device)
        gx = torch.where(valid, g_xy[..., 0], zero)
        gy = torch.where(valid, g_xy[..., 1], zero)
        # w = J^-T g  (J symmetric off-diagonal: J^T has the same b).
        wx = (d * gx - b * gy) / det
        wy = (a * gy - b * gx) / det
        g_coeffs = None
        if ctx.needs_input_grad[1]:
            Jk = _bc_coeff_jacobian(x, y, c, coeffs.shape[-1])  # (..., 2, D)
            g_full = -(Jk[..., 0, :] * wx.unsqueeze(-1) + Jk[..., 1, :] * wy.unsqueeze(-1))
            g_coeffs = _sum_to_shape(g_full, coeffs.shape)
        return torch.stack((wx, wy), dim=-1), g_coeffs, None


def _sum_to_shape(g: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    """Reduce a broadcast gradient back to ``shape``."""
    if g.shape == shape:
        return g
    lead = g.dim() - len(shape)
    g = g.sum(dim=tuple(range(lead))) if lead > 0 else g
    dims = tuple(
        i for i, (gs, s) in enumerate(zip(g.shape, shape, strict=True)) if s == 1 and gs != 1
    )
    return g.sum(dim=dims, keepdim=True) if dims else g


def brown_conrady_undistort(
    xy_distorted: torch.Tensor, coeffs: torch.Tensor, *, max_iterations: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Invert :func:`brown_conrady_distort` by Newton's method with exact implicit gradients.

    Args:
        xy_distorted: distorted normalised coordinates ``(..., 2)``.
        coeffs: ``(..., D)`` Brown-Conrady coefficients (``D`` in ``(4, 5, 8)``), broadcasting
            with ``xy_distorted``'s batch dims.
        max_iterations: fixed upper bound on Newton steps (the loop exits early once every
            residual is below ``64 eps (1 + |x_d|)``; float64 reaches about ``1e-15``).

    Returns:
        ``(xy, valid)``: undistorted coordinates ``(..., 2)`` and a boolean mask ``(...)``.
        Invalid entries (outside the invertible region, or not converged) hold the input
        coordinates and get zero gradient.

    Examples:
        >>> k = torch.tensor([0.1, -0.05, 0.001, 0.002, 0.01], dtype=torch.float64)
        >>> xy = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
        >>> xy_u, valid = brown_conrady_undistort(brown_conrady_distort(xy, k), k)
        >>> bool(valid.all()), torch.allclose(xy_u, xy, atol=1e-14)
        (True, True)
    """
    check_shape(xy_distorted, ("...", 2), "xy_distorted")
    check_floating(xy_distorted, "xy_distorted")
    _bc_coeffs(coeffs)
    batch = broadcast_batch(("xy_distorted", xy_distorted.shape[:-1]),
                            ("coeffs", coeffs.shape[:-1]))
    xy_distorted = xy_distorted.expand(*batch, 2)
    return _BrownConradyUndistort.apply(xy_distorted, coeffs, max_iterations)


# --------------------------------------------------------------------------- Kannala-Brandt


def _kb_poly(theta2, k):
    """``1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8`` and ``d(theta_d)/d(theta)``."""
    k1, k2, k3, k4 = k.unbind(-1)
    poly = 1 + theta2 * (k1 + theta2 * (k2 + theta2 * (k3 + theta2 * k4)))
    dtheta_d = 1 + theta2 * (3 * k1 + theta2 * (5 * k2 + theta2 * (7 * k3 + theta2 * 9 * k4)))
    return poly, dtheta_d


def _check_kb(coeffs: torch.Tensor) -> None:
    if coeffs.shape[-1] != 4:
        raise ShapeError(
            f"Kannala-Brandt distortion must have 4 coefficients (last dim), got {coeffs.shape[-1]}"
        )


def kannala_brandt_max_theta(coeffs: torch.Tensor, *, samples: int = 2048) -> torch.Tensor:
    """Largest angle ``theta_max`` (radians, at most pi) on which ``theta_d(theta)`` increases.

    Found on a uniform grid of ``samples`` angles in ``(0, pi]``: the last grid angle before the
    first one where ``d theta_d / d theta <= 0`` (conservative by one grid step), or pi.

    Examples:
        >>> kannala_brandt_max_theta(torch.zeros(4))
        tensor(3.1416)
    """
    _check_kb(coeffs)
    grid = torch.linspace(0, torch.pi, samples + 1, dtype=coeffs.dtype, device=coeffs.device)[1:]
    _, dtd = _kb_poly(
        (grid * grid).reshape((1,) * (coeffs.dim() - 1) + (samples,)), coeffs.detach().unsqueeze(-2)
    )
    first_bad = torch.where(dtd <= 0, torch.arange(samples, device=coeffs.device), samples).amin(-1)
    prev = (first_bad - 1).clamp(min=0)
    tmax = torch.where(first_bad == 0, torch.zeros_like(grid[0]), grid[prev])
    return torch.where(first_bad >= samples, torch.full_like(tmax, torch.pi), tmax)


def _atan_over(s2: torch.Tensor) -> torch.Tensor:
    """``atan(s)/s`` for ``s = sqrt(s2) >= 0``, series below the per-dtype threshold."""

    small, s2_safe = safe_where_small(s2)
    s = s2_safe.sqrt()
    series = 1 - s2 * (1 / 3 - s2 * (1 / 5 - s2 / 7))
    return torch.where(small, series, torch.atan(s) / s)


def kannala_brandt_distort(
    points_cam: torch.Tensor, coeffs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fisheye (Kannala-Brandt, ``cv2.fisheye``) projection to distorted normalised coordinates.

    Args:
        points_cam: camera-frame points ``(..., 3)`` (OpenCV frame, any length unit).
        coeffs: ``(..., 4)`` ``(k1, k2, k3, k4)``, broadcasting with the points' batch dims.

    Returns:
        ``(xy_d, valid)``: ``theta_d (x, y) / r`` ``(..., 2)`` (unitless) and ``(...)`` bool,
        true for ``z > 0`` and ``theta < theta_max`` (:func:`kannala_brandt_max_theta`).  For
        ``z <= 0`` the values are computed as if ``z = 1`` (finite, meaningless).  On the
        optical axis (``theta = 0``) a series keeps values and gradients exact.

    Examples:
        >>> kannala_brandt_distort(torch.tensor([[0.0, 0.0, 2.0]]), torch.zeros(4))[0]
        tensor([[0., 0.]])
    """
    check_shape(points_cam, ("...", 3), "points_cam")
    _check_kb(coeffs)
    x, y, z = points_cam.unbind(-1)
    in_front = z > 0
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    s2 = (x * x + y * y) / (z_safe * z_safe)  # tan(theta)^2
    factor = _atan_over(s2)  # theta / tan(theta)
    theta2 = factor * factor * s2
    poly, _ = _kb_poly(theta2, coeffs)
    scale = factor * poly / z_safe
    valid = in_front & (theta2 < kannala_brandt_max_theta(coeffs).square())
    return torch.stack((x * scale, y * scale), dim=-1), valid


class _KannalaBrandtTheta(torch.autograd.Function):
    """Solve ``theta poly(theta^2) = theta_d`` (Newton); implicit-function backward."""

    @staticmethod
    def forward(ctx, theta_d, coeffs, max_iterations):
        tol, tol_valid = _tolerances(theta_d)
        scale = 1 + theta_d
        theta = theta_d.clone()
        for _ in range(max_iterations):
            poly, dtd = _kb_poly(theta * theta, coeffs)
            err = theta * poly - theta_d
            if not bool((err.abs() > tol * scale).any()):
                break
            theta = theta - err / dtd
        poly, dtd = _kb_poly(theta * theta, coeffs)
        residual = (theta * poly - theta_d).abs() / scale
        tmax = kannala_brandt_max_theta(coeffs)
        valid = (
            torch.isfinite(theta)
            & (residual <= tol_valid)
            & (theta >= 0)
            & (theta < tmax)
            & (dtd > 0)
        )
        theta = torch.where(valid, theta, theta_d)
        ctx.save_for_backward(theta, coeffs, valid)
        ctx.mark_non_differentiable(valid)
        return theta, valid

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g, _gvalid):
        theta, coeffs, valid = ctx.saved_tensors
        t2 = theta * theta
        _, dtd = _kb_poly(t2, coeffs)
        w = torch.where(valid, g, torch.zeros_like(g)) / torch.where(
            valid, dtd, torch.ones_like(dtd)
        )
        g_coeffs = None
        if ctx.needs_input_grad[1]:
            t3 = theta * t2
            cols = torch.stack((t3, t3 * t2, t3 * t2 * t2, t3 * t2 * t2 * t2), dim=-1)
            g_coeffs = _sum_to_shape(-cols * w.unsqueeze(-1), coeffs.shape)
        return w, g_coeffs, None


def _kb_solve(xy_distorted: torch.Tensor, coeffs: torch.Tensor, max_iterations: int):
    """``theta``, ``poly(theta^2)``, ``|x_d| > 0`` mask and solver validity."""
    check_shape(xy_distorted, ("...", 2), "xy_distorted")
    check_floating(xy_distorted, "xy_distorted")
    _check_kb(coeffs)
    batch = broadcast_batch(("xy_distorted", xy_distorted.shape[:-1]),
                            ("coeffs", coeffs.shape[:-1]))
    xy_distorted = xy_distorted.expand(*batch, 2)
    td2 = (xy_distorted * xy_distorted).sum(-1)
    off_axis = td2 > 0
    theta_d = torch.where(off_axis, td2, torch.ones_like(td2)).sqrt()
    theta, valid = _KannalaBrandtTheta.apply(theta_d, coeffs.expand(*batch, 4), max_iterations)
    theta = torch.where(off_axis, theta, torch.zeros_like(theta))
    valid = valid | ~off_axis
    poly, _ = _kb_poly(theta * theta, coeffs)
    return xy_distorted, theta, poly, valid


def kannala_brandt_undistort(
    xy_distorted: torch.Tensor, coeffs: torch.Tensor, *, max_iterations: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Invert :func:`kannala_brandt_distort` to undistorted normalised coordinates ``x/z, y/z``.

    Args:
        xy_distorted: ``(..., 2)`` distorted normalised coordinates.
        coeffs: ``(..., 4)`` ``(k1, k2, k3, k4)``.
        max_iterations: upper bound on the scalar Newton steps in ``theta``.

    Returns:
        ``(xy, valid)``: ``tan(theta) (x_d, y_d) / theta_d`` ``(..., 2)`` and ``(...)`` bool,
        false where the solve failed, ``theta >= theta_max`` or ``theta >= pi/2`` (no finite
        ``z``-normalised point; use :func:`kannala_brandt_unproject_directions` there).  Invalid
        entries hold the input coordinates and get zero gradient.

    Examples:
        >>> k = torch.tensor([0.05, -0.01, 0.002, 0.0], dtype=torch.float64)
        >>> p = torch.tensor([[0.3, -0.2, 1.0]], dtype=torch.float64)
        >>> xy, valid = kannala_brandt_undistort(kannala_brandt_distort(p, k)[0], k)
        >>> torch.allclose(xy, p[:, :2], atol=1e-14)
        True
    """
    xy_d, theta, poly, valid = _kb_solve(xy_distorted, coeffs, max_iterations)
    valid = valid & (theta < torch.pi / 2)
    t2 = theta * theta

    small, t2_safe = safe_where_small(t2)
    t_safe = torch.where(valid, t2_safe, torch.ones_like(t2_safe)).sqrt()
    tan_over = torch.where(small, 1 + t2 * (1 / 3 + t2 * 2 / 15), torch.tan(t_safe) / t_safe)
    scale = torch.where(valid, tan_over / poly, torch.ones_like(poly))
    return xy_d * scale.unsqueeze(-1), valid


def kannala_brandt_unproject_directions(
    xy_distorted: torch.Tensor, coeffs: torch.Tensor, *, max_iterations: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit camera-frame ray directions of distorted normalised fisheye coordinates.

    Unlike :func:`kannala_brandt_undistort` this is valid beyond 90 degrees from the axis (up
    to ``theta_max``).

    Returns:
        ``(directions, valid)``: ``(sin(theta) x_d/theta_d, sin(theta) y_d/theta_d, cos(theta))``
        ``(..., 3)`` and ``(...)`` bool.  Invalid entries are the optical axis ``(0, 0, 1)``.

    Examples:
        >>> d, v = kannala_brandt_unproject_directions(torch.zeros(1, 2), torch.zeros(4))
        >>> d
        tensor([[0., 0., 1.]])
    """
    xy_d, theta, poly, valid = _kb_solve(xy_distorted, coeffs, max_iterations)
    t2 = theta * theta

    small, t2_safe = safe_where_small(t2)
    t_safe = t2_safe.sqrt()
    sin_over = torch.where(small, 1 - t2 / 6 * (1 - t2 / 20), torch.sin(t_safe) / t_safe)
    s = (sin_over / poly).unsqueeze(-1)
    dirs = torch.cat((xy_d * s, torch.cos(theta).unsqueeze(-1)), dim=-1)
    axis = torch.zeros_like(dirs)
    axis[..., 2] = 1
    return torch.where(valid.unsqueeze(-1), dirs, axis), valid
