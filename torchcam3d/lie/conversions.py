"""Rotation conversions: axis-angle, rotation vectors, the 6D representation, distances, sampling.

Quaternion conversions live in :mod:`torchcam3d.lie.quaternion` (scalar-first ``(w, x, y, z)``,
re-exported here); Euler angles in :mod:`torchcam3d.lie.euler`.
"""

from __future__ import annotations

import torch

from .._checks import check_floating, check_same_device_dtype, check_shape
from .._numerics import near_zero_threshold
from .quaternion import matrix_to_quaternion, quaternion_to_matrix, random_quaternion
from .so3 import so3_exp, so3_log

__all__ = [
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "rotation_angle",
    "rotation_angle_between",
    "geodesic_distance",
    "random_rotation",
]


def axis_angle_to_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation by ``angle`` (radians, right-handed) about ``axis`` (normalised here).

    Args:
        axis: ``(..., 3)``, non-zero (any length; it is normalised).
        angle: ``(...)`` radians, broadcasting with ``axis``'s batch shape.

    Returns:
        ``(..., 3, 3)``.

    Raises:
        ValueError: if an axis is zero.

    Examples:
        >>> R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 2.0]), torch.tensor(torch.pi / 2))
        >>> (R @ torch.tensor([1.0, 0.0, 0.0])).round(decimals=6) + 0.0
        tensor([0., 1., 0.])
    """
    check_shape(axis, ("...", 3), "axis")
    check_floating(axis, "axis")
    if not isinstance(angle, torch.Tensor):
        angle = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    check_same_device_dtype(("axis", axis), ("angle", angle))
    norm = torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    if bool((norm <= near_zero_threshold(axis.dtype)).any()):
        raise ValueError("axis contains a zero vector; a rotation axis must be non-zero")
    return so3_exp(axis / norm * angle.unsqueeze(-1))


def matrix_to_axis_angle(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit axis and angle in ``[0, pi]`` of rotation matrices.

    For the identity (angle exactly 0) the axis is undefined; ``(1, 0, 0)`` is returned there,
    with zero gradient.  At angle ``pi`` the axis sign is the one chosen by :func:`so3_log`.

    Args:
        R: ``(..., 3, 3)``.

    Returns:
        ``axis (..., 3)`` unit vectors and ``angle (...)`` radians.

    Examples:
        >>> axis, angle = matrix_to_axis_angle(so3_exp(torch.tensor([0.0, 0.5, 0.0])))
        >>> axis, angle
        (tensor([0., 1., 0.]), tensor(0.5000))
    """
    omega = so3_log(R)
    theta2 = (omega * omega).sum(-1, keepdim=True)
    nonzero = theta2 > near_zero_threshold(R.dtype) ** 2
    theta = torch.where(nonzero, theta2, torch.ones_like(theta2)).sqrt()
    default = torch.zeros_like(omega)
    default[..., 0] = 1
    axis = torch.where(nonzero, omega / theta, default)
    return axis, torch.where(nonzero, theta, torch.zeros_like(theta)).squeeze(-1)


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Alias of :func:`~torchcam3d.lie.so3_exp`: rotation vector (axis * angle) to matrix.

    Examples:
        >>> rotvec_to_matrix(torch.zeros(3)).diagonal()
        tensor([1., 1., 1.])
    """
    check_shape(rotvec, ("...", 3), "rotvec")
    check_floating(rotvec, "rotvec")
    return so3_exp(rotvec)


def matrix_to_rotvec(R: torch.Tensor) -> torch.Tensor:
    """Alias of :func:`~torchcam3d.lie.so3_log` (angle in ``[0, pi]``).

    Examples:
        >>> matrix_to_rotvec(torch.eye(3))
        tensor([0., 0., 0.])
    """
    return so3_log(R)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Continuous 6D representation (Zhou et al., CVPR 2019) to a rotation matrix.

    Convention of PyTorch3D's ``rotation_6d_to_matrix``: ``d6 = (a1, a2)`` are the first two
    **rows** of the matrix before orthonormalisation; Gram-Schmidt gives
    ``b1 = a1 / |a1|``, ``b2 = normalise(a2 - (b1 . a2) b1)``, ``b3 = b1 x b2``, and the
    result has rows ``(b1, b2, b3)``.

    Args:
        d6: ``(..., 6)``.

    Returns:
        ``(..., 3, 3)``.

    Raises:
        ValueError: if ``a1`` is zero or ``a2`` is parallel to ``a1`` to within rounding (no
            rotation is defined).

    Examples:
        >>> rotation_6d_to_matrix(torch.tensor([2.0, 0.0, 0.0, 1.0, 3.0, 0.0]))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    check_shape(d6, ("...", 6), "d6")
    check_floating(d6, "d6")
    a1, a2 = d6[..., :3], d6[..., 3:]
    tiny = near_zero_threshold(d6.dtype)
    n1 = torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    if bool((n1 <= tiny).any()):
        raise ValueError("d6: the first 3-vector is zero, so no rotation is defined")
    b1 = a1 / n1
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    n2 = torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    # parallel to within rounding: the residual of a2 is then a few ulps of |a2|
    rounding = 64 * torch.finfo(d6.dtype).eps * torch.linalg.vector_norm(a2, dim=-1, keepdim=True)
    if bool((n2 <= torch.clamp(rounding, min=tiny)).any()):
        raise ValueError("d6: the two 3-vectors are parallel (or the second is zero)")
    b2 = u2 / n2
    b3 = torch.linalg.cross(b1, b2)
    return torch.stack((b1, b2, b3), dim=-2)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """First two rows of ``R``, flattened: the inverse of :func:`rotation_6d_to_matrix`.

    Args:
        R: ``(..., 3, 3)``.

    Returns:
        ``(..., 6)``.

    Examples:
        >>> matrix_to_rotation_6d(torch.eye(3))
        tensor([1., 0., 0., 0., 1., 0.])
    """
    check_shape(R, ("...", 3, 3), "R")
    return R[..., :2, :].flatten(-2)


def _skew_norm_and_trace(M: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``|vee(M - M^T)| = 2 sin t`` (safe at 0) and ``tr(M) - 1 = 2 cos t``."""
    v = torch.stack(
        (M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]),
        dim=-1,
    )
    n2 = (v * v).sum(-1)
    nonzero = n2 > 0
    # double where: sqrt'(0) is infinite; use the zero subgradient where v vanishes
    norm = torch.where(nonzero, torch.where(nonzero, n2, torch.ones_like(n2)).sqrt(), 0.0)
    return norm, M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation angle in ``[0, pi]``: ``atan2(|vee(R - R^T)|, tr(R) - 1)``.

    The ``atan2`` of the skew part's norm (``2 sin t``) and the trace (``2 cos t``) is accurate
    for tiny angles and near ``pi`` alike, unlike ``acos((tr R - 1) / 2)``.  The angle is not
    differentiable at 0 and ``pi`` (a cone point); the zero subgradient is returned there.

    Args:
        R: ``(..., 3, 3)``.

    Returns:
        ``(...)`` radians.

    Examples:
        >>> rotation_angle(so3_exp(torch.tensor([0.0, 0.0, 1e-9], dtype=torch.float64))).item()
        1e-09
    """
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    s, c = _skew_norm_and_trace(R)
    return torch.atan2(s, c)


def rotation_angle_between(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Geodesic distance on SO(3): the angle of ``R1^T R2`` in ``[0, pi]`` (radians).

    Args:
        R1: ``(..., 3, 3)``.
        R2: ``(..., 3, 3)``, broadcasting with ``R1``.

    Returns:
        ``(...)`` radians; see :func:`rotation_angle` for the numerics.

    Examples:
        >>> R = so3_exp(torch.tensor([0.3, 0.0, 0.0]))
        >>> round(rotation_angle_between(torch.eye(3), R).item(), 6)
        0.3
    """
    check_shape(R1, ("...", 3, 3), "R1")
    check_shape(R2, ("...", 3, 3), "R2")
    check_same_device_dtype(("R1", R1), ("R2", R2))
    return rotation_angle(R1.transpose(-1, -2) @ R2)


def geodesic_distance(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Alias of :func:`rotation_angle_between`.

    Examples:
        >>> geodesic_distance(torch.eye(3), torch.eye(3))
        tensor(0.)
    """
    return rotation_angle_between(R1, R2)


def random_rotation(
    n: int | tuple[int, ...],
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Uniformly distributed (Haar) random rotation matrices.

    Args:
        n: number of rotations, or a batch shape.
        generator: optional :class:`torch.Generator` (on ``device``) for reproducibility.
        dtype: floating dtype (default: torch's default dtype).
        device: device.

    Returns:
        ``(n, 3, 3)`` or ``(*n, 3, 3)``.

    Examples:
        >>> R = random_rotation(4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> bool(torch.allclose(R @ R.mT, torch.eye(3, dtype=torch.float64).expand(4, 3, 3)))
        True
    """
    q = random_quaternion(n, generator=generator, dtype=dtype, device=device)
    return quaternion_to_matrix(q)
