"""Essential matrices: estimation from pixels and intrinsics (5-point RANSAC / LMedS, 8-point,
LM refinement), decomposition into motions and ``recover_pose`` with the cheirality test.

Conventions as :mod:`.epipolar`: ``E = [t]_x R`` with ``cam2_from_cam1 = [R | t]`` and
``F = K2^-T E K1^-1``; pixels in torchcam3d's convention.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from .._checks import (
    check_finite,
    check_rank,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
)
from ..optim import LMConfig, levenberg_marquardt
from ._common import (
    ROBUST_METHODS,
    check_correspondences,
    check_intrinsics,
    ransac,
    refine_on_host,
    rodrigues_host,
    single_threaded,
)
from ._five_point import essential_five_point
from .epipolar import (
    _generators,
    _sampson_and_jacobian,
    _svd_so3,
    _unit,
    fundamental_8point,
    sampson_distance,
)

__all__ = [
    "EssentialResult",
    "RecoverPoseResult",
    "find_essential",
    "decompose_essential",
    "recover_pose",
]


def decompose_essential(E: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two rotations and the unit translation of ``E`` (as ``cv2.decomposeEssentialMat``).

    Returns:
        ``R1, R2 (..., 3, 3)`` and ``t (..., 3)``; the four motions are ``(R1, t), (R2, t),
        (R1, -t), (R2, -t)``.
    """
    check_shape(E, ("...", 3, 3), "E")
    check_supported_float(E, "E")
    check_finite(E, "E")
    U, _, Vh = torch.linalg.svd(E)
    U = U * torch.sign(torch.linalg.det(U))[..., None, None]
    Vh = Vh * torch.sign(torch.linalg.det(Vh))[..., None, None]
    W = torch.tensor(
        [[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]], dtype=E.dtype, device=E.device
    )  # OpenCV's W
    return U @ W @ Vh, U @ W.T @ Vh, U[..., :, 2]


@dataclass
class EssentialResult:
    """Result of :func:`find_essential`.

    Attributes:
        E: ``(3, 3)`` essential matrix (singular values ``(1, 1, 0)``).
        inliers: ``(N,)`` bool; for the robust methods, within the threshold and in front of
            both cameras under the motion of ``E``.
        errors: ``(N,)`` absolute Sampson distances of ``F = K2^-T E K1^-1``, pixels.
        rms: RMS Sampson distance over the inliers, pixels.
        iterations: hypotheses drawn.
    """

    E: torch.Tensor
    inliers: torch.Tensor
    errors: torch.Tensor
    rms: torch.Tensor
    iterations: int = 0


def _project_essential(E):
    U, _, V = _svd_so3(E)
    D = torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=E.dtype, device=E.device))
    return U @ D @ V.transpose(-1, -2)


def _refine_essential(E, points1, points2, K1, K2, iters=30):
    """LM on the pixel Sampson distance over ``E = U diag(1, 1, 0) V^T``, ``U, V`` in SO(3)."""
    U, _, V = _svd_so3(E)
    D = torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=E.dtype, device=E.device))
    K1i, K2it = torch.linalg.inv(K1), torch.linalg.inv(K2).T
    G = _generators(E.dtype, E.device)

    def residual(U_, V_):
        F = K2it @ (U_ @ D @ V_.transpose(-1, -2)) @ K1i
        return sampson_distance(F, points1, points2)

    def jacobian(U_, V_):
        Em = U_[0] @ D @ V_[0].T
        _, JF = _sampson_and_jacobian(K2it @ Em @ K1i, points1, points2)
        dU = (K2it @ (G @ Em) @ K1i).flatten(-2).T
        dV = -(K2it @ (Em @ G) @ K1i).flatten(-2).T
        return [(JF @ dU)[None], (JF @ dV)[None]]

    res = levenberg_marquardt(
        residual,
        [U[None], V[None]],
        manifolds=["so3", "so3"],
        jacobian_fn=jacobian,
        config=LMConfig(max_iterations=iters, ftol=1e-10),
    )
    U_, V_ = res.params
    return (U_ @ D @ V_.transpose(-1, -2))[0]


