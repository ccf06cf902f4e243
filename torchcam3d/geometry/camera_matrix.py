"""3x4 camera (projection) matrices: build, project, estimate by DLT, decompose by RQ.

``C = K [R | t]`` maps homogeneous world points to homogeneous torchcam3d pixels, with
``cam_from_world = [R | t]`` (OpenCV camera frame).  Equivalent to machinevisiontoolbox's
``CentralCamera.C``, ``points2C`` and ``decomposeC`` (whose pose is ``world_from_cam``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .._checks import check_finite, check_shape, check_supported_float, validate_args
from ._common import from_homogeneous, to_homogeneous

__all__ = [
    "camera_matrix",
    "project_points",
    "CameraMatrixResult",
    "estimate_camera_matrix",
    "decompose_camera_matrix",
    "rq3",
]


@validate_args(K=("...", 3, 3), cam_from_world=("...", 4, 4))
def camera_matrix(K: torch.Tensor, cam_from_world: torch.Tensor) -> torch.Tensor:
    """``C = K @ cam_from_world[:3, :]``: ``(..., 3, 3), (..., 4, 4) -> (..., 3, 4)``.

    Examples:
        >>> K = torch.tensor([[800.0, 0, 500], [0, 800, 500], [0, 0, 1]])
        >>> camera_matrix(K, torch.eye(4))[0].tolist()
        [800.0, 0.0, 500.0, 0.0]
    """
    check_shape(K, ("...", 3, 3), "K")
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    return K @ cam_from_world[..., :3, :]


@validate_args(C=("...", 3, 4), points_world=("...", 3))
def project_points(
    C: torch.Tensor, points_world: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ``points_world (..., N, 3)`` with ``C (..., 3, 4)``.

    Returns:
        ``pixels (..., N, 2)`` and the projective depth ``w (..., N)`` (the camera-frame z when
        ``C = K [R | t]`` with ``K[2] = (0, 0, 1)``).  Points with ``w == 0`` give inf.

    Examples:
        >>> C = torch.tensor([[800.0, 0, 500, 0], [0, 800, 500, 0], [0, 0, 1, 0]])
        >>> project_points(C, torch.tensor([[0.3, 0.4, 2.0]]))[0].tolist()
        [[620.0, 660.0]]
    """
    check_shape(C, ("...", 3, 4), "C")
    check_shape(points_world, ("...", 3), "points_world")
    xh = to_homogeneous(points_world) @ C.transpose(-1, -2)
    return from_homogeneous(xh), xh[..., 2]


@dataclass
class CameraMatrixResult:
    """Result of :func:`estimate_camera_matrix`.

    Attributes:
        C: ``(3, 4)`` camera matrix scaled so that ``C[2, 3] == 1`` (machinevisiontoolbox's
            normalisation), torchcam3d pixels.
        residual: max absolute reprojection error over the points and both coordinates, pixels
            (machinevisiontoolbox's ``points2C`` residual).
        errors: ``(N,)`` reprojection error norms, pixels.
    """

    C: torch.Tensor
    residual: torch.Tensor
    errors: torch.Tensor


@validate_args(points_world=("N", 3), pixels=("N", 2))
def estimate_camera_matrix(points_world: torch.Tensor, pixels: torch.Tensor) -> CameraMatrixResult:
    """Camera matrix from >= 6 non-coplanar 3D-2D correspondences (normalised DLT).

    Hartley & Zisserman, algorithm 7.1 (with isotropic normalisation of both point sets).
    No lens distortion is modelled.

    Args:
        points_world: ``(N, 3)``; pixels: ``(N, 2)``.

    Raises:
        ValueError: fewer than 6 points, coplanar points, non-finite input.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> X = torch.rand(8, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 3.0])
        >>> C = torch.tensor([[800.0, 0, 320, 10], [0, 800, 240, 5], [0, 0, 1, 1]]).double()
        >>> res = estimate_camera_matrix(X, project_points(C, X)[0])
        >>> bool(torch.allclose(res.C, C))
        True
    """
    n = check_shape(points_world, ("N", 3), "points_world")["N"]
    check_shape(pixels, (n, 2), "pixels")
    if n < 6:
        raise ValueError(
            f"points_world and pixels: need at least 6 correspondences for a camera matrix, "
            f"got {n}"
        )
    check_finite(points_world, "points_world")
    check_finite(pixels, "pixels")
    Xc = points_world - points_world.mean(0)
    sv = torch.linalg.svdvals(Xc)
    if bool(sv[2] <= 1e-9 * sv[0]):
        raise ValueError("the 3D points are coplanar; a camera matrix needs non-coplanar points")
    T3 = _normalise(points_world)
    T2 = _normalise(pixels)
    Xn = from_homogeneous(to_homogeneous(points_world) @ T3.T)
    xn = from_homogeneous(to_homogeneous(pixels) @ T2.T)
    Xh = to_homogeneous(Xn)
    z = torch.zeros_like(Xh)
    r1 = torch.cat([Xh, z, -xn[:, :1] * Xh], -1)
    r2 = torch.cat([z, Xh, -xn[:, 1:] * Xh], -1)
    A = torch.cat([r1, r2], 0)
    p = torch.linalg.svd(A, full_matrices=False).Vh[-1]
    C = torch.linalg.solve(T2, p.reshape(3, 4) @ T3)
    C = C / C[2, 3]
    proj, _ = project_points(C, points_world)
    diff = proj - pixels
    return CameraMatrixResult(C, diff.abs().max(), diff.norm(dim=-1))


