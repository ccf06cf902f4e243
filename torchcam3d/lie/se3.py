"""SE(3): rigid transforms as ``(..., 4, 4)`` matrices, tangent vectors ``xi = (rho, omega)``.

Tangent order is translation first, then rotation (docs/conventions.md), as in jaxlie and
Sophus. ``se3_exp(xi)`` returns ``[[R, V rho], [0, 1]]`` with ``R = so3_exp(omega)`` and ``V`` the
left Jacobian of SO(3).
"""

from __future__ import annotations

import torch

from .._checks import (
    as_tensor_like,
    broadcast_batch,
    check_floating,
    check_same_device_dtype,
    check_shape,
)
from ._coefficients import coefficients
from ._fast import se3_exp_fused
from .so3 import (
    so3_exp,
    so3_hat,
    so3_left_jacobian,
    so3_left_jacobian_inverse,
    so3_log,
    so3_vee,
    use_fused,
)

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
    "se3_adjoint",
    "se3_left_jacobian",
    "se3_right_jacobian",
    "se3_left_jacobian_inverse",
    "se3_right_jacobian_inverse",
    "se3_interpolate",
]


def se3_hat(xi: torch.Tensor) -> torch.Tensor:
    """``(..., 6) -> (..., 4, 4)`` twist matrix ``[[hat(omega), rho], [0, 0]]``.

    Examples:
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

    Examples:
        >>> xi = torch.arange(6.0)
        >>> torch.equal(se3_vee(se3_hat(xi)), xi)
        True
    """
    check_shape(Xi, ("...", 4, 4), "Xi")
    return torch.cat((Xi[..., :3, 3], so3_vee(Xi[..., :3, :3])), dim=-1)


