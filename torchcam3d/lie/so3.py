"""SO(3): rotations as ``(..., 3, 3)`` matrices, tangent vectors ``omega (..., 3)``.

``so3_exp(omega) = expm(hat(omega))`` (Rodrigues), ``so3_log`` its inverse on angles in
``[0, pi]``.  Small-angle coefficients switch to Taylor series on ``theta**2`` with the per-dtype
threshold of :mod:`torchcam3d._numerics`, with safe inputs in the unused branch.
"""

from __future__ import annotations

import torch
import torch.autograd.forward_ad as fwAD

from .._checks import ShapeError, check_floating, check_shape
from ._coefficients import coefficients
from ._fast import _rot_entries, functorch_active, so3_exp_fused
from .quaternion import matrix_to_quaternion, unit_quaternion_to_rotvec

__all__ = [
    "so3_hat",
    "so3_vee",
    "so3_exp",
    "so3_log",
    "so3_coefficients",
    "so3_left_jacobian",
    "so3_right_jacobian",
    "so3_left_jacobian_inverse",
    "so3_right_jacobian_inverse",
]


def so3_hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of a 3-vector, ``hat(w) @ v == cross(w, v)``.

    Args:
        omega: ``(..., 3)``.

    Returns:
        ``(..., 3, 3)``.

    Examples:
        >>> so3_hat(torch.tensor([1.0, 2.0, 3.0]))
        tensor([[ 0., -3.,  2.],
                [ 3.,  0., -1.],
                [-2.,  1.,  0.]])
    """
    check_shape(omega, ("...", 3), "omega")
    x, y, z = omega.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), dim=-1).unflatten(-1, (3, 3))


def so3_vee(Omega: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`so3_hat`: ``(..., 3, 3) -> (..., 3)``.

    The input is not required to be exactly skew-symmetric; its skew part is used
    (``vee((A - A^T) / 2)``), which is the orthogonal projection onto so(3).

    Examples:
        >>> so3_vee(so3_hat(torch.tensor([1.0, 2.0, 3.0])))
        tensor([1., 2., 3.])
    """
    check_shape(Omega, ("...", 3, 3), "Omega")
    return 0.5 * torch.stack(
        (
            Omega[..., 2, 1] - Omega[..., 1, 2],
            Omega[..., 0, 2] - Omega[..., 2, 0],
            Omega[..., 1, 0] - Omega[..., 0, 1],
        ),
        dim=-1,
    )


def so3_coefficients(theta2: torch.Tensor, order: int = 2) -> tuple[torch.Tensor, ...]:
    """Rodrigues coefficients ``A = sin(t)/t``, ``B = (1-cos t)/t^2``, ``C = (t - sin t)/t^3``.

    Args:
        theta2: squared rotation angle ``(...)``.
        order: how many coefficients to return (1, 2 or 3).

    Returns:
        ``(A, B[, C])`` each ``(...)``, finite with finite gradients for every ``theta2 >= 0``.

    Examples:
        >>> [c.item() for c in so3_coefficients(torch.tensor(0.0), order=3)]
        [1.0, 0.5, 0.1666666716337204]
    """
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order}")
    if not isinstance(theta2, torch.Tensor):
        raise ShapeError(f"theta2 must be a torch.Tensor, got {type(theta2).__name__}")
    check_floating(theta2, "theta2")
    return tuple(coefficients(" ".join("ABC"[:order]), theta2))


def _so3_exp_composable(omega: torch.Tensor) -> torch.Tensor:
    """Composable (plain autograd, ``torch.func``-friendly) Rodrigues' formula: the fused
    kernel's entries (:func:`torchcam3d.lie._fast._rot_entries`) on safe-where coefficients."""
    x, y, z = omega.unbind(-1)
    t2 = x * x + y * y + z * z
    A, B = coefficients("A B", t2)
    return torch.stack(_rot_entries(x, y, z, A, B, t2), dim=-1).unflatten(-1, (3, 3))


