"""Triangulation of points seen in ``V >= 2`` views, batched over points, with validity masks.

Methods: linear DLT (Hartley & Zisserman, section 12.2, rows normalised per observation),
midpoint (least-squares point closest to all rays), and refinement of either by LM on the
reprojection error (all points solved as one batch of independent 3-parameter problems).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from .._checks import (
    ShapeError,
    check_baseline,
    check_finite,
    check_rank,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
)
from ..optim import LMConfig, levenberg_marquardt
from .camera_matrix import camera_matrix

__all__ = ["TriangulationResult", "triangulate", "projection_matrices"]


@dataclass
class TriangulationResult:
    """Result of :func:`triangulate`.

    Attributes:
        points_world: ``(N, 3)`` triangulated points.
        errors: ``(V, N)`` reprojection error norms, pixels (NaN where not observed).
        valid: ``(N,)`` observed in >= 2 views and in front of every camera that observes it.
        rms: RMS reprojection error over the valid observations, pixels; NaN when no
            observation is valid (e.g. ``N = 0``).
    """

    points_world: torch.Tensor
    errors: torch.Tensor
    valid: torch.Tensor
    rms: torch.Tensor


def projection_matrices(cameras) -> torch.Tensor:
    """``(V, 3, 4)`` camera matrices from a ``(V, 3, 4)`` tensor or a camera module (K, pose)."""
    if isinstance(cameras, torch.Tensor):
        check_shape(cameras, ("V", 3, 4), "cameras")
        check_supported_float(cameras, "cameras")
        return cameras
    if hasattr(cameras, "K") and hasattr(cameras, "cam_from_world"):
        return camera_matrix(cameras.K, cameras.cam_from_world)
    raise TypeError("cameras must be a (V, 3, 4) tensor of camera matrices or a camera module")


def _undistort_if_needed(cameras, pixels):
    dist = getattr(cameras, "distortion", None)
    if isinstance(cameras, torch.Tensor) or dist is None:
        return pixels
    from ..cameras.distortion import brown_conrady_undistort

    K = cameras.K
    xd = (pixels - K[:, None, :2, 2]) / torch.stack([K[:, 0, 0], K[:, 1, 1]], -1)[:, None]
    xu, _ = brown_conrady_undistort(xd, dist[:, None])
    return xu * torch.stack([K[:, 0, 0], K[:, 1, 1]], -1)[:, None] + K[:, None, :2, 2]


def _dlt(P, x, w):
    # rows u P3 - P1, v P3 - P2 for each view, weighted by the validity mask
    r1 = x[..., 0:1] * P[:, None, 2] - P[:, None, 0]  # (V, N, 4)
    r2 = x[..., 1:2] * P[:, None, 2] - P[:, None, 1]
    A = torch.stack([r1, r2], 1) * w[:, None, :, None]  # (V, 2, N, 4)
    A = A / A.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny)
    A = A.permute(2, 0, 1, 3).reshape(x.shape[1], -1, 4)  # (N, 2V, 4)
    Xh = torch.linalg.svd(A.transpose(-1, -2) @ A).Vh[..., -1, :]  # smallest eigenvector of A^T A
    return Xh[:, :3] / Xh[:, 3:]


def _midpoint(P, x, w):
    M, p4 = P[:, :, :3], P[:, :, 3]
    Minv = torch.linalg.inv(M)
    centres = -(Minv @ p4.unsqueeze(-1)).squeeze(-1)  # (V, 3)
    xh = torch.cat([x, torch.ones_like(x[..., :1])], -1)  # (V, N, 3)
    d = xh @ Minv.transpose(-1, -2)
    d = d / d.norm(dim=-1, keepdim=True)
    eye = torch.eye(3, dtype=x.dtype, device=x.device)
    proj = (eye - d.unsqueeze(-1) * d.unsqueeze(-2)) * w[..., None, None]  # (V, N, 3, 3)
    A = proj.sum(0)
    b = (proj @ centres[:, None, :, None]).sum(0).squeeze(-1)
    return torch.linalg.solve(A, b)


def _reproject(P, X):
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)  # (N, 4)
    uvw = torch.einsum("vij,nj->vni", P, Xh)
    return uvw[..., :2] / uvw[..., 2:], uvw[..., 2]


def triangulate(
    cameras,
    pixels: torch.Tensor,
    *,
    valid: torch.Tensor | None = None,
    method: Literal["dlt", "midpoint"] = "dlt",
    refine: bool = False,
    max_iterations: int = 20,
) -> TriangulationResult:
    """Triangulate ``N`` points from their pixels in ``V`` views.

    Args:
        cameras: ``(V, 3, 4)`` camera matrices ``K [R | t]`` (torchcam3d pixels) or a camera
            module with ``V`` cameras (its distortion, if any, is removed from the pixels).
        pixels: ``(V, N, 2)`` observations.
        valid: ``(V, N)`` bool, which observations exist (default all).
        method: "dlt" or "midpoint".
        refine: polish every point by LM on its reprojection error (batched over points).

    Returns:
        :class:`TriangulationResult`; differentiable in the pixels and camera matrices.

    ``N = 0`` points give an empty result (``points_world (0, 3)``, ``rms`` NaN).

    Raises:
        ShapeError / ValueError: shapes, fewer than 2 views, non-finite values, unknown method,
            mixed dtypes / devices, degenerate cameras: a camera matrix of rank < 3 (e.g. all
            zeros) or cameras without a baseline (one common centre).

    Examples:
        >>> K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64)
        >>> T2 = torch.eye(4, dtype=torch.float64); T2[0, 3] = -1.0
        >>> P = torch.stack([K @ torch.eye(4, dtype=torch.float64)[:3], K @ T2[:3]])
        >>> X = torch.tensor([[0.2, -0.1, 4.0]], dtype=torch.float64)
        >>> x = torch.stack([project(P[0], X), project(P[1], X)])
        >>> triangulate(P, x).points_world.round(decimals=6).tolist()
        [[0.2, -0.1, 4.0]]
    """
    if method not in ("dlt", "midpoint"):
        raise ValueError(f"method must be 'dlt' or 'midpoint', got {method!r}")
    P = projection_matrices(cameras)
    V = P.shape[0]
    sizes = check_shape(pixels, ("V", "N", 2), "pixels")
    if sizes["V"] != V:
        raise ShapeError(f"pixels must have shape ({V}, N, 2) for the {V} views of cameras, got "
                         f"{tuple(pixels.shape)}")
    if V < 2:
        raise ValueError(f"cameras: need at least 2 views to triangulate, got {V}")
    if valid is None:
        valid = torch.ones(V, sizes["N"], dtype=torch.bool, device=pixels.device)
    check_shape(valid, (V, sizes["N"]), "valid")
    check_same_device_dtype(("cameras", P), ("pixels", pixels))
    check_supported_float(P, "cameras")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid must be a bool tensor, got {valid.dtype}")
    check_finite(torch.where(valid.unsqueeze(-1), pixels, torch.zeros_like(pixels)), "pixels")
    check_finite(P, "cameras")
    check_rank(P, "cameras", 3, what="every camera matrix must have rank 3")
    check_baseline(torch.linalg.svd(P.detach()).Vh[..., -1, :], "cameras")
    if sizes["N"] == 0:
        empty = pixels.new_zeros(0, 3) + P.sum() * 0  # keeps the graph for autograd users
        nan = torch.full((), float("nan"), dtype=P.dtype, device=P.device)
        return TriangulationResult(
            empty, pixels.new_zeros(V, 0), torch.zeros(0, dtype=torch.bool, device=P.device), nan
        )
    x = _undistort_if_needed(cameras, pixels)
    x = torch.where(valid.unsqueeze(-1), x, torch.zeros_like(x))
    w = valid.to(P.dtype)
    enough = valid.sum(0) >= 2
    X = _dlt(P, x, w) if method == "dlt" else _midpoint(P, x, w + (~enough).to(P.dtype))
    if refine:
        X = _refine(P, x, w, X, max_iterations)
    uv, depth = _reproject(P, X)
    err = (uv - x).norm(dim=-1)
    ok = enough & ((depth > 0) | ~valid).all(0) & torch.isfinite(X).all(-1)
    err = torch.where(valid, err, torch.full_like(err, float("nan")))
    use = valid & ok.unsqueeze(0)
    rms = (torch.where(use, err, torch.zeros_like(err)) ** 2).sum() / use.sum().clamp_min(1)
    rms = torch.where(use.any(), rms, torch.full_like(rms, float("nan")))
    return TriangulationResult(X, err, ok, rms.sqrt())


def project(P: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``(3, 4)``, ``(N, 3)`` -> ``(N, 2)`` pixels (helper for the docstring example)."""
    uvw = torch.cat([X, torch.ones_like(X[..., :1])], -1) @ P.T
    return uvw[..., :2] / uvw[..., 2:]


def _refine(P, x, w, X0, iters):
    V, N = x.shape[:2]

    def residual(Xb):
        uv, _ = _reproject(P, Xb)
        return ((uv - x) * w.unsqueeze(-1)).permute(1, 0, 2).reshape(N, 2 * V)

    def jacobian(Xb):
        Xh = torch.cat([Xb, torch.ones_like(Xb[..., :1])], -1)
        uvw = torch.einsum("vij,nj->vni", P, Xh)  # (V, N, 3)
        z = uvw[..., 2:3]
        J = (
            P[:, None, :2, :3] - (uvw[..., :2] / z).unsqueeze(-1) * P[:, None, 2:3, :3]
        ) / z.unsqueeze(-1)
        J = J * w[..., None, None]  # (V, N, 2, 3)
        return [J.permute(1, 0, 2, 3).reshape(N, 2 * V, 3)]

    res = levenberg_marquardt(
        residual, [X0], jacobian_fn=jacobian, config=LMConfig(max_iterations=iters)
    )
    return res.params[0]
