"""Perspective-n-point: camera pose from 3D-2D correspondences and known intrinsics.

Initialisations: EPnP (Lepetit, Moreno-Noguer & Fua, IJCV 2009; the N = 1, 2, 3 and 4
null-space cases with Gauss-Newton on the betas), DLT (camera matrix, then the nearest
rotation) and, for planar targets, a plane homography.  Any of them is polished by
Gauss-Newton / LM on the reprojection error over SE(3) (left perturbation, analytic Jacobian;
a dedicated one-pose loop, with the implicit gradients of :func:`levenberg_marquardt`).
``method="ransac"`` draws minimal P3P samples (:func:`~torchcam3d.geometry.p3p.p3p`, all
roots of all samples scored at once; ``init="epnp"``: 5-point EPnP samples, planar targets:
4-point homographies); the pose is refined on the best hypothesis' inliers, the inliers are
re-selected at the refined pose and the refinement repeated while the set changes.
"""

from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from .._checks import (
    ShapeError,
    broadcast_batch,
    check_finite,
    check_not_collinear,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
    validate_args,
)
from ..cameras.jacobians import pinhole_project_jacobians, pose_jacobian_from_point_jacobian
from ..optim import LMConfig, levenberg_marquardt
from ._common import (
    SPREAD_RATIO,
    check_intrinsics,
    native_errors,
    native_geometry,
    native_gram,
    ransac,
    refine_on_host,
    rodrigues_host,
    scatter_spectra,
    single_threaded,
    well_spread,
    without_autograd,
)
from .calibration import pose_from_homography
from .camera_matrix import estimate_camera_matrix
from .homography import homography_dlt
from .p3p import _p3p

__all__ = ["PnPResult", "solve_pnp", "epnp", "reprojection_errors"]


@dataclass
class PnPResult:
    """Result of :func:`solve_pnp`.

    Attributes:
        cam_from_world: ``(4, 4)`` estimated pose.
        inliers: ``(N,)`` bool (all True without RANSAC).
        errors: ``(N,)`` reprojection error norms, pixels.
        rms: RMS reprojection error over the inliers, pixels.
        iterations: RANSAC hypotheses drawn.
    """

    cam_from_world: torch.Tensor
    inliers: torch.Tensor
    errors: torch.Tensor
    rms: torch.Tensor
    iterations: int = 0


def _project(K, T, X):
    Xc = X @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]
    uv = Xc[..., :2] / Xc[..., 2:]
    return uv * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2], Xc[..., 2]


@validate_args(K=(3, 3), cam_from_world=("...", 4, 4), points_world=("...", "N", 3),
               pixels=("...", "N", 2), floating=True, broadcast=True)
def reprojection_errors(
    K: torch.Tensor, cam_from_world: torch.Tensor, points_world: torch.Tensor, pixels: torch.Tensor
) -> torch.Tensor:
    """Squared reprojection errors ``(..., N)`` (pixels^2) of poses ``(..., 4, 4)`` for points
    ``(..., N, 3)`` and pixels ``(..., N, 2)`` (batches broadcast) with intrinsics ``K (3, 3)``;
    points behind the camera get ``inf``."""
    uv, z = _project(K, cam_from_world, points_world)
    e = ((uv - pixels) ** 2).sum(-1)
    return torch.where(z > 0, e, torch.full_like(e, float("inf")))


def _reprojection_errors_cols(
    C: torch.Tensor, Xh: torch.Tensor, xt: torch.Tensor, sel: torch.Tensor | None = None
) -> torch.Tensor:
    """Squared reprojection errors ``(K, N)`` of camera matrices ``C = K [R | t] (K, 3, 4)``
    (zero skew, ``K[2] = (0, 0, 1)``) for points as columns, ``Xh (4, N)`` homogeneous and
    ``xt (2, N)`` pixels (the columns ``sel`` only, when given); ``inf`` behind the camera.
    One batched matmul and in-place passes (RANSAC scoring), or the C kernel
    ``torchcam3d_pnp_errors``."""
    lib = native_geometry(C, Xh, xt)
    if lib is not None:
        return native_errors(lib.torchcam3d_pnp_errors, C, (Xh, xt), Xh.shape[1], sel)
    if sel is not None:
        Xh, xt = Xh[:, sel], xt[:, sel]
    P = C @ Xh  # (K, 3, N)
    z = P[:, 2]
    uv = P[:, :2]
    uv /= P[:, 2:]
    uv -= xt
    uv.square_()
    e = uv[:, 0] + uv[:, 1]
    return e.masked_fill_(z <= 0, float("inf"))


