"""SO(3): rotations as ``(..., 3, 3)`` matrices, tangent vectors ``omega (..., 3)``.

``so3_exp(omega) = expm(hat(omega))`` (Rodrigues), ``so3_log`` its inverse on angles in
``[0, pi]``.  Small-angle coefficients switch to Taylor series on ``theta**2`` with the per-dtype
threshold of :mod:`torchcam3d._numerics`, with safe inputs in the unused branch.
"""

from __future__ import annotations

import torch

from .._checks import check_floating, check_shape
from .._numerics import safe_where_small

__all__ = [
    "so3_hat",
    "so3_vee",
    "so3_exp",
    "so3_log",
    "so3_coefficients",
]


def so3_hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of a 3-vector, ``hat(w) @ v == cross(w, v)``.

    Args:
        omega: ``(..., 3)``.

    Returns:
        ``(..., 3, 3)``.

    Example:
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

    Example:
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
    """
    small, t2 = safe_where_small(theta2)
    t = t2.sqrt()
    # Closed forms evaluated on the safe input; B uses the half-angle identity
    # 1 - cos t = 2 sin^2(t/2), which has no cancellation.
    s = torch.sin(t)
    A = torch.where(small, 1 - theta2 / 6 * (1 - theta2 / 20), s / t)
    half = torch.sin(0.5 * t)
    B = torch.where(small, 0.5 - theta2 / 24 * (1 - theta2 / 30), 2 * half * half / t2)
    if order == 1:
        return (A,)
    if order == 2:
        return A, B
    C = torch.where(small, 1.0 / 6 - theta2 / 120 * (1 - theta2 / 42), (t - s) / (t2 * t))
    return A, B, C


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Exponential map so(3) -> SO(3) (Rodrigues' formula).

    Args:
        omega: rotation vectors ``(..., 3)`` (axis times angle, radians).

    Returns:
        Rotation matrices ``(..., 3, 3)``.

    Example:
        >>> R = so3_exp(torch.tensor([0.0, 0.0, torch.pi / 2], dtype=torch.float64))
        >>> R.round(decimals=6) + 0.0
        tensor([[ 0., -1.,  0.],
                [ 1.,  0.,  0.],
                [ 0.,  0.,  1.]], dtype=torch.float64)
    """
    check_shape(omega, ("...", 3), "omega")
    check_floating(omega, "omega")
    x, y, z = omega.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    A, B = so3_coefficients(xx + yy + zz)
    Bxy, Bxz, Byz = B * x * y, B * x * z, B * y * z
    Ax, Ay, Az = A * x, A * y, A * z
    R = torch.stack(
        (
            1 - B * (yy + zz), Bxy - Az, Bxz + Ay,
            Bxy + Az, 1 - B * (xx + zz), Byz - Ax,
            Bxz - Ay, Byz + Ax, 1 - B * (xx + yy),
        ),
        dim=-1,
    )
    return R.unflatten(-1, (3, 3))


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Logarithm SO(3) -> so(3), rotation vectors with angle in ``[0, pi]``.

    Computed through the unit quaternion (Shepperd's branch selection, robust for every angle
    including exactly ``pi``, where a valid axis times ``pi`` is returned):
    ``omega = 2 atan2(|v|, w) v / |v|`` with ``w >= 0``.  The factor ``2 atan2(s, w) / s`` is
    replaced by its series ``(2/w) sum_k (-r)^k / (2k + 1)``, ``r = s^2 / w^2``, to ``k = 4`` (the omitted term
    ``r^5 / 11`` is below the dtype's resolution at the switch) for small ``s^2``.

    Args:
        R: rotation matrices ``(..., 3, 3)``.

    Returns:
        Rotation vectors ``(..., 3)``.

    Example:
        >>> w = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
        >>> torch.allclose(so3_log(so3_exp(w)), w, atol=1e-14)
        True
    """
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    from .conversions import matrix_to_quaternion  # local: conversions imports this module

    q = matrix_to_quaternion(R)
    # Canonical hemisphere w >= 0 keeps the angle in [0, pi].
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    s2 = (v * v).sum(-1)
    # Switch on the squared half-angle sine; the quaternion is unit so w ~ 1 there.
    small, s2_safe = safe_where_small(s2)
    s = s2_safe.sqrt()
    # The series branch divides by w: feed it 1 where it is not used (w may be 0 at pi).
    w_series = torch.where(small, w, torch.ones_like(w))
    closed = 2 * torch.atan2(s, w) / s
    r = s2 / (w_series * w_series)
    series = 2 / w_series * (1 - r * (1 / 3 - r * (1 / 5 - r * (1 / 7 - r / 9))))
    factor = torch.where(small, series, closed)
    return factor.unsqueeze(-1) * v