def use_fused(x: torch.Tensor) -> bool:
    """Whether the fused autograd kernels may be used (not under torch.func or forward AD)."""
    if functorch_active():
        return False
    return fwAD.unpack_dual(x).tangent is None


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Exponential map so(3) -> SO(3) (Rodrigues' formula).

    Runs the fused kernel of :mod:`torchcam3d.lie._fast` (forward chunked on CPU,
    closed-form backward, double backward supported); under ``torch.func`` transforms or
    forward-mode AD the plain composable implementation is used.

    Args:
        omega: rotation vectors ``(..., 3)`` (axis times angle, radians).

    Returns:
        Rotation matrices ``(..., 3, 3)``.

    Examples:
        >>> R = so3_exp(torch.tensor([0.0, 0.0, torch.pi / 2], dtype=torch.float64))
        >>> R.round(decimals=6) + 0.0
        tensor([[ 0., -1.,  0.],
                [ 1.,  0.,  0.],
                [ 0.,  0.,  1.]], dtype=torch.float64)
    """
    check_shape(omega, ("...", 3), "omega")
    check_floating(omega, "omega")
    if use_fused(omega):
        return so3_exp_fused(omega)
    return _so3_exp_composable(omega)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Logarithm SO(3) -> so(3), rotation vectors with angle in ``[0, pi]``.

    Computed through the unit quaternion (Shepperd's branch selection, robust for every angle
    including exactly ``pi``, where a valid axis times ``pi`` is returned):
    ``omega = 2 atan2(|v|, w) v / |v|`` with ``w >= 0``.  For small ``s^2 = |v|^2`` the factor
    ``2 atan2(s, w) / s`` is replaced by its series ``(2/w) sum_k (-r)^k / (2k + 1)``,
    ``r = s^2 / w^2``, to ``k = 4`` (the omitted term ``r^5 / 11`` is below the dtype's
    resolution at the switch).

    Args:
        R: rotation matrices ``(..., 3, 3)``.

    Returns:
        Rotation vectors ``(..., 3)``.

    Examples:
        >>> w = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
        >>> torch.allclose(so3_log(so3_exp(w)), w, atol=1e-14)
        True
    """
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    return unit_quaternion_to_rotvec(matrix_to_quaternion(R))


def _jacobian(omega: torch.Tensor, c1: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    """``I + c1 hat(w) + c2 hat(w)^2`` with ``hat(w)^2 = w w^T - |w|^2 I``."""
    K = so3_hat(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    theta2 = (omega * omega).sum(-1)
    K2 = omega.unsqueeze(-1) * omega.unsqueeze(-2) - theta2[..., None, None] * eye
    return eye + c1[..., None, None] * K + c2[..., None, None] * K2


def so3_left_jacobian(omega: torch.Tensor) -> torch.Tensor:
    """Left Jacobian ``J_l(w) = I + B hat(w) + C hat(w)^2`` of SO(3).

    ``exp(w + d) = exp(J_l(w) d) exp(w)`` to first order in ``d``; ``J_l`` is also the ``V``
    matrix of :func:`~torchcam3d.lie.se3_exp` (``t = J_l(omega) rho``).  Coefficients
    ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` (Barfoot 2017, eq. 7.77a).

    Args:
        omega: rotation vectors ``(..., 3)`` (radians).

    Returns:
        ``(..., 3, 3)``.

    Examples:
        >>> so3_left_jacobian(torch.zeros(3))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    check_shape(omega, ("...", 3), "omega")
    check_floating(omega, "omega")
    B, C = coefficients("B C", (omega * omega).sum(-1))
    return _jacobian(omega, B, C)


def so3_right_jacobian(omega: torch.Tensor) -> torch.Tensor:
    """Right Jacobian ``J_r(w) = J_l(-w) = I - B hat(w) + C hat(w)^2`` of SO(3).

    ``exp(w + d) = exp(w) exp(J_r(w) d)`` to first order; ``J_l(w) = exp(w) J_r(w)``.

    Args:
        omega: rotation vectors ``(..., 3)``.

    Returns:
        ``(..., 3, 3)``.

    Examples:
        >>> w = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
        >>> torch.allclose(so3_right_jacobian(w), so3_left_jacobian(-w))
        True
    """
    check_shape(omega, ("...", 3), "omega")
    return so3_left_jacobian(-omega)


def so3_left_jacobian_inverse(omega: torch.Tensor) -> torch.Tensor:
    """``J_l(w)^{-1} = I - hat(w) / 2 + D hat(w)^2``, ``D = (1 - (t/2) cot(t/2)) / t^2``.

    Closed form (Barfoot 2017, eq. 7.77b), no matrix inverse; singular only at
    ``|w| = 2 pi k``, ``k >= 1`` (outside the range ``[0, pi]`` of :func:`so3_log`).

    Args:
        omega: rotation vectors ``(..., 3)`` with ``|omega| < 2 pi``.

    Returns:
        ``(..., 3, 3)``.

    Examples:
        >>> w = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
        >>> eye = torch.eye(3, dtype=torch.float64)
        >>> torch.allclose(so3_left_jacobian_inverse(w) @ so3_left_jacobian(w), eye)
        True
    """
    check_shape(omega, ("...", 3), "omega")
    check_floating(omega, "omega")
    D = coefficients("D", (omega * omega).sum(-1))[0]
    return _jacobian(omega, torch.full_like(D, -0.5), D)


def so3_right_jacobian_inverse(omega: torch.Tensor) -> torch.Tensor:
    """``J_r(w)^{-1} = J_l(-w)^{-1} = I + hat(w) / 2 + D hat(w)^2``.

    Args:
        omega: rotation vectors ``(..., 3)`` with ``|omega| < 2 pi``.

    Returns:
        ``(..., 3, 3)``.

    Examples:
        >>> w = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
        >>> eye = torch.eye(3, dtype=torch.float64)
        >>> torch.allclose(so3_right_jacobian(w) @ so3_right_jacobian_inverse(w), eye)
        True
    """
    check_shape(omega, ("...", 3), "omega")
    return so3_left_jacobian_inverse(-omega)
