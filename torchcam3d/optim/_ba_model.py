"""Per-observation reprojection residuals and analytic Jacobians for bundle adjustment.

The camera model is the one of :class:`torchcam3d.cameras.PinholeCamera`: OpenCV camera frame,
``points_cam = R @ points_world + t``, normalised ``(x, y) = (X / Z, Y / Z)``, Brown-Conrady
distortion in OpenCV's order ``(k1, k2, p1, p2, k3, k4, k5, k6)`` (shorter vectors mean the
missing coefficients are zero), pixels ``u = fx * xd + cx``, ``v = fy * yd + cy`` (origin at the
image's top-left corner; the principal point carries that convention, nothing is shifted here).

Parameterisation of the Jacobians (the one of the camera modules, docs/cameras.md):

* pose: left perturbation ``cam_from_world <- se3_exp(delta) @ cam_from_world`` with
  ``delta = (rho, omega)``, so ``d points_cam / d delta = [I, -hat(points_cam)]`` at ``delta = 0``;
* point: ``d points_cam / d points_world = R``;
* focal lengths in log space (``fx = fx0 * exp(d)``, so ``d u / d d = fx * xd``); ``"focal"``
  is one log scale shared by ``fx`` and ``fy``; principal point and distortion coefficients
  additive.

The kernel, :func:`project_observations`, works on *component-major* tensors (``(C, M)``: one
contiguous row of ``M`` observations per scalar), so that every operation is one vectorised
pass over ``M`` values; :func:`reprojection_jacobians` is the same kernel on the usual
observation-major shapes. Nothing loops in Python over observations.

Why not :func:`torchcam3d.cameras.jacobians.pinhole_project_jacobians`: it gives the same
values (both are tested against autograd) but evaluates the distortion's monotonic range
(:func:`~torchcam3d.cameras.distortion.brown_conrady_max_radius2`, a 1024-sample search) for
every point, i.e. per observation here: ``O(1024 M)`` memory and time, gigabytes for BAL-sized
problems; it also returns observation-major ``(M, 2, k)`` blocks, which bundle adjustment would
transpose (see ``docs/bundle_adjustment.md``). Bundle adjustment needs that range once per
camera (``r2_max`` below).
"""

from __future__ import annotations

import torch

from ..cameras.distortion import (
    _bc_apply,
    _bc_point_jacobian,
    _bc_polynomial,
    _bc_radial_slope2,
)

__all__ = ["DISTORTION_NAMES", "project_observations", "reprojection_jacobians"]

