"""Projection and unprojection of camera-frame points (plain tensors).

Intrinsics are packed as ``intrinsics (..., 4) = (fx, fy, cx, cy)`` in pixels, in torchcam3d's
pixel convention (origin at the image's top-left *corner*, the centre of pixel ``(i, j)`` at
``(j + 0.5, i + 0.5)``); their batch dims broadcast with the points'.  Camera frame: OpenCV
(+x right, +y down, +z forward).

Points with ``z <= 0`` cannot be projected: they come back with their depth, ``valid = False``,
and pixels computed as if ``z = 1`` -- finite values with finite gradients (double ``where``:
the division only ever sees a safe denominator).  The pinhole projection uses the fused kernel
of :mod:`torchcam3d.cameras._fused` (analytic backward); there, invalid points receive exactly
zero gradient.
"""

from __future__ import annotations

import torch

from .._checks import ShapeError, broadcast_batch, check_shape
from ._fused import fused_pinhole_project
from ._kernels import COMPILED_NEWTON_STEPS, compiled_kernels_enabled, undistort_pixels_compiled
from .distortion import (
    _bc_coeffs,
    _tolerances,
    brown_conrady_max_radius2,
    brown_conrady_undistort,
    kannala_brandt_distort,
    kannala_brandt_undistort,
    kannala_brandt_unproject_directions,
)

__all__ = [
    "pinhole_project",
    "pinhole_unproject",
    "pinhole_ray_directions",
    "undistort_pixels",
    "fisheye_project",
    "fisheye_unproject",
    "fisheye_ray_directions",
    "orthographic_project",
    "orthographic_unproject",
]


def _check(points: torch.Tensor, intrinsics: torch.Tensor, name: str, last: int) -> None:
    check_shape(points, ("...", last), name)
    check_shape(intrinsics, ("...", 4), "intrinsics")


