"""Plain pure-torch formulas the tests compare the fast camera kernels against.

Written for reading, not speed: one expression per formula, the textbook order of terms, no
``addcmul`` chains, no in-place updates, no masking, autograd for every derivative that is not
the subject of the formula.  The fast paths (:mod:`.distortion`'s ``_bc_forward``, the
undistortion kernels of :mod:`._kernels`, the fused projection of :mod:`._fused`, bundle
adjustment's :mod:`torchcam3d.optim._ba_model`) must agree with these to rounding.
"""

from __future__ import annotations

import torch

__all__ = ["brown_conrady_distort", "brown_conrady_jacobian", "pinhole_project"]


def _coefficients(coeffs: torch.Tensor) -> list[torch.Tensor]:
    """The eight ``(...)`` coefficients ``k1, k2, p1, p2, k3, k4, k5, k6`` (absent: zero)."""
    c = list(coeffs.unbind(-1))
    return c + [torch.zeros_like(c[0])] * (8 - len(c))


def brown_conrady_distort(xy: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
    """OpenCV's Brown-Conrady model on ``(..., 2)`` normalised coordinates, ``D <= 8``.

    Examples:
        >>> brown_conrady_distort(torch.tensor([0.5, 0.0]), torch.tensor([0.1, 0.0, 0.0, 0.0]))
        tensor([0.5125, 0.0000])
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(coeffs)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack((xd, yd), dim=-1)


def brown_conrady_jacobian(xy: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
    """``d distort / d xy`` ``(..., 2, 2)`` of :func:`brown_conrady_distort`, by hand.

    With ``radial = N / M`` and ``radial' = (N' M - N M') / M^2`` (derivatives in ``r2``):
    ``d x_d / d x = radial + 2 x^2 radial' + 2 p1 y + 6 p2 x`` and so on.

    Examples:
        >>> brown_conrady_jacobian(torch.zeros(2), torch.zeros(4))
        tensor([[1., 0.],
                [0., 1.]])
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(coeffs)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    num = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    den = 1 + k4 * r2 + k5 * r2**2 + k6 * r2**3
    dnum = k1 + 2 * k2 * r2 + 3 * k3 * r2**2
    dden = k4 + 2 * k5 * r2 + 3 * k6 * r2**2
    radial = num / den
    dradial = (dnum * den - num * dden) / den**2
    a = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
    b = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
    d = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
    return torch.stack((torch.stack((a, b), -1), torch.stack((b, d), -1)), -2)


def pinhole_project(
    points_cam: torch.Tensor, intrinsics: torch.Tensor, coeffs: torch.Tensor | None
) -> torch.Tensor:
    """Pixels ``(..., 2)`` of camera-frame points: ``(fx x_d + cx, fy y_d + cy)``.

    ``intrinsics (..., 4)`` is ``(fx, fy, cx, cy)``; ``coeffs`` Brown-Conrady or ``None``.
    No validity test (points are assumed in front of the camera and in range).

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 40.0])
        >>> pinhole_project(torch.tensor([1.0, 1.0, 4.0]), K, None)
        tensor([75., 65.])
    """
    xy = points_cam[..., :2] / points_cam[..., 2:]
    if coeffs is not None:
        xy = brown_conrady_distort(xy, coeffs)
    return xy * intrinsics[..., :2] + intrinsics[..., 2:]