def _sampson_jacobian_host(F, x1, y1, x2, y2):
    """Signed Sampson distances ``(N,)`` of ``F (3, 3)`` and their derivatives ``(N, 9)`` in
    the entries of ``F`` (row-major), written out per component with ``F``'s entries as host
    floats (no small matmuls: on busy cores each waits for a second thread); values only."""
    f = F.flatten().tolist()
    a2 = x1 * f[0] + y1 * f[1] + f[2]  # F x1
    b2 = x1 * f[3] + y1 * f[4] + f[5]
    c2 = x1 * f[6] + y1 * f[7] + f[8]
    a1 = x2 * f[0] + y2 * f[3] + f[6]  # F^T x2
    b1 = x2 * f[1] + y2 * f[4] + f[7]
    num = x2 * a2 + y2 * b2 + c2
    den = a2 * a2 + b2 * b2 + a1 * a1 + b1 * b1
    inv = den.rsqrt()
    e = num * inv
    # d e / d F_ij = h2_i h1_j / s - (e / den) (a_i h1_j + h2_i b_j), with a = (F x1)_{0,1},
    # b = (F^T x2)_{0,1} (zero for the third components)
    q = e / den
    u0, u1 = a2 * q, b2 * q
    w0, w1 = a1 * q, b1 * q
    h2 = (x2 * inv, y2 * inv, inv)
    cols = []
    for i, g in enumerate(h2):
        ui = (u0, u1, None)[i]
        hi = (x2, y2, None)[i]
        for j, h in enumerate((x1, y1, None)):
            c = g * h if h is not None else g
            if ui is not None:
                c = c - (ui * h if h is not None else ui)
            if j < 2:
                wj = (w0, w1)[j]
                c = c - (hi * wj if hi is not None else wj)
            cols.append(c)
    return e, torch.stack(cols, -1)


def _gauss_newton_essential(E, points1, points2, K1i, K2it, max_iterations, ftol=1e-10):
    """The minimisation of :func:`_refine_essential` on the library's Levenberg-Marquardt loop
    (:func:`~torchcam3d.geometry._common.refine_on_host`; values only): ``J^T J`` and ``J^T r``
    from one ``(10, 10)`` Gram matrix of the Sampson distances' ``(N, 9)`` Jacobian in the
    entries of ``F = K2^-T E K1^-1`` and the residuals, mapped to the six rotation parameters of
    ``U, V`` by a ``(9, 6)`` matrix (the one gauge direction, a common rotation about the third
    axes, is held by the damping).  Returns ``E = U diag(1, 1, 0) V^T``."""
    with torch.no_grad():
        dt, dev = E.dtype, E.device
        G = _generators(dt, dev)
        d = torch.tensor([1.0, 1.0, 0.0], dtype=dt, device=dev)
        U, _, V = _svd_so3(E)

        x1, y1, x2, y2 = points1[:, 0], points1[:, 1], points2[:, 0], points2[:, 1]

        def evaluate(U, V):
            Em = (U * d) @ V.T
            e, JF = _sampson_jacobian_host(K2it @ Em @ K1i, x1, y1, x2, y2)
            return Em, e, JF, 0.5 * float(e @ e)

        def linearize(state):
            _, _, Em, e, JF = state
            P = torch.cat(
                [(K2it @ (G @ Em) @ K1i).flatten(-2).T, -(K2it @ (Em @ G) @ K1i).flatten(-2).T], -1
            )  # (9, 6)
            Je = torch.cat([JF, e.unsqueeze(-1)], -1)
            M = Je.T @ Je
            return P.T @ M[:9, :9] @ P, P.T @ M[:9, 9]

        def retract(state, step, _):
            U, V = state[:2]
            Rs = torch.tensor([rodrigues_host(step[:3]), rodrigues_host(step[3:])], dtype=dt,
                              device=dev)
            U1, V1 = Rs[0] @ U, Rs[1] @ V
            *rest, cost1 = evaluate(U1, V1)
            return (U1, V1, *rest), cost1

        *first, cost = evaluate(U, V)
        (U, V, *_), _ = refine_on_host((U, V, *first), cost, linearize, retract, max_iterations,
                                       ftol)
        return (U * d) @ V.T


