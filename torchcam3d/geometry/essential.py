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
from ._common import ROBUST_METHODS, check_correspondences, check_intrinsics, ransac
from ._five_point import essential_five_point
from .epipolar import (
    _apply,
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
        inliers: ``(N,)`` bool.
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
    on the pixel Sampson distance over ``E = U diag(1,1,0) V^T`` (``U, V`` in SO(3)).
    ``method=None`` uses the normalised 8-point algorithm on calibrated coordinates (projected
    onto the essential manifold) on all points, then LM.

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
    m1 = _apply(torch.linalg.inv(K1), points1)
    m2 = _apply(torch.linalg.inv(K2), points2)
    K1i, K2it = torch.linalg.inv(K1), torch.linalg.inv(K2).T

    def fit(mask):
        return _project_essential(fundamental_8point(m1[mask], m2[mask]))

    def local_fit(mask):
        E0 = fit(mask)
        return _refine_essential(E0, points1[mask], points2[mask], K1, K2, iters=5)

    iters = 0
    if method is None:
        inl = torch.ones(n, dtype=torch.bool, device=points1.device)
    else:

        def solver(idx):
            idx = idx.to(points1.device)
            Es, good = essential_five_point(m1[idx], m2[idx])
            Es = Es.flatten(0, 1)
            return Es, good.flatten() & torch.isfinite(Es).flatten(1).all(-1)

        def errors(Es, sel=None):
            p1, p2 = (points1, points2) if sel is None else (points1[sel], points2[sel])
            return sampson_distance(K2it @ Es @ K1i, p1, p2) ** 2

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
            inl2 = errors(fit(inl)[None])[0] <= thr2  # all points
        if int(inl2.sum()) >= int(inl.sum()):
            inl = inl2
    E = fit(inl)
    if refine:
        E = _refine_essential(E, points1[inl], points2[inl], K1, K2)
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
    r = torch.stack(
        [
            m1[:, 0:1] * P1[2] - P1[0],
            m1[:, 1:2] * P1[2] - P1[1],
            m2[:, 0:1] * P2[2] - P2[0],
            m2[:, 1:2] * P2[2] - P2[1],
        ],
        -2,
    )  # (N, 4, 4)
    X = torch.linalg.svd(r).Vh[..., -1, :]
    return X  # homogeneous (N, 4)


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
    m1 = _apply(torch.linalg.inv(K1), points1)
    m2 = _apply(torch.linalg.inv(K2), points2)
    mask = torch.ones(n, dtype=torch.bool, device=points1.device) if mask is None else mask.bool()
    R1, R2, t = decompose_essential(E)
    P1 = torch.eye(3, 4, dtype=E.dtype, device=E.device)
    best = None
    for R, tt in ((R1, t), (R2, t), (R1, -t), (R2, -t)):
        P2 = torch.cat([R, tt[:, None]], -1)
        Xh = _triangulate_pair(P1, P2, m1, m2)
        # cv2.recoverPose: Q = X / w, keep w != 0 and the sign test on w * z
        w = Xh[:, 3]
        X = Xh[:, :3] / torch.where(w == 0, torch.ones_like(w), w).unsqueeze(-1)
        z1 = X[:, 2]
        z2 = (X @ R.T + tt)[:, 2]
        good = (
            mask
            & (w != 0)
            & (z1 > 0)
            & (z1 < distance_threshold)
            & (z2 > 0)
            & (z2 < distance_threshold)
        )
        count = int(good.sum())
        if best is None or count > best[0]:
            best = (count, R, tt, good, X)
    count, R, tt, good, X = best
    if count == 0:
        raise ValueError("no motion candidate puts any point in front of both cameras")
    T = torch.eye(4, dtype=E.dtype, device=E.device)
    T[:3, :3], T[:3, 3] = R, tt
    return RecoverPoseResult(T, good, X, count)
