"""Per-observation reprojection residuals and analytic Jacobians for bundle adjustment.

The camera model is the one of :class:`torchcam3d.cameras.PinholeCamera`: OpenCV camera frame,
``points_cam = R @ points_world + t``, normalised ``(x, y) = (X / Z, Y / Z)``, Brown-Conrady
distortion in OpenCV's order ``(k1, k2, p1, p2, k3, k4, k5, k6)`` (shorter vectors mean the
missing coefficients are zero), pixels ``u = fx * xd + cx``, ``v = fy * yd + cy`` (origin at the
image's top-left corner; the principal point carries that convention, nothing is shifted here).

Parameterisation of the Jacobians (the one of the camera modules, DESIGN.md section 3):

* pose: left perturbation ``cam_from_world <- se3_exp(delta) @ cam_from_world`` with
  ``delta = (rho, omega)``, so ``d points_cam / d delta = [I, -hat(points_cam)]`` at ``delta = 0``;
* point: ``d points_cam / d points_world = R``;
* focal lengths in log space (``fx = fx0 * exp(d)``, so ``d u / d d = fx * xd``); ``"focal"``
  is one log scale shared by ``fx`` and ``fy``; principal point and distortion coefficients
  additive.

Everything is vectorised over observations ``M``; nothing loops in Python over observations.

Why not :func:`torchcam3d.cameras.jacobians.pinhole_project_jacobians`: it gives the same
values (both are tested against autograd) but evaluates the distortion's monotonic range
(:func:`~torchcam3d.cameras.distortion.brown_conrady_max_radius2`, a 1024-sample search) for
every point, i.e. per observation here: ``O(1024 M)`` memory and time, gigabytes for BAL-sized
problems. Bundle adjustment needs that range once per camera (``r2_max`` below).
"""

from __future__ import annotations

import torch

__all__ = ["DISTORTION_NAMES", "intrinsic_columns", "reprojection_jacobians"]