def _to_pixels(xy: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    return xy * intrinsics[..., :2] + intrinsics[..., 2:]


def _to_normalised(pixels: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    return (pixels - intrinsics[..., 2:]) / intrinsics[..., :2]


def _safe_normalise(points_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(x/z, y/z)`` with a safe ``z = 1`` where ``z <= 0``; returns ``xy, depth, in_front``."""
    z = points_cam[..., 2]
    in_front = z > 0
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    return points_cam[..., :2] / z_safe.unsqueeze(-1), z, in_front


def pinhole_project(
    points_cam: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pinhole projection with optional Brown-Conrady distortion.

    Args:
        points_cam: ``(..., 3)`` camera-frame points.
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)`` pixels.
        distortion: ``None`` or ``(..., D)`` Brown-Conrady coefficients (OpenCV order).

    Returns:
        ``(pixels (..., 2), depth (...), valid (...))``: ``depth`` is the camera-frame ``z``;
        ``valid`` is ``z > 0`` and, with distortion, ``r^2 < r2_max`` (the monotonic range of
        the radial profile, :func:`~torchcam3d.cameras.distortion.brown_conrady_max_radius2`).
        Where the radius is outside that range the undistorted pinhole pixel is returned.

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 40.0])
        >>> pinhole_project(torch.tensor([[0.1, 0.2, 1.0]]), K)[0]
        tensor([[60., 60.]])
    """
    _check(points_cam, intrinsics, "points_cam", 3)
    r2max = None
    if distortion is not None:
        _bc_coeffs(distortion)
        r2max = brown_conrady_max_radius2(distortion)
    pixels, valid = fused_pinhole_project(points_cam, intrinsics, distortion, r2max)
    return pixels, points_cam[..., 2], valid


def pinhole_unproject(
    pixels: torch.Tensor,
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    distortion: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`pinhole_project`: pixels and ``z``-depth to camera-frame points.

    Args:
        pixels: ``(..., 2)``.
        depth: ``(...)`` camera-frame ``z`` (same unit as the returned points).
        intrinsics: ``(..., 4)``.
        distortion: ``None`` or ``(..., D)`` Brown-Conrady coefficients.

    Returns:
        ``(points_cam (..., 3), valid (...))``; ``valid`` is false where undistortion failed
        (see :func:`~torchcam3d.cameras.distortion.brown_conrady_undistort`).

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 40.0])
        >>> pinhole_unproject(torch.tensor([[60.0, 60.0]]), torch.tensor([2.0]), K)[0]
        tensor([[0.2000, 0.4000, 2.0000]])
    """
    _check(pixels, intrinsics, "pixels", 2)
    check_shape(depth, pixels.shape[:-1], "depth")
    xy, valid = _undistort(_to_normalised(pixels, intrinsics), distortion)
    d = depth.unsqueeze(-1)
    return torch.cat((xy * d, d), dim=-1), valid


def _undistort(xy_d: torch.Tensor, distortion: torch.Tensor | None):
    if distortion is None:
        return xy_d, torch.ones(xy_d.shape[:-1], dtype=torch.bool, device=xy_d.device)
    return brown_conrady_undistort(xy_d, distortion)


def pinhole_ray_directions(
    pixels: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit camera-frame ray directions through pixels.

    Returns:
        ``(directions (..., 3), valid (...))``.

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 50.0])
        >>> pinhole_ray_directions(torch.tensor([[50.0, 50.0]]), K)[0]
        tensor([[0., 0., 1.]])
    """
    _check(pixels, intrinsics, "pixels", 2)
    xy, valid = _undistort(_to_normalised(pixels, intrinsics), distortion)
    d = torch.cat((xy, torch.ones_like(xy[..., :1])), dim=-1)
    return d / torch.linalg.vector_norm(d, dim=-1, keepdim=True), valid


def undistort_pixels(
    pixels: torch.Tensor,
    intrinsics: torch.Tensor,
    distortion: torch.Tensor,
    *,
    max_iterations: int = 20,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Distorted pixels to the pixels of the ideal (distortion-free) camera with the same K.

    Args:
        pixels: ``(..., 2)`` observed pixels.
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)``.
        distortion: ``(..., D)`` Brown-Conrady coefficients.

    Returns:
        ``(pixels_ideal (..., 2), valid (...))`` (see
        :func:`~torchcam3d.cameras.distortion.brown_conrady_undistort`; invalid entries hold the
        input pixels).  With ``torchcam3d.set_backend("compiled")`` and no
        gradient required, one fused compiled kernel does the whole conversion.

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 50.0], dtype=torch.float64)
        >>> k = torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        >>> uv = pinhole_project(torch.tensor([[0.2, 0.1, 1.0]], dtype=torch.float64), K, k)[0]
        >>> undistort_pixels(uv, K, k)[0].round(decimals=9)
        tensor([[70., 60.]], dtype=torch.float64)
    """
    _check(pixels, intrinsics, "pixels", 2)
    c = _bc_coeffs(distortion)
    needs_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (pixels, intrinsics, distortion)
    )
    if compiled_kernels_enabled() and not needs_grad:
        r2max = brown_conrady_max_radius2(distortion)
        batch = broadcast_batch(("pixels", pixels.shape[:-1]),
                                ("intrinsics", intrinsics.shape[:-1]),
                                ("distortion", distortion.shape[:-1]))
        uv = pixels.expand(*batch, 2)
        steps = min(max_iterations, COMPILED_NEWTON_STEPS)
        return undistort_pixels_compiled(uv, intrinsics, c, r2max, steps, _tolerances(pixels)[1])
    xy, valid = brown_conrady_undistort(
        _to_normalised(pixels, intrinsics), distortion, max_iterations=max_iterations
    )
    return _to_pixels(xy, intrinsics), valid


def _check_fisheye(distortion: torch.Tensor | None) -> torch.Tensor:
    if distortion is None:
        raise ShapeError("fisheye distortion must be a (..., 4) tensor, got None")
    return distortion


def fisheye_project(
    points_cam: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Kannala-Brandt (OpenCV fisheye) projection.

    Args:
        points_cam: ``(..., 3)``.
        intrinsics: ``(..., 4)``.
        distortion: ``(..., 4)`` ``(k1, k2, k3, k4)``.

    Returns:
        ``(pixels (..., 2), depth (...), valid (...))`` with ``depth = z`` and ``valid`` true for
        ``z > 0`` and ``theta < theta_max``.

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 50.0])
        >>> fisheye_project(torch.tensor([[0.0, 0.0, 1.0]]), K, torch.zeros(4))[0]
        tensor([[50., 50.]])
    """
    _check(points_cam, intrinsics, "points_cam", 3)
    xy_d, valid = kannala_brandt_distort(points_cam, _check_fisheye(distortion))
    return _to_pixels(xy_d, intrinsics), points_cam[..., 2], valid


