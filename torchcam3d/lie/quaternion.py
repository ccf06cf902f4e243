"""Unit quaternions, scalar first: ``q = (w, x, y, z)``.

Every function here takes and returns quaternions in the order ``(w, x, y, z)`` (PyTorch3D,
kornia, Eigen's constructor).  SciPy's ``Rotation.as_quat`` uses ``(x, y, z, w)``: convert with
``q_wxyz = q_xyzw[..., [3, 0, 1, 2]]``.  Products are Hamilton products, and ``q`` rotates a
vector as ``q v q^*`` (active rotation, same matrix as :func:`quaternion_to_matrix`).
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
from .._numerics import near_zero_threshold, safe_where_small
from ._coefficients import coefficients

__all__ = [
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_apply",
    "quaternion_to_rotvec",
    "rotvec_to_quaternion",
    "quaternion_slerp",
    "random_quaternion",
]


def _check_quaternion(q: torch.Tensor, name: str) -> None:
    check_shape(q, ("...", 4), name)
    check_floating(q, name)


def _normalize(q: torch.Tensor, name: str) -> torch.Tensor:
    norm2 = (q * q).sum(-1, keepdim=True)
    if bool((norm2 <= near_zero_threshold(q.dtype) ** 2).any()):
        raise ValueError(f"{name} contains a zero (or denormal) quaternion, which is no rotation")
    return q * torch.rsqrt(norm2)


def quaternion_to_matrix(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a quaternion ``(w, x, y, z)``; the quaternion is normalised first.

    Args:
        q_wxyz: ``(..., 4)``, scalar first, any non-zero norm.

    Returns:
        ``(..., 3, 3)`` rotation matrices.

    Raises:
        ValueError: if a quaternion is zero.

    Examples:
        >>> quaternion_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0]))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    _check_quaternion(q_wxyz, "q_wxyz")
    w, x, y, z = _normalize(q_wxyz, "q_wxyz").unbind(-1)
    R = torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    )
    return R.unflatten(-1, (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd's method).

    Of the four algebraically equivalent formulas the one with the largest pivot
    ``4 q_i^2`` is used, so no square root or division ever sees a value below 1 for a
    rotation matrix (Shepperd 1978, "Quaternion from rotation matrix", J. Guidance and
    Control 1(3)).  The result is normalised, which projects slightly non-orthogonal input to a
    unit quaternion, and put in the hemisphere ``w >= 0`` (``q`` and ``-q`` are the same
    rotation; for rotations by exactly ``pi`` both have ``w = 0`` and the sign is arbitrary).

    Args:
        R: ``(..., 3, 3)``.

    Returns:
        ``(..., 4)`` unit quaternions, scalar first.

    Examples:
        >>> matrix_to_quaternion(torch.eye(3))
        tensor([1., 0., 0., 0.])
    """
    check_shape(R, ("...", 3, 3), "R")
    check_floating(R, "R")
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.flatten(-2).unbind(-1)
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
    )  # (..., 4 candidates, 4); candidate i is 4 q_i q
    best = torch.stack((t_w, t_x, t_y, t_z), -1).argmax(-1)  # (...)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    q = candidates.gather(-2, idx).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(q1_wxyz: torch.Tensor, q2_wxyz: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 q2`` (rotation ``q2`` first, then ``q1``), ``(w, x, y, z)``.

    Args:
        q1_wxyz: ``(..., 4)``.
        q2_wxyz: ``(..., 4)``, broadcasting with ``q1_wxyz``.

    Returns:
        ``(..., 4)``, not renormalised.

    Examples:
        >>> i = torch.tensor([0.0, 1.0, 0.0, 0.0]); j = torch.tensor([0.0, 0.0, 1.0, 0.0])
        >>> quaternion_multiply(i, j)
        tensor([0., 0., 0., 1.])
    """
    _check_quaternion(q1_wxyz, "q1_wxyz")
    _check_quaternion(q2_wxyz, "q2_wxyz")
    check_same_device_dtype(("q1_wxyz", q1_wxyz), ("q2_wxyz", q2_wxyz))
    w1, v1 = q1_wxyz[..., :1], q1_wxyz[..., 1:]
    w2, v2 = q2_wxyz[..., :1], q2_wxyz[..., 1:]
    w = w1 * w2 - (v1 * v2).sum(-1, keepdim=True)
    v = w1 * v2 + w2 * v1 + torch.linalg.cross(v1.expand_as(v2 + v1), v2.expand_as(v2 + v1))
    return torch.cat((w, v), dim=-1)


def quaternion_conjugate(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(w, -x, -y, -z)``, the inverse rotation of a unit quaternion.

    Examples:
        >>> quaternion_conjugate(torch.tensor([1.0, 2.0, 3.0, 4.0]))
        tensor([ 1., -2., -3., -4.])
    """
    _check_quaternion(q_wxyz, "q_wxyz")
    return torch.cat((q_wxyz[..., :1], -q_wxyz[..., 1:]), dim=-1)