#: OpenCV's order of the Brown-Conrady (rational) coefficients.
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _small_matmul(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for ``(M, i, 3) @ (M, 3, j)`` as three outer products (faster than CPU bmm)."""
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out = out.addcmul_(A[..., :, k, None], B[..., None, k, :])
    return out


def _pad_distortion(distortion: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    """``(M, D)`` coefficients -> ``(M, 8)`` with zeros for the missing ones."""
    M = like.shape[0]
    out = like.new_zeros(M, 8)
    if distortion is not None and distortion.shape[-1] > 0:
        out[:, : distortion.shape[-1]] = distortion
    return out


def reprojection_jacobians(
    R: torch.Tensor,
    t: torch.Tensor,
    points_world: torch.Tensor,
    intrinsics: torch.Tensor,
    distortion: torch.Tensor | None,
    intrinsic_names: tuple[str, ...] = (),
    with_jacobians: bool = True,
    r2_max: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Projected pixels of one point per observation, and the Jacobians of the pixels.

    Args:
        R: rotations ``cam_from_world`` ``(M, 3, 3)``.
        t: translations ``(M, 3)`` (OpenCV camera frame, world units).
        points_world: ``(M, 3)`` world points.
        intrinsics: ``(M, 4)`` as ``(fx, fy, cx, cy)`` in pixels.
        distortion: ``(M, D)`` Brown-Conrady coefficients in OpenCV order, ``D <= 8``, or None.
        intrinsic_names: names of the intrinsic parameters to differentiate, among ``"focal"``,
            ``"fx"``, ``"fy"``, ``"cx"``, ``"cy"`` and :data:`DISTORTION_NAMES`.
        with_jacobians: False returns only ``"pixels"``, ``"depth"`` and ``"valid"``.
        r2_max: optional ``(M,)`` squared normalised radius of the distortion's monotonic
            range (per camera, gathered per observation), used only for ``"valid"``.

    Returns:
        ``"pixels"`` ``(M, 2)``, ``"depth"`` ``(M,)`` (camera-frame z), ``"valid"`` ``(M,)``
        (in front of the camera and, given ``r2_max``, inside the monotonic range; the
        polynomial model is used everywhere), and with Jacobians
        ``"pose"`` ``(M, 2, 6)`` (tangent ``(rho, omega)``, left perturbation), ``"point"``
        ``(M, 2, 3)`` and ``"intrinsics"`` ``(M, 2, len(intrinsic_names))``.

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
    X, Y, Z = P.unbind(-1)
    iz = 1.0 / Z
    x, y = X * iz, Y * iz
    fx, fy, cx, cy = intrinsics.unbind(-1)
    rational = distortion is not None and distortion.shape[-1] > 5
    d = _pad_distortion(distortion, x)
    k1, k2, p1, p2, k3, k4, k5, k6 = d.unbind(-1)
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if rational:
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = num / den
    else:
        den = None
        radial = num
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    pixels = torch.stack((fx * xd + cx, fy * yd + cy), dim=-1)
    valid = Z > 0
    if r2_max is not None:
        valid = valid & (r2 < r2_max)
    out = {"pixels": pixels, "depth": Z, "valid": valid}
    if not with_jacobians:
        return out

    # d radial / d r2
    dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    if den is not None:
        dden = k4 + r2 * (2 * k5 + 3 * k6 * r2)
        dradial = (dnum * den - num * dden) / (den * den)
    else:
        dradial = dnum
    # d (xd, yd) / d (x, y)
    a_xx = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
    a_xy = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
    a_yy = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
    # d (u, v) / d (X, Y, Z) = diag(fx, fy) A [[1/Z, 0, -x/Z], [0, 1/Z, -y/Z]]
    zeros = torch.zeros_like(x)
    du = torch.stack((fx * a_xx * iz, fx * a_xy * iz, -fx * (a_xx * x + a_xy * y) * iz), -1)
    dv = torch.stack((fy * a_xy * iz, fy * a_yy * iz, -fy * (a_xy * x + a_yy * y) * iz), -1)
    J_cam = torch.stack((du, dv), dim=-2)  # (M, 2, 3)
    # d points_cam / d omega = -hat(P)
    hat_P = torch.stack(
        (
            torch.stack((zeros, -Z, Y), -1),
            torch.stack((Z, zeros, -X), -1),
            torch.stack((-Y, X, zeros), -1),
        ),
        dim=-2,
    )
    out["pose"] = torch.cat((J_cam, -_small_matmul(J_cam, hat_P)), dim=-1)
    out["point"] = _small_matmul(J_cam, R)
    if intrinsic_names:
        cols = intrinsic_columns(
            intrinsic_names, x, y, r2, r4, r6, xd, yd, fx, fy, num, den
        )
        out["intrinsics"] = torch.stack(cols, dim=-1)  # (M, 2, q)
    return out


def intrinsic_columns(names, x, y, r2, r4, r6, xd, yd, fx, fy, num, den) -> list[torch.Tensor]:
    """Columns ``(M, 2)`` of ``d (u, v) / d theta`` for each intrinsic parameter name."""
    zeros = torch.zeros_like(x)
    ones = torch.ones_like(x)
    inv_den = None if den is None else 1.0 / den
    cols = []
    for name in names:
        if name == "focal":
            c = (fx * xd, fy * yd)
        elif name == "fx":
            c = (fx * xd, zeros)
        elif name == "fy":
            c = (zeros, fy * yd)
        elif name == "cx":
            c = (ones, zeros)
        elif name == "cy":
            c = (zeros, ones)
        elif name in ("k1", "k2", "k3"):
            power = {"k1": r2, "k2": r4, "k3": r6}[name]
            g = power if inv_den is None else power * inv_den  # d radial / d k
            c = (fx * x * g, fy * y * g)
        elif name in ("k4", "k5", "k6"):
            power = {"k4": r2, "k5": r4, "k6": r6}[name]
            g = -num * power * inv_den * inv_den
            c = (fx * x * g, fy * y * g)
        elif name == "p1":
            c = (fx * 2 * x * y, fy * (r2 + 2 * y * y))
        elif name == "p2":
            c = (fx * (r2 + 2 * x * x), fy * 2 * x * y)
        else:  # validated by the caller
            raise ValueError(f"unknown intrinsic parameter {name!r}")
        cols.append(torch.stack(c, dim=-1))
    return cols