def _calibrated(Ki, points):
    """The affine part of ``K^-1`` applied to pixels ``(N, 2)`` (as :func:`.epipolar._apply`),
    per component (differentiable)."""
    x, y = points[:, 0], points[:, 1]
    return torch.stack([x * Ki[0, 0] + y * Ki[0, 1] + Ki[0, 2],
                        x * Ki[1, 0] + y * Ki[1, 1] + Ki[1, 2]], -1)


def _sampson2_cols(F, hom1, hom2):
    """Squared Sampson distances ``(K, N)`` of ``F (K, 3, 3)`` for homogeneous pixels given as
    columns ``hom1, hom2 (3, N)``: two batched matmuls and a few in-place passes."""
    if F.shape[0] == 1:  # one model: per component (a small matmul waits for a second thread)
        f = F.flatten().tolist()
        x1, y1, x2, y2 = hom1[0], hom1[1], hom2[0], hom2[1]
        a2, b2 = x1 * f[0] + y1 * f[1] + f[2], x1 * f[3] + y1 * f[4] + f[5]
        a1, b1 = x2 * f[0] + y2 * f[3] + f[6], x2 * f[1] + y2 * f[4] + f[7]
        num = x2 * a2 + y2 * b2 + (x1 * f[6] + y1 * f[7] + f[8])
        return (num.square_() / (a2 * a2 + b2 * b2 + a1 * a1 + b1 * b1)).unsqueeze(0)
    Fx1 = F @ hom1  # (K, 3, N)
    Ftx2 = F.transpose(-1, -2) @ hom2
    num = (Fx1 * hom2).sum(-2)
    den = Fx1[:, :2].square_().sum(-2).add_(Ftx2[:, :2].square_().sum(-2))
    return num.square_().div_(den)


def _linear_essential(m1, m2):
    """The linear fit of the local optimisation: the null vector of the ``(M, 9)`` epipolar
    constraints on calibrated coordinates (already of order one: no normalisation) from the
    eigenvectors of their ``(9, 9)`` normal matrix, projected onto the essential matrices."""
    x1, y1, x2, y2 = m1[:, 0], m1[:, 1], m2[:, 0], m2[:, 1]
    o = torch.ones_like(x1)
    A = torch.stack([x2 * x1, x2 * y1, x2, y2 * x1, y2 * y1, y2, x1, y1, o], -1)
    return _project_essential(torch.linalg.eigh(A.T @ A).eigenvectors[:, 0].reshape(3, 3))


def _depths(R, t, m1, m2):
    """Depths ``(N,)`` in cameras 1 and 2 of the points closest to both rays (midpoint
    triangulation) of ``cam2_from_cam1 = [R | t]``; NaN where the rays are parallel.  The
    motion ``[R | -t]`` has the negated depths."""
    x1, y1, x2, y2 = m1[:, 0], m1[:, 1], m2[:, 0], m2[:, 1]
    a0 = R[0, 0] * x1 + R[0, 1] * y1 + R[0, 2]  # a = R (x1, y1, 1): ray 1 in camera 2
    a1 = R[1, 0] * x1 + R[1, 1] * y1 + R[1, 2]
    a2 = R[2, 0] * x1 + R[2, 1] * y1 + R[2, 2]
    aa = a0 * a0 + a1 * a1 + a2 * a2
    bb = x2 * x2 + y2 * y2 + 1
    ab = a0 * x2 + a1 * y2 + a2
    at = a0 * t[0] + a1 * t[1] + a2 * t[2]
    bt = x2 * t[0] + y2 * t[1] + t[2]
    det = aa * bb - ab * ab  # l1 a + t = l2 b in least squares
    det = torch.where(det > 1e-12 * aa * bb, det, torch.full_like(det, float("nan")))
    return (ab * bt - bb * at) / det, (aa * bt - ab * at) / det