def _rigid_fit(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Least-squares ``T`` with ``B ~ R A + t`` for ``(..., n, 3)`` point sets (Kabsch/Umeyama)."""
    ca, cb = A.mean(-2, keepdim=True), B.mean(-2, keepdim=True)
    Hm = (A - ca).transpose(-1, -2) @ (B - cb)
    U, _, Vh = torch.linalg.svd(Hm)
    d = torch.sign(torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    R = Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)
    t = cb.squeeze(-2) - (R @ ca.squeeze(-2).unsqueeze(-1)).squeeze(-1)
    T = torch.zeros(A.shape[:-2] + (4, 4), dtype=A.dtype, device=A.device)
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


_PAIRS = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]


@validate_args(points_world=("...", "N", 3), pixels=("...", "N", 2), K=(3, 3), supported=True,
               finite=("points_world", "pixels", "K"), broadcast=True)
def epnp(points_world: torch.Tensor, pixels: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """EPnP pose ``(..., 4, 4)`` from ``(..., N, 3)`` points and ``(..., N, 2)`` pixels, ``N >= 4``,
    with intrinsics ``K (3, 3)``.

    Batched over leading dims, which broadcast (used for RANSAC samples).  Control points from
    PCA; the four null-space cases are solved and the one with the smallest reprojection error
    is kept.  Planar points are handled by the degenerate (zero-variance) PCA direction, as in
    the paper.
    """
    n = points_world.shape[-2]
    if n < 4:
        raise ValueError(f"points_world and pixels: EPnP needs at least 4 correspondences, got {n}")
    batch = broadcast_batch(("points_world", points_world.shape[:-2]),
                            ("pixels", pixels.shape[:-2]))
    X = points_world.expand(*batch, n, 3)
    x = pixels.expand(*batch, n, 2)
    dt = X.dtype
    c0 = X.mean(-2, keepdim=True)  # (..., 1, 3)
    Xc = X - c0
    cov = Xc.transpose(-1, -2) @ Xc / X.shape[-2]
    evals, evecs = torch.linalg.eigh(cov)
    scale = evals.clamp_min(1e-12 * evals[..., -1:]).sqrt()
    axes = evecs * scale.unsqueeze(-2)  # columns: control directions
    ctrl = torch.cat([c0, c0 + axes.transpose(-1, -2)], -2)  # (..., 4, 3)
    alphas3 = torch.linalg.solve(axes, Xc.transpose(-1, -2)).transpose(-1, -2)  # (..., N, 3)
    alphas = torch.cat([1 - alphas3.sum(-1, keepdim=True), alphas3], -1)  # (..., N, 4)
    fu, fv, uc, vc = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u, v = x[..., 0:1], x[..., 1:2]
    z = torch.zeros_like(alphas)
    Mu = torch.stack([alphas * fu, z, alphas * (uc - u)], -1).flatten(-2)  # (..., N, 12)
    Mv = torch.stack([z, alphas * fv, alphas * (vc - v)], -1).flatten(-2)
    M = torch.cat([Mu, Mv], -2)
    _, V = torch.linalg.eigh(M.transpose(-1, -2) @ M)
    null = V[..., :, :4]  # (..., 12, 4): eigh is ascending, v1 = smallest eigenvalue
    vs = null.transpose(-1, -2).reshape(null.shape[:-2] + (4, 4, 3))  # (..., k, ctrl, xyz)
    pi = torch.tensor([i for i, _ in _PAIRS], device=X.device)
    pj = torch.tensor([j for _, j in _PAIRS], device=X.device)
    rho = (ctrl[..., pi, :] - ctrl[..., pj, :]).square().sum(-1)  # (..., 6)
    dv = (vs[..., :, pi, :] - vs[..., :, pj, :]).transpose(-3, -2)  # (..., 6, 4, 3)
    dots = dv @ dv.transpose(-1, -2)  # (..., 6, 4, 4)
    iu = torch.triu_indices(4, 4)
    L = dots[..., iu[0], iu[1]] * torch.where(iu[0] == iu[1], 1.0, 2.0).to(dt)  # (..., 6, 10)
    # the four null-space dimensions nb = 1..4 as one extra batch dimension (..., 4 cases, ...)
    beta = torch.stack([_initial_betas(L, rho, nb) for nb in (1, 2, 3, 4)], -2)  # (..., 4, 4)
    beta = _gauss_newton_betas(L.unsqueeze(-3), rho.unsqueeze(-2), beta)
    cc = (beta[..., :, :, None, None] * vs.unsqueeze(-4)).sum(-3)  # (..., 4, 4, 3)
    Xcam = alphas.unsqueeze(-3) @ cc  # (..., 4, N, 3)
    sgn = torch.sign(Xcam[..., 2].mean(-1))
    sgn = torch.where(sgn == 0, torch.ones_like(sgn), sgn)
    Ts = _rigid_fit(X.unsqueeze(-3).expand_as(Xcam), Xcam * sgn[..., None, None])  # (..., 4, 4, 4)
    err = reprojection_errors(K, Ts, X.unsqueeze(-3), x.unsqueeze(-3)).mean(-1)
    err = torch.where(torch.isfinite(err), err, torch.full_like(err, float("inf")))
    best = err.argmin(-1)
    return torch.take_along_dim(Ts, best[..., None, None, None], dim=-3).squeeze(-3)


# indices into the 10 products b11, b12, b22, b13, b23, b33, b14, b24, b34, b44 (triu order)
_TRIU = {
    (0, 0): 0,
    (0, 1): 1,
    (0, 2): 2,
    (0, 3): 3,
    (1, 1): 4,
    (1, 2): 5,
    (1, 3): 6,
    (2, 2): 7,
    (2, 3): 8,
    (3, 3): 9,
}


def _initial_betas(L, rho, nb):
    """Linearised betas for ``nb`` null vectors (EPnP section 3.3), others zero."""
    sol = lambda cols: torch.linalg.lstsq(L[..., cols], rho.unsqueeze(-1)).solution.squeeze(-1)  # noqa: E731
    zeros = torch.zeros(L.shape[:-2] + (4,), dtype=L.dtype, device=L.device)
    if nb == 1:
        b = sol([_TRIU[(0, 0)]])
        return torch.cat([b.clamp_min(0).sqrt(), zeros[..., 1:]], -1)
    if nb == 2:
        b = sol([_TRIU[(0, 0)], _TRIU[(0, 1)], _TRIU[(1, 1)]])
        b1 = b[..., 0].abs().sqrt()
        b2 = b[..., 2].abs().sqrt() * torch.sign(b[..., 1]) * torch.sign(b[..., 0])
        return torch.stack([b1, b2, zeros[..., 0], zeros[..., 0]], -1)
    if nb == 3:
        b = sol([_TRIU[(0, 0)], _TRIU[(0, 1)], _TRIU[(1, 1)], _TRIU[(0, 2)], _TRIU[(1, 2)]])
        b1 = b[..., 0].abs().sqrt()
        b2 = b[..., 2].abs().sqrt() * torch.sign(b[..., 1]) * torch.sign(b[..., 0])
        b3 = b[..., 3] / torch.where(b1 == 0, torch.ones_like(b1), b1)
        return torch.stack([b1, b2, b3, zeros[..., 0]], -1)
    b = sol([_TRIU[(0, 0)], _TRIU[(0, 1)], _TRIU[(0, 2)], _TRIU[(0, 3)]])
    b1 = b[..., 0].abs().sqrt()
    safe = torch.where(b1 == 0, torch.ones_like(b1), b1)
    return torch.stack([b1, b[..., 1] / safe, b[..., 2] / safe, b[..., 3] / safe], -1)


def _gauss_newton_betas(L, rho, beta, iters=5):
    """Minimise ``||L (beta x beta) - rho||`` (EPnP eq. 15) for the four cases at once:
    ``beta (..., 4, 4)`` holds case ``nb = 1..4`` in row ``nb - 1``, whose betas beyond the
    first ``nb`` stay zero (their Jacobian columns are masked out and their diagonal set to 1).
    """
    dt, dev = L.dtype, L.device
    iu = torch.triu_indices(4, 4, device=dev)
    eye = torch.eye(4, dtype=dt, device=dev)
    free = torch.tril(torch.ones(4, 4, dtype=dt, device=dev))  # row nb-1: first nb betas free
    ridge = torch.diag_embed(1e-12 * free + (1 - free))  # (4, 4, 4)
    for _ in range(iters):
        bb = beta[..., iu[0]] * beta[..., iu[1]]  # (..., 4, 10)
        r = (L * bb.unsqueeze(-2)).sum(-1) - rho  # (..., 4, 6)
        # d(b_i b_j)/d b_k = b_j [i=k] + b_i [j=k]
        dbb = beta[..., iu[1], None] * eye[iu[0]] + beta[..., iu[0], None] * eye[iu[1]]
        J = (L @ dbb) * free.unsqueeze(-2)  # (..., 4, 6, 4)
        Jt = J.transpose(-1, -2)
        step = torch.linalg.solve(Jt @ J + ridge, -(Jt @ r.unsqueeze(-1))).squeeze(-1)
        beta = beta + torch.where(torch.isfinite(step), step, torch.zeros_like(step))
    return beta


def _planar_pose(X, x, K):
    c = X.mean(0)
    _, _, Vh = torch.linalg.svd(X - c)
    board_from_world = torch.eye(4, dtype=X.dtype, device=X.device)
    R = (
        Vh
        if bool(torch.linalg.det(Vh) > 0)
        else Vh * torch.tensor([1.0, 1.0, -1.0], dtype=X.dtype)[:, None]
    )
    board_from_world[:3, :3], board_from_world[:3, 3] = R, -(R @ c)
    Xb = (X - c) @ R.T
    H = homography_dlt(Xb[:, :2], x)
    return pose_from_homography(K, H) @ board_from_world


def _dlt_pose(X, x, K):
    # K^-1 C = s [R | t]: remove the scale and sign, then take the nearest rotation
    C = estimate_camera_matrix(X, x).C
    M = torch.linalg.inv(K) @ C
    s = torch.linalg.det(M[:, :3]).abs() ** (1.0 / 3.0)
    M = M / s * torch.sign(torch.linalg.det(M[:, :3]))
    U, _, Vh = torch.linalg.svd(M[:, :3])
    T = torch.eye(4, dtype=X.dtype, device=X.device)
    T[:3, :3], T[:3, 3] = U @ Vh, M[:, 3]
    return T


def _refine_pose_lm(T, X, x, K, iters):
    """LM on the reprojection error over SE(3) (:func:`levenberg_marquardt`, left perturbation,
    analytic Jacobian); with ``iters=0`` it only attaches the implicit-function gradients."""
    intrinsics = torch.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])

    def residual(Tb):
        uv, _ = _project(K, Tb, X)
        return (uv - x).reshape(Tb.shape[0], -1)

    def jacobian(Tb):
        # d(u, v) / d(rho, omega) of the left perturbation: the cameras' projection Jacobian
        Xc = X @ Tb[:, :3, :3].transpose(-1, -2) + Tb[:, None, :3, 3]  # (B, N, 3)
        J = pinhole_project_jacobians(Xc, intrinsics).d_points_cam  # (B, N, 2, 3)
        return [pose_jacobian_from_point_jacobian(J, Xc).reshape(Tb.shape[0], -1, 6)]

    res = levenberg_marquardt(
        residual,
        [T[None]],
        manifolds=["se3"],
        jacobian_fn=jacobian,
        config=LMConfig(max_iterations=iters, ftol=1e-10),
    )
    return res.params[0][0]


# the Jacobian of the pixel residuals w.r.t. the left perturbation (rho, omega), with
# x = X/Z, y = Y/Z: u-row f_u (1/Z, 0, -x/Z, -x y, 1 + x^2, -y), v-row f_v (0, 1/Z, -y/Z,
# -(1 + y^2), x y, x).  _gauss_newton_pose stacks the per-point "atoms" (x/Z, y/Z, 1/Z, x, y,
# x y, 1 + x^2, 1 + y^2, r_u, r_v) as rows; [J | r]^T is their gather by _JT_ROWS times the
# signs of _JT_SIGNS (and f_u, f_v on the Jacobian rows).
_JT_ROWS = [[2, 2], [2, 2], [0, 1], [5, 7], [6, 5], [4, 3], [8, 9]]
_JT_SIGNS = [[1, 0], [0, 1], [-1, -1], [-1, -1], [1, 1], [-1, 1], [1, 1]]


@functools.lru_cache(maxsize=8)
def _jt_tables(dtype, device):
    """``_JT_ROWS``, ``_JT_SIGNS`` and the mask of the Jacobian rows as tensors (built once)."""
    jac = torch.tensor([[True, True]] * 6 + [[False, False]], device=device)
    return (torch.tensor(_JT_ROWS, device=device),
            torch.tensor(_JT_SIGNS, dtype=dtype, device=device), jac)


def _pose_gram_consts(xt: torch.Tensor, K: torch.Tensor) -> tuple:
    """The parts of :func:`_pose_gram` that do not depend on the pose."""
    f, cx = K.diagonal()[:2, None], K[:2, 2:] - xt
    rows, signs, jac = _jt_tables(xt.dtype, xt.device)
    scale = (signs * torch.where(jac, f.T, 1.0))[..., None]  # f_u, f_v on the J rows
    return f, cx, rows, scale


def _pose_gram(T: np.ndarray, Xh: torch.Tensor, consts: tuple) -> np.ndarray:
    """``M = [J | r]^T [J | r] (7, 7)`` (host array) of the pixel residuals of the pose ``T (4,
    4)`` (host array) w.r.t. its left perturbation, points as columns ``Xh (4, N)``, pixels
    and intrinsics in ``consts`` (:func:`_pose_gram_consts`): the per-point "atoms" gathered by
    ``_JT_ROWS`` (the C kernel ``torchcam3d_pnp_gram`` is its twin)."""
    f, cx, rows, scale = consts
    Xc = torch.as_tensor(T[:3], dtype=Xh.dtype, device=Xh.device) @ Xh
    iz = Xc[2:].reciprocal()
    n = Xc[:2] * iz
    r = torch.addcmul(cx, n, f)
    atoms = torch.cat([n * iz, iz, n, n[:1] * n[1:], 1 + n.square(), r])  # (10, N)
    Jt = (atoms[rows] * scale).reshape(7, -1)  # (7, 2N): [J | r]^T
    return (Jt @ Jt.T).cpu().numpy()


def _gauss_newton_pose(T, Xh, xt, K, max_iterations, ftol=1e-10, mask=None):
    """Minimise the squared reprojection error of ``cam_from_world T (4, 4)`` on points given
    as columns, ``Xh (4, N)`` homogeneous and ``xt (2, N)`` pixels, by the library's
    Levenberg-Marquardt loop (:func:`~torchcam3d.geometry._common.refine_on_host`, nearly
    undamped); values only.  Returns the pose and the number of steps.

    The one-pose problem is bound by the number of tensor operations, so its linearisation is
    written for it: the normal equations, gradient and cost come from one ``(7, 7)`` Gram
    matrix of ``[J | r]`` (one matmul, or the C kernel ``torchcam3d_pnp_gram``), and the
    update is ``T <- [exp(w) | rho] T`` (the left perturbation of :func:`_refine_pose_lm`)
    with Rodrigues' formula evaluated on the host.  Only the points of ``mask (N,)`` when
    given."""
    with torch.no_grad():
        dt, dev = Xh.dtype, Xh.device
        lib = native_geometry(Xh, xt, K)
        if lib is not None:
            Xh, xt = Xh.contiguous(), xt.contiguous()
            mask = None if mask is None else mask.contiguous()
            fc = (ctypes.c_double * 4)(*K[[0, 1, 0, 1], [0, 1, 2, 2]].tolist())
            buf, read = native_gram(7)
            args = (Xh.data_ptr(), xt.data_ptr(), Xh.shape[1],
                    None if mask is None else mask.data_ptr(), fc, buf)

            def evaluate(T):
                lib.torchcam3d_pnp_gram((ctypes.c_double * 12)(*T[:3].ravel().tolist()), *args)
                M = read()
                return (T, M), 0.5 * float(M[6, 6])
        else:
            if mask is not None:
                Xh, xt = Xh[:, mask], xt[:, mask]
            consts = _pose_gram_consts(xt, K)

            def evaluate(T):  # state (T on the host, Gram matrix of [J | r]) and cost
                M = _pose_gram(T, Xh, consts)
                return (T, M), 0.5 * float(M[6, 6])

        state, cost = evaluate(T.detach().cpu().double().numpy())

        def linearize(state):
            M = state[1]
            return M[:6, :6], M[6, :6]  # J^T J, J^T r

        def retract(state, d, _):
            dR = rodrigues_host(d[3:])
            G = np.array([[*dR[0], d[0]], [*dR[1], d[1]], [*dR[2], d[2]], [0.0, 0.0, 0.0, 1.0]])
            return evaluate(G @ state[0])

        (T, _), it = refine_on_host(state, cost, linearize, retract, max_iterations, ftol,
                                    step_tolerance=1e-15)
        return torch.as_tensor(T, dtype=dt, device=dev), it


def _refine_pose(T, X, x, K, iters):
    """Least-squares pose on the given correspondences: :func:`_gauss_newton_pose`, then the
    implicit-function gradients of :func:`_refine_pose_lm` when a gradient is recorded."""
    Xh = torch.cat([X, torch.ones_like(X[:, :1])], -1).T.detach()
    T1, _ = _gauss_newton_pose(T.detach(), Xh, x.T.detach(), K.detach(), iters)
    return _attach_pose_gradients(T1, T, X, x, K)


def _attach_pose_gradients(T1, T, X, x, K, mask=None):
    """``T1`` with the implicit-function gradients of :func:`_refine_pose_lm` on the
    correspondences (those of ``mask`` when given) when a gradient is recorded."""
    if torch.is_grad_enabled() and any(a.requires_grad for a in (T, X, x, K)):
        if mask is not None:
            X, x = X[mask], x[mask]
        return _refine_pose_lm(T1, X, x, K, 0)
    return T1


@single_threaded
@without_autograd
def solve_pnp(
    points_world: torch.Tensor,
    pixels: torch.Tensor,
    K: torch.Tensor,
    *,
    distortion: torch.Tensor | None = None,
    init: str = "auto",
    method: Literal["ransac"] | None = None,
    threshold: float = 8.0,
    confidence: float = 0.99,
    max_iterations: int = 1000,
    refine: bool = True,
    generator: torch.Generator | None = None,
) -> PnPResult:
    """Estimate ``cam_from_world`` from ``N`` 3D-2D correspondences.

    Args:
        points_world: ``(N, 3)``; pixels: ``(N, 2)`` torchcam3d pixels; K: ``(3, 3)``.
        distortion: optional Brown-Conrady coefficients ``(D,)``; the pixels are undistorted
            first (Newton with implicit gradients, from :mod:`torchcam3d.cameras.distortion`).
        init: "auto" (homography for planar points, else EPnP), "epnp", "dlt" (>= 6
            non-coplanar points) or "homography" (planar, >= 4).
        method: ``None`` (all points) or "ransac" (minimal samples: P3P for ``init="auto"``
            on non-planar points, else EPnP / DLT / homography samples as ``init`` says).
        threshold: RANSAC inlier threshold on the reprojection error, pixels (OpenCV's 8 px).
        refine: polish by Gauss-Newton / LM on the reprojection error (inliers).

    Returns:
        :class:`PnPResult`.

    Threads: on CPU problems of up to 20,000 points the estimator runs with one torch thread
    (the caller's count is restored afterwards): its many small tensor operations gain nothing
    from a parallel region but its thread wake-ups.

    Raises:
        ShapeError: wrong shapes.
        TypeError: not float32 / float64.
        ValueError: mixed dtypes / devices, too few points, non-finite values, unknown
            options, a non-positive focal length, degenerate data (collinear 3D points or
            collinear pixels), or an estimate whose reprojection error is not finite: a
            degenerate problem raises rather than return a pose.

    Examples:
        >>> K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64)
        >>> g = torch.Generator().manual_seed(0)
        >>> X = torch.rand(10, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 4.0])
        >>> uv = X[:, :2] / X[:, 2:] * 500 + torch.tensor([320.0, 240.0])
        >>> T = solve_pnp(X, uv.double(), K).cam_from_world
        >>> bool(torch.allclose(T, torch.eye(4, dtype=torch.float64), atol=1e-9))
        True
    """
    n = check_shape(points_world, ("N", 3), "points_world")["N"]
    if check_shape(pixels, ("N", 2), "pixels")["N"] != n:
        raise ShapeError(f"pixels must have shape (N, 2) with N = {n} as points_world, got "
                         f"{tuple(pixels.shape)}")
    check_same_device_dtype(("points_world", points_world), ("pixels", pixels))
    check_supported_float(points_world, "points_world")
    check_intrinsics(K, "K", like=("points_world", points_world))
    if distortion is not None:
        check_same_device_dtype(("points_world", points_world), ("distortion", distortion))
        check_finite(distortion, "distortion")
    if init not in ("auto", "epnp", "dlt", "homography"):
        raise ValueError(f"init must be 'auto', 'epnp', 'dlt' or 'homography', got {init!r}")
    if method not in (None, "ransac"):
        raise ValueError(f"method must be None or 'ransac', got {method!r}")
    # quick pre-tests (finite, far from collinear / coplanar), the exact checks where they fail
    quick_pixels = well_spread(pixels)
    spectrum = scatter_spectra(points_world) if quick_pixels else None
    quick = spectrum is not None and spectrum[0] > SPREAD_RATIO * spectrum[-1]
    if not quick:
        check_finite(points_world, "points_world")
        check_finite(pixels, "pixels")
    if n < 4:
        raise ValueError(f"points_world and pixels: need at least 4 correspondences for PnP, "
                         f"got {n}")
    if not quick_pixels:
        check_not_collinear(pixels, "pixels")
    if distortion is not None:
        from ..cameras.distortion import brown_conrady_undistort

        f = torch.stack([K[0, 0], K[1, 1]])
        xu, _ = brown_conrady_undistort((pixels - K[:2, 2]) / f, distortion)
        pixels = xu * f + K[:2, 2]
    planar = False
    if not quick:
        sv = torch.linalg.svdvals(points_world - points_world.mean(0)).tolist()
        if sv[1] <= 1e-9 * sv[0]:
            raise ValueError("the 3D points are collinear; the pose is not determined")
        planar = sv[2] <= 1e-6 * sv[0]
    minimal = "p3p" if init == "auto" and not planar else None
    if init == "auto":
        init = "homography" if planar else "epnp"
    if init == "dlt" and (planar or n < 6):
        raise ValueError("init='dlt' needs >= 6 non-coplanar points")
    if init == "homography" and not planar:
        raise ValueError("init='homography' needs coplanar points")
    fit = {"epnp": epnp, "dlt": _dlt_pose, "homography": _planar_pose}[init]
    X, x = points_world, pixels
    inl = torch.ones(n, dtype=torch.bool, device=X.device)
    iters, err2 = 0, None
    if method == "ransac":
        with torch.no_grad():  # points as columns for the batched scoring
            Xh = torch.cat([X, torch.ones_like(X[:, :1])], -1).T.contiguous()  # (4, N)
            xt = x.T.contiguous()  # (2, N)
        T, inl, iters = _ransac_pose(
            X, x, Xh, xt, K, init, minimal, fit, threshold, confidence, max_iterations, generator
        )
        if refine:
            T, inl, err2 = _refine_with_reselection(T, X, x, Xh, xt, K, inl, threshold)
        else:
            T = fit(X[inl], x[inl], K)
    else:
        T = fit(X, x, K)
        if refine:
            T = _refine_pose(T, X, x, K, 30)
    err = (reprojection_errors(K, T, X, x) if err2 is None else err2).sqrt()
    rms = err[inl].pow(2).mean().sqrt()
    if not bool(torch.isfinite(rms)):
        raise ValueError(
            "solve_pnp found no pose with a finite reprojection error: points_world and pixels "
            "are degenerate (e.g. points on the camera's plane) or inconsistent with K"
        )
    return PnPResult(T, inl, err, rms, iters)


def _refine_with_reselection(T, X, x, Xh, xt, K, inl, threshold):
    """Gauss-Newton on the RANSAC inliers, then re-select the inliers at the refined pose and
    refine again while the set changes (at most three times; a set that would shrink is not
    taken).  The first refinement takes two steps only (from a minimal-sample pose the set
    changes anyway); the last one runs to convergence.  Returns the pose (with implicit
    gradients when recorded), the final inliers and the squared reprojection errors of all
    points at the returned pose (``None`` when the pose moved after they were computed)."""
    thr2 = float(threshold) ** 2
    with torch.no_grad():

        def refine(T, inl, steps):
            return _gauss_newton_pose(T, Xh, xt, K, steps, mask=inl)[0]

        T = refine(T, inl, 2)
        converged, err = False, None
        for _ in range(3):
            err = _reprojection_errors_cols((K @ T[:3])[None], Xh, xt)[0]
            new = err <= thr2
            if int(new.count_nonzero()) < int(inl.count_nonzero()) or torch.equal(new, inl):
                break
            inl = new
            T = refine(T, inl, 30)
            converged, err = True, None
        if not converged:
            T = refine(T, inl, 30)
            err = None
    T1 = _attach_pose_gradients(T, T, X, x, K, inl)
    return T1, inl, (err if T1 is T else None)


def _ransac_pose(
    X, x, Xh, xt, K, init, minimal, fit, threshold, confidence, max_iterations, generator
):
    """RANSAC over minimal samples: P3P (3 points, up to 4 poses each, all scored), EPnP (5),
    DLT (6) or the plane homography (4).  Returns the best pose, its inliers and the number
    of samples drawn."""
    n = X.shape[0]
    s = 3 if minimal == "p3p" else (4 if init == "homography" else (6 if init == "dlt" else 5))
    wide = torch.promote_types(X.dtype, torch.float64)  # p3p's quartic needs float64
    Xw, xw, Kw = X.to(wide), x.to(wide), K.to(wide)
    lib = native_geometry(X, x, K) if minimal == "p3p" else None
    if lib is not None:
        Xw, xw = Xw.contiguous(), xw.contiguous()
        fc = torch.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])

    def solver(idx):
        idx = idx.to(X.device)
        if lib is not None:  # _p3p in C
            idx = idx.contiguous()
            Ts = torch.empty(idx.shape[0] * 4, 4, 4, dtype=torch.float64)
            ok = torch.empty(idx.shape[0] * 4, dtype=torch.bool)
            lib.torchcam3d_p3p(idx.shape[0], idx.data_ptr(), Xw.data_ptr(), xw.data_ptr(),
                               fc.data_ptr(), Ts.data_ptr(), ok.data_ptr())
            return Ts, ok
        if minimal == "p3p":  # the solver of p3p without its input checks (validated above)
            Ts, ok = _p3p(Xw[idx], xw[idx], Kw)
            return Ts.flatten(0, 1).to(X.dtype), ok.flatten()
        if init == "epnp":
            Ts = epnp(X[idx], x[idx], K)
        else:
            Ts = torch.stack([fit(X[i], x[i], K) for i in idx])
        return Ts, torch.isfinite(Ts).flatten(1).all(-1)

    def errors(Ts, sel=None):
        return _reprojection_errors_cols(K @ Ts[:, :3], Xh, xt, sel)

    scorer = native_geometry(Xh, xt, K)

    def scores(Ts, key, thr2):  # RANSAC's scores in the C kernel, without the error matrix
        return native_errors(scorer.torchcam3d_pnp_errors, K @ Ts[:, :3], (Xh, xt), n, None,
                             key, thr2)

    with torch.no_grad():
        out = ransac(
            solver,
            errors,
            n,
            s,
            method="ransac",
            threshold=threshold,
            confidence=confidence,
            max_iterations=max_iterations,
            generator=generator,
            # one P3P round covers the adaptive count at 50 % outliers even when the best
            # hypothesis sees only ~42 % inliers (99 %: 61 samples)
            first_chunk=64 if minimal == "p3p" else None,
            score_fn=None if scorer is None else scores,
        )
    if int(out.inliers.count_nonzero()) < 4:
        raise ValueError("fewer than 4 inliers; no pose is supported by the data")
    return out.model, out.inliers, out.iterations
