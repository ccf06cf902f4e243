"""Plane homographies: estimation (normalised DLT, RANSAC, LMedS, LM refinement), construction
from a plane and a relative motion, decomposition into (R, t/d, n), and image warping.

Pixels are in torchcam3d's convention (origin at the top-left *corner* of the image).  A
homography ``H (3, 3)`` maps pixels of image 1 to image 2: ``x2 ~ H @ x1`` in homogeneous
coordinates; returned matrices are scaled so that ``H[2, 2] == 1`` where possible.  Pure
point-to-point estimation does not depend on the pixel convention; warping does and is handled
by :func:`warp_image`.
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from .._checks import check_finite, check_rank, check_shape, validate_args
from ..lie.sl3 import sl3_act
from ..optim import LMConfig, levenberg_marquardt
from ._common import (
    ROBUST_METHODS,
    check_correspondences,
    hartley_normalisation,
    native_errors,
    native_geometry,
    native_gram,
    ransac,
    refine_on_host,
    single_threaded,
    to_homogeneous,
    without_autograd,
)

__all__ = [
    "HomographyResult",
    "HomographyDecomposition",
    "find_homography",
    "homography_dlt",
    "homography_transfer_error",
    "homography_from_plane",
    "decompose_homography",
    "warp_image",
    "apply_homography",
]


@dataclass
class HomographyResult:
    """Result of :func:`find_homography`.

    Attributes:
        H: ``(..., 3, 3)`` homography mapping pixels of image 1 to image 2, ``H[2, 2] = 1``.
        inliers: ``(..., N)`` bool mask (all True for the non-robust method).
        errors: ``(..., N)`` transfer errors ``||x2 - H x1||`` in pixels.
        rms: ``(...)`` RMS transfer error over the inliers, pixels.
        iterations: number of RANSAC/LMedS hypotheses drawn (0 for plain DLT).
    """

    H: torch.Tensor
    inliers: torch.Tensor
    errors: torch.Tensor
    rms: torch.Tensor
    iterations: int = 0


@validate_args(H=("...", 3, 3), points=("...", 2))
def apply_homography(H: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Map pixels through a homography: ``H (..., 3, 3)``, ``points (..., N, 2) -> (..., N, 2)``.

    The same as :func:`torchcam3d.lie.sl3_act` (the shared implementation), named for this module.

    Examples:
        >>> H = torch.tensor([[2.0, 0, 1], [0, 2, 0], [0, 0, 1]])
        >>> apply_homography(H, torch.tensor([[1.0, 1.0]])).tolist()
        [[3.0, 2.0]]
    """
    return sl3_act(H, points)


@validate_args(H=("...", 3, 3), points1=("...", "N", 2), points2=("...", "N", 2), floating=True)
def homography_transfer_error(
    H: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor
) -> torch.Tensor:
    """Squared forward transfer errors ``||x2 - H x1||^2`` (pixels^2).

    ``H (..., 3, 3)`` broadcasts against ``points (N, 2)``: the result is ``(..., N)``.
    """
    x, y = points1[..., 0], points1[..., 1]
    h = H.flatten(-2).unsqueeze(-2)  # (..., 1, 9)
    w = h[..., 6] * x + h[..., 7] * y + h[..., 8]
    du = (h[..., 0] * x + h[..., 1] * y + h[..., 2]) / w - points2[..., 0]
    dv = (h[..., 3] * x + h[..., 4] * y + h[..., 5]) / w - points2[..., 1]
    return du * du + dv * dv


def _transfer_error_batch(
    H: torch.Tensor, hom1: torch.Tensor, p2t: torch.Tensor, sel: torch.Tensor | None = None,
) -> torch.Tensor:
    """Squared transfer errors ``(K, N)`` of ``H (K, 3, 3)`` for points given as columns:
    ``hom1 (3, N)`` homogeneous pixels of image 1, ``p2t (2, N)`` pixels of image 2 (the
    columns ``sel`` only, when given).  One batched matmul and a few in-place passes (the
    hypothesis scoring of RANSAC), or the C kernel ``torchcam3d_h_errors``."""
    lib = native_geometry(H, hom1, p2t)
    if lib is not None:
        return native_errors(lib.torchcam3d_h_errors, H, (hom1, p2t), hom1.shape[1], sel)
    if sel is not None:
        hom1, p2t = hom1[:, sel], p2t[:, sel]
    P = H @ hom1  # (K, 3, N)
    uv = P[:, :2]
    uv /= P[:, 2:]
    uv -= p2t
    uv.square_()
    return uv[:, 0] + uv[:, 1]


def _scale_h(H: torch.Tensor) -> torch.Tensor:
    """Scale to ``H[2, 2] = 1`` (OpenCV's normalisation); Frobenius norm where ``H[2,2] ~ 0``."""
    h22 = H[..., 2:3, 2:3]
    fro = H.flatten(-2).norm(dim=-1)[..., None, None]
    ok = h22.abs() > 1e-12 * fro
    denom = torch.where(ok, h22, fro)
    return H / denom


def _scale_h_host(h: list) -> list:
    """:func:`_scale_h` of one homography given as its nine entries (host floats)."""
    fro = math.sqrt(sum(v * v for v in h))
    denom = h[8] if abs(h[8]) > 1e-12 * fro else fro
    return [v / denom for v in h]