def _cheirality(E, m1, m2, mask):
    """The motion among the four of ``E`` that puts the most ``mask`` points in front of both
    cameras (midpoint triangulation, :func:`_depths`), and its ``(N,)`` in-front mask over all
    points."""
    R1, R2, t = decompose_essential(E)
    best = None
    for R in (R1, R2):
        z1, z2 = _depths(R, t, m1, m2)
        for sign, front in ((1.0, (z1 > 0) & (z2 > 0)), (-1.0, (z1 < 0) & (z2 < 0))):
            count = int((front & mask).sum())
            if best is None or count > best[0]:
                best = (count, R, sign * t, front)
    return best[1], best[2], best[3]


def _robust_final(E, inl, thr2, errors, m1, m2, points1, points2, K1i, K2it, refine):
    """The final estimate of the robust search from its best model ``E`` and inliers ``inl``:
    fit on the inliers (LM on the Sampson distance from ``E``, or the 8-point fit without
    ``refine``), then repeatedly take as inliers the points within the threshold that are in
    front of both cameras under the motion of the fit (:func:`_cheirality`) and refit, until
    the inlier set no longer changes (at most four refits)."""

    def refit(E, mask):
        if refine:
            return _gauss_newton_essential(E, points1[mask], points2[mask], K1i, K2it, 30)
        return _project_essential(fundamental_8point(m1[mask], m2[mask]))

    E = refit(E, inl)
    for _ in range(4):
        _, _, front = _cheirality(E, m1, m2, inl)
        new = (errors(E[None])[0] <= thr2) & front
        if int(new.sum()) < 8 or torch.equal(new, inl):
            break
        inl = new
        E = refit(E, inl)
    return E


