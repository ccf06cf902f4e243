"""Rotation conversions: quaternions ``(w, x, y, z)``, rotation matrices and more.

Every function that takes or returns a quaternion uses the scalar-first order
``(w, x, y, z)`` (the order of PyTorch3D, kornia and Eigen's constructor; SciPy uses
``(x, y, z, w)``).
"""

from __future__ import annotations

import torch

from .._checks import check_floating, check_shape

__all__ = ["matrix_to_quaternion", "quaternion_to_matrix"]


def quaternion_to_matrix(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a quaternion ``(w, x, y, z)``; the quaternion is normalised first.

    Args:
        q_wxyz: ``(..., 4)``, scalar first, any non-zero norm.

    Returns:
        ``(..., 3, 3)`` rotation matrices.

    Example:
        >>> quaternion_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0]))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    check_shape(q_wxyz, ("...", 4), "q_wxyz")
    check_floating(q_wxyz, "q_wxyz")
    w, x, y, z = q_wxyz.unbind(-1)
    two_s = 2.0 / (q_wxyz * q_wxyz).sum(-1)
    R = torch.stack(
        (
            1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
            two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
            two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
        ),
        dim=-1,
    )
    return R.unflatten(-1, (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (Shepperd's method).

    Of the four algebraically equivalent formulas the one with the largest pivot
    ``4 q_i^2`` is used, so no square root or division ever sees a value below 1 for a
    rotation matrix (Shepperd 1978, "Quaternion from rotation matrix", J. Guidance and
    Control 1(3)). The result is normalised, which projects slightly non-orthogonal input to the
    nearest unit quaternion of the chosen branch. The sign is not canonicalised (``q`` and
    ``-q`` are the same rotation).

    Args:
        R: ``(..., 3, 3)``.

    Returns:
        ``(..., 4)`` unit quaternions, scalar first.

    Example:
        >>> matrix_to_quaternion(torch.eye(3))
        tensor([1., 0., 0., 0.])
    """
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    m = R.flatten(-2)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m.unbind(-1)
    t_w = 1 + r00 + r11 + r22
    t_x = 1 + r00 - r11 - r22
    t_y = 1 - r00 + r11 - r22
    t_z = 1 - r00 - r11 + r22
    candidates = torch.stack(
        (
            torch.stack((t_w, r21 - r12, r02 - r20, r10 - r01), -1),
            torch.stack((r21 - r12, t_x, r10 + r01, r02 + r20), -1),
            torch.stack((r02 - r20, r10 + r01, t_y, r21 + r12), -1),
            torch.stack((r10 - r01, r02 + r20, r21 + r12, t_z), -1),
        ),
        dim=-2,
    )  # (..., 4 candidates, 4)
    best = torch.stack((t_w, t_x, t_y, t_z), -1).argmax(-1)  # (...)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    q = candidates.gather(-2, idx).squeeze(-2)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
