"""Per-observation reprojection residuals and analytic Jacobians for bundle adjustment.

The camera model is the one of :class:`torchcam3d.cameras.PinholeCamera`: OpenCV camera frame,
``points_cam = R @ points_world + t``, normalised ``(x, y) = (X / Z, Y / Z)``, Brown-Conrady
distortion in OpenCV's order ``(k1, k2, p1, p2, k3[, k4, k5, k6])``, pixels
``u = fx * xd + cx``, ``v = fy * yd + cy`` (origin at the image's top-left corner). The
projection and its Jacobians w.r.t. the camera-frame point, ``(fx, fy, cx, cy)`` and the
distortion coefficients come from the camera modules' analytic kernels
(:func:`torchcam3d.cameras.jacobians.pinhole_project_jacobians`); this module chains them to
the bundle-adjustment parameters (the parameterisation of the camera modules, DESIGN.md
section 3):

* pose: left perturbation ``cam_from_world <- se3_exp(delta) @ cam_from_world`` with
  ``delta = (rho, omega)``, so ``d points_cam / d delta = [I, -hat(points_cam)]`` at ``delta = 0``;
* point: ``d points_cam / d points_world = R``;
* focal lengths in log space (``fx = fx0 * exp(d)``, so ``d u / d d = fx * du/dfx``);
  ``"focal"`` is one log scale shared by ``fx`` and ``fy``; principal point and distortion
  coefficients additive.

Everything is vectorised over observations ``M``; nothing loops in Python over observations.
"""

from __future__ import annotations

import torch

from ..cameras.jacobians import pinhole_project_jacobians
from ..cameras.projection import pinhole_project

__all__ = ["DISTORTION_NAMES", "reprojection_jacobians"]

#: OpenCV's order of the Brown-Conrady (rational) coefficients.
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _small_matmul(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for ``(M, i, 3) @ (M, 3, j)`` as three outer products (faster than CPU bmm)."""
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out = out.addcmul_(A[..., :, k, None], B[..., None, k, :])
    return out


def reprojection_jacobians(
    R: torch.Tensor,
    t: torch.Tensor,
    points_world: torch.Tensor,
    intrinsics: torch.Tensor,
    distortion: torch.Tensor | None,
    intrinsic_names: tuple[str, ...] = (),
    with_jacobians: bool = True,
) -> dict[str, torch.Tensor]:
    """Projected pixels of one point per observation, and the Jacobians of the pixels.

    Args:
        R: rotations ``cam_from_world`` ``(M, 3, 3)``.
        t: translations ``(M, 3)`` (OpenCV camera frame, world units).
        points_world: ``(M, 3)`` world points.
        intrinsics: ``(M, 4)`` as ``(fx, fy, cx, cy)`` in pixels.
        distortion: ``(M, D)`` Brown-Conrady coefficients in OpenCV order, ``D`` in
            ``(4, 5, 8)``, or None.
        intrinsic_names: names of the intrinsic parameters to differentiate, among ``"focal"``,
            ``"fx"``, ``"fy"``, ``"cx"``, ``"cy"`` and :data:`DISTORTION_NAMES`.
        with_jacobians: False returns only ``"pixels"``, ``"depth"`` and ``"valid"``.

    Returns:
        ``"pixels"`` ``(M, 2)``, ``"depth"`` ``(M,)`` (camera-frame z), ``"valid"`` ``(M,)``
        (in front of the camera and inside the distortion's monotonic range; the Jacobian rows
        of invalid observations are zero), and with Jacobians ``"pose"`` ``(M, 2, 6)``
        (tangent ``(rho, omega)``, left perturbation), ``"point"`` ``(M, 2, 3)`` and
        ``"intrinsics"`` ``(M, 2, len(intrinsic_names))``.

    Example:
        >>> M = 2
        >>> out = reprojection_jacobians(torch.eye(3).expand(M, 3, 3), torch.zeros(M, 3),
        ...     torch.tensor([[0.0, 0.0, 2.0], [1.0, 1.0, 4.0]]),
        ...     torch.tensor([[100.0, 100.0, 50.0, 40.0]]).expand(M, 4), None)
        >>> out["pixels"]
        tensor([[50., 40.],
                [75., 65.]])
        >>> out["pose"].shape, out["point"].shape
        (torch.Size([2, 2, 6]), torch.Size([2, 2, 3]))
    """
    P = _small_matmul(R, points_world.unsqueeze(-1))[..., 0] + t  # (M, 3) camera frame
    if not with_jacobians:
        pixels, depth, valid = pinhole_project(P, intrinsics, distortion)
        return {"pixels": pixels, "depth": depth, "valid": valid}
    J = pinhole_project_jacobians(P, intrinsics, distortion)
    X, Y, Z = P.unbind(-1)
    zeros = torch.zeros_like(X)
    hat_P = torch.stack(
        (
            torch.stack((zeros, -Z, Y), -1),
            torch.stack((Z, zeros, -X), -1),
            torch.stack((-Y, X, zeros), -1),
        ),
        dim=-2,
    )
    J_cam = J.d_points_cam  # (M, 2, 3)
    out = {"pixels": J.pixels, "depth": Z, "valid": J.valid}
    out["pose"] = torch.cat((J_cam, -_small_matmul(J_cam, hat_P)), dim=-1)
    out["point"] = _small_matmul(J_cam, R)
    if intrinsic_names:
        cols = [_intrinsic_column(n, J.d_intrinsics, J.d_distortion, intrinsics)
                for n in intrinsic_names]
        out["intrinsics"] = torch.stack(cols, dim=-1)  # (M, 2, q)
    return out


def _intrinsic_column(name, d_intrinsics, d_distortion, intrinsics) -> torch.Tensor:
    """``(M, 2)`` column of ``d (u, v) / d theta`` in the BA parameterisation (log focal)."""
    fx, fy = intrinsics[:, :1], intrinsics[:, 1:2]
    if name == "focal":
        return d_intrinsics[..., 0] * fx + d_intrinsics[..., 1] * fy
    if name == "fx":
        return d_intrinsics[..., 0] * fx
    if name == "fy":
        return d_intrinsics[..., 1] * fy
    if name in ("cx", "cy"):
        return d_intrinsics[..., 2 if name == "cx" else 3]
    return d_distortion[..., DISTORTION_NAMES.index(name)]