@single_threaded
def find_essential(
    points1: torch.Tensor,
    points2: torch.Tensor,
    K1: torch.Tensor,
    K2: torch.Tensor | None = None,
    *,
    method: Literal["ransac", "lmeds"] | None = "ransac",
    threshold: float = 1.0,
    confidence: float = 0.999,
    max_iterations: int = 2000,
    refine: bool = True,
    generator: torch.Generator | None = None,
) -> EssentialResult:
    """Estimate the essential matrix from pixel correspondences and intrinsics.

    Robust hypotheses come from the five-point solver (Nister 2004 in the action-matrix form of
    Stewenius et al. 2006, :mod:`._five_point`), which also handles planar scenes; every new
    best hypothesis is locally optimised (LO-RANSAC) and the final estimate is refined with LM
    on the pixel Sampson distance over ``E = U diag(1,1,0) V^T`` (``U, V`` in SO(3)).  Before
    the final fit the cheirality test is applied: the robust methods' inliers are the points
    within the threshold that triangulate in front of both cameras (positive depths, rays not
    parallel) under the motion of ``E`` that :func:`recover_pose` picks, and the fit is
    repeated on them until they no longer change, so the returned inliers match the returned
    ``E`` and its motion.  ``method=None`` uses the normalised 8-point algorithm on calibrated
    coordinates (projected onto the essential manifold) on all points, then LM.

    Args:
        points1, points2: ``(N, 2)`` pixels; K1, K2: ``(3, 3)`` intrinsics (``K2 = K1``).
        method: ``None`` (all points), "ransac" or "lmeds".
        threshold: inlier threshold on the Sampson distance, pixels.

    Returns:
        :class:`EssentialResult`.

    Raises:
        ShapeError: wrong shapes. ValueError: mixed dtypes / devices, fewer than 8 points,
            non-finite values, collinear points, a non-positive focal length, no sample
            supported by 8 inliers (degenerate data raise; no result is returned for them).
    """
    if method is not None and method not in ROBUST_METHODS:
        raise ValueError(f"method must be None, 'ransac' or 'lmeds', got {method!r}")
    n = check_correspondences(points1, points2, 8, batched=False)
    check_intrinsics(K1, "K1", like=("points1", points1))
    if K2 is not None:
        check_intrinsics(K2, "K2", like=("points1", points1))
    K2 = K1 if K2 is None else K2
    K1i, K2i = torch.linalg.inv(K1), torch.linalg.inv(K2)
    m1, m2 = _calibrated(K1i, points1), _calibrated(K2i, points2)
    K2it = K2i.T

    def fit(mask):
        return _project_essential(fundamental_8point(m1[mask], m2[mask]))

    def local_fit(mask):
        return _linear_essential(m1[mask], m2[mask])

    iters = 0
    if method is None:
        inl = torch.ones(n, dtype=torch.bool, device=points1.device)
        E = fit(inl)
        if refine:
            E = _gauss_newton_essential(E, points1, points2, K1i, K2it, 30)
    else:
        def solver(idx):
            idx = idx.to(points1.device)
            Es, good = essential_five_point(m1[idx], m2[idx])
            Es = Es.flatten(0, 1)
            return Es, good.flatten() & torch.isfinite(Es).flatten(1).all(-1)

        hom1 = torch.cat([points1, torch.ones_like(points1[:, :1])], -1).T.contiguous()
        hom2 = torch.cat([points2, torch.ones_like(points2[:, :1])], -1).T.contiguous()

        def errors(Es, sel=None):
            if sel is None:
                return _sampson2_cols(K2it @ Es @ K1i, hom1, hom2)
            return _sampson2_cols(K2it @ Es @ K1i, hom1[:, sel], hom2[:, sel])

        with torch.no_grad():
            out = ransac(
                solver,
                errors,
                n,
                5,
                method=method,
                threshold=threshold,
                confidence=confidence,
                max_iterations=max_iterations,
                generator=generator,
                local_fit=local_fit,
                min_inliers=9,
            )
        inl, iters = out.inliers, out.iterations
        thr2 = float(threshold) ** 2 if method == "ransac" else float(out.errors[inl].max())
        if int(inl.sum()) < 8:
            raise ValueError("fewer than 8 inliers; no essential matrix is supported by the data")
        with torch.no_grad():
            E = _robust_final(out.model, inl, thr2, errors, m1, m2, points1, points2, K1i, K2it,
                              refine)
            _, _, front = _cheirality(E, m1, m2, inl)
            inl = (errors(E[None])[0] <= thr2) & front
        if int(inl.sum()) < 8:
            raise ValueError("fewer than 8 inliers in front of both cameras; no essential matrix "
                             "is supported by the data")
        if not refine:
            E = fit(inl)
    if refine and torch.is_grad_enabled() and any(
        a.requires_grad for a in (points1, points2, K1, K2)
    ):  # the implicit-function gradients at the solution
        E = _refine_essential(E, points1[inl], points2[inl], K1, K2, iters=0)
    E = _unit(E) * 2**0.5
    err = sampson_distance(K2it @ E @ K1i, points1, points2).abs()
    return EssentialResult(E, inl, err, err[inl].pow(2).mean().sqrt(), iters)


@dataclass
class RecoverPoseResult:
    """Result of :func:`recover_pose`.

    Attributes:
        cam2_from_cam1: ``(4, 4)`` relative motion, unit-norm translation.
        inliers: ``(N,)`` points that pass the cheirality test (in front of both cameras and
            closer than ``distance_threshold``) among the input ``mask``.
        points_cam1: ``(N, 3)`` triangulated points in camera-1 coordinates (unit baseline).
        num_good: number of inliers.
    """

    cam2_from_cam1: torch.Tensor
    inliers: torch.Tensor
    points_cam1: torch.Tensor
    num_good: int


def _triangulate_pair(P1, P2, m1, m2):
    """DLT triangulation (as ``cv2.triangulatePoints``) of calibrated points ``m1, m2 (N, 2)``
    for each camera pair ``P1, P2 (..., 3, 4)``: homogeneous points ``(..., N, 4)``, the
    eigenvectors of the smallest eigenvalue of ``A^T A`` (the last right singular vectors of the
    ``(4, 4)`` DLT matrices ``A``, :func:`_smallest_eigenvector`)."""
    P1, P2 = torch.broadcast_tensors(P1, P2)
    P1, P2 = P1.unsqueeze(-3), P2.unsqueeze(-3)
    r = torch.stack(
        [
            m1[:, 0:1] * P1[..., 2, :] - P1[..., 0, :],
            m1[:, 1:2] * P1[..., 2, :] - P1[..., 1, :],
            m2[:, 0:1] * P2[..., 2, :] - P2[..., 0, :],
            m2[:, 1:2] * P2[..., 2, :] - P2[..., 1, :],
        ],
        -2,
    )  # (..., N, 4, 4)
    return _smallest_eigenvector(r)


