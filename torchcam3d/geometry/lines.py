"""Plücker lines, projection of lines and quadrics, and pixel rays.

A 3D line is a 6-vector ``L = (v, w)`` (moment first, then direction, the order of
spatialmath's ``Line3`` used by machinevisiontoolbox): for two points ``p, q`` on it,
``w = p - q`` and ``v = p x q``; for any point ``p`` on the line ``v = w x p``, and ``v . w = 0``.
Image lines are homogeneous ``(a, b, c)`` with ``a u + b v + c = 0`` in torchcam3d pixels.
"""

from __future__ import annotations

import torch

from .._checks import validate_args
from ..lie import so3_hat
from .camera_matrix import camera_matrix

__all__ = [
    "plucker_join",
    "plucker_from_point_direction",
    "plucker_matrix",
    "plucker_point_nearest_origin",
    "plucker_closest_points",
    "plucker_intersection",
    "pixel_rays_plucker",
    "project_line",
    "project_quadric",
    "adjugate",
]


@validate_args(p=("...", 3), q=("...", 3), floating=True, broadcast=True)
def plucker_join(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Line through points ``p, q (..., 3)``: ``(p x q, p - q)`` ``(..., 6)``.

    Examples:
        >>> plucker_join(torch.tensor([-3.0, -4, 5]), torch.tensor([5.0, 2, 6])).tolist()
        [-34.0, 43.0, 14.0, -8.0, -6.0, -1.0]
    """
    p, q = torch.broadcast_tensors(p, q)
    return torch.cat([torch.linalg.cross(p, q), p - q], -1)


@validate_args(point=("...", 3), direction=("...", 3), floating=True, broadcast=True)
def plucker_from_point_direction(point: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
    """Line through ``point`` along ``direction`` (both ``(..., 3)``): ``(w x p, w)``."""
    point, direction = torch.broadcast_tensors(point, direction)
    return torch.cat([torch.linalg.cross(direction, point), direction], -1)


@validate_args(L=("...", 6), floating=True)
def plucker_matrix(L: torch.Tensor) -> torch.Tensor:
    """Plücker matrix ``A B^T - B A^T`` ``(..., 4, 4)`` (``A, B``: homogeneous points on L)."""
    v, w = L[..., :3], L[..., 3:]
    top = torch.cat([-so3_hat(v), w.unsqueeze(-1)], -1)
    bottom = torch.cat([-w, torch.zeros_like(w[..., :1])], -1).unsqueeze(-2)
    return torch.cat([top, bottom], -2)


@validate_args(L=("...", 6), floating=True)
def plucker_point_nearest_origin(L: torch.Tensor) -> torch.Tensor:
    """Point of the line closest to the origin, ``(v x w) / |w|^2`` ``(..., 3)``."""
    v, w = L[..., :3], L[..., 3:]
    return torch.linalg.cross(v, w) / (w * w).sum(-1, keepdim=True)


@validate_args(L1=("...", 6), L2=("...", 6), floating=True, broadcast=True)
def plucker_closest_points(
    L1: torch.Tensor, L2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closest points ``p1`` on ``L1`` and ``p2`` on ``L2`` and their distance.

    Raises:
        ValueError: the lines are parallel (the closest points are not unique).
    """
    L1, L2 = torch.broadcast_tensors(L1, L2)
    p, u = plucker_point_nearest_origin(L1), L1[..., 3:]
    q, d = plucker_point_nearest_origin(L2), L2[..., 3:]
    n = torch.linalg.cross(u, d)
    nn = (n * n).sum(-1)
    if bool((nn <= 1e-14 * (u * u).sum(-1) * (d * d).sum(-1)).any()):
        raise ValueError("the lines are parallel; their closest points are not unique")
    r = q - p
    s = (torch.linalg.cross(r, d) * n).sum(-1) / nn
    t = (torch.linalg.cross(r, u) * n).sum(-1) / nn
    p1 = p + s.unsqueeze(-1) * u
    p2 = q + t.unsqueeze(-1) * d
    return p1, p2, (p1 - p2).norm(dim=-1)


@validate_args(L1=("...", 6), L2=("...", 6), floating=True, broadcast=True)
def plucker_intersection(L1: torch.Tensor, L2: torch.Tensor, *, tol: float = 1e-9) -> torch.Tensor:
    """Intersection point ``(..., 3)`` of two lines.

    Raises:
        ValueError: the lines do not intersect (distance above ``tol`` times their scale).
    """
    p1, p2, dist = plucker_closest_points(L1, L2)
    scale = 1 + p1.norm(dim=-1)
    if bool((dist > tol * scale).any()):
        raise ValueError(f"the lines do not intersect (distance {float(dist.max()):.3g})")
    return 0.5 * (p1 + p2)


@validate_args(K=("...", 3, 3), cam_from_world=("...", 4, 4), pixels=("...", 2), supported=True)
def pixel_rays_plucker(
    K: torch.Tensor, cam_from_world: torch.Tensor, pixels: torch.Tensor
) -> torch.Tensor:
    """Plücker lines ``(..., N, 6)`` (world frame) of the rays through ``pixels (..., N, 2)``.

    The direction is ``R^T K^-1 (u, v, 1)`` (not normalised) and the line passes through the
    camera centre (machinevisiontoolbox's ``CentralCamera.ray``).
    """
    R, t = cam_from_world[..., :3, :3], cam_from_world[..., :3, 3]
    centre = -(R.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)
    xh = torch.cat([pixels, torch.ones_like(pixels[..., :1])], -1)
    d_cam = xh @ torch.linalg.inv(K).transpose(-1, -2)
    d_world = d_cam @ R  # R^T d
    return plucker_from_point_direction(centre.unsqueeze(-2).expand_as(d_world), d_world)


@validate_args(K=("...", 3, 3), cam_from_world=("...", 4, 4), L=("...", 6), supported=True)
def project_line(K: torch.Tensor, cam_from_world: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    """Image lines ``(..., 3)`` of 3D lines ``L (..., 6)``: ``vex(C [L] C^T)``, ``a^2 + b^2 = 1``.

    Examples:
        >>> K = torch.eye(3, dtype=torch.float64)
        >>> L = plucker_join(torch.tensor([0.0, 0, 2]), torch.tensor([1.0, 0, 2])).double()
        >>> project_line(K, torch.eye(4, dtype=torch.float64), L).abs().tolist()
        [0.0, 1.0, 0.0]
    """
    C = camera_matrix(K, cam_from_world)
    S = C @ plucker_matrix(L) @ C.transpose(-1, -2)
    line = torch.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], -1)
    return line / line[..., :2].norm(dim=-1, keepdim=True)


