"""SE(3): rigid transforms as ``(..., 4, 4)`` matrices, tangent vectors ``xi = (rho, omega)``.

Tangent order is translation first, then rotation (DESIGN.md section 2), as in jaxlie and
Sophus. ``se3_exp(xi)`` returns ``[[R, V rho], [0, 1]]`` with ``R = so3_exp(omega)`` and ``V`` the
left Jacobian of SO(3).
"""

from __future__ import annotations

import torch

from .._checks import check_floating, check_shape
from .._numerics import safe_where_small
from .so3 import so3_coefficients, so3_exp, so3_hat, so3_log, so3_vee

__all__ = [
    "se3_hat",
    "se3_vee",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "se3_compose",
    "se3_apply",
    "se3_from_rt",
    "se3_to_rt",
]


def se3_hat(xi: torch.Tensor) -> torch.Tensor:
    """``(..., 6) -> (..., 4, 4)`` twist matrix ``[[hat(omega), rho], [0, 0]]``.

    Example:
        >>> se3_hat(torch.tensor([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]))[:3, 3]
        tensor([1., 2., 3.])
    """
    check_shape(xi, ("...", 6), "xi")
    rho, omega = xi[..., :3], xi[..., 3:]
    top = torch.cat((so3_hat(omega), rho.unsqueeze(-1)), dim=-1)  # (..., 3, 4)
    bottom = torch.zeros_like(top[..., :1, :])
    return torch.cat((top, bottom), dim=-2)


def se3_vee(Xi: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`se3_hat`: ``(..., 4, 4) -> (..., 6)`` as ``(rho, omega)``.

    Example:
        >>> xi = torch.arange(6.0)
        >>> torch.equal(se3_vee(se3_hat(xi)), xi)
        True
    """
    check_shape(Xi, ("...", 4, 4), "Xi")
    return torch.cat((Xi[..., :3, 3], so3_vee(Xi[..., :3, :3])), dim=-1)


def se3_from_rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Assemble ``(..., 4, 4)`` from a rotation ``(..., 3, 3)`` and a translation ``(..., 3)``.

    Example:
        >>> se3_from_rt(torch.eye(3), torch.ones(3))[:3, 3]
        tensor([1., 1., 1.])
    """
    check_shape(R, ("...", 3, 3), "R")
    check_shape(t, ("...", 3), "t")
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat((R.expand(*batch, 3, 3), t.expand(*batch, 3).unsqueeze(-1)), dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


def se3_to_rt(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split ``(..., 4, 4)`` into ``R (..., 3, 3)`` and ``t (..., 3)``."""
    check_shape(T, ("...", 4, 4), "T")
    return T[..., :3, :3], T[..., :3, 3]


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map se(3) -> SE(3).

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        Transforms ``(..., 4, 4)``.

    Example:
        >>> T = se3_exp(torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        >>> T[:3, 3]
        tensor([1., 0., 0.])
    """
    check_shape(xi, ("...", 6), "xi")
    check_floating(xi, "xi")
    rho, omega = xi[..., :3], xi[..., 3:]
    theta2 = (omega * omega).sum(-1)
    _, B, C = so3_coefficients(theta2, order=3)
    w_x_rho = torch.linalg.cross(omega, rho)
    t = rho + B.unsqueeze(-1) * w_x_rho + C.unsqueeze(-1) * torch.linalg.cross(omega, w_x_rho)
    return se3_from_rt(so3_exp(omega), t)


def _v_inverse_coefficient(theta2: torch.Tensor) -> torch.Tensor:
    """``D = (1 - (t/2) cot(t/2)) / t^2`` of ``V^{-1} = I - hat/2 + D hat^2``.

    Series ``1/12 + t^2/720 + t^4/30240`` below the threshold (omitted term ``t^6/1209600``).
    Valid for ``t`` in ``[0, pi]`` (the range of :func:`so3_log`).
    """
    small, t2 = safe_where_small(theta2)
    half = 0.5 * t2.sqrt()
    closed = (1 - half * torch.cos(half) / torch.sin(half)) / t2
    series = 1.0 / 12 + theta2 / 720 * (1 + theta2 / 42)
    return torch.where(small, series, closed)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm SE(3) -> se(3), returning ``(rho, omega)`` with ``|omega|`` in ``[0, pi]``.

    Args:
        T: transforms ``(..., 4, 4)`` (the last row is ignored).

    Returns:
        Twists ``(..., 6)``.

    Example:
        >>> xi = torch.tensor([0.3, -0.1, 0.2, 0.1, 0.2, -0.3], dtype=torch.float64)
        >>> torch.allclose(se3_log(se3_exp(xi)), xi, atol=1e-14)
        True
    """
    check_shape(T, ("...", 4, 4), "T")
    check_floating(T, "T")
    R, t = T[..., :3, :3], T[..., :3, 3]
    omega = so3_log(R)
    D = _v_inverse_coefficient((omega * omega).sum(-1)).unsqueeze(-1)
    w_x_t = torch.linalg.cross(omega, t)
    rho = t - 0.5 * w_x_t + D * torch.linalg.cross(omega, w_x_t)
    return torch.cat((rho, omega), dim=-1)


def se3_inverse(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform, ``[[R^T, -R^T t], [0, 1]]`` (exact, no matrix inverse).

    Example:
        >>> T = se3_exp(torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], dtype=torch.float64))
        >>> torch.allclose(se3_inverse(T) @ T, torch.eye(4, dtype=torch.float64))
        True
    """
    check_shape(T, ("...", 4, 4), "T")
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return se3_from_rt(Rt, -(Rt @ t.unsqueeze(-1)).squeeze(-1))


def se3_compose(c_from_b: torch.Tensor, b_from_a: torch.Tensor) -> torch.Tensor:
    """``c_from_a = c_from_b @ b_from_a`` with broadcasting over batch dimensions.

    Example:
        >>> se3_compose(torch.eye(4), torch.eye(4)).shape
        torch.Size([4, 4])
    """
    check_shape(c_from_b, ("...", 4, 4), "c_from_b")
    check_shape(b_from_a, ("...", 4, 4), "b_from_a")
    return c_from_b @ b_from_a


def se3_apply(b_from_a: torch.Tensor, points_a: torch.Tensor) -> torch.Tensor:
    """Transform points: ``points_b = R @ points_a + t``.

    Args:
        b_from_a: ``(..., 4, 4)``.
        points_a: ``(..., P, 3)``; batch dimensions broadcast with ``b_from_a``'s.

    Returns:
        ``(..., P, 3)``.

    Example:
        >>> se3_apply(torch.eye(4), torch.ones(5, 3)).shape
        torch.Size([5, 3])
    """
    check_shape(b_from_a, ("...", 4, 4), "b_from_a")
    check_shape(points_a, ("...", 3), "points_a")
    R, t = b_from_a[..., :3, :3], b_from_a[..., :3, 3]
    return points_a @ R.transpose(-1, -2) + t.unsqueeze(-2)