def _det3(a, b, c, d, e, f, g, h, i):
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _smallest_eigenvector(A):
    """Unit eigenvectors ``(..., 4)`` of the smallest eigenvalue of ``S = A^T A`` for
    ``A (..., 4, 4)``, without a batched eigensolver (whose per-matrix overhead dominates for
    4x4 matrices).

    The smallest eigenvalue is the smallest root of the characteristic polynomial of ``S``,
    reached by Newton's method from zero: all roots are real and non-negative, so the iterates
    increase monotonically towards it.  The constant coefficient is ``det(A)^2`` (no
    cancellation from squaring ``A`` first).  Two steps of inverse iteration with a shift just
    below that root give the eigenvector.  Wherever the result's residual
    ``|S v - (v.S v) v|`` exceeds ``1e-12 tr S`` (a double smallest eigenvalue, a rank-2
    ``A``), ``torch.linalg.eigh`` decides."""
    S = sum(A[..., k, :, None] * A[..., k, None, :] for k in range(4))  # sum of outer products
    s = [[S[..., i, j] for j in range(4)] for i in range(4)]
    a = [[A[..., i, j] for j in range(4)] for i in range(4)]
    c3 = s[0][0] + s[1][1] + s[2][2] + s[3][3]
    c2 = sum(s[i][i] * s[j][j] - s[i][j] * s[i][j] for i in range(4) for j in range(i + 1, 4))
    c1 = sum(_det3(*[s[i][j] for i in t for j in t])
             for t in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)))
    det_a = sum((-1) ** j * a[0][j] * _det3(*[a[i][k] for i in (1, 2, 3) for k in range(4)
                                              if k != j]) for j in range(4))
    c0 = det_a * det_a
    lam = torch.zeros_like(c0)
    for _ in range(8):  # p(l) = l^4 - c3 l^3 + c2 l^2 - c1 l + c0
        p = (((lam - c3) * lam + c2) * lam - c1) * lam + c0
        dp = ((4 * lam - 3 * c3) * lam + 2 * c2) * lam - c1
        lam = lam - p / dp
    shift = lam - 1e-13 * c3
    eye = torch.eye(4, dtype=S.dtype, device=S.device)
    shift = torch.where(torch.isfinite(shift), shift, torch.zeros_like(shift))
    M = S - shift[..., None, None] * eye
    v = torch.full_like(S[..., 0], 0.5)
    ok = torch.isfinite(shift)
    for _ in range(2):
        y, info = torch.linalg.solve_ex(M, v.unsqueeze(-1))
        y = y.squeeze(-1)
        ok = ok & (info == 0)
        v = y / y.norm(dim=-1, keepdim=True)
    Sv = sum(S[..., :, k] * v[..., k, None] for k in range(4))
    res = (Sv - (v * Sv).sum(-1, keepdim=True) * v).norm(dim=-1)
    bad = ~(ok & (res <= 1e-12 * c3))
    if bool(bad.any()):
        v = torch.where(bad.unsqueeze(-1), torch.zeros_like(v), v)
        v[bad] = torch.linalg.eigh(S[bad]).eigenvectors[..., 0]
    return v