@validate_args(M=("...", "n", "n"), supported=True)
def adjugate(M: torch.Tensor) -> torch.Tensor:
    """Adjugate (classical adjoint) ``det(M) M^-1`` of ``(..., n, n)``, via cofactors (works for
    singular matrices too)."""
    n = M.shape[-1]
    cof = torch.empty_like(M)
    idx = torch.arange(n)
    for i in range(n):
        for j in range(n):
            minor = M[..., idx != i, :][..., :, idx != j]
            cof[..., i, j] = (-1) ** (i + j) * torch.linalg.det(minor)
    return cof.transpose(-1, -2)


@validate_args(K=("...", 3, 3), cam_from_world=("...", 4, 4), Q=("...", 4, 4), supported=True)
def project_quadric(
    K: torch.Tensor, cam_from_world: torch.Tensor, Q: torch.Tensor, *, dual: bool = False
) -> torch.Tensor:
    """Outline conic ``(..., 3, 3)`` of a quadric ``X^T Q X = 0`` (``Q (..., 4, 4)``, world).

    The dual conic is ``C* = P Q* P^T`` with ``Q* = adj(Q)`` (Hartley & Zisserman, result 8.9);
    ``dual=True`` returns it unscaled (machinevisiontoolbox's ``project_quadric`` output).  By
    default the point conic ``adj(C*)`` is returned, scaled to unit Frobenius norm, so image
    points ``x`` on the outline satisfy ``x^T c x = 0`` (torchcam3d pixels).
    """
    P = camera_matrix(K, cam_from_world)
    dual_conic = P @ adjugate(Q) @ P.transpose(-1, -2)
    if dual:
        return dual_conic
    conic = adjugate(dual_conic)
    return conic / conic.flatten(-2).norm(dim=-1)[..., None, None]
