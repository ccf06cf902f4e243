"""Camera calibration from planar targets (Zhang 2000) with Brown-Conrady distortion.

Closed-form initialisation from the plane homographies (Zhang, "A flexible new technique for
camera calibration", PAMI 2000, with zero skew), then one joint Levenberg-Marquardt over
intrinsics, distortion and the per-view poses, with analytic Jacobians.  The defaults are
OpenCV's (``cv2.calibrateCamera`` with ``flags=0``): five free coefficients
``(k1, k2, p1, p2, k3)``, free aspect ratio, free principal point.  Pixels are in
torchcam3d's convention (origin at the image's top-left corner): OpenCV's corner detections
must be shifted by +0.5 px (:func:`find_chessboard_corners` does it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .._checks import (
    check_finite,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
    validate_args,
)
from ..cameras import FisheyeCamera, PinholeCamera
from ..cameras.distortion import brown_conrady_distort, brown_conrady_jacobian
from ..optim import LMConfig, LMReport, levenberg_marquardt
from ._common import check_intrinsics
from .homography import homography_dlt

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "calibrate_camera",
    "init_intrinsics_zhang",
    "pose_from_homography",
]


@dataclass(frozen=True)
class CalibrationConfig:
    """Options of :func:`calibrate_camera` (OpenCV flag in brackets).

    Attributes:
        num_coefficients: 4, 5 or 8 Brown-Conrady coefficients (``CALIB_RATIONAL_MODEL``: 8).
        fix_aspect_ratio: keep ``fy / fx`` at its initial value (``CALIB_FIX_ASPECT_RATIO``;
            without ``K_init`` the ratio is 1).
        fix_principal_point: keep ``(cx, cy)`` at the initial value, the image centre unless
            ``K_init`` is given (``CALIB_FIX_PRINCIPAL_POINT``).
        zero_tangent: ``p1 = p2 = 0`` (``CALIB_ZERO_TANGENT_DIST``).
        fix_k: indices (1-based: 1..6) of radial coefficients held at zero / their initial value
            (``CALIB_FIX_K1`` ...).
        max_iterations: LM iterations (OpenCV uses 30 by default; we stop when an accepted
            step lowers the cost by less than 1e-12 relative, usually after 8-10).
        model: "pinhole" (Brown-Conrady) or "fisheye" (Kannala-Brandt ``k1..k4`` as
            ``cv2.fisheye``; ``num_coefficients`` and ``zero_tangent`` are then ignored, ``fix_k``
            indexes ``k1..k4``; the result's camera is a :class:`FisheyeCamera`).
    """

    num_coefficients: int = 5
    fix_aspect_ratio: bool = False
    fix_principal_point: bool = False
    zero_tangent: bool = False
    fix_k: tuple[int, ...] = ()
    max_iterations: int = 100
    model: str = "pinhole"

    def __post_init__(self) -> None:
        if self.model not in ("pinhole", "fisheye"):
            raise ValueError(f"model must be 'pinhole' or 'fisheye', got {self.model!r}")
        if self.model == "fisheye":
            bad = [k for k in self.fix_k if k not in range(1, 5)]
            if bad:
                raise ValueError(
                    f"fix_k entries {bad} are not coefficients k1..k4 of the fisheye model"
                )
            return
        if self.num_coefficients not in (4, 5, 8):
            raise ValueError(f"num_coefficients must be 4, 5 or 8, got {self.num_coefficients}")
        bad = [
            k
            for k in self.fix_k
            if k not in range(1, 7) or (k >= 3 and k - 2 > self.num_coefficients - 4)
        ]
        if bad:
            raise ValueError(
                f"fix_k entries {bad} are not radial coefficients of a "
                f"{self.num_coefficients}-term model"
            )


@dataclass
class CalibrationResult:
    """Result of :func:`calibrate_camera`.

    Attributes:
        camera: :class:`PinholeCamera` (one camera, identity pose) with the calibrated K and
            distortion.
        cam_from_board: ``(V, 4, 4)`` pose of every view's board in the camera frame.
        rms: overall RMS reprojection error, pixels (``sqrt(sum ||e||^2 / num_points)``, as
            OpenCV's return value).
        per_view_rms: ``(V,)`` RMS reprojection error per view, pixels.
        K: ``(3, 3)``; distortion: ``(D,)`` in OpenCV order.
        errors: list of ``(M_v, 2)`` reprojection residuals (projected - observed), pixels.
        report: the LM convergence report.
        std_intrinsics: ``(4 + D,)`` standard deviations of ``(fx, fy, cx, cy, k1, ...)`` from
            ``s^2 (J^T J)^+`` with ``s^2 = ||r||^2 / (2 M - P)`` (as OpenCV's
            ``stdDeviationsIntrinsics``); zero for fixed parameters.
    """

    camera: PinholeCamera
    cam_from_board: torch.Tensor
    rms: torch.Tensor
    per_view_rms: torch.Tensor
    K: torch.Tensor
    distortion: torch.Tensor
    errors: list[torch.Tensor]
    report: LMReport
    std_intrinsics: torch.Tensor | None = None


def _validate(object_points, image_points):
    if isinstance(object_points, torch.Tensor) or isinstance(image_points, torch.Tensor):
        raise TypeError("object_points and image_points must be sequences (one tensor per view)")
    if len(object_points) != len(image_points):
        raise ValueError(
            f"got {len(object_points)} object point sets but {len(image_points)} image point sets"
        )
    if len(object_points) < 1:
        raise ValueError("need at least one view")
    for v, (X, x) in enumerate(zip(object_points, image_points, strict=True)):
        m = check_shape(X, ("M", 3), f"object_points[{v}]")["M"]
        check_shape(x, (m, 2), f"image_points[{v}]")
        check_same_device_dtype(("object_points[0]", object_points[0]),
                                (f"object_points[{v}]", X), (f"image_points[{v}]", x))
        check_supported_float(X, f"object_points[{v}]")
        if m < 4:
            raise ValueError(f"view {v} has {m} points; at least 4 per view are needed")
        check_finite(X, f"object_points[{v}]")
        check_finite(x, f"image_points[{v}]")
        if bool(X[:, 2].abs().max() > 1e-9 * X.abs().max().clamp_min(1)):
            raise ValueError(
                f"object_points[{v}] are not planar with z = 0 "
                "(Zhang's method needs a planar target)"
            )


@validate_args(homographies=("V", 3, 3), supported=True, finite=("homographies",))
def init_intrinsics_zhang(
    homographies: torch.Tensor, *, height: int, width: int, aspect_ratio: float | None = None
) -> torch.Tensor:
    """Closed-form ``K (3, 3)`` from ``V >= 2`` board-to-image homographies ``(V, 3, 3)``.

    Zhang (2000), section 3.1, with the zero-skew constraint ``B12 = 0``.  If that yields an
    invalid ``K`` (fewer than 3 views, near-degenerate poses) or ``aspect_ratio`` is given, the
    principal point is placed at the image centre and only the focal lengths are solved from the
    two orthogonality constraints per view (OpenCV's ``initIntrinsicParams2D`` idea).
    """
    if homographies.shape[0] < 2:
        raise ValueError(
            f"homographies: need at least 2 views, got {homographies.shape[0]}")
    H = homographies / homographies.flatten(-2).norm(dim=-1)[..., None, None]
    dt, dev = H.dtype, H.device

    def v(i, j):
        hi, hj = H[..., :, i], H[..., :, j]
        return torch.stack(
            [
                hi[:, 0] * hj[:, 0],
                hi[:, 0] * hj[:, 1] + hi[:, 1] * hj[:, 0],
                hi[:, 1] * hj[:, 1],
                hi[:, 2] * hj[:, 0] + hi[:, 0] * hj[:, 2],
                hi[:, 2] * hj[:, 1] + hi[:, 1] * hj[:, 2],
                hi[:, 2] * hj[:, 2],
            ],
            -1,
        )

    if aspect_ratio is None and H.shape[0] >= 3:
        skew = torch.tensor([[0.0, 1, 0, 0, 0, 0]], dtype=dt, device=dev)
        A = torch.cat([v(0, 1), v(0, 0) - v(1, 1), skew * H.shape[0]], 0)
        b = torch.linalg.svd(A).Vh[-1]
        B11, B12, B22, B13, B23, B33 = b.unbind()
        den = B11 * B22 - B12 * B12
        v0 = (B12 * B13 - B11 * B23) / den
        lam = B33 - (B13 * B13 + v0 * (B12 * B13 - B11 * B23)) / B11
        if float((lam / B11).detach()) > 0 and float((lam * B11 / den).detach()) > 0:
            fx = torch.sqrt(lam / B11)
            fy = torch.sqrt(lam * B11 / den)
            u0 = -B13 * fx * fx / lam
            K = torch.stack(
                [
                    fx,
                    torch.zeros_like(fx),
                    u0,
                    torch.zeros_like(fx),
                    fy,
                    v0,
                    torch.zeros_like(fx),
                    torch.zeros_like(fx),
                    torch.ones_like(fx),
                ]
            ).reshape(3, 3)
            if 0 < float(u0.detach()) < width and 0 < float(v0.detach()) < height:
                return K
    # principal point at the centre; solve a = 1/fx^2, b = 1/fy^2 from h1.h2 = 0, |h1| = |h2|
    c = torch.tensor([[1.0, 0, -width / 2], [0, 1, -height / 2], [0, 0, 1]], dtype=dt, device=dev)
    Hc = c @ homographies
    h1, h2 = Hc[..., :, 0], Hc[..., :, 1]
    rows = torch.stack(
        [
            torch.stack([h1[:, 0] * h2[:, 0], h1[:, 1] * h2[:, 1]], -1),
            torch.stack([h1[:, 0] ** 2 - h2[:, 0] ** 2, h1[:, 1] ** 2 - h2[:, 1] ** 2], -1),
        ],
        1,
    )
    rhs = -torch.stack([h1[:, 2] * h2[:, 2], h1[:, 2] ** 2 - h2[:, 2] ** 2], 1)
    A, y = rows.reshape(-1, 2), rhs.reshape(-1, 1)
    if aspect_ratio is not None:  # b = a / aspect^2
        A = A[:, :1] + A[:, 1:] / aspect_ratio**2
        a = torch.linalg.lstsq(A, y).solution[0, 0]
        ab = torch.stack([a, a / aspect_ratio**2])
    else:
        ab = torch.linalg.lstsq(A, y).solution[:, 0]
    if not bool((ab > 0).all()):
        raise ValueError(
            "cannot initialise the focal length: the views are degenerate (e.g. fronto-parallel)"
        )
    f = 1.0 / ab.sqrt()
    return torch.tensor(
        [
            [float(f[0].detach()), 0.0, width / 2],
            [0.0, float(f[1].detach()), height / 2],
            [0.0, 0.0, 1.0],
        ],
        dtype=dt,
        device=dev,
    )


@validate_args(K=("...", 3, 3), H=("...", 3, 3), supported=True, broadcast=True)
def pose_from_homography(K: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """``cam_from_board (..., 4, 4)`` from ``H ~ K [r1 r2 t]`` (Zhang 2000, section 3.1).

    The rotation is the nearest one (SVD) to ``[r1 r2 r1 x r2]``; the sign puts the board in
    front of the camera (``t_z > 0``).
    """
    M = torch.linalg.solve(K, H)
    lam = 1.0 / M[..., :, 0].norm(dim=-1)
    lam = lam * torch.sign(M[..., 2, 2])
    r1, r2, t = (
        M[..., :, 0] * lam[..., None],
        M[..., :, 1] * lam[..., None],
        M[..., :, 2] * lam[..., None],
    )
    R0 = torch.stack([r1, r2, torch.linalg.cross(r1, r2)], -1)
    U, _, Vh = torch.linalg.svd(R0)
    d = torch.sign(torch.linalg.det(U @ Vh))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    T = torch.zeros(M.shape[:-2] + (4, 4), dtype=H.dtype, device=H.device)
    T[..., :3, :3] = U @ D @ Vh
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def _kannala_brandt(Xc: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Distorted normalised coordinates ``theta_d (x, y) / r`` of camera points ``(..., 3)``."""
    x, y, z = Xc.unbind(-1)
    r2 = x * x + y * y
    on_axis = r2 <= torch.finfo(Xc.dtype).tiny
    r = torch.sqrt(torch.where(on_axis, torch.ones_like(r2), r2))  # double where: safe sqrt
    theta = torch.atan2(r, z)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
    scale = torch.where(on_axis, 1.0 / z, theta_d / r)  # theta_d / r -> 1 / z on the axis
    return torch.stack([x * scale, y * scale], -1)


class _Model:
    """Maps the free parameters to (fx, fy, cx, cy, coeffs) and evaluates residuals/Jacobians."""

    def __init__(self, cfg: CalibrationConfig, K0, X, x, mask):
        self.cfg, self.X, self.x, self.mask = cfg, X, x, mask  # (V, M, 3), (V, M, 2), (V, M)
        self.ratio = float((K0[1, 1] / K0[0, 0]).detach())
        self.pp0 = K0[:2, 2].clone()
        self.fisheye = cfg.model == "fisheye"
        D = 4 if self.fisheye else cfg.num_coefficients
        self.D = D
        free = torch.ones(D, dtype=X.dtype, device=X.device)
        if cfg.zero_tangent and not self.fisheye:
            free[2:4] = 0
        for k in cfg.fix_k:
            free[k - 1 if self.fisheye else {1: 0, 2: 1}.get(k, k + 1)] = 0
        self.dist_free = free

    def intrinsics(self, intr):
        if self.cfg.fix_aspect_ratio:
            fx = intr[:, 0]
            fy = fx * self.ratio
        else:
            fx, fy = intr[:, 0], intr[:, 1]
        if self.cfg.fix_principal_point:
            cx, cy = self.pp0[0].expand_as(fx), self.pp0[1].expand_as(fx)
        else:
            cx, cy = intr[:, -2], intr[:, -1]
        return fx, fy, cx, cy

    def pack(self, K):
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        vals = [fx] if self.cfg.fix_aspect_ratio else [fx, fy]
        if not self.cfg.fix_principal_point:
            vals += [cx, cy]
        return torch.stack(vals)[None]

    def _project(self, intr, dist, poses):
        R, t = poses[0, :, :3, :3], poses[0, :, :3, 3]
        Xc = self.X @ R.transpose(-1, -2) + t.unsqueeze(-2)  # (V, M, 3)
        z = Xc[..., 2]
        xy = Xc[..., :2] / z.unsqueeze(-1)
        if self.fisheye:
            xyd = _kannala_brandt(Xc, dist[0] * self.dist_free)
        else:
            xyd = brown_conrady_distort(xy, dist[0])
        fx, fy, cx, cy = self.intrinsics(intr)
        u = fx * xyd[..., 0] + cx
        v = fy * xyd[..., 1] + cy
        return torch.stack([u, v], -1), Xc, xy, xyd

    def residual(self, intr, dist, poses):
        uv, *_ = self._project(intr, dist, poses)
        return ((uv - self.x) * self.mask.unsqueeze(-1)).reshape(1, -1)

    def jacobian_autograd(self, intr, dist, poses):
        from torch.func import jacfwd

        from ..optim import retract

        def f(di, dd, dp):
            return self.residual(intr + di, dist + dd, retract(poses, dp, "se3"))

        zi, zd = torch.zeros_like(intr), torch.zeros_like(dist)
        zp = torch.zeros(1, 6 * poses.shape[1], dtype=intr.dtype, device=intr.device)
        Ji, Jd, Jp = jacfwd(f, argnums=(0, 1, 2))(zi, zd, zp)
        return [Ji[:, :, 0], Jd[:, :, 0], Jp[:, :, 0]]

    def _blocks(self, intr, dist, poses):
        """Per-view Jacobian blocks: intrinsics + distortion ``(V, M, 2, P + D)`` and the
        view's own pose ``(V, M, 2, 6)`` (left se(3) perturbation); padded points are zero."""
        uv, Xc, xy, xyd = self._project(intr, dist, poses)
        V, M = self.X.shape[:2]
        fx, fy, cx, cy = self.intrinsics(intr)
        m = self.mask.unsqueeze(-1).unsqueeze(-1)  # (V, M, 1, 1)
        o, zr = torch.ones_like(xyd[..., 0]), torch.zeros_like(xyd[..., 0])
        cols = []
        if self.cfg.fix_aspect_ratio:
            cols.append(torch.stack([xyd[..., 0], self.ratio * xyd[..., 1]], -1))
        else:
            cols += [torch.stack([xyd[..., 0], zr], -1), torch.stack([zr, xyd[..., 1]], -1)]
        if not self.cfg.fix_principal_point:
            cols += [torch.stack([o, zr], -1), torch.stack([zr, o], -1)]
        J_int = torch.stack(cols, -1)  # (V, M, 2, P)
        J_xy, J_k = brown_conrady_jacobian(xy, dist[0])
        F = torch.stack([fx, fy]).reshape(1, 1, 2, 1)
        J_dist = F * J_k * self.dist_free  # (V, M, 2, D)
        # d(x/z, y/z) / d(rho, omega) of the left perturbation, written out per entry:
        # x-row (1/z, 0, -x/z, -x y, 1 + x^2, -y), y-row (0, 1/z, -y/z, -(1 + y^2), x y, x)
        iz = Xc[..., 2].reciprocal()
        u, v = xy[..., 0], xy[..., 1]
        uv = u * v
        J_n = torch.stack(
            [iz, zr, -u * iz, -uv, 1 + u * u, -v, zr, iz, -v * iz, -1 - v * v, uv, u], -1
        ).unflatten(-1, (2, 6))  # (V, M, 2, 6)
        A2 = F * J_xy * m  # (V, M, 2, 2): pixels per distorted normalised coordinate
        J_pose = A2[..., :1] * J_n[..., :1, :] + A2[..., 1:] * J_n[..., 1:, :]  # (V, M, 2, 6)
        return torch.cat([J_int, J_dist], -1) * m, J_pose

    def jacobian(self, intr, dist, poses):
        if self.fisheye:
            return self.jacobian_autograd(intr, dist, poses)
        J_c, J_pose_v = self._blocks(intr, dist, poses)
        V, M = self.X.shape[:2]
        J_pose = torch.zeros(V, M, 2, V, 6, dtype=J_c.dtype, device=J_c.device)
        idx = torch.arange(V, device=J_c.device)
        J_pose[idx, :, :, idx] = J_pose_v
        R, P = 2 * V * M, intr.shape[1]
        J_c = J_c.reshape(1, R, -1)
        return [J_c[..., :P], J_c[..., P:], J_pose.reshape(1, R, 6 * V)]

    def normal_equations(self, intr, dist, poses, r, w):
        """``J^T W J`` and ``J^T W r`` from the per-view blocks: the pose-pose part is block
        diagonal, so no dense ``(2 V M, 6 V)`` Jacobian is formed."""
        J_c, J_p = self._blocks(intr, dist, poses)
        V, M = self.X.shape[:2]
        C = J_c.shape[-1]
        J_c, J_p = J_c.reshape(V, 2 * M, C), J_p.reshape(V, 2 * M, 6)
        rv = r.reshape(V, 2 * M, 1)
        if w.shape[-1] != 1:
            wv = w.reshape(V, 2 * M, 1)
            Wc, Wp = J_c * wv, J_p * wv
        else:
            Wc, Wp = J_c, J_p
        WcT = Wc.transpose(-1, -2)
        D = C + 6 * V
        A = torch.zeros(D, D, dtype=r.dtype, device=r.device)
        A[:C, :C] = (WcT @ J_c).sum(0)
        A_cp = (WcT @ J_p).transpose(0, 1).reshape(C, 6 * V)  # (C, V * 6)
        A[:C, C:] = A_cp
        A[C:, :C] = A_cp.T
        blocks = A[C:, C:].view(V, 6, V, 6)
        idx = torch.arange(V, device=r.device)
        blocks[idx, :, idx] = Wp.transpose(-1, -2) @ J_p
        g = torch.cat([(WcT @ rv).sum(0).flatten(), (Wp.transpose(-1, -2) @ rv).flatten()])
        return A[None], g[None]


def calibrate_camera(
    object_points: Sequence[torch.Tensor],
    image_points: Sequence[torch.Tensor],
    *,
    height: int,
    width: int,
    K_init: torch.Tensor | None = None,
    config: CalibrationConfig | None = None,
) -> CalibrationResult:
    """Calibrate a pinhole camera with Brown-Conrady distortion from views of a planar target.

    Args:
        object_points: per view ``(M_v, 3)`` board points in the board frame, ``z = 0``.
        image_points: per view ``(M_v, 2)`` detected pixels (torchcam3d convention).
        height, width: image size in pixels.
        K_init: optional ``(3, 3)`` initial intrinsics (OpenCV's ``CALIB_USE_INTRINSIC_GUESS``).
        config: :class:`CalibrationConfig` (OpenCV's defaults if ``None``).

    Returns:
        :class:`CalibrationResult` (``.camera``, ``.cam_from_board``, ``.rms``, ...).

    Raises:
        ShapeError / ValueError: mismatched or non-planar input, fewer than 4 points per view,
            non-finite values, degenerate views.
    """
    cfg = config or CalibrationConfig()
    _validate(object_points, image_points)
    if K_init is not None:  # before any work: a bad guess is refused up front
        check_intrinsics(K_init, "K_init", like=("object_points[0]", object_points[0]))
    V = len(object_points)
    if V < 2 and K_init is None and not cfg.fix_principal_point:
        raise ValueError(
            "need at least 2 views to calibrate "
            "(3 for Zhang's closed form with a free principal point)"
        )
    dt, dev = object_points[0].dtype, object_points[0].device
    Ms = [int(X.shape[0]) for X in object_points]
    Mmax = max(Ms)
    X = torch.zeros(V, Mmax, 3, dtype=dt, device=dev)
    x = torch.zeros(V, Mmax, 2, dtype=dt, device=dev)
    mask = torch.zeros(V, Mmax, dtype=dt, device=dev)
    for v in range(V):
        X[v, : Ms[v]], x[v, : Ms[v]], mask[v, : Ms[v]] = object_points[v], image_points[v], 1.0
        x[v, Ms[v] :] = image_points[v][:1]
        X[v, Ms[v] :] = object_points[v][:1]
    if all(m == Mmax for m in Ms):  # one batched DLT (the usual case: one board, all corners)
        Hs = homography_dlt(X[..., :2], x)
    else:
        Hs = torch.stack(
            [homography_dlt(object_points[v][:, :2], image_points[v]) for v in range(V)]
        )
    if K_init is not None:
        K0 = K_init
    else:
        K0 = init_intrinsics_zhang(
            Hs, height=height, width=width, aspect_ratio=1.0 if cfg.fix_aspect_ratio else None
        )
        if cfg.fix_principal_point:
            K0 = K0.clone()
            K0[0, 2], K0[1, 2] = width / 2, height / 2
    poses = pose_from_homography(K0, Hs)  # (V, 4, 4)
    model = _Model(cfg, K0, X, x, mask)
    dist0 = torch.zeros(1, model.D, dtype=dt, device=dev)
    res = levenberg_marquardt(
        model.residual,
        [model.pack(K0), dist0, poses[None]],
        manifolds=["euclidean", "euclidean", "se3"],
        jacobian_fn=None if model.fisheye else model.jacobian,
        normal_equations_fn=None if model.fisheye else model.normal_equations,
        config=LMConfig(max_iterations=cfg.max_iterations, ftol=1e-12, xtol=1e-15, gtol=1e-12),
    )
    intr, dist, poses = res.params
    fx, fy, cx, cy = model.intrinsics(intr)
    K = torch.zeros(3, 3, dtype=dt, device=dev)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[2, 2] = fx[0], fy[0], cx[0], cy[0], 1.0
    r = model.residual(intr, dist, poses).reshape(V, Mmax, 2)
    sq = (r * r).sum(-1)  # (V, M)
    per_view = (sq.sum(-1) / mask.sum(-1)).sqrt()
    rms = (sq.sum() / mask.sum()).sqrt()
    errors = [r[v, : Ms[v]] for v in range(V)]
    std = _std_intrinsics(model, intr, dist, poses, r, mask)
    camera = (FisheyeCamera if model.fisheye else PinholeCamera)(
        K=K,
        cam_from_world=torch.eye(4, dtype=dt, device=dev),
        height=height,
        width=width,
        distortion=dist[0],
    )
    return CalibrationResult(camera, poses[0], rms, per_view, K, dist[0], errors, res.report, std)


def _std_intrinsics(model, intr, dist, poses, r, mask):
    with torch.no_grad():
        if model.fisheye:
            J = torch.cat(model.jacobian(intr, dist, poses), -1)[0]  # (R, P)
            JtJ = J.T @ J
        else:  # J^T J from the per-view blocks (no dense Jacobian)
            rr = r.reshape(1, -1)
            JtJ = model.normal_equations(intr, dist, poses, rr, torch.ones_like(rr[:, :1]))[0][0]
        nonzero = JtJ.diagonal() > 0  # parameters the data constrain (held-fixed ones are not)
        dof = 2 * float(mask.sum()) - int(nonzero.sum())
        s2 = float((r * r).sum()) / max(dof, 1)
        cov = torch.linalg.pinv(JtJ) * s2
        sd = cov.diagonal().clamp_min(0).sqrt()
        ni = intr.shape[1]
        cfg = model.cfg
        names = (["fx"] if cfg.fix_aspect_ratio else ["fx", "fy"]) + (
            [] if cfg.fix_principal_point else ["cx", "cy"]
        )
        full = torch.zeros(4 + dist.shape[1], dtype=JtJ.dtype, device=JtJ.device)
        for i, nm in enumerate(names):
            full[["fx", "fy", "cx", "cy"].index(nm)] = sd[i]
        if cfg.fix_aspect_ratio:
            full[1] = sd[0] * model.ratio
        full[4:] = sd[ni : ni + dist.shape[1]]
        return full