def recover_pose(
    E: torch.Tensor,
    points1: torch.Tensor,
    points2: torch.Tensor,
    K1: torch.Tensor,
    K2: torch.Tensor | None = None,
    *,
    mask: torch.Tensor | None = None,
    distance_threshold: float = 50.0,
) -> RecoverPoseResult:
    """Choose among the four motions of :func:`decompose_essential` by cheirality.

    Follows ``cv2.recoverPose``: each candidate triangulates the (masked) points; a point counts
    when its depth is positive and below ``distance_threshold`` (units of the unit baseline) in
    both cameras; the candidate with the most such points wins.

    Raises:
        ShapeError: wrong shapes (``E`` not ``(3, 3)``, ``mask`` not ``(N,)``).
        ValueError: mixed dtypes / devices, non-finite values, a non-positive focal length, an
            ``E`` of rank < 2 (zero or rank-deficient: no motion is determined), no candidate
            with a point in front of both cameras.
    """
    n = check_correspondences(points1, points2, 5, batched=False, check_collinear=False)
    check_shape(E, (3, 3), "E")
    check_same_device_dtype(("points1", points1), ("E", E))
    check_finite(E, "E")
    check_rank(E, "E", 2, rtol=1e-6, what="an essential matrix has singular values (s, s, 0)")
    check_intrinsics(K1, "K1", like=("points1", points1))
    if K2 is not None:
        check_intrinsics(K2, "K2", like=("points1", points1))
    if mask is not None:
        check_shape(mask, (n,), "mask")
    K2 = K1 if K2 is None else K2
    m1 = _calibrated(torch.linalg.inv(K1), points1)
    m2 = _calibrated(torch.linalg.inv(K2), points2)
    mask = torch.ones(n, dtype=torch.bool, device=points1.device) if mask is None else mask.bool()
    R1, R2, t = decompose_essential(E)
    P1 = torch.eye(3, 4, dtype=E.dtype, device=E.device)

    def triangulate(Rs, a, b):
        # cv2.recoverPose: Q = X / w, keep w != 0 and the sign test on w * z.  The motion
        # [R | -t] triangulates the same points with w negated (its DLT matrix is that of
        # [R | t] with the last column negated): its points are -X, with depths -z1, -z2.
        Xh = _triangulate_pair(P1, torch.cat([Rs, t.expand(Rs.shape[0], 3)[..., None]], -1), a, b)
        w = Xh[..., 3]
        X = Xh[..., :3] / torch.where(w == 0, torch.ones_like(w), w).unsqueeze(-1)
        Rz = Rs[:, 2, :, None]  # depth in camera 2: R[2] . X + t[2]
        z2 = X[..., 0] * Rz[:, 0] + X[..., 1] * Rz[:, 1] + X[..., 2] * Rz[:, 2] + t[2]
        return w, X, X[..., 2], z2

    # the four motions are told apart by the masked points; the others are triangulated for
    # the chosen motion only
    sub = None if bool(mask.all()) else mask.nonzero().squeeze(-1)
    Rs = torch.stack([R1, R2])
    w, Xs, z1s, z2s = triangulate(Rs, m1, m2) if sub is None else triangulate(Rs, m1[sub], m2[sub])
    best = None
    for sign in (1.0, -1.0):  # cv2's order: (R1, t), (R2, t), (R1, -t), (R2, -t)
        for i in range(2):
            z1, z2 = sign * z1s[i], sign * z2s[i]
            good = (
                (w[i] != 0)
                & (z1 > 0)
                & (z1 < distance_threshold)
                & (z2 > 0)
                & (z2 < distance_threshold)
            )
            count = int(good.sum())
            if best is None or count > best[0]:
                best = (count, i, sign, good)
    count, i, sign, good_sub = best
    R, tt = Rs[i], sign * t
    if sub is None:
        good, X = good_sub, sign * Xs[i]
    else:
        good = torch.zeros_like(mask)
        good[sub] = good_sub
        X = torch.empty(n, 3, dtype=E.dtype, device=E.device)
        X[sub] = sign * Xs[i]
        rest = (~mask).nonzero().squeeze(-1)
        if rest.numel():
            X[rest] = sign * triangulate(R[None], m1[rest], m2[rest])[1][0]
    if count == 0:
        raise ValueError("no motion candidate puts any point in front of both cameras")
    T = torch.eye(4, dtype=E.dtype, device=E.device)
    T[:3, :3], T[:3, 3] = R, tt
    return RecoverPoseResult(T, good, X, count)