def fisheye_unproject(
    pixels: torch.Tensor, depth: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`fisheye_project` with ``depth`` the camera-frame ``z``.

    Returns:
        ``(points_cam (..., 3), valid (...))``; pixels whose ray is 90 degrees or more from the
        optical axis have no finite ``z``-depth point and are invalid.

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 50.0])
        >>> uv, z = torch.tensor([[50.0, 50.0]]), torch.tensor([3.0])
        >>> fisheye_unproject(uv, z, K, torch.zeros(4))[0]
        tensor([[0., 0., 3.]])
    """
    _check(pixels, intrinsics, "pixels", 2)
    check_shape(depth, pixels.shape[:-1], "depth")
    xy, valid = kannala_brandt_undistort(
        _to_normalised(pixels, intrinsics), _check_fisheye(distortion)
    )
    d = depth.unsqueeze(-1)
    return torch.cat((xy * d, d), dim=-1), valid


def fisheye_ray_directions(
    pixels: torch.Tensor, intrinsics: torch.Tensor, distortion: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit camera-frame ray directions through fisheye pixels (valid beyond 90 degrees).

    Examples:
        >>> K = torch.tensor([100.0, 100.0, 50.0, 50.0])
        >>> fisheye_ray_directions(torch.tensor([[50.0, 50.0]]), K, torch.zeros(4))[0]
        tensor([[0., 0., 1.]])
    """
    _check(pixels, intrinsics, "pixels", 2)
    return kannala_brandt_unproject_directions(
        _to_normalised(pixels, intrinsics), _check_fisheye(distortion)
    )


def orthographic_project(
    points_cam: torch.Tensor, intrinsics: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Orthographic projection ``u = fx x + cx``, ``v = fy y + cy`` (``fx`` in pixels per unit).

    Returns:
        ``(pixels (..., 2), depth (...), valid (...))`` with ``depth = z`` and ``valid = z > 0``
        (in front of the image plane).

    Examples:
        >>> K = torch.tensor([10.0, 10.0, 0.0, 0.0])
        >>> orthographic_project(torch.tensor([[1.0, 2.0, 5.0]]), K)[0]
        tensor([[10., 20.]])
    """
    _check(points_cam, intrinsics, "points_cam", 3)
    z = points_cam[..., 2]
    return _to_pixels(points_cam[..., :2], intrinsics), z, z > 0


def orthographic_unproject(
    pixels: torch.Tensor, depth: torch.Tensor, intrinsics: torch.Tensor
) -> torch.Tensor:
    """Inverse of :func:`orthographic_project`: ``(..., 2), (...) -> (..., 3)`` camera-frame points.

    Examples:
        >>> K = torch.tensor([10.0, 10.0, 0.0, 0.0])
        >>> orthographic_unproject(torch.tensor([[10.0, 20.0]]), torch.tensor([5.0]), K)
        tensor([[1., 2., 5.]])
    """
    _check(pixels, intrinsics, "pixels", 2)
    check_shape(depth, pixels.shape[:-1], "depth")
    return torch.cat((_to_normalised(pixels, intrinsics), depth.unsqueeze(-1)), dim=-1)