def _normalise(x):
    """Similarity ``T (d + 1, d + 1)`` moving ``x (N, d)`` to zero mean and mean norm ``sqrt(d)``
    (Hartley's normalisation, for the pixels ``d = 2`` and the world points ``d = 3``)."""
    d = x.shape[-1]
    mean = x.mean(0)
    s = d**0.5 / (x - mean).norm(dim=-1).mean()
    T = torch.eye(d + 1, dtype=x.dtype, device=x.device) * s
    T[d, d] = 1
    T[:d, d] = -s * mean
    return T


def rq3(M: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """RQ decomposition ``M = R_upper @ Q`` of ``(..., 3, 3)`` with ``diag(R_upper) > 0``.

    Computed from the QR decomposition of the row-reversed transpose.

    Examples:
        >>> M = torch.tensor([[2.0, 1, 0], [0, 3, 1], [1, 0, 4]], dtype=torch.float64)
        >>> Rm, Q = rq3(M)
        >>> bool(torch.allclose(Rm @ Q, M)), bool((Rm.tril(-1).abs() < 1e-12).all())
        (True, True)
    """
    check_shape(M, ("...", 3, 3), "M")
    check_supported_float(M, "M")
    P = torch.flip(torch.eye(3, dtype=M.dtype, device=M.device), dims=[0])
    Q0, R0 = torch.linalg.qr((P @ M).transpose(-1, -2))
    Rm = P @ R0.transpose(-1, -2) @ P
    Q = P @ Q0.transpose(-1, -2)
    s = torch.sign(torch.diagonal(Rm, dim1=-2, dim2=-1))
    s = torch.where(s == 0, torch.ones_like(s), s)
    return Rm * s.unsqueeze(-2), Q * s.unsqueeze(-1)


def decompose_camera_matrix(C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split ``C (..., 3, 4)`` into ``K (..., 3, 3)`` (``K[2, 2] = 1``, positive focal lengths)
    and ``cam_from_world (..., 4, 4)`` (a proper rotation), by RQ of ``C[:, :3]``.

    The overall sign of ``C`` is chosen so that ``det(R) = +1``.  Hartley & Zisserman,
    section 6.2.4.

    Examples:
        >>> K = torch.tensor([[800.0, 0, 500], [0, 700, 400], [0, 0, 1]], dtype=torch.float64)
        >>> T = torch.eye(4, dtype=torch.float64); T[0, 3] = -0.1
        >>> K2, T2 = decompose_camera_matrix(3.0 * camera_matrix(K, T))
        >>> bool(torch.allclose(K2, K)), bool(torch.allclose(T2, T))
        (True, True)
    """
    check_shape(C, ("...", 3, 4), "C")
    check_supported_float(C, "C")
    check_finite(C, "C")
    M = C[..., :3, :3]
    det = torch.linalg.det(M)
    if bool((det.abs() <= torch.finfo(C.dtype).tiny).any()):
        raise ValueError("C[:, :3] is singular; not a finite projective camera")
    sgn = torch.sign(det)[..., None, None]
    M, c4 = M * sgn, C[..., :3, 3:] * sgn
    Kup, R = rq3(M)
    t = torch.linalg.solve(Kup, c4).squeeze(-1)
    K = Kup / Kup[..., 2:3, 2:3]
    T = torch.zeros(*C.shape[:-2], 4, 4, dtype=C.dtype, device=C.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return K, T