#: OpenCV's order of the Brown-Conrady (rational) coefficients.
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def project_observations(
    R: torch.Tensor,
    t: torch.Tensor,
    points_world: torch.Tensor,
    intrinsics: torch.Tensor,
    distortion: torch.Tensor | None,
    intrinsic_names: tuple[str, ...] = (),
    with_jacobians: bool = True,
) -> dict[str, torch.Tensor]:
    """Component-major projection of one point per observation, with analytic Jacobians.

    Args:
        R: ``(9, M)`` rotations ``cam_from_world``, row-major entries ``R00, R01, .., R22``.
        t: ``(3, M)`` translations (OpenCV camera frame, world units).
        points_world: ``(3, M)`` world points.
        intrinsics: ``(4, M)`` rows ``fx, fy, cx, cy`` in pixels.
        distortion: ``(D, M)`` Brown-Conrady coefficients in OpenCV order, ``D <= 8``, or None;
            or a sequence of up to 8 ``(M,)`` rows in that order with None for coefficients
            known to be zero (their terms are skipped).
        intrinsic_names: intrinsic parameters to differentiate, among ``"focal"``, ``"fx"``,
            ``"fy"``, ``"cx"``, ``"cy"`` and :data:`DISTORTION_NAMES`.
        with_jacobians: False returns only ``"pixels"`` and ``"depth"``.

    Returns:
        ``"pixels"`` ``(2, M)``, ``"depth"`` ``(M,)`` (camera-frame z), ``"r2"`` ``(M,)``
        (squared normalised radius before distortion) and, with Jacobians,
        ``"camera"`` ``(2, 6 + q, M)`` (pose tangent ``(rho, omega)`` then the ``q`` intrinsic
        names, per pixel coordinate) and ``"point"`` ``(2, 3, M)``.

    Examples:
        >>> R = torch.eye(3).reshape(9, 1).expand(9, 2)
        >>> X = torch.tensor([[0.0, 1.0], [0.0, 1.0], [2.0, 4.0]])
        >>> K = torch.tensor([[100.0], [100.0], [50.0], [40.0]]).expand(4, 2)
        >>> out = project_observations(R, torch.zeros(3, 2), X, K, None)
        >>> out["pixels"]
        tensor([[50., 75.],
                [40., 65.]])
        >>> out["camera"].shape, out["point"].shape
        (torch.Size([2, 6, 2]), torch.Size([2, 3, 2]))
    """
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R.unbind(0)
    X, Y, Z = points_world.unbind(0)
    PX = torch.addcmul(torch.addcmul(torch.addcmul(t[0], R00, X), R01, Y), R02, Z)
    PY = torch.addcmul(torch.addcmul(torch.addcmul(t[1], R10, X), R11, Y), R12, Z)
    PZ = torch.addcmul(torch.addcmul(torch.addcmul(t[2], R20, X), R21, Y), R22, Z)
    iz = 1.0 / PZ
    x, y = PX * iz, PY * iz
    fx, fy, cx, cy = intrinsics.unbind(0)
    if isinstance(distortion, (list, tuple)):  # rows, None for coefficients known to be zero
        k = [*distortion, *([None] * (8 - len(distortion)))]
    else:
        D = 0 if distortion is None else distortion.shape[0]
        k = [distortion[j] if j < D else None for j in range(8)]
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    den = None
    if all(c is None for c in (k1, k2, k3, k4, k5, k6)):
        num = radial = torch.ones_like(r2)
        dr2 = None
    else:  # absent k1, k2, k4, k5 are zeros; absent k3, k6 are dropped
        k1 = torch.zeros_like(r2) if k1 is None else k1
        k2 = torch.zeros_like(r2) if k2 is None else k2
        num = _bc_polynomial(r2, k1, k2, k3)
        if k4 is not None or k5 is not None or k6 is not None:
            k4 = torch.zeros_like(r2) if k4 is None else k4
            k5 = torch.zeros_like(r2) if k5 is None else k5
            den = _bc_polynomial(r2, k4, k5, k6)
        radial = num if den is None else num / den
        dr2 = _bc_radial_slope2(r2, radial, den, k1, k2, k3, k4, k5, k6)
    if p1 is not None or p2 is not None:
        p1 = torch.zeros_like(x) if p1 is None else p1
        p2 = torch.zeros_like(x) if p2 is None else p2
        xd, yd = _bc_apply(x, y, r2, radial, p1, p2)
    else:
        xd, yd = x * radial, y * radial
    pixels = torch.stack((torch.addcmul(cx, fx, xd), torch.addcmul(cy, fy, yd)))
    out = {"pixels": pixels, "depth": PZ, "r2": r2}
    if not with_jacobians:
        return out
    # A = d (xd, yd) / d (x, y) (symmetric off-diagonal)
    a_xx, a_xy, a_yy = _bc_point_jacobian(x, y, xx, yy, xy, radial, dr2, p1, p2)
    # d (u, v) / d (X, Y, Z) = diag(fx, fy) A [[1/Z, 0, -x/Z], [0, 1/Z, -y/Z]]
    fxz, fyz = fx * iz, fy * iz
    u0, u1 = fxz * a_xx, fxz * a_xy
    v0, v1 = fyz * a_xy, fyz * a_yy
    u2 = -(u0 * x + u1 * y)
    v2 = -(v0 * x + v1 * y)
    rows = []
    for a0, a1, a2 in ((u0, u1, u2), (v0, v1, v2)):
        # pose: [a, P x a]  (d P / d omega = -hat(P), and -a hat(P) = P x a)
        rows += [a0, a1, a2, PY * a2 - PZ * a1, PZ * a0 - PX * a2, PX * a1 - PY * a0]
        rows += _intrinsic_rows(intrinsic_names, a0 is u0, x, y, r2, xd, yd, fx, fy, num, den)
    m = 6 + len(intrinsic_names)
    out["camera"] = torch.stack(rows).reshape(2, m, -1)
    point = []
    for a0, a1, a2 in ((u0, u1, u2), (v0, v1, v2)):  # a @ R
        point += [a0 * R00 + a1 * R10 + a2 * R20, a0 * R01 + a1 * R11 + a2 * R21,
                  a0 * R02 + a1 * R12 + a2 * R22]
    out["point"] = torch.stack(point).reshape(2, 3, -1)
    return out


def _intrinsic_rows(names, is_u, x, y, r2, xd, yd, fx, fy, num, den) -> list[torch.Tensor]:
    """Rows ``(M,)`` of ``d u / d theta`` (``is_u``) or ``d v / d theta`` per intrinsic name."""
    f, c, cd = (fx, x, xd) if is_u else (fy, y, yd)
    rows = []
    for name in names:
        if name == "focal":
            rows.append(f * cd)
        elif name in ("fx", "fy"):
            rows.append(f * cd if (name == "fx") == is_u else torch.zeros_like(x))
        elif name in ("cx", "cy"):
            rows.append(torch.full_like(x, 1.0 if (name == "cx") == is_u else 0.0))
        elif name in ("k1", "k2", "k3", "k4", "k5", "k6"):
            power = r2 ** {"1": 1, "2": 2, "3": 3, "4": 1, "5": 2, "6": 3}[name[1]]
            if name in ("k1", "k2", "k3"):  # d radial / d k
                g = power if den is None else power / den
            else:
                g = -num * power / (den * den)
            rows.append(f * c * g)
        elif name == "p1":
            rows.append(f * (2 * x * y if is_u else r2 + 2 * y * y))
        elif name == "p2":
            rows.append(f * (r2 + 2 * x * x if is_u else 2 * x * y))
        else:  # validated by the caller
            raise ValueError(f"unknown intrinsic parameter {name!r}")
    return rows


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

    :func:`project_observations` on observation-major shapes.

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

    Examples:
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
    M = points_world.shape[0]
    soa = project_observations(
        R.reshape(M, 9).T, t.T, points_world.T, intrinsics.T,
        None if distortion is None else distortion.T, intrinsic_names, with_jacobians,
    )
    Z = soa["depth"]
    valid = Z > 0
    if r2_max is not None:
        valid = valid & (soa["r2"] < r2_max)
    out = {"pixels": soa["pixels"].T, "depth": Z, "valid": valid}
    if with_jacobians:
        cam = soa["camera"].permute(2, 0, 1)  # (M, 2, m)
        out["pose"] = cam[..., :6]
        out["point"] = soa["point"].permute(2, 0, 1)
        out["intrinsics"] = cam[..., 6:]
    return out
