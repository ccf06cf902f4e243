"""Euler / Tait-Bryan angles with a named axis sequence, SciPy's conventions.

A sequence is three axis letters: lowercase ``"xyz"`` means **extrinsic** rotations (about the
fixed frame's axes, applied first-to-last), uppercase ``"XYZ"`` means **intrinsic** rotations
(about the moving frame's axes).  So ``euler_to_matrix((a, b, c), "xyz") = Rz(c) Ry(b) Rx(a)``
and ``euler_to_matrix((a, b, c), "XYZ") = Rx(a) Ry(b) Rz(c)``; the intrinsic sequence equals the
reversed extrinsic one with reversed angles.  Both Tait-Bryan (``"zyx"``, roll-pitch-yaw is
``"ZYX"`` with angles ``(yaw, pitch, roll)``) and proper Euler sequences (``"zxz"``) are
accepted; consecutive axes must differ.  This is :class:`scipy.spatial.transform.Rotation`'s
``from_euler`` / ``as_euler`` convention.

The inverse uses the quaternion formula of Bernardes & Viollet, "Quaternion to Euler angles
conversion: A direct, general and computationally efficient method", PLoS ONE 17(11), 2022,
which is exact everywhere including the gimbal lock, where (as in SciPy) the third angle is set
to zero and the first absorbs the whole rotation about the locked axis.
"""

from __future__ import annotations

import math

import torch

from .._checks import check_floating, check_shape
from .quaternion import matrix_to_quaternion

__all__ = ["euler_to_matrix", "matrix_to_euler"]

# |middle angle| (or |middle - pi|) below this is treated as gimbal lock, as in SciPy.
_GIMBAL_EPS = 1e-7


def _parse(seq: str) -> tuple[bool, list[int]]:
    if not isinstance(seq, str) or len(seq) != 3:
        raise ValueError(f"seq must be a string of 3 axes such as 'xyz' or 'ZYX', got {seq!r}")
    if seq.islower() and set(seq) <= set("xyz"):
        extrinsic = True
    elif seq.isupper() and set(seq) <= set("XYZ"):
        extrinsic = False
    else:
        raise ValueError(
            f"seq must be all lowercase (extrinsic) or all uppercase (intrinsic) letters from "
            f"x, y, z, got {seq!r}"
        )
    axes = ["xyz".index(a) for a in seq.lower()]
    if axes[0] == axes[1] or axes[1] == axes[2]:
        raise ValueError(f"consecutive axes of seq must differ, got {seq!r}")
    return extrinsic, axes


def _elementary(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrix about coordinate axis ``axis`` by ``angle`` ``(...) -> (..., 3, 3)``."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == 1:
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return torch.stack(rows, dim=-1).unflatten(-1, (3, 3))


def euler_to_matrix(angles: torch.Tensor, seq: str) -> torch.Tensor:
    """Rotation matrix from three angles about the axes named by ``seq``.

    Args:
        angles: ``(..., 3)`` radians, in the order of ``seq``.
        seq: e.g. ``"xyz"`` (extrinsic) or ``"ZYX"`` (intrinsic); see the module docstring.

    Returns:
        ``(..., 3, 3)``.

    Raises:
        ValueError: for an invalid ``seq``.

    Examples:
        >>> a = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
        >>> torch.allclose(euler_to_matrix(a, "xyz"), euler_to_matrix(a.flip(-1), "ZYX"))
        True
    """
    extrinsic, axes = _parse(seq)
    check_shape(angles, ("...", 3), "angles")
    check_floating(angles, "angles")
    mats = [_elementary(ax, angles[..., i]) for i, ax in enumerate(axes)]
    if extrinsic:  # first rotation acts first: R = R3 R2 R1
        return mats[2] @ mats[1] @ mats[0]
    return mats[0] @ mats[1] @ mats[2]


def _safe_atan2(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``atan2`` with a finite (zero) gradient at ``x = y = 0`` (double where)."""
    ok = (x * x + y * y) > 0
    return torch.where(ok, torch.atan2(torch.where(ok, y, 0.0), torch.where(ok, x, 1.0)), 0.0)


def _safe_hypot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``sqrt(a^2 + b^2)`` with the zero subgradient at the origin (double where)."""
    r2 = a * a + b * b
    ok = r2 > 0
    return torch.where(ok, torch.where(ok, r2, 1.0).sqrt(), 0.0)


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Wrap to ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def matrix_to_euler(R: torch.Tensor, seq: str) -> torch.Tensor:
    """Angles ``(..., 3)`` in the order of ``seq`` with ``euler_to_matrix(angles, seq) == R``.

    Ranges (SciPy's): first and third angle in ``[-pi, pi)``; the middle angle in
    ``[-pi/2, pi/2]`` for Tait-Bryan sequences and ``[0, pi]`` for proper Euler sequences.  At
    gimbal lock (middle angle within ``1e-7`` of its limits) the third angle is set to 0.
    Gradients are finite everywhere (zero subgradients at the singular points).

    Args:
        R: ``(..., 3, 3)`` rotation matrices.
        seq: e.g. ``"xyz"`` or ``"ZYX"``.

    Returns:
        ``(..., 3)`` radians.

    Examples:
        >>> a = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
        >>> torch.allclose(matrix_to_euler(euler_to_matrix(a, "ZXY"), "ZXY"), a)
        True
    """
    extrinsic, axes = _parse(seq)
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    q = matrix_to_quaternion(R)
    # The formula is for extrinsic sequences; an intrinsic one is the reversed extrinsic one.
    i, j, k = axes if extrinsic else axes[::-1]
    proper = i == k
    if proper:
        k = 3 - i - j
    sign = float((i - j) * (j - k) * (k - i) // 2)  # Levi-Civita symbol of (i, j, k)
    w, qi, qj, qk = q[..., 0], q[..., 1 + i], q[..., 1 + j], q[..., 1 + k] * sign
    if proper:
        a, b, c, d = w, qi, qj, qk
    else:  # rotate the sequence by pi/2 about axis j to make it proper (paper, sec. 2.3)
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi
    middle = 2 * _safe_atan2(_safe_hypot(c, d), _safe_hypot(a, b))
    half_sum, half_diff = _safe_atan2(b, a), _safe_atan2(d, c)
    lock0 = middle.abs() <= _GIMBAL_EPS
    lock_pi = (middle - math.pi).abs() <= _GIMBAL_EPS
    regular = ~(lock0 | lock_pi)
    locked_first = torch.where(lock0, 2 * half_sum, 2 * half_diff * (-1.0 if extrinsic else 1.0))
    first = torch.where(regular, half_sum - half_diff, locked_first if extrinsic else 0.0)
    third = torch.where(regular, half_sum + half_diff, 0.0 if extrinsic else locked_first)
    if not proper:
        third = third * sign
        middle = middle - math.pi / 2
    # ``first``/``third`` refer to the extrinsic order; flip back for intrinsic sequences.
    out = (first, middle, third) if extrinsic else (third, middle, first)
    return _wrap(torch.stack(out, dim=-1))
