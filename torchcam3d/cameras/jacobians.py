"""Analytic Jacobians of the projection (for bundle adjustment and calibration).

All Jacobians are of the *pixels* ``(u, v)`` (torchcam3d convention) and have the output on
the second-to-last axis: ``d_x`` has shape ``(..., 2, n_x)`` with row 0 for ``u`` and row 1 for
``v``.  They are exact (no finite differences) and equal to ``torch.autograd`` of
:func:`~torchcam3d.cameras.projection.pinhole_project` /
:func:`~torchcam3d.cameras.projection.fisheye_project` at valid points (tested).

Parameter conventions:

* ``d_points_cam (..., 2, 3)``: w.r.t. the camera-frame point.
* ``d_intrinsics (..., 2, 4)``: w.r.t. ``(fx, fy, cx, cy)`` in pixels -- *not* the log-focal
  residuals of the camera modules (multiply the first two columns by ``fx``, ``fy`` for those).
* ``d_distortion (..., 2, D)``: w.r.t. the coefficients in OpenCV order.
* ``d_pose (..., 2, 6)``: w.r.t. a *left* perturbation ``xi = (rho, omega)`` of
  ``cam_from_world``: ``T <- se3_exp(xi) @ T`` at ``xi = 0``.  Then
  ``d p_cam / d xi = [I | -hat(p_cam)]``.  For the camera modules this equals the derivative
  w.r.t. ``delta`` only where ``delta = 0``; an optimiser should fold each step into the initial
  pose (``T <- se3_exp(step) @ T``) and re-linearise at zero.
* ``d_points_world (..., 2, 3)``: ``d_points_cam @ R``.

Rows of invalid points (``z <= 0``, or outside the distortion's valid range) are set to zero,
so they drop out of normal equations; the returned ``valid`` mask says which they are.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .._checks import check_shape
from ..lie import so3_hat
from .distortion import (
    _atan_over,
    _bc_coeff_jacobian,
    _bc_coeffs,
    _bc_forward,
    _kb_poly,
    brown_conrady_max_radius2,
    kannala_brandt_max_theta,
)

__all__ = [
    "ProjectionJacobians",
    "pinhole_project_jacobians",
    "fisheye_project_jacobians",
    "orthographic_project_jacobians",
    "pose_jacobian_from_point_jacobian",
]


class ProjectionJacobians(NamedTuple):
    """Pixels and their Jacobians (see the module docstring for conventions)."""

    pixels: torch.Tensor  #: ``(..., 2)``
    valid: torch.Tensor  #: ``(...)`` bool
    d_points_cam: torch.Tensor  #: ``(..., 2, 3)``
    d_intrinsics: torch.Tensor  #: ``(..., 2, 4)`` w.r.t. ``(fx, fy, cx, cy)``
    d_distortion: torch.Tensor | None  #: ``(..., 2, D)`` or ``None`` without distortion


def _finish(u, v, valid, du_dp, dv_dp, intrinsics, xd, yd, d_dist):
    """Stack rows and zero the rows of invalid points."""
    fx, fy, cx, cy = intrinsics.unbind(-1)
    pixels = torch.stack((u, v), dim=-1)
    J_p = torch.stack((du_dp, dv_dp), dim=-2)  # (..., 2, 3)
    one, zero = torch.ones_like(xd), torch.zeros_like(xd)
    J_i = torch.stack(
        (torch.stack((xd, zero, one, zero), -1), torch.stack((zero, yd, zero, one), -1)), dim=-2
    )
    m = valid.unsqueeze(-1).unsqueeze(-1)
    J_p = torch.where(m, J_p, torch.zeros_like(J_p))
    J_i = torch.where(m, J_i, torch.zeros_like(J_i))
    if d_dist is not None:
        d_dist = torch.where(m, d_dist, torch.zeros_like(d_dist))
    return ProjectionJacobians(pixels, valid, J_p, J_i, d_dist)


def _normalise(points_cam):
    """``valid = z > 0``, ``1 / z`` (safe ``z = 1`` where invalid) and ``(x/z, y/z)``."""
    x, y, z = points_cam.unbind(-1)
    valid = z > 0
    inv_z = 1 / torch.where(valid, z, torch.ones_like(z))
    return valid, inv_z, x * inv_z, y * inv_z


def _point_rows(inv_z, xn, yn, fx, fy, a, b, d):
    """``d (u, v) / d points_cam``: ``diag(fx, fy) [[a, b], [b, d]] d(xn, yn)/dp``, with
    ``d(xn, yn)/dp = [[1/z, 0, -xn/z], [0, 1/z, -yn/z]]``."""
    zero = torch.zeros_like(inv_z)
    dxn = torch.stack((inv_z, zero, -xn * inv_z), dim=-1)
    dyn = torch.stack((zero, inv_z, -yn * inv_z), dim=-1)
    du_dp = (fx * a).unsqueeze(-1) * dxn + (fx * b).unsqueeze(-1) * dyn
    dv_dp = (fy * b).unsqueeze(-1) * dxn + (fy * d).unsqueeze(-1) * dyn
    return du_dp, dv_dp


def pinhole_project_jacobians(
    points_cam: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor | None = None
) -> ProjectionJacobians:
    """Pinhole (+ Brown-Conrady) projection and its analytic Jacobians.

    Args:
        points_cam: ``(..., 3)`` camera-frame points (OpenCV frame).
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)`` pixels, broadcasting with the points.
        distortion: ``None`` or ``(..., D)`` Brown-Conrady coefficients, ``D`` in ``(4, 5, 8)``.

    Returns:
        :class:`ProjectionJacobians` ``(pixels, valid, d_points_cam, d_intrinsics,
        d_distortion)``; pixels are those of
        :func:`~torchcam3d.cameras.projection.pinhole_project`.

    Examples:
        >>> intrinsics = torch.tensor([100.0, 100.0, 0.0, 0.0])
        >>> J = pinhole_project_jacobians(torch.tensor([0.0, 0.0, 2.0]), intrinsics)
        >>> J.d_points_cam
        tensor([[50.,  0., -0.],
                [ 0., 50., -0.]])
    """
    check_shape(points_cam, ("...", 3), "points_cam")
    check_shape(intrinsics, ("...", 4), "intrinsics")
    valid, inv_z, xn, yn = _normalise(points_cam)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    if distortion is None:
        xd, yd = xn, yn
        a, b, d = torch.ones_like(xn), torch.zeros_like(xn), torch.ones_like(xn)
        d_dist = None
    else:
        c = _bc_coeffs(distortion)
        in_range = (xn * xn + yn * yn) < brown_conrady_max_radius2(distortion)
        valid = valid & in_range
        xs = torch.where(valid, xn, torch.zeros_like(xn))
        ys = torch.where(valid, yn, torch.zeros_like(yn))
        xd, yd, a, b, d = _bc_forward(xs, ys, c, with_jacobian=True)
        xd, yd = torch.where(valid, xd, xn), torch.where(valid, yd, yn)
        Jk = _bc_coeff_jacobian(xs, ys, c, distortion.shape[-1])
        scale = torch.stack((fx, fy), dim=-1).unsqueeze(-1)
        d_dist = Jk * scale
    du_dp, dv_dp = _point_rows(inv_z, xn, yn, fx, fy, a, b, d)
    return _finish(fx * xd + cx, fy * yd + cy, valid, du_dp, dv_dp, intrinsics, xd, yd, d_dist)


def fisheye_project_jacobians(
    points_cam: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor
) -> ProjectionJacobians:
    """Kannala-Brandt (OpenCV fisheye) projection and its analytic Jacobians.

    Same conventions as :func:`pinhole_project_jacobians`; ``distortion`` is ``(..., 4)``.
    On the optical axis the limits are used (``d(x_d)/d(x/z) = 1`` there).

    Examples:
        >>> intrinsics = torch.tensor([100.0, 100.0, 0.0, 0.0])
        >>> J = fisheye_project_jacobians(torch.tensor([0.0, 0.0, 2.0]), intrinsics, torch.zeros(4))
        >>> J.d_points_cam
        tensor([[50.,  0.,  0.],
                [ 0., 50.,  0.]])
    """
    check_shape(points_cam, ("...", 3), "points_cam")
    check_shape(intrinsics, ("...", 4), "intrinsics")
    check_shape(distortion, ("...", 4), "distortion")
    valid, inv_z, xn, yn = _normalise(points_cam)
    s2 = xn * xn + yn * yn
    factor = _atan_over(s2)  # theta / s, s = tan(theta)
    theta2 = factor * factor * s2
    valid = valid & (theta2 < kannala_brandt_max_theta(distortion).square())
    poly, dtd = _kb_poly(theta2, distortion)
    g = factor * poly  # x_d = g(s2) xn
    # dg/ds2 = (dtheta_d/dtheta * dtheta/ds - theta_d / s) / (2 s^2), with dtheta/ds = 1/(1+s^2);
    # series for small s2: g = 1 + (k1 - 1/3) s2 + (k2 - k1 + 1/5) s2^2 + O(s2^3).  dg enters
    # the Jacobian times s2, so the series' error there is O(s2^3): switch at 0.1 eps^(1/3).
    # The closed form loses ~eps/s2 relative in dg, i.e. ~eps absolute after the factor s2.
    small = s2 < 0.1 * torch.finfo(s2.dtype).eps ** (1 / 3)
    s2_safe = torch.where(small, torch.ones_like(s2), s2)
    s_safe = s2_safe.sqrt()
    theta_safe = torch.atan(s_safe)
    poly_safe, dtd_safe = _kb_poly(theta_safe * theta_safe, distortion)
    closed = (dtd_safe / (1 + s2_safe) - theta_safe * poly_safe / s_safe) / (2 * s2_safe)
    k1, k2 = distortion[..., 0], distortion[..., 1]
    series = (k1 - 1 / 3) + 2 * s2 * (k2 - k1 + 1 / 5)
    dg = torch.where(small, series, closed)
    xd, yd = g * xn, g * yn
    # d(x_d, y_d)/d(xn, yn) = g I + 2 dg [xn; yn][xn, yn]
    a, b, d = g + 2 * dg * xn * xn, 2 * dg * xn * yn, g + 2 * dg * yn * yn
    fx, fy, cx, cy = intrinsics.unbind(-1)
    du_dp, dv_dp = _point_rows(inv_z, xn, yn, fx, fy, a, b, d)
    t2 = theta2
    powers = torch.stack((t2, t2 * t2, t2 * t2 * t2, t2 * t2 * t2 * t2), dim=-1) * factor.unsqueeze(
        -1
    )
    d_dist = torch.stack(
        ((fx * xn).unsqueeze(-1) * powers, (fy * yn).unsqueeze(-1) * powers), dim=-2
    )
    return _finish(fx * xd + cx, fy * yd + cy, valid, du_dp, dv_dp, intrinsics, xd, yd, d_dist)


def pose_jacobian_from_point_jacobian(
    d_points_cam: torch.Tensor, points_cam: torch.Tensor
) -> torch.Tensor:
    """``d pixels / d xi`` for the left perturbation ``T <- exp(xi) T``, ``xi = (rho, omega)``.

    Args:
        d_points_cam: ``(..., 2, 3)``.
        points_cam: ``(..., 3)`` the camera-frame points at which it was evaluated.

    Returns:
        ``(..., 2, 6)`` ``d_points_cam @ [I | -hat(points_cam)]``.

    Examples:
        >>> J = pose_jacobian_from_point_jacobian(torch.eye(3)[:2], torch.tensor([0.0, 0.0, 1.0]))
        >>> J[0].tolist()
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    """
    return torch.cat((d_points_cam, -d_points_cam @ so3_hat(points_cam)), dim=-1)


def orthographic_project_jacobians(
    points_cam: torch.Tensor, intrinsics: torch.Tensor
) -> ProjectionJacobians:
    """Orthographic projection ``u = fx x + cx`` and its Jacobians (``d_distortion`` is None).

    ``valid`` is ``z > 0``; as for the other models, rows of invalid points are zero.

    Examples:
        >>> J = orthographic_project_jacobians(torch.ones(3), torch.tensor([2.0, 3.0, 0.0, 0.0]))
        >>> J.d_points_cam
        tensor([[2., 0., 0.],
                [0., 3., 0.]])
    """
    check_shape(points_cam, ("...", 3), "points_cam")
    check_shape(intrinsics, ("...", 4), "intrinsics")
    x, y, z = points_cam.unbind(-1)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    zero = torch.zeros_like(x)
    du_dp = torch.stack((fx + zero, zero, zero), dim=-1)
    dv_dp = torch.stack((zero, fy + zero, zero), dim=-1)
    return _finish(fx * x + cx, fy * y + cy, z > 0, du_dp, dv_dp, intrinsics, x, y, None)