def se3_from_rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Assemble ``(..., 4, 4)`` from a rotation ``(..., 3, 3)`` and a translation ``(..., 3)``.

    Examples:
        >>> se3_from_rt(torch.eye(3), torch.ones(3))[:3, 3]
        tensor([1., 1., 1.])
    """
    check_shape(R, ("...", 3, 3), "R")
    check_shape(t, ("...", 3), "t")
    check_same_device_dtype(("R", R), ("t", t))
    batch = broadcast_batch(("R", R.shape[:-2]), ("t", t.shape[:-1]))
    top = torch.cat((R.expand(*batch, 3, 3), t.expand(*batch, 3).unsqueeze(-1)), dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


def se3_to_rt(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split ``(..., 4, 4)`` into ``R (..., 3, 3)`` and ``t (..., 3)``."""
    check_shape(T, ("...", 4, 4), "T")
    return T[..., :3, :3], T[..., :3, 3]


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map se(3) -> SE(3), ``[[so3_exp(omega), J_l(omega) rho], [0, 1]]``.

    Uses the fused kernel of :mod:`torchcam3d.lie._fast` like :func:`so3_exp`.

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        Transforms ``(..., 4, 4)``.

    Examples:
        >>> T = se3_exp(torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        >>> T[:3, 3]
        tensor([1., 0., 0.])
    """
    check_shape(xi, ("...", 6), "xi")
    check_floating(xi, "xi")
    if use_fused(xi):
        return se3_exp_fused(xi)
    return _se3_exp_reference(xi)


def _se3_exp_reference(xi: torch.Tensor) -> torch.Tensor:
    """Composable (plain autograd, ``torch.func``-friendly) SE(3) exponential."""
    rho, omega = xi[..., :3], xi[..., 3:]
    B, C = coefficients("B C", (omega * omega).sum(-1))
    w_x_rho = torch.linalg.cross(omega, rho)
    t = rho + B.unsqueeze(-1) * w_x_rho + C.unsqueeze(-1) * torch.linalg.cross(omega, w_x_rho)
    return se3_from_rt(so3_exp(omega), t)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm SE(3) -> se(3), returning ``(rho, omega)`` with ``|omega|`` in ``[0, pi]``.

    Args:
        T: transforms ``(..., 4, 4)`` (the last row is ignored).

    Returns:
        Twists ``(..., 6)``.

    Examples:
        >>> xi = torch.tensor([0.3, -0.1, 0.2, 0.1, 0.2, -0.3], dtype=torch.float64)
        >>> torch.allclose(se3_log(se3_exp(xi)), xi, atol=1e-14)
        True
    """
    check_shape(T, ("...", 4, 4), "T")
    check_floating(T, "T")
    R, t = T[..., :3, :3], T[..., :3, 3]
    omega = so3_log(R)
    # V^{-1} = J_l(omega)^{-1} = I - hat/2 + D hat^2 (Barfoot 2017, eq. 7.77b)
    D = coefficients("D", (omega * omega).sum(-1))[0].unsqueeze(-1)
    w_x_t = torch.linalg.cross(omega, t)
    rho = t - 0.5 * w_x_t + D * torch.linalg.cross(omega, w_x_t)
    return torch.cat((rho, omega), dim=-1)


def se3_inverse(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform, ``[[R^T, -R^T t], [0, 1]]`` (exact, no matrix inverse).

    Examples:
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

    Examples:
        >>> se3_compose(torch.eye(4), torch.eye(4)).shape
        torch.Size([4, 4])
    """
    check_shape(c_from_b, ("...", 4, 4), "c_from_b")
    check_shape(b_from_a, ("...", 4, 4), "b_from_a")
    check_same_device_dtype(("c_from_b", c_from_b), ("b_from_a", b_from_a))
    return c_from_b @ b_from_a


def se3_apply(b_from_a: torch.Tensor, points_a: torch.Tensor) -> torch.Tensor:
    """Transform points: ``points_b = R @ points_a + t``.

    Args:
        b_from_a: ``(..., 4, 4)``.
        points_a: ``(..., P, 3)``; batch dimensions broadcast with ``b_from_a``'s.

    Returns:
        ``(..., P, 3)``.

    Examples:
        >>> se3_apply(torch.eye(4), torch.ones(5, 3)).shape
        torch.Size([5, 3])
    """
    check_shape(b_from_a, ("...", 4, 4), "b_from_a")
    check_shape(points_a, ("...", 3), "points_a")
    check_same_device_dtype(("b_from_a", b_from_a), ("points_a", points_a))
    R, t = b_from_a[..., :3, :3], b_from_a[..., :3, 3]
    return points_a @ R.transpose(-1, -2) + t.unsqueeze(-2)


def se3_adjoint(T: torch.Tensor) -> torch.Tensor:
    """Adjoint ``Ad_T = [[R, hat(t) R], [0, R]]`` for tangent order ``(rho, omega)``.

    ``T exp(xi) T^{-1} = exp(Ad_T xi)``.

    Args:
        T: transforms ``(..., 4, 4)``.

    Returns:
        ``(..., 6, 6)``.

    Examples:
        >>> se3_adjoint(torch.eye(4)).shape
        torch.Size([6, 6])
    """
    check_shape(T, ("...", 4, 4), "T")
    R, t = T[..., :3, :3], T[..., :3, 3]
    top = torch.cat((R, so3_hat(t) @ R), dim=-1)
    bottom = torch.cat((torch.zeros_like(R), R), dim=-1)
    return torch.cat((top, bottom), dim=-2)


def _q_matrix(rho: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
    """Barfoot's ``Q(rho, omega)`` (2017, eq. 7.86b), the off-diagonal block of ``J_l``.

    Coefficients ``C = (t - sin t) / t^3``, ``E = (t^2 + 2 cos t - 2) / (2 t^4)`` and
    ``F = (2 t - 3 sin t + t cos t) / (2 t^5) = -dC/d(t^2)``, all with series near 0.
    """
    W, P = so3_hat(omega), so3_hat(rho)
    C, E, dC = coefficients("C E dC", (omega * omega).sum(-1))
    C, E, F = C[..., None, None], E[..., None, None], -dC[..., None, None]
    WP, PW = W @ P, P @ W
    WPW = WP @ W
    return (
        0.5 * P
        + C * (WP + PW + WPW)
        + E * (W @ WP + PW @ W - 3 * WPW)
        + F * (WPW @ W + W @ WPW)
    )


def _block_upper(Jw: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
    top = torch.cat((Jw, Q), dim=-1)
    bottom = torch.cat((torch.zeros_like(Jw), Jw), dim=-1)
    return torch.cat((top, bottom), dim=-2)


def se3_left_jacobian(xi: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of SE(3), ``[[J_l(omega), Q(rho, omega)], [0, J_l(omega)]]``.

    ``exp(xi + d) = exp(J_l(xi) d) exp(xi)`` to first order (Barfoot 2017, eq. 7.85).

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        ``(..., 6, 6)``.

    Examples:
        >>> torch.equal(se3_left_jacobian(torch.zeros(6)), torch.eye(6))
        True
    """
    check_shape(xi, ("...", 6), "xi")
    check_floating(xi, "xi")
    rho, omega = xi[..., :3], xi[..., 3:]
    return _block_upper(so3_left_jacobian(omega), _q_matrix(rho, omega))


def se3_right_jacobian(xi: torch.Tensor) -> torch.Tensor:
    """Right Jacobian of SE(3), ``J_r(xi) = J_l(-xi)``: ``exp(xi + d) = exp(xi) exp(J_r d)``.

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        ``(..., 6, 6)``.

    Examples:
        >>> xi = torch.tensor([0.1, 0.2, 0.3, 0.3, -0.2, 0.1], dtype=torch.float64)
        >>> lhs = se3_left_jacobian(xi)
        >>> torch.allclose(lhs, se3_adjoint(se3_exp(xi)) @ se3_right_jacobian(xi))
        True
    """
    check_shape(xi, ("...", 6), "xi")
    return se3_left_jacobian(-xi)


def se3_left_jacobian_inverse(xi: torch.Tensor) -> torch.Tensor:
    """``J_l(xi)^{-1} = [[J^{-1}, -J^{-1} Q J^{-1}], [0, J^{-1}]]``, ``J = J_l(omega)``.

    Closed form (Barfoot 2017, eq. 7.95), no 6x6 inverse; needs ``|omega| < 2 pi``.

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        ``(..., 6, 6)``.

    Examples:
        >>> xi = torch.tensor([0.1, 0.2, 0.3, 0.3, -0.2, 0.1], dtype=torch.float64)
        >>> eye = torch.eye(6, dtype=torch.float64)
        >>> torch.allclose(se3_left_jacobian_inverse(xi) @ se3_left_jacobian(xi), eye)
        True
    """
    check_shape(xi, ("...", 6), "xi")
    check_floating(xi, "xi")
    rho, omega = xi[..., :3], xi[..., 3:]
    Jinv = so3_left_jacobian_inverse(omega)
    return _block_upper(Jinv, -Jinv @ _q_matrix(rho, omega) @ Jinv)


def se3_right_jacobian_inverse(xi: torch.Tensor) -> torch.Tensor:
    """``J_r(xi)^{-1} = J_l(-xi)^{-1}``.

    Args:
        xi: twists ``(..., 6)`` ordered ``(rho, omega)``.

    Returns:
        ``(..., 6, 6)``.

    Examples:
        >>> xi = torch.tensor([0.1, 0.2, 0.3, 0.3, -0.2, 0.1], dtype=torch.float64)
        >>> eye = torch.eye(6, dtype=torch.float64)
        >>> torch.allclose(se3_right_jacobian(xi) @ se3_right_jacobian_inverse(xi), eye)
        True
    """
    check_shape(xi, ("...", 6), "xi")
    return se3_left_jacobian_inverse(-xi)


def se3_interpolate(T0: torch.Tensor, T1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Geodesic interpolation ``T0 exp(t log(T0^{-1} T1))`` (constant body-frame twist).

    ``t = 0`` gives ``T0``, ``t = 1`` gives ``T1``; values outside ``[0, 1]`` extrapolate.
    Rotation and translation move together along the screw motion (not a separate slerp and
    lerp); if the relative rotation is exactly ``pi`` the axis chosen by :func:`se3_log` is used.

    Args:
        T0: ``(..., 4, 4)`` start transforms.
        T1: ``(..., 4, 4)`` end transforms.
        t: interpolation parameter, a float or a tensor ``(...)`` broadcasting with the batch.

    Returns:
        ``(..., 4, 4)``.

    Examples:
        >>> T1 = se3_exp(torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.5], dtype=torch.float64))
        >>> T = se3_interpolate(torch.eye(4, dtype=torch.float64), T1, 0.5)
        >>> torch.allclose(T @ T, T1)
        True
    """
    check_shape(T0, ("...", 4, 4), "T0")
    check_shape(T1, ("...", 4, 4), "T1")
    check_same_device_dtype(("T0", T0), ("T1", T1))
    t = as_tensor_like(t, T0, "t")
    xi = se3_log(se3_inverse(T0) @ T1)
    return T0 @ se3_exp(t.unsqueeze(-1) * xi)