def quaternion_apply(q_wxyz: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Rotate points by unit quaternions: ``v' = q v q^*`` (``= quaternion_to_matrix(q) @ v``).

    Uses ``v' = v + 2 w (u x v) + 2 u x (u x v)`` with ``q = (w, u)`` (normalised first).

    Args:
        q_wxyz: ``(..., 4)``.
        points: ``(..., 3)``, broadcasting with the quaternion batch.

    Returns:
        ``(..., 3)``.

    Examples:
        >>> q = torch.tensor([0.0, 0.0, 0.0, 1.0])  # pi about z
        >>> quaternion_apply(q, torch.tensor([1.0, 0.0, 0.0]))
        tensor([-1.,  0.,  0.])
    """
    _check_quaternion(q_wxyz, "q_wxyz")
    check_shape(points, ("...", 3), "points")
    check_same_device_dtype(("q_wxyz", q_wxyz), ("points", points))
    broadcast_batch(("q_wxyz", q_wxyz.shape[:-1]), ("points", points.shape[:-1]))
    q = _normalize(q_wxyz, "q_wxyz")
    w, u = q[..., :1], q[..., 1:]
    u, p = torch.broadcast_tensors(u, points)
    uxp = torch.linalg.cross(u, p)
    return p + 2 * w * uxp + 2 * torch.linalg.cross(u, uxp)


def quaternion_to_rotvec(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis times angle, angle in ``[0, pi]``) of a quaternion ``(w, x, y, z)``.

    ``omega = 2 atan2(|v|, w) v / |v|`` after normalising and moving ``q`` to ``w >= 0``.  For
    small ``s^2 = |v|^2`` (the per-dtype threshold of :mod:`torchcam3d._numerics`) the factor
    ``2 atan2(s, w) / s`` is replaced by its series ``(2 / w) sum_k (-r)^k / (2k + 1)``,
    ``r = s^2 / w^2``, to ``k = 4`` (omitted term ``r^5 / 11``, below resolution); ``w`` is
    close to 1 there.  At ``w = 0`` (angle ``pi``) the closed form is exact.

    Args:
        q_wxyz: ``(..., 4)``, any non-zero norm.

    Returns:
        ``(..., 3)``.

    Examples:
        >>> quaternion_to_rotvec(torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
        tensor([0.0000, 0.0000, 3.1416], dtype=torch.float64)
    """
    _check_quaternion(q_wxyz, "q_wxyz")
    return unit_quaternion_to_rotvec(_normalize(q_wxyz, "q_wxyz"))


def unit_quaternion_to_rotvec(q: torch.Tensor) -> torch.Tensor:
    """:func:`quaternion_to_rotvec` for already normalised input (no check, no sync)."""
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    s2 = (v * v).sum(-1)
    small, s2_safe = safe_where_small(s2)
    s = s2_safe.sqrt()
    closed = 2 * torch.atan2(s, w) / s
    # The series divides by w: feed it 1 where it is not used (w may be 0 at pi).
    w_series = torch.where(small, w, torch.ones_like(w))
    r = s2 / (w_series * w_series)
    series = 2 / w_series * (1 - r * (1 / 3 - r * (1 / 5 - r * (1 / 7 - r / 9))))
    return torch.where(small, series, closed).unsqueeze(-1) * v


def rotvec_to_quaternion(rotvec: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(cos(t/2), sin(t/2) / t * rotvec)``, ``t = |rotvec|``, scalar first.

    Both coefficients switch to Taylor series in ``t^2`` near 0, so the gradient is finite at
    exactly zero.  The result has ``w >= 0`` only for ``t <= pi``.

    Args:
        rotvec: ``(..., 3)`` (radians).

    Returns:
        ``(..., 4)``.

    Examples:
        >>> rotvec_to_quaternion(torch.zeros(3))
        tensor([1., 0., 0., 0.])
    """
    check_shape(rotvec, ("...", 3), "rotvec")
    check_floating(rotvec, "rotvec")
    Hc, Hs = coefficients("Hc Hs", (rotvec * rotvec).sum(-1))
    return torch.cat((Hc.unsqueeze(-1), Hs.unsqueeze(-1) * rotvec), dim=-1)


def quaternion_slerp(
    q0_wxyz: torch.Tensor, q1_wxyz: torch.Tensor, t: torch.Tensor | float
) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc, ``q0 (q0^* q1)^t``.

    ``q1`` is flipped to the hemisphere of ``q0`` first (the same rotation), so the result
    interpolates rotations the short way, as :class:`scipy.spatial.transform.Slerp` does.
    Computed through the rotation vector of the relative rotation (stable for nearly equal
    inputs; no division by ``sin`` of a small angle).

    Args:
        q0_wxyz: ``(..., 4)`` start, scalar first.
        q1_wxyz: ``(..., 4)`` end, scalar first.
        t: float or tensor ``(...)``; 0 gives ``q0``, 1 gives ``q1`` (up to sign).

    Returns:
        ``(..., 4)`` unit quaternions.

    Examples:
        >>> q0 = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        >>> q1 = rotvec_to_quaternion(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        >>> quaternion_to_rotvec(quaternion_slerp(q0, q1, 0.25))
        tensor([0.0000, 0.0000, 0.2500], dtype=torch.float64)
    """
    _check_quaternion(q0_wxyz, "q0_wxyz")
    _check_quaternion(q1_wxyz, "q1_wxyz")
    check_same_device_dtype(("q0_wxyz", q0_wxyz), ("q1_wxyz", q1_wxyz))
    t = as_tensor_like(t, q0_wxyz, "t")
    q0 = _normalize(q0_wxyz, "q0_wxyz")
    rel = quaternion_multiply(quaternion_conjugate(q0), _normalize(q1_wxyz, "q1_wxyz"))
    step = rotvec_to_quaternion(t.unsqueeze(-1) * quaternion_to_rotvec(rel))
    return quaternion_multiply(q0, step)


def random_quaternion(
    n: int | tuple[int, ...],
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Uniformly distributed (Haar measure) unit quaternions ``(w, x, y, z)`` with ``w >= 0``.

    A normalised 4D standard normal sample is uniform on the 3-sphere (Marsaglia 1972), and the
    double cover maps that to the Haar measure on SO(3).

    Args:
        n: number of samples, or a batch shape.
        generator: optional :class:`torch.Generator` for reproducibility (on ``device``).
        dtype: floating dtype (default: torch's default dtype).
        device: device (default: CPU / the default device).

    Returns:
        ``(n, 4)`` or ``(*n, 4)``.

    Examples:
        >>> q = random_quaternion(5, generator=torch.Generator().manual_seed(0))
        >>> q.shape, bool(torch.allclose(q.norm(dim=-1), torch.ones(5)))
        (torch.Size([5, 4]), True)
    """
    shape = (n,) if isinstance(n, int) else tuple(n)
    if any((not isinstance(s, int)) or s < 0 for s in shape):
        raise ValueError(f"n must be a non-negative int or a tuple of them, got {n!r}")
    g = torch.randn(*shape, 4, generator=generator, dtype=dtype, device=device)
    g = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)  # norm 0 has probability 0
    return torch.where(g[..., :1] < 0, -g, g)