def _dlt_rows(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """The two DLT rows ``(..., N, 2, 9)`` of each correspondence (normalised points):
    ``(-h, 0, u' h)`` and ``(0, -h, v' h)`` with ``h = (u, v, 1)``."""
    u, v = x1[..., 0], x1[..., 1]
    up, vp = x2[..., 0], x2[..., 1]
    o, z = torch.ones_like(u), torch.zeros_like(u)
    r1 = torch.stack([-u, -v, -o, z, z, z, up * u, up * v, up], dim=-1)
    r2 = torch.stack([z, z, z, -u, -v, -o, vp * u, vp * v, vp], dim=-1)
    return torch.stack([r1, r2], dim=-2)


def _dlt_features(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """Per-point features ``(..., 9, N)``, ``(h, u' h, v' h)`` with ``h = (u, v, 1)``, of
    normalised points ``(..., N, 2)``: every entry of the normal matrix ``A^T A`` of the DLT
    rows (:func:`_dlt_rows`) is a signed sum of entries of their Gram matrix
    (:func:`_dlt_normal_matrix`)."""
    h = to_homogeneous(x1).transpose(-1, -2)  # (..., 3, N)
    return torch.cat([h, h * x2[..., None, :, 0], h * x2[..., None, :, 1]], -2)


@functools.lru_cache(maxsize=8)
def _normal_map(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(81, 81)``: ``vec(A^T A) = vec(G) @ map`` for the Gram matrix ``G`` of
    :func:`_dlt_features`.  The rows are ``(-h, 0, u' h)``, ``(0, -h, v' h)``, so ``A^T A`` has
    the blocks ``[[G_hh, 0, -G_hu], [0, G_hh, -G_hv], [-G_uh, -G_vh, G_uu + G_vv]]``."""
    M = torch.zeros(81, 81, dtype=torch.float64)
    blocks = {(0, 0): [(0, 0, 1.0)], (1, 1): [(0, 0, 1.0)], (0, 2): [(0, 1, -1.0)],
              (2, 0): [(1, 0, -1.0)], (1, 2): [(0, 2, -1.0)], (2, 1): [(2, 0, -1.0)],
              (2, 2): [(1, 1, 1.0), (2, 2, 1.0)]}
    for (bi, bj), terms in blocks.items():
        for gi, gj, sign in terms:
            for i in range(3):
                for j in range(3):
                    M[9 * (3 * gi + i) + 3 * gj + j, 9 * (3 * bi + i) + 3 * bj + j] += sign
    return M.to(dtype=dtype, device=device)


def _dlt_normal_matrix(F: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """``A^T A (..., 9, 9)`` of the DLT rows of the points whose features are ``F (..., 9,
    N)`` (:func:`_dlt_features`), each point weighted by ``weights (N,)`` (a mask: the
    inliers) when given: one Gram matrix and one fixed linear map."""
    return _normal_from_gram((F if weights is None else F * weights) @ F.transpose(-1, -2))


def _normal_from_gram(G: torch.Tensor) -> torch.Tensor:
    """``A^T A (..., 9, 9)`` of the DLT rows from the Gram matrix ``G (..., 9, 9)`` of their
    features (:func:`_normal_map`)."""
    return (G.flatten(-2) @ _normal_map(G.dtype, G.device)).unflatten(-1, (9, 9))


def _dlt_normalised(x1: torch.Tensor, x2: torch.Tensor, fast: bool = False) -> torch.Tensor:
    """DLT on already normalised points ``(..., N, 2)`` -> ``(..., 3, 3)`` (unit Frobenius).

    ``fast``: null vector from the eigenvectors of the 9x9 normal matrix ``A^T A``
    (:func:`_dlt_normal_matrix`) instead of the SVD of ``A`` (squares the condition number;
    used inside RANSAC's local optimisation, whose result is refined afterwards)."""
    if fast:
        AtA = _dlt_normal_matrix(_dlt_features(x1, x2))
        return torch.linalg.eigh(AtA).eigenvectors[..., 0].unflatten(-1, (3, 3))
    A = _dlt_rows(x1, x2).transpose(-3, -2).flatten(-3, -2)  # (..., 2N, 9)
    if A.shape[-2] < 9:  # pad to a square system so the null vector is the last row of V^T
        A = torch.cat(
            [A, torch.zeros(*A.shape[:-2], 9 - A.shape[-2], 9, dtype=A.dtype, device=A.device)], -2
        )
    h = torch.linalg.svd(A, full_matrices=False).Vh[..., -1, :]
    return h.unflatten(-1, (3, 3))


def homography_dlt(points1: torch.Tensor, points2: torch.Tensor) -> torch.Tensor:
    """Normalised direct linear transform (Hartley & Zisserman, algorithm 4.2).

    Args:
        points1: ``(..., N, 2)`` pixels in image 1, ``N >= 4``.
        points2: ``(..., N, 2)`` corresponding pixels in image 2.

    Returns:
        ``(..., 3, 3)`` homography with ``H[2, 2] = 1``; differentiable in the points.

    Examples:
        >>> x1 = torch.tensor([[0.0, 0], [1, 0], [1, 1], [0, 1]], dtype=torch.float64)
        >>> (homography_dlt(x1, 2 * x1 + 1).round(decimals=6) + 0.0).tolist()
        [[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]]
    """
    check_correspondences(points1, points2, 4)
    if points1.shape[-2] == 4:
        _check_four_points(points1, "points1")
        _check_four_points(points2, "points2")
    H = _dlt(points1, points2)
    _check_invertible(H)
    return H


def _check_four_points(points: torch.Tensor, name: str) -> None:
    """A homography from 4 correspondences needs every 3 of the 4 points non-collinear."""
    p = points.detach()
    scale = (p - p.mean(-2, keepdim=True)).abs().amax((-1, -2)).clamp_min(
        torch.finfo(p.dtype).tiny)
    for i, j, k in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        d1, d2 = p[..., j, :] - p[..., i, :], p[..., k, :] - p[..., i, :]
        area = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]).abs()
        if bool((area <= 1e3 * torch.finfo(p.dtype).eps * scale * scale).any()):
            raise ValueError(
                f"points {i}, {j}, {k} of {name} are collinear: four correspondences determine "
                "a homography only when no three of them are collinear"
            )


def _check_invertible(H: torch.Tensor) -> None:
    if H.dim() == 2:  # sufficient on the host: |det| > rtol |H|_F^3 gives s3 > rtol s1
        (a, b, c), (d, e, f), (g, h, i) = H.detach().tolist()
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        fro2 = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
        if math.isfinite(det) and math.isfinite(fro2) and abs(det) > 2e-10 * fro2 ** 1.5:
            return
    check_rank(H, "the homography estimated from points1 and points2", 3, rtol=1e-10,
               what="the points are degenerate, e.g. three of four collinear")


def _dlt(points1: torch.Tensor, points2: torch.Tensor, fast: bool = False) -> torch.Tensor:
    """:func:`homography_dlt` without the input checks (callers validated the points)."""
    T1, T2 = hartley_normalisation(points1), hartley_normalisation(points2)
    x1 = apply_homography(T1, points1)
    x2 = apply_homography(T2, points2)
    Hn = _dlt_normalised(x1, x2, fast)
    return _scale_h(torch.linalg.solve(T2, Hn @ T1))


def _minimal_4point(x1: torch.Tensor, x2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Homographies ``(K, 3, 3)`` of ``K`` 4-point samples ``(K, 4, 2)`` of normalised points.

    With ``h33 = 1`` the 8 DLT equations are a square system, solved by one batched LU
    (an order of magnitude cheaper than batched SVDs of the 8x9 systems).  ``h33 = 0`` would
    map the centroid of the normalised points to infinity; such samples come out singular and
    are flagged invalid, as are samples whose four points are not in the same cyclic order in
    both images up to a global flip (a homography between views of points in front of both
    cameras preserves or mirrors the orientation of every triangle: OpenCV's ``checkSubset``).
    """
    h1 = to_homogeneous(x1)  # (K, 4, 3)
    z = torch.zeros_like(h1)
    top = torch.cat([h1, z, x2[..., :1] * x1.neg()], -1)  # u, v, 1, 0, 0, 0, -u' u, -u' v
    bottom = torch.cat([z, h1, x2[..., 1:] * x1.neg()], -1)
    A = torch.cat([top, bottom], -2)  # (K, 8, 8)
    b = x2.transpose(-1, -2).reshape(*x2.shape[:-2], 8, 1)  # u'_1..4, v'_1..4
    h, info = torch.linalg.solve_ex(A, b)
    H = torch.cat([h.squeeze(-1), h1[..., :1, 2]], -1).unflatten(-1, (3, 3))
    return H, (info == 0) & _same_orientation(x1, x2)


def _minimal_homographies(x1n, x2n, idx, T1, T2inv):
    """RANSAC's hypotheses: the homographies ``(K, 3, 3)`` in pixels, ``T2^-1 Hn T1``, of the
    4-point samples ``idx (K, 4)`` of the normalised points ``x1n, x2n (N, 2)``
    (:func:`_minimal_4point`), and ``ok (K,)``: the sample is regular, keeps its orientation,
    ``|det Hn| > 1e-8 ||Hn||_F^3`` (three collinear points give a singular ``Hn``) and ``H``
    is finite.  The C kernel ``torchcam3d_h_minimal`` is its twin."""
    Hn, ok = _minimal_4point(x1n[idx], x2n[idx])  # (K, 3, 3)
    Hp = T2inv @ Hn @ T1
    det = torch.linalg.det(Hn).abs()
    regular = det > 1e-8 * Hn.flatten(-2).norm(dim=-1).pow(3)
    return Hp, ok & regular & torch.isfinite(Hp).flatten(-2).all(-1)


def _same_orientation(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """``(K,)``: the signed areas of the four triangles ``(i, i+1, i+2)`` of each sample keep
    their signs, or all flip (a mirroring homography)."""
    x = torch.stack([x1, x2])  # (2, K, 4, 2)
    d1 = x.roll(-1, -2) - x
    d2 = x.roll(-2, -2) - x
    area = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]  # (2, K, 4)
    prod = area[0] * area[1]
    return (prod > 0).all(-1) | (prod < 0).all(-1)


def _refine(
    H: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor, iters: int
) -> torch.Tensor:
    """Least squares on the forward transfer error with ``H[2,2] = 1`` held fixed (OpenCV's
    refinement): :func:`_gauss_newton_h`, then the implicit-function gradients of
    :func:`_refine_lm` when a gradient is recorded."""
    hom1 = to_homogeneous(points1.detach()).T
    H1 = _gauss_newton_h(H.detach(), hom1, points2.detach().T, iters)
    return _attach_h_gradients(H1, H, points1, points2)


def _attach_h_gradients(H1, H, points1, points2, mask=None):
    """``H1`` with the implicit-function gradients of :func:`_refine_lm` on the points (those
    of ``mask`` when given) when a gradient is recorded."""
    if torch.is_grad_enabled() and any(a.requires_grad for a in (H, points1, points2)):
        if mask is not None:
            points1, points2 = points1[mask], points2[mask]
        return _refine_lm(H1, points1, points2, 0)
    return H1


def _refine_lm(
    H: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor, iters: int
) -> torch.Tensor:
    """LM (:func:`levenberg_marquardt`) on the forward transfer error with ``H[2,2] = 1`` held
    fixed; with ``iters=0`` it only attaches the implicit-function gradients."""
    hom1 = to_homogeneous(points1)  # (N, 3)
    n = hom1.shape[0]

    def project(h):
        P = hom1 @ torch.cat([h[0], torch.ones_like(h[0, :1])]).reshape(3, 3).T  # (N, 3)
        w = P[:, 2:]
        return P[:, :2] / w, w

    def residual(h):
        uv, _ = project(h)
        return (uv - points2).reshape(1, -1)

    def jacobian(h):
        # du/dh = (x, y, 1, 0, 0, 0, -u x, -u y) / w, dv/dh = (0, 0, 0, x, y, 1, -v x, -v y) / w
        uv, w = project(h)
        g = hom1 / w
        J = torch.zeros(n, 2, 8, dtype=g.dtype, device=g.device)
        J[:, 0, 0:3] = g
        J[:, 1, 3:6] = g
        J[:, :, 6:8] = -uv.unsqueeze(-1) * g[:, None, :2]
        return [J.reshape(1, -1, 8)]

    h0 = _scale_h(H).reshape(1, 9)[:, :8]
    res = levenberg_marquardt(
        residual, [h0], jacobian_fn=jacobian, config=LMConfig(max_iterations=iters, ftol=1e-10)
    )
    h = res.params[0]
    return torch.cat([h, torch.ones_like(h[:, :1])], -1).reshape(3, 3)


def _normal_equations_h(G: list) -> list:
    """``[A | -J^T r]`` (8 x 9 nested lists) of the transfer error w.r.t. h11..h32
    from the Gram matrix ``G = F F^T`` (nested lists) of the per-point rows ``F = (g, u g_xy,
    v g_xy, r_u, r_v)`` with ``g = (x, y, 1) / w``: the Jacobian rows are ``(g, 0, -u g_xy)``
    and ``(0, g, -v g_xy)``, so every entry of ``J^T J`` and ``J^T r`` is a (sum of) entry of
    ``G``.  The refinement applies it as the linear map :func:`_normal_equations_map`."""
    A = [[0.0] * 9 for _ in range(8)]
    for i in range(3):
        for j in range(3):
            A[i][j] = A[3 + i][3 + j] = G[i][j]
        for k in range(2):
            A[i][6 + k] = A[6 + k][i] = -G[i][3 + k]
            A[3 + i][6 + k] = A[6 + k][3 + i] = -G[i][5 + k]
        A[i][8], A[3 + i][8] = -G[i][7], -G[i][8]
    for k in range(2):
        for m in range(2):
            A[6 + k][6 + m] = G[3 + k][3 + m] + G[5 + k][5 + m]
        A[6 + k][8] = G[3 + k][7] + G[5 + k][8]
    return A


def _transfer_gram(h: list, hom1: torch.Tensor, p2t: torch.Tensor) -> np.ndarray:
    """``G = F F^T (9, 9)`` (host array) of the rows ``F = (g, u g_xy, v g_xy, u - u_2, v -
    v_2)`` with ``g = (x, y, 1) / w`` at the homography of entries ``h`` (list of 9), points as
    columns ``hom1 (3, N)``, ``p2t (2, N)``: the cost and normal equations of the transfer
    error (:func:`_normal_equations_h`; the C kernel ``torchcam3d_h_gram`` is its twin)."""
    P = torch.tensor(h, dtype=hom1.dtype, device=hom1.device).reshape(3, 3) @ hom1
    iw = P[2:].reciprocal()
    g = hom1 * iw
    uv = P[:2] * iw
    F = torch.cat([g, (uv[:, None] * g[:2]).reshape(4, -1), uv - p2t])  # (9, N)
    return (F @ F.T).cpu().numpy()


@functools.lru_cache(maxsize=1)
def _normal_equations_map() -> np.ndarray:
    """``(81, 72)``: ``vec([A | -J^T r]) = vec(G) @ map``, :func:`_normal_equations_h` applied
    to the unit matrices (one small matmul per linearisation instead of the nested loops)."""
    rows = []
    for k in range(81):
        unit = [[1.0 if 9 * i + j == k else 0.0 for j in range(9)] for i in range(9)]
        rows.append([v for row in _normal_equations_h(unit) for v in row])
    return np.array(rows)


def _gauss_newton_h(H, hom1, p2t, max_iterations, ftol=1e-10, mask=None):
    """Minimise the forward transfer error ``sum ||x2 - H x1||^2`` over the eight entries of
    ``H`` with ``H[2, 2] = 1`` (OpenCV's refinement) by the library's Levenberg-Marquardt loop
    (:func:`~torchcam3d.geometry._common.refine_on_host`, nearly undamped); values only.
    Points as columns: ``hom1 (3, N)`` homogeneous pixels of image 1, ``p2t (2, N)`` pixels of
    image 2; those of ``mask (N,)`` only when given.  Each evaluation is one ``(9, 9)`` Gram
    matrix of per-point rows (one matmul, or the C kernel ``torchcam3d_h_gram``), read to the
    host: it holds the cost and the normal equations (:func:`_normal_equations_h`); the damped
    steps are solved there."""
    with torch.no_grad():
        dt, dev = hom1.dtype, hom1.device
        lib = native_geometry(hom1, p2t)
        if lib is not None:
            hom1, p2t = hom1.contiguous(), p2t.contiguous()
            mask = None if mask is None else mask.contiguous()
            buf, read = native_gram(9)
            args = (hom1.data_ptr(), p2t.data_ptr(), hom1.shape[1],
                    None if mask is None else mask.data_ptr(), buf)

            def evaluate(h):
                lib.torchcam3d_h_gram((ctypes.c_double * 9)(*h), *args)
                G = read()
                return (h, G), 0.5 * float(G[7, 7] + G[8, 8])
        else:
            if mask is not None:
                hom1, p2t = hom1[:, mask], p2t[:, mask]

            def evaluate(h):  # state (h, Gram matrix) and cost at the 9 entries h of H
                G = _transfer_gram(h, hom1, p2t)
                return (h, G), 0.5 * float(G[7, 7] + G[8, 8])

        h0 = _scale_h_host(H.reshape(-1).tolist())
        h0[8] = 1.0
        state, cost = evaluate(h0)

        def linearize(state):
            Ab = (state[1].reshape(81) @ _normal_equations_map()).reshape(8, 9)
            return Ab[:, :8], -Ab[:, 8]  # J^T J, J^T r

        def retract(state, d, _):
            return evaluate([a + b for a, b in zip(state[0], [*d, 0.0], strict=True)])

        (h, _), _ = refine_on_host(state, cost, linearize, retract, max_iterations, ftol)
        return torch.tensor(h, dtype=dt, device=dev).reshape(3, 3)


_FIRST_ROUND = 96
_LO_STEPS = 2


def _refine_with_reselection(H, hom1, p2t, inl, thr2):
    """Gauss-Newton on the inliers of the robust search, then re-select the inliers at the
    refined homography and refine again while the set changes (at most three times, as the
    local optimisation of LO-RANSAC).  The first refinement takes two steps only (the set
    usually changes after it); the last one runs to convergence.  Returns the homography, the
    final inliers and the squared transfer errors of all points at the returned homography
    (``None`` when the last refinement moved it after they were computed)."""
    with torch.no_grad():

        def refine(H, inl, steps):
            return _gauss_newton_h(H, hom1, p2t, steps, mask=inl)

        H = refine(H, inl, 2)
        converged, err = False, None
        for _ in range(3):
            err = _transfer_error_batch(H[None], hom1, p2t)[0]
            new = err <= thr2
            if int(new.count_nonzero()) <= 4 or torch.equal(new, inl):
                break
            inl = new
            H = refine(H, inl, 30)
            converged, err = True, None
        if not converged:
            H = refine(H, inl, 30)
            err = None
    return H, inl, err


def _prepare_native(lib, points1, points2):
    """Hartley's normalisation of both point sets and the pixels as columns by the C kernel
    ``torchcam3d_h_prepare``: ``T1, T2^-1 (3, 3)``, the normalised points ``x1n, x2n (N,
    2)``, ``hom1 (3, N)`` and ``p2t (2, N)``."""
    n = points1.shape[0]
    p1, p2 = points1.detach().contiguous(), points2.detach().contiguous()
    f64 = dict(dtype=torch.float64)
    T, T2inv = torch.empty(2, 3, 3, **f64), torch.empty(3, 3, **f64)
    xn = torch.empty(2, n, 2, **f64)
    hom1, p2t, dist = torch.empty(3, n, **f64), torch.empty(2, n, **f64), torch.empty(2, **f64)
    lib.torchcam3d_h_prepare(n, p1.data_ptr(), p2.data_ptr(), T.data_ptr(), T2inv.data_ptr(),
                             xn.data_ptr(), hom1.data_ptr(), p2t.data_ptr(), dist.data_ptr())
    if not bool((dist > 0).all()):
        raise ValueError("all points coincide; cannot normalise them")
    return T[0], T2inv, xn[0], xn[1], hom1, p2t


@single_threaded
@without_autograd
def find_homography(
    points1: torch.Tensor,
    points2: torch.Tensor,
    *,
    method: Literal["ransac", "lmeds"] | None = None,
    threshold: float = 3.0,
    confidence: float = 0.995,
    max_iterations: int = 2000,
    refine: bool = True,
    generator: torch.Generator | None = None,
) -> HomographyResult:
    """Estimate the homography mapping ``points1`` to ``points2``.

    Args:
        points1: ``(..., N, 2)`` pixels of image 1 (batch dims only for ``method=None``).
        points2: ``(..., N, 2)`` pixels of image 2.
        method: ``None`` (normalised DLT on all points, then LM if ``refine``), ``"ransac"``
            or ``"lmeds"`` (robust, ``(N, 2)`` only).
        threshold: RANSAC inlier threshold on the transfer error, pixels.
        confidence: RANSAC/LMedS confidence for the adaptive number of samples.
        max_iterations: cap on the number of minimal samples.
        refine: polish by Gauss-Newton / Levenberg-Marquardt on the (inlier) transfer error
            (unbatched input with more than 4 points; batched DLT results are returned
            unrefined).  Robust methods refine the best minimal-sample model on its inliers,
            re-select the inliers at the refined model and repeat while the set changes
            (at most three times).
        generator: CPU ``torch.Generator`` for reproducible sampling.

    Returns:
        :class:`HomographyResult`.

    Threads: on CPU problems of up to 20,000 points the estimator runs with one torch thread
    (the caller's count is restored afterwards): its many small tensor operations gain nothing
    from a parallel region but its thread wake-ups.

    Raises:
        ShapeError / ValueError: mismatched shapes, fewer than 4 points, collinear points,
            non-finite values, unknown method, mixed dtypes / devices; degenerate data that
            determine no invertible homography (three of four points collinear, a singular
            estimate) raise ``ValueError`` rather than return a singular ``H``.

    Examples:
        >>> x1 = torch.tensor([[0.0, 0], [4, 0], [4, 3], [0, 3], [2, 1]], dtype=torch.float64)
        >>> H = torch.tensor([[1.0, 0.1, 2], [0, 1.2, -1], [1e-3, 0, 1]], dtype=torch.float64)
        >>> res = find_homography(x1, apply_homography(H, x1))
        >>> bool(torch.allclose(res.H, H))
        True
    """
    if method is not None and method not in ROBUST_METHODS:
        raise ValueError(f"method must be None, 'ransac' or 'lmeds', got {method!r}")
    if method is None:
        H = homography_dlt(points1, points2)
        if refine and points1.dim() == 2 and points1.shape[0] > 4:
            H = _refine(H, points1, points2, 30)
            _check_invertible(H)
        err = homography_transfer_error(H, points1, points2)
        inl = torch.ones(err.shape, dtype=torch.bool, device=err.device)
        return HomographyResult(H, inl, err.sqrt(), err.mean(-1).sqrt(), 0)
    n = check_correspondences(points1, points2, 4, batched=False)
    lib = native_geometry(points1, points2)
    if lib is None:
        both = torch.stack([points1, points2])
        T = hartley_normalisation(both)  # both at once: (2, 3, 3)
        x1n, x2n = torch.addcmul(T[:, None, :2, 2], both, T[:, None, None, 0, 0]).unbind(0)
        T1, T2 = T.unbind(0)
        T2inv = torch.linalg.inv(T2)
        hom1 = to_homogeneous(points1).T.contiguous()  # (3, N)
        p2t = points2.T.contiguous()  # (2, N)
    else:  # the same in one C call
        T1, T2inv, x1n, x2n, hom1, p2t = _prepare_native(lib, points1, points2)
        T1_np, T2inv_np = T1.numpy(), T2inv.numpy()
        normal_map = _normal_map(torch.float64, T1.device).numpy()
        buf, read = native_gram(9)

    def solver(idx):
        idx = idx.to(points1.device)
        if lib is not None:  # _minimal_homographies in C
            idx = idx.contiguous()
            Hp = torch.empty(idx.shape[0], 3, 3, dtype=torch.float64)
            ok = torch.empty(idx.shape[0], dtype=torch.bool)
            lib.torchcam3d_h_minimal(idx.shape[0], idx.data_ptr(), x1n.data_ptr(),
                                     x2n.data_ptr(), T1.data_ptr(), T2inv.data_ptr(),
                                     Hp.data_ptr(), ok.data_ptr())
            return Hp, ok
        return _minimal_homographies(x1n, x2n, idx, T1, T2inv)

    def errors(Hs, sel=None):
        return _transfer_error_batch(Hs, hom1, p2t, sel)

    def scores(Hs, key, thr2):  # RANSAC's scores in the C kernel, without the error matrix
        return native_errors(lib.torchcam3d_h_errors, Hs, (hom1, p2t), n, None, key, thr2)

    features = None

    def local_fit(mask):  # LO-RANSAC: DLT on the inliers of a new best model
        nonlocal features
        if lib is not None:  # the Gram matrix in C, the 9x9 eigenproblem on the host
            mask = mask.contiguous()  # held while the kernel reads it
            lib.torchcam3d_dlt_gram(x1n.data_ptr(), x2n.data_ptr(), n, mask.data_ptr(), buf)
            AtA = (read().reshape(81) @ normal_map).reshape(9, 9)
            h = np.linalg.eigh(AtA)[1][:, 0].reshape(3, 3)
            return torch.from_numpy(T2inv_np @ h @ T1_np)
        if features is None:  # the DLT features of every point, built on the first call
            features = _dlt_features(x1n, x2n)
        h = torch.linalg.eigh(_dlt_normal_matrix(features, mask)).eigenvectors[:, 0]
        return T2inv @ h.reshape(3, 3) @ T1

    with torch.no_grad():
        out = ransac(
            solver,
            errors,
            n,
            4,
            method=method,
            threshold=threshold,
            confidence=confidence,
            max_iterations=max_iterations,
            generator=generator,
            local_fit=local_fit,
            min_inliers=8,
            # one round covers the adaptive count up to ~50 % outliers (99.5 %: 82 samples)
            first_chunk=_FIRST_ROUND,
            local_steps=_LO_STEPS,
            score_fn=None if lib is None else scores,
        )
        inl = out.inliers
        thr2 = float(threshold) ** 2 if method == "ransac" else float(out.errors[inl].max())
    count = int(inl.count_nonzero())
    if count < 4:
        raise ValueError("fewer than 4 inliers; no homography is supported by the data")
    err = None
    if refine and count > 4:
        H, inl, err = _refine_with_reselection(out.model, hom1, p2t, inl, thr2)
        H1 = _attach_h_gradients(H, H, points1, points2, inl)
        if H1 is not H:
            H, err = H1, None
    else:
        with torch.no_grad():
            for _ in range(3):  # local optimisation: refit on the inliers until the set is stable
                H = _dlt(points1[inl], points2[inl], fast=True)
                new = homography_transfer_error(H, points1, points2) <= thr2
                if torch.equal(new, inl) or int(new.count_nonzero()) < 4:
                    break
                inl = new
        H = _dlt(points1[inl], points2[inl])
    _check_invertible(H)
    if err is None:
        err = homography_transfer_error(H, points1, points2)
    rms = err[inl].mean().sqrt()
    return HomographyResult(H, inl, err.sqrt(), rms, out.iterations)


@validate_args(K1=("...", 3, 3), cam2_from_cam1=("...", 4, 4), normal=("...", 3),
               K2=("...", 3, 3), agree=("distance",))
def homography_from_plane(
    K1: torch.Tensor,
    cam2_from_cam1: torch.Tensor,
    normal: torch.Tensor,
    distance: torch.Tensor | float,
    K2: torch.Tensor | None = None,
) -> torch.Tensor:
    """Homography induced by a plane between two views: ``H = K2 (R + t n^T / d) K1^-1``.

    The plane is ``{X : n . X = d}`` in camera-1 coordinates (``n`` need not be unit; it is
    normalised, and ``d`` is scaled with it), and ``x_cam2 = R x_cam1 + t``.

    Args:
        K1: ``(..., 3, 3)`` intrinsics of view 1 (torchcam3d pixels); ``K2`` defaults to ``K1``.
        cam2_from_cam1: ``(..., 4, 4)`` relative motion.
        normal: ``(..., 3)`` plane normal in camera-1 coordinates.
        distance: plane offset ``d`` (same length unit as ``t``), nonzero.

    Returns:
        ``(..., 3, 3)`` with ``H[2, 2] = 1``.

    Examples:
        >>> K = torch.tensor([[800.0, 0, 500], [0, 800, 500], [0, 0, 1]], dtype=torch.float64)
        >>> T = torch.eye(4, dtype=torch.float64)
        >>> n = torch.tensor([0.0, 0, 1], dtype=torch.float64)
        >>> homography_from_plane(K, T, n, 5.0)[0, 0].item()
        1.0
    """
    check_shape(K1, ("...", 3, 3), "K1")
    check_shape(cam2_from_cam1, ("...", 4, 4), "cam2_from_cam1")
    check_shape(normal, ("...", 3), "normal")
    K2 = K1 if K2 is None else K2
    d = torch.as_tensor(distance, dtype=K1.dtype, device=K1.device)
    nn = normal.norm(dim=-1)
    if bool((nn <= 0).any()) or bool((d == 0).any()):
        raise ValueError("plane normal must be nonzero and the plane distance nonzero")
    n, d = normal / nn.unsqueeze(-1), d / nn
    R, t = cam2_from_cam1[..., :3, :3], cam2_from_cam1[..., :3, 3]
    He = R + t.unsqueeze(-1) * n.unsqueeze(-2) / d[..., None, None]
    return _scale_h(K2 @ He @ torch.linalg.inv(K1))


@dataclass
class HomographyDecomposition:
    """The four motion/plane solutions of a calibrated homography ``K2^-1 H K1 = R + t n^T``.

    Attributes:
        rotations: ``(..., 4, 3, 3)`` candidate ``R`` of ``cam2_from_cam1``.
        translations: ``(..., 4, 3)`` candidate ``t / d`` (translation over plane distance).
        normals: ``(..., 4, 3)`` unit plane normals in camera-1 coordinates.
    """

    rotations: torch.Tensor
    translations: torch.Tensor
    normals: torch.Tensor


@validate_args(H=("...", 3, 3), K1=("...", 3, 3), K2=("...", 3, 3))
def decompose_homography(
    H: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor | None = None
) -> HomographyDecomposition:
    """Decompose a homography into its four (R, t/d, n) solutions.

    Uses the SVD construction of Ma, Soatto, Kosecka & Sastry, "An Invitation to 3-D Vision"
    (2004), section 5.3.3 (the same four solutions as OpenCV's ``decomposeHomographyMat``; two
    of them are physically valid, see :func:`filter_homography_solutions`).  The scale of ``H``
    is fixed by its middle singular value and its sign by ``det > 0``.

    Args:
        H: ``(..., 3, 3)`` homography between pixels of views 1 and 2.
        K1: ``(..., 3, 3)`` intrinsics of view 1; ``K2`` defaults to ``K1``.

    Returns:
        :class:`HomographyDecomposition`.  For a pure rotation (``sigma1 == sigma3``) all four
        solutions equal ``(H, 0, n)`` with an arbitrary ``n``.

    Examples:
        >>> K = torch.eye(3, dtype=torch.float64)
        >>> dec = decompose_homography(torch.eye(3, dtype=torch.float64) * 2, K)
        >>> dec.rotations.shape, float(dec.translations.abs().max())
        (torch.Size([4, 3, 3]), 0.0)
    """
    check_shape(H, ("...", 3, 3), "H")
    check_shape(K1, ("...", 3, 3), "K1")
    check_finite(H, "H")
    K2 = K1 if K2 is None else K2
    Hc = torch.linalg.inv(K2) @ H @ K1
    sv = torch.linalg.svdvals(Hc)
    Hc = Hc / sv[..., 1, None, None]
    Hc = Hc * torch.sign(torch.linalg.det(Hc))[..., None, None]
    evals, V = torch.linalg.eigh(Hc.transpose(-1, -2) @ Hc)  # ascending: s3^2, 1, s1^2
    s3sq, s1sq = evals[..., 0].clamp(max=1.0), evals[..., 2].clamp(min=1.0)
    v1, v2, v3 = V[..., :, 2], V[..., :, 1], V[..., :, 0]
    denom = (s1sq - s3sq).clamp_min(torch.finfo(H.dtype).tiny).sqrt()
    pure_rot = (s1sq - s3sq) <= 1e-12
    a = (1.0 - s3sq).sqrt().unsqueeze(-1)
    b = (s1sq - 1.0).sqrt().unsqueeze(-1)
    u1 = (a * v1 + b * v3) / denom.unsqueeze(-1)
    u2 = (a * v1 - b * v3) / denom.unsqueeze(-1)
    sols = []
    for u in (u1, u2):
        U = torch.stack([v2, u, torch.linalg.cross(v2, u)], -1)
        Hv2, Hu = (Hc @ v2.unsqueeze(-1)).squeeze(-1), (Hc @ u.unsqueeze(-1)).squeeze(-1)
        W = torch.stack([Hv2, Hu, torch.linalg.cross(Hv2, Hu)], -1)
        R = W @ U.transpose(-1, -2)
        nrm = torch.linalg.cross(v2, u)
        t = ((Hc - R) @ nrm.unsqueeze(-1)).squeeze(-1)
        sols.append((R, t, nrm))
    (R1, t1, n1), (R2, t2, n2) = sols
    Rs = torch.stack([R1, R1, R2, R2], -3)
    ts = torch.stack([t1, -t1, t2, -t2], -2)
    ns = torch.stack([n1, -n1, n2, -n2], -2)
    if bool(pure_rot.any()):
        eye_n = torch.zeros_like(ns)
        eye_n[..., 2] = 1
        m = pure_rot[..., None, None]
        Rs = torch.where(m[..., None], Hc.unsqueeze(-3).expand_as(Rs), Rs)
        ts = torch.where(m, torch.zeros_like(ts), ts)
        ns = torch.where(m, eye_n, ns)
    return HomographyDecomposition(Rs, ts, ns)


@validate_args(points1=("N", 2), K1=("...", 3, 3), points2=("N", 2), K2=("...", 3, 3),
               supported=True)
def filter_homography_solutions(
    decomposition: HomographyDecomposition,
    points1: torch.Tensor,
    K1: torch.Tensor,
    points2: torch.Tensor | None = None,
    K2: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mask ``(4,)`` of the solutions for which all plane points are visible in both views.

    As OpenCV's ``filterHomographyDecompByVisibleRefpoints``: solution ``(R, t, n)`` is kept
    when ``n . m1 > 0`` for every normalised point ``m1 = K1^-1 x1`` and, if ``points2`` is
    given, ``(R n) . m2 > 0`` for every ``m2 = K2^-1 x2``.

    Args:
        decomposition: from :func:`decompose_homography`.
        points1: ``(N, 2)`` pixels of the plane points in view 1; ``points2`` likewise in view 2.
        K1, K2: intrinsics (``K2`` defaults to ``K1``).
    """
    m1 = to_homogeneous(points1) @ torch.linalg.inv(K1).transpose(-1, -2)  # (N, 3)
    ok = ((decomposition.normals @ m1.transpose(-1, -2)) > 0).all(-1)
    if points2 is not None:
        K2 = K1 if K2 is None else K2
        m2 = to_homogeneous(points2) @ torch.linalg.inv(K2).transpose(-1, -2)
        n2 = (decomposition.rotations @ decomposition.normals.unsqueeze(-1)).squeeze(-1)  # (4, 3)
        ok = ok & ((n2 @ m2.transpose(-1, -2)) > 0).all(-1)
    return ok


__all__.append("filter_homography_solutions")


@validate_args(image=("B", None, None, None), H=("B", 3, 3), supported=True)
def warp_image(
    image: torch.Tensor,
    H: torch.Tensor,
    *,
    height: int,
    width: int,
    mode: str = "bilinear",
    padding_mode: str = "zeros",
) -> torch.Tensor:
    """Warp ``image (B, C, h, w)`` by ``H (B, 3, 3)`` (source pixels -> destination pixels).

    Uses :func:`kornia.geometry.transform.warp_perspective`; ``H`` is in torchcam3d pixels and
    is conjugated by the half-pixel shift into kornia's convention (integer coordinates at pixel
    centres): ``H_kornia = S^-1 H S`` with ``S = [[1, 0, .5], [0, 1, .5], [0, 0, 1]]``.

    Returns:
        ``(B, C, height, width)``.

    Examples:
        >>> img = torch.rand(1, 1, 8, 8, dtype=torch.float64)
        >>> out = warp_image(img, torch.eye(3, dtype=torch.float64)[None], height=8, width=8)
        >>> bool(torch.allclose(out, img))
        True
    """
    from kornia.geometry.transform import warp_perspective

    S = torch.eye(3, dtype=H.dtype, device=H.device)
    S[0, 2] = S[1, 2] = 0.5
    Hk = torch.linalg.inv(S) @ H @ S
    return warp_perspective(
        image,
        Hk,
        (int(height), int(width)),
        mode=mode,
        padding_mode=padding_mode,
        align_corners=True,
    )
