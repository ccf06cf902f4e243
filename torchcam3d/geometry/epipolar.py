"""Two-view epipolar geometry: fundamental matrices (7-point, 8-point, robust, refined),
epipolar distances and lines, and the conversions between F, E and cameras.  Essential-matrix
estimation, its decomposition and ``recover_pose`` are in :mod:`.essential` (also reachable
from this module under their old names).

Conventions: ``x2^T F x1 = 0`` for corresponding torchcam3d pixels ``x1`` (image 1) and ``x2``
(image 2), homogeneous; ``E = [t]_x R`` with ``cam2_from_cam1 = [R | t]`` and
``F = K2^-T E K1^-1``.  Matrices from point data are scaled to unit Frobenius norm (OpenCV
scales ``F[2, 2] = 1`` instead; compare up to scale).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from .._checks import check_shape, validate_args
from ..lie import so3_hat
from ..optim import LMConfig, levenberg_marquardt
from ._common import (
    ROBUST_METHODS,
    check_correspondences,
    hartley_normalisation,
    ransac,
    refine_on_host,
    rodrigues_host,
    single_threaded,
    to_homogeneous,
    without_autograd,
)

__all__ = [
    "FundamentalResult",
    "fundamental_8point",
    "fundamental_7point",
    "find_fundamental",
    "fundamental_from_cameras",
    "essential_from_cameras",
    "essential_from_fundamental",
    "fundamental_from_essential",
    "epipolar_lines",
    "epidist",
    "sampson_distance",
    "symmetric_epipolar_distance",
    "epipoles",
]


def _unit(F: torch.Tensor) -> torch.Tensor:
    return F / F.flatten(-2).norm(dim=-1)[..., None, None]


def _apply(T: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return x @ T[..., :2, :2].transpose(-1, -2) + T[..., :2, 2].unsqueeze(-2)


def _design(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """Rows ``kron(x2, x1)`` of the epipolar constraint ``(..., N, 9)``."""
    h1, h2 = to_homogeneous(x1), to_homogeneous(x2)
    return (h2.unsqueeze(-1) * h1.unsqueeze(-2)).flatten(-2)


def _rank2(F: torch.Tensor) -> torch.Tensor:
    U, s, Vh = torch.linalg.svd(F)
    s = torch.cat([s[..., :2], torch.zeros_like(s[..., 2:])], -1)
    return U @ torch.diag_embed(s) @ Vh


def _null_vector(A: torch.Tensor) -> torch.Tensor:
    if A.shape[-2] < A.shape[-1]:
        pad = torch.zeros(
            *A.shape[:-2], A.shape[-1] - A.shape[-2], A.shape[-1], dtype=A.dtype, device=A.device
        )
        A = torch.cat([A, pad], -2)
    return torch.linalg.svd(A, full_matrices=False).Vh[..., -1, :]


def _eight_point_fast(x1n: torch.Tensor, x2n: torch.Tensor, T1: torch.Tensor,
                      T2: torch.Tensor, reweight: int = 1) -> torch.Tensor:
    """The 8-point fit of RANSAC's local optimisation: already normalised points ``(M, 2)``
    (similarities ``T1``, ``T2``), the null vector from the eigenvectors of the ``(9, 9)``
    normal matrix, then ``reweight`` refits with the rows weighted by the inverse Sampson
    denominators of the previous fit (iteratively reweighted least squares towards the
    Sampson distance), rank 2 by one 3x3 SVD; no input checks.  Unit Frobenius norm."""
    h1, h2 = to_homogeneous(x1n), to_homogeneous(x2n)
    A = (h2.unsqueeze(-1) * h1.unsqueeze(-2)).flatten(-2)  # (M, 9)
    f = torch.linalg.eigh(A.T @ A).eigenvectors[:, 0]
    for _ in range(reweight):
        Fm = f.reshape(3, 3)
        Fx1, Ftx2 = h1 @ Fm[:2].T, h2 @ Fm[:, :2]
        Aw = A * (Fx1.square().sum(-1) + Ftx2.square().sum(-1)).rsqrt().unsqueeze(-1)
        f = torch.linalg.eigh(Aw.T @ Aw).eigenvectors[:, 0]
    U, s, Vh = torch.linalg.svd(f.reshape(3, 3))
    return _unit(T2.T @ ((U[:, :2] * s[:2]) @ Vh[:2]) @ T1)


def fundamental_8point(points1: torch.Tensor, points2: torch.Tensor) -> torch.Tensor:
    """Normalised 8-point algorithm with rank-2 enforcement (Hartley 1997).

    Args:
        points1, points2: ``(..., N, 2)`` corresponding pixels, ``N >= 8``.

    Returns:
        ``(..., 3, 3)`` rank-2 fundamental matrix of unit Frobenius norm; differentiable.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> X = torch.rand(12, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 4.0])
        >>> x1 = X[:, :2] / X[:, 2:]
        >>> X2 = X + torch.tensor([0.5, 0.0, 0.0])
        >>> x2 = X2[:, :2] / X2[:, 2:]
        >>> F = fundamental_8point(x1, x2)
        >>> bool(sampson_distance(F, x1, x2).abs().max() < 1e-9)
        True
    """
    check_correspondences(points1, points2, 8)
    T1, T2 = hartley_normalisation(points1), hartley_normalisation(points2)
    f = _null_vector(_design(_apply(T1, points1), _apply(T2, points2)))
    Fn = _rank2(f.unflatten(-1, (3, 3)))
    return _unit(T2.transpose(-1, -2) @ Fn @ T1)


def _cubic_real_roots(c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Real roots of ``c0 l^3 + c1 l^2 + c2 l + c3`` (rows of ``c (K, 4)``) -> (K, 3), mask."""
    lead = c[:, 0:1]
    ok_lead = lead.abs() > 1e-12 * c.abs().amax(-1, keepdim=True)
    safe = torch.where(ok_lead, lead, torch.ones_like(lead))
    a = c[:, 1:] / safe  # monic coefficients
    K = c.shape[0]
    comp = torch.zeros(K, 3, 3, dtype=c.dtype, device=c.device)
    comp[:, 0, :] = -a
    comp[:, 1, 0] = 1
    comp[:, 2, 1] = 1
    roots = torch.linalg.eigvals(comp)
    real = roots.imag.abs() <= 1e-8 * (1 + roots.real.abs())
    return roots.real, real & ok_lead


def _null_space_7x9(A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two vectors spanning the null space of each ``(K, 7, 9)`` system, as ``(K, 3, 3)`` each.

    Solves ``A[:, :7] X = -A[:, 7:]`` by batched LU (``f = [X; I]``), much cheaper than
    batched SVDs; samples whose leading 7x7 block is singular (rare on Hartley-normalised
    points) fall back to the SVD.
    """
    X, info = torch.linalg.solve_ex(A[..., :7], -A[..., 7:])  # (K, 7, 2)
    eye = torch.eye(2, dtype=A.dtype, device=A.device).expand(A.shape[:-2] + (2, 2))
    N = torch.cat([X, eye], -2)  # (K, 9, 2)
    bad = (info != 0) | ~torch.isfinite(N).flatten(-2).all(-1)
    if bool(bad.any()):
        Vh = torch.linalg.svd(torch.cat([A[bad], torch.zeros_like(A[bad][:, :2])], -2)).Vh
        N = N.clone()
        N[bad] = Vh[:, -2:].transpose(-1, -2)
    return N[..., 0].unflatten(-1, (3, 3)), N[..., 1].unflatten(-1, (3, 3))


def fundamental_7point(
    points1: torch.Tensor, points2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Seven-point algorithm: up to three fundamental matrices per sample.

    Args:
        points1, points2: ``(K, 7, 2)`` (or ``(7, 2)``) pixel correspondences.

    Returns:
        ``F (K, 3, 3, 3)`` (three candidates per sample, unit Frobenius norm) and a ``(K, 3)``
        mask of the real solutions.
    """
    squeeze = points1.dim() == 2
    if squeeze:
        points1, points2 = points1[None], points2[None]
    check_correspondences(points1, points2, 7, check_collinear=False)
    T1, T2 = hartley_normalisation(points1), hartley_normalisation(points2)
    Fs, real = _seven_point(_apply(T1, points1), _apply(T2, points2))
    Fs = _unit(T2.transpose(-1, -2)[:, None] @ Fs @ T1[:, None])
    if squeeze:
        return Fs[0], real[0]
    return Fs, real


def _seven_point(x1: torch.Tensor, x2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`fundamental_7point` on normalised points ``(K, 7, 2)``, no checks: ``(K, 3, 3,
    3)`` candidates in the normalised coordinates (not scaled) and the ``(K, 3)`` real mask."""
    A = _design(x1, x2)  # (K, 7, 9)
    F1, F2 = _null_space_7x9(A)
    # det(l F1 + (1 - l) F2) = c0 l^3 + c1 l^2 + c2 l + c3: fit by four evaluations (exact)
    ls = torch.tensor([0.0, 1.0, -1.0, 2.0], dtype=A.dtype, device=A.device)
    dets = torch.linalg.det(
        ls[:, None, None, None] * F1 + (1 - ls)[:, None, None, None] * F2
    ).T  # (K, 4)
    V = torch.stack([ls**3, ls**2, ls, torch.ones_like(ls)], -1)  # (4, 4)
    coeffs = torch.linalg.solve(V, dets.T).T  # (K, 4)
    roots, real = _cubic_real_roots(coeffs)
    Fs = (
        roots[..., None, None] * F1[:, None] + (1 - roots)[..., None, None] * F2[:, None]
    )  # (K, 3, 3, 3)
    return Fs, real


@validate_args(F=("...", 3, 3), points1=("...", "N", 2), points2=("...", "N", 2), floating=True)
def sampson_distance(F: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor) -> torch.Tensor:
    """Signed Sampson distance (pixels), first-order geometric error of ``x2^T F x1 = 0``.

    ``F (..., 3, 3)`` broadcasts against ``points (N, 2)``; returns ``(..., N)``.  Square it for
    the usual squared Sampson error (Hartley & Zisserman eq. 11.9).
    """
    check_shape(points1, ("N", 2), "points1")
    check_shape(points2, ("N", 2), "points2")
    num, n2, n1 = _epipolar_terms(F, points1, points2)
    return num / (n1 + n2).sqrt()


@validate_args(F=("...", 3, 3), points1=("...", "N", 2), points2=("...", "N", 2), floating=True)
def symmetric_epipolar_distance(
    F: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor
) -> torch.Tensor:
    """Squared symmetric epipolar distance ``d(x2, F x1)^2 + d(x1, F^T x2)^2`` (pixels^2)."""
    h1, h2 = to_homogeneous(points1), to_homogeneous(points2)
    Fx1 = h1 @ F.transpose(-1, -2)
    Ftx2 = h2 @ F
    num = (h2 * Fx1).sum(-1) ** 2
    return num / (Fx1[..., 0] ** 2 + Fx1[..., 1] ** 2) + num / (
        Ftx2[..., 0] ** 2 + Ftx2[..., 1] ** 2
    )


def _epipolar_terms(F, points1, points2):
    """Elementwise pieces of ``x2^T F x1``: ``num, |(F x1)_ab|^2, |(F^T x2)_ab|^2`` ``(..., N)``.

    ``F (..., 3, 3)`` broadcasts against ``points (N, 2)``; written out per component because
    reductions over a size-3 last dimension are slow on CPU.
    """
    f = F.flatten(-2).unsqueeze(-2)  # (..., 1, 9)
    x1, y1, x2, y2 = points1[:, 0], points1[:, 1], points2[:, 0], points2[:, 1]
    a2 = f[..., 0] * x1 + f[..., 1] * y1 + f[..., 2]
    b2 = f[..., 3] * x1 + f[..., 4] * y1 + f[..., 5]
    c2 = f[..., 6] * x1 + f[..., 7] * y1 + f[..., 8]
    a1 = f[..., 0] * x2 + f[..., 3] * y2 + f[..., 6]
    b1 = f[..., 1] * x2 + f[..., 4] * y2 + f[..., 7]
    num = x2 * a2 + y2 * b2 + c2
    return num, a2 * a2 + b2 * b2, a1 * a1 + b1 * b1


def _sampson2_cols(F, hom1, hom2):
    """Squared Sampson distances ``(K, N)`` of ``F (K, 3, 3)`` for homogeneous points given as
    columns ``hom1, hom2 (3, N)`` (last row ones).  Two batched matmuls, then per-component
    passes on ``(K, N)`` (reductions over a size-3 dimension are slow on CPU)."""
    Fx1 = F @ hom1  # (K, 3, N): epipolar lines in image 2
    Ftx2 = F[:, :, :2].transpose(-1, -2) @ hom2  # (K, 2, N): line normals in image 1
    a, b = Fx1[:, 0], Fx1[:, 1]
    num = torch.addcmul(torch.addcmul(Fx1[:, 2], a, hom2[0]), b, hom2[1])
    den = torch.addcmul(torch.addcmul(a * a, b, b), Ftx2[:, 0], Ftx2[:, 0])
    den.addcmul_(Ftx2[:, 1], Ftx2[:, 1])
    return num.square_().div_(den)


@validate_args(F=("...", 3, 3), points=("...", 2))
def epipolar_lines(F: torch.Tensor, points: torch.Tensor, *, image: int = 1) -> torch.Tensor:
    """Epipolar lines ``(..., N, 3)`` (a, b, c) with ``a u + b v + c = 0``, ``a^2 + b^2 = 1``.

    Args:
        F: ``(..., 3, 3)``.
        points: ``(..., N, 2)`` pixels in image ``image``.
        image: 1: points of image 1, lines ``F x1`` in image 2; 2: points of image 2, lines
            ``F^T x2`` in image 1.
    """
    check_shape(F, ("...", 3, 3), "F")
    check_shape(points, ("...", 2), "points")
    if image not in (1, 2):
        raise ValueError(f"image must be 1 or 2, got {image}")
    M = F if image == 1 else F.transpose(-1, -2)
    lines = to_homogeneous(points) @ M.transpose(-1, -2)
    return lines / lines[..., :2].norm(dim=-1, keepdim=True)


@validate_args(F=(3, 3), points1=("N", 2), points2=("M", 2), floating=True)
def epidist(F: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor) -> torch.Tensor:
    """Distance matrix ``D (N, M)``: ``D[i, j]`` is the distance (pixels) of ``points2[j]`` from
    the epipolar line of ``points1[i]`` (machinevisiontoolbox's ``epidist``)."""
    check_shape(points1, ("N", 2), "points1")
    check_shape(points2, ("M", 2), "points2")
    lines = epipolar_lines(F, points1)  # (N, 3)
    return (lines @ to_homogeneous(points2).T).abs()


@validate_args(F=("...", 3, 3), supported=True)
def epipoles(F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Epipoles ``(e1, e2)``, homogeneous ``(..., 3)`` with ``F e1 = 0`` and ``F^T e2 = 0``."""
    U, _, Vh = torch.linalg.svd(F)
    return Vh[..., -1, :], U[..., :, -1]


@validate_args(cam1_from_world=("...", 4, 4), cam2_from_world=("...", 4, 4))
def essential_from_cameras(
    cam1_from_world: torch.Tensor, cam2_from_world: torch.Tensor
) -> torch.Tensor:
    """``E = [t]_x R`` of ``cam2_from_cam1 = cam2_from_world @ inverse(cam1_from_world)``."""
    check_shape(cam1_from_world, ("...", 4, 4), "cam1_from_world")
    check_shape(cam2_from_world, ("...", 4, 4), "cam2_from_world")
    T = cam2_from_world @ torch.linalg.inv(cam1_from_world)
    return so3_hat(T[..., :3, 3]) @ T[..., :3, :3]


@validate_args(K1=("...", 3, 3), cam1_from_world=("...", 4, 4), K2=("...", 3, 3),
               cam2_from_world=("...", 4, 4))
def fundamental_from_cameras(
    K1: torch.Tensor, cam1_from_world: torch.Tensor, K2: torch.Tensor, cam2_from_world: torch.Tensor
) -> torch.Tensor:
    """``F = K2^-T [t]_x R K1^-1`` (not normalised: the scale follows ``t``).

    Examples:
        >>> K = torch.eye(3, dtype=torch.float64)
        >>> T2 = torch.eye(4, dtype=torch.float64); T2[0, 3] = -1.0
        >>> F = fundamental_from_cameras(K, torch.eye(4, dtype=torch.float64), K, T2)
        >>> F[1:, 1:].tolist()
        [[0.0, 1.0], [-1.0, 0.0]]
    """
    E = essential_from_cameras(cam1_from_world, cam2_from_world)
    return torch.linalg.inv(K2).transpose(-1, -2) @ E @ torch.linalg.inv(K1)


@validate_args(F=("...", 3, 3), K1=("...", 3, 3), K2=("...", 3, 3))
def essential_from_fundamental(
    F: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor | None = None
) -> torch.Tensor:
    """``E = K2^T F K1``."""
    K2 = K1 if K2 is None else K2
    return K2.transpose(-1, -2) @ F @ K1


@validate_args(E=("...", 3, 3), K1=("...", 3, 3), K2=("...", 3, 3))
def fundamental_from_essential(
    E: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor | None = None
) -> torch.Tensor:
    """``F = K2^-T E K1^-1``."""
    K2 = K1 if K2 is None else K2
    return torch.linalg.inv(K2).transpose(-1, -2) @ E @ torch.linalg.inv(K1)


@dataclass
class FundamentalResult:
    """Result of :func:`find_fundamental`.

    Attributes:
        F: ``(3, 3)`` rank-2, unit Frobenius norm.
        inliers: ``(N,)`` bool.
        errors: ``(N,)`` absolute Sampson distances, pixels.
        rms: RMS Sampson distance over the inliers, pixels.
        iterations: hypotheses drawn (0 for the direct methods).
    """

    F: torch.Tensor
    inliers: torch.Tensor
    errors: torch.Tensor
    rms: torch.Tensor
    iterations: int = 0


def _svd_so3(F: torch.Tensor):
    U, s, Vh = torch.linalg.svd(F)
    V = Vh.transpose(-1, -2)
    U = torch.cat([U[..., :2], U[..., 2:] * torch.sign(torch.linalg.det(U))[..., None, None]], -1)
    V = torch.cat([V[..., :2], V[..., 2:] * torch.sign(torch.linalg.det(V))[..., None, None]], -1)
    return U, s, V


def _sampson_and_jacobian(F: torch.Tensor, points1: torch.Tensor, points2: torch.Tensor):
    """Signed Sampson distances ``(N,)`` and their derivative w.r.t. the entries of F ``(N, 9)``."""
    h1, h2 = to_homogeneous(points1), to_homogeneous(points2)
    Fx1, Ftx2 = h1 @ F.T, h2 @ F  # (N, 3)
    num = (h2 * Fx1).sum(-1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    sq = den.sqrt()
    dnum = h2.unsqueeze(-1) * h1.unsqueeze(-2)  # (N, 3, 3): x2_i x1_j
    a = torch.cat([Fx1[:, :2], torch.zeros_like(Fx1[:, 2:])], -1)  # (Fx1)_i for i < 2
    b = torch.cat([Ftx2[:, :2], torch.zeros_like(Ftx2[:, 2:])], -1)  # (F^T x2)_j for j < 2
    dden = 2 * (a.unsqueeze(-1) * h1.unsqueeze(-2) + h2.unsqueeze(-1) * b.unsqueeze(-2))
    J = dnum / sq[:, None, None] - 0.5 * (num / (sq * den))[:, None, None] * dden
    return num / sq, J.flatten(-2)


def _tangent_map(U, V, Fm, G, e1):
    """``d F / d (a, r, b)`` ``(9, 7)`` of ``F = U diag(1, r, 0) V^T`` under the left updates
    ``U <- exp(a) U``, ``V <- exp(b) V`` (``dF = [a]_x F - F [b]_x``) and ``r <- r + dr``;
    ``G`` the generators ``[e_k]_x``, ``e1 = diag(0, 1, 0)``."""
    return torch.cat(
        [(G @ Fm).flatten(-2).T, (U @ e1 @ V.T).reshape(9, 1), -(Fm @ G).flatten(-2).T], -1
    )


def _generators(dtype, device):
    return so3_hat(torch.eye(3, dtype=dtype, device=device))  # (3, 3, 3): [e_k]_x


_TAU = 1e-8
_LO_STEPS = 30
_LO_ON = "sample"


def _gauss_newton_fundamental(F, points1, points2, max_iterations, ftol=1e-10):
    """The minimisation of :func:`_refine_fundamental` on the library's Levenberg-Marquardt
    loop (:func:`~torchcam3d.geometry._common.refine_on_host`; values only): ``J^T J`` and ``J^T r``
    from one ``(10, 10)`` Gram matrix of the Sampson distances' ``(N, 9)`` entry Jacobian and
    the residuals, mapped to the seven manifold parameters by a ``(9, 7)`` matrix; the
    rotation updates are evaluated on the host.  Returns ``(U, r, V)``."""
    with torch.no_grad():
        dt, dev = F.dtype, F.device
        G = _generators(dt, dev)
        e1 = torch.diag(torch.tensor([0.0, 1.0, 0.0], dtype=dt, device=dev))
        U, s, V = _svd_so3(F)
        r = float(s[1] / s[0])

        def evaluate(U, r, V):
            Fm = (U * torch.tensor([1.0, r, 0.0], dtype=dt, device=dev)) @ V.T
            e, JF = _sampson_and_jacobian(Fm, points1, points2)
            return Fm, e, JF, 0.5 * float(e @ e)

        Fm, e, JF, cost = evaluate(U, r, V)

        def linearize(state):
            U, _, V, Fm, e, JF = state
            P = _tangent_map(U, V, Fm, G, e1)
            Je = torch.cat([JF, e.unsqueeze(-1)], -1)
            M = Je.T @ Je
            return P.T @ M[:9, :9] @ P, P.T @ M[:9, 9]  # J^T J, J^T r

        def retract(state, d, _):
            U, r, V = state[:3]
            E = torch.tensor([rodrigues_host(d[:3]), rodrigues_host(d[4:])], dtype=dt, device=dev)
            U1, r1, V1 = E[0] @ U, r + d[3], E[1] @ V
            *rest, cost1 = evaluate(U1, r1, V1)
            return (U1, r1, V1, *rest), cost1

        (U, r, V, *_), _ = refine_on_host((U, r, V, Fm, e, JF), cost, linearize, retract,
                                          max_iterations, ftol, tau=_TAU)
        return U, r, V


def _common_scale_normalisation(points1, points2):
    """Similarities ``T1, T2`` moving each point set to zero mean with one scale for both
    (mean distance sqrt(2) over both sets).  Translations leave the Sampson distance unchanged
    and a common scale multiplies it by that scale, so the Sampson optimum maps to itself; in
    these coordinates the rank-2 parametrisation ``U diag(1, r, 0) V^T`` is well conditioned
    (in pixels ``r`` is ~1e-4)."""
    c1, c2 = points1.mean(0), points2.mean(0)
    d = 0.5 * ((points1 - c1).norm(dim=-1).mean() + (points2 - c2).norm(dim=-1).mean())
    s = 2.0**0.5 / d.clamp_min(torch.finfo(points1.dtype).tiny)
    eye = torch.eye(3, dtype=points1.dtype, device=points1.device)
    T1, T2 = eye * s, eye * s
    T1[2, 2] = T2[2, 2] = 1.0
    T1[:2, 2], T2[:2, 2] = -s * c1, -s * c2
    return T1, T2


def _refine_fundamental(F, points1, points2, iters=30):
    """Least squares on the Sampson distance over the rank-2 manifold
    ``F = U diag(1, s, 0) V^T``: :func:`_gauss_newton_fundamental` in the coordinates of
    :func:`_common_scale_normalisation`, then the implicit-function gradients of
    :func:`_refine_fundamental_lm` when a gradient is recorded."""
    p1, p2 = points1.detach(), points2.detach()
    T1, T2 = _common_scale_normalisation(p1, p2)
    Fn = _unit(torch.linalg.solve(T2.T, torch.linalg.solve(T1.T, F.detach().T).T))
    U, r, V = _gauss_newton_fundamental(Fn, _apply(T1, p1), _apply(T2, p2), iters)
    Fn = (U * torch.tensor([1.0, r, 0.0], dtype=U.dtype, device=U.device)) @ V.T
    F1 = _unit(T2.T @ Fn @ T1)
    if torch.is_grad_enabled() and any(a.requires_grad for a in (F, points1, points2)):
        return _refine_fundamental_lm(F1, points1, points2, 0)
    return F1


def _refine_fundamental_lm(F, points1, points2, iters=30):
    """LM on the Sampson distance over the rank-2 manifold ``F = U diag(1, s, 0) V^T``.

    Left updates ``U <- exp(a) U``, ``V <- exp(b) V`` give ``dF = [a]_x F - F [b]_x``.
    """
    U, s, V = _svd_so3(F)
    ratio = (s[1] / s[0]).reshape(1, 1)
    G = _generators(F.dtype, F.device)
    e1 = torch.diag(torch.tensor([0.0, 1.0, 0.0], dtype=F.dtype, device=F.device))

    def build(U_, r_, V_):
        z = torch.zeros_like(r_[:, 0])
        D = torch.diag_embed(torch.stack([torch.ones_like(z), r_[:, 0], z], -1))
        return U_ @ D @ V_.transpose(-1, -2)

    def residual(U_, r_, V_):
        return sampson_distance(build(U_, r_, V_), points1, points2)

    def jacobian(U_, r_, V_):
        Fm = build(U_, r_, V_)[0]
        _, JF = _sampson_and_jacobian(Fm, points1, points2)  # (N, 9)
        J = (JF @ _tangent_map(U_[0], V_[0], Fm, G, e1))[None]  # (1, N, 7)
        return [J[..., :3], J[..., 3:4], J[..., 4:]]

    res = levenberg_marquardt(
        residual,
        [U[None], ratio, V[None]],
        manifolds=["so3", "euclidean", "so3"],
        jacobian_fn=jacobian,
        config=LMConfig(max_iterations=iters, ftol=1e-10),
    )
    return _unit(build(*res.params)[0])


@single_threaded
@without_autograd
def find_fundamental(
    points1: torch.Tensor,
    points2: torch.Tensor,
    *,
    method: Literal["8point", "7point", "ransac", "lmeds"] = "8point",
    threshold: float = 3.0,
    confidence: float = 0.99,
    max_iterations: int = 2000,
    refine: bool = True,
    generator: torch.Generator | None = None,
) -> FundamentalResult:
    """Estimate the fundamental matrix ``x2^T F x1 = 0``.

    Args:
        points1, points2: ``(N, 2)`` corresponding pixels.
        method: "8point" (normalised, N >= 8), "7point" (exactly 7 points: the real solution
            with the smallest Sampson error), "ransac" / "lmeds" (7-point hypotheses; inliers
            by the Sampson distance, as COLMAP; RANSAC scores hypotheses by the truncated
            quadratic cost ``sum min(d^2, threshold^2)`` (MSAC) and refits each new best one
            by the 8-point algorithm on its inliers (LO-RANSAC)).
        threshold: RANSAC threshold on the Sampson distance, pixels.
        refine: after the linear estimate on the (inlier) points, minimise the Sampson
            distance with LM on the rank-2 manifold; robust methods then re-select the
            inliers at the refined matrix and refine again while the set changes and the
            truncated cost decreases (at most three times).

    Returns:
        :class:`FundamentalResult`.

    Raises:
        ValueError: too few points, non-finite or collinear input, unknown method.
    """
    methods = ("8point", "7point") + ROBUST_METHODS
    if method not in methods:
        raise ValueError(f"method must be one of {methods}, got {method!r}")
    n = check_correspondences(points1, points2, 7 if method == "7point" else 8, batched=False)
    iters = 0
    if method == "7point":
        if n != 7:
            raise ValueError(f"method='7point' needs exactly 7 correspondences, got {n}")
        Fs, real = fundamental_7point(points1, points2)
        err = (sampson_distance(Fs, points1, points2) ** 2).sum(-1)
        err = torch.where(real, err, torch.full_like(err, float("inf")))
        F = Fs[int(err.argmin())]
        inl = torch.ones(n, dtype=torch.bool, device=points1.device)
    elif method == "8point":
        F = fundamental_8point(points1, points2)
        inl = torch.ones(n, dtype=torch.bool, device=points1.device)
        if refine:
            F = _refine_fundamental(F, points1, points2)
    else:
        F, inl, iters = _robust_fundamental(
            points1, points2, method, threshold, confidence, max_iterations, generator, refine
        )
    err = sampson_distance(F, points1, points2).abs()
    return FundamentalResult(F, inl, err, err[inl].pow(2).mean().sqrt(), iters)


def _robust_fundamental(
    points1, points2, method, threshold, confidence, max_iterations, generator, refine
):
    n = points1.shape[0]

    T1, T2 = hartley_normalisation(points1), hartley_normalisation(points2)
    x1n, x2n = _apply(T1, points1), _apply(T2, points2)

    def solver(idx):  # 7-point samples of the (globally) normalised points, no input checks
        idx = idx.to(points1.device)
        Fs, real = _seven_point(x1n[idx], x2n[idx])
        Fs = _unit(T2.T @ Fs.flatten(0, 1) @ T1)
        return Fs, real.flatten() & torch.isfinite(Fs).flatten(1).all(-1)

    hom1 = to_homogeneous(points1).T.contiguous()  # (3, N)
    hom2 = to_homogeneous(points2).T.contiguous()

    def errors(Fs, sel=None):
        if sel is None:
            return _sampson2_cols(Fs, hom1, hom2)
        return _sampson2_cols(Fs, hom1[:, sel], hom2[:, sel])

    def local_fit(mask):
        return _eight_point_fast(x1n[mask], x2n[mask], T1, T2)

    with torch.no_grad():
        out = ransac(
            solver,
            errors,
            n,
            7,
            method=method,
            threshold=threshold,
            confidence=confidence,
            max_iterations=max_iterations,
            generator=generator,
            local_fit=local_fit,
            min_inliers=8,
            score="msac",
            local_steps=_LO_STEPS,
            local_on=_LO_ON,
            chunk=128,  # 7-point RANSAC needs ~10^3 samples at 50 % outliers: fewer, larger chunks
        )
    inl = out.inliers
    thr2 = float(threshold) ** 2 if method == "ransac" else float(out.errors[inl].max())
    if int(inl.sum()) < 8:
        raise ValueError("fewer than 8 inliers; no fundamental matrix is supported by the data")
    F = fundamental_8point(points1[inl], points2[inl])
    if refine:
        F, inl = _refine_fundamental_with_reselection(F, points1, points2, hom1, hom2, inl, thr2)
        return F, inl, out.iterations
    with torch.no_grad():
        inl2 = _sampson2_cols(F.detach()[None], hom1, hom2)[0] <= thr2
    if int(inl2.sum()) >= int(inl.sum()):
        inl = inl2
        F = fundamental_8point(points1[inl], points2[inl])
    return F, inl, out.iterations


def _refine_fundamental_with_reselection(F, points1, points2, hom1, hom2, inl, thr2):
    """Sampson refinement on the inliers, then re-select the inliers (squared Sampson distance
    within ``thr2``) at the refined matrix and refine again while the set changes and the
    truncated cost ``sum min(d^2, thr2)`` over all points (MSAC's) decreases, at most three
    times.  Returns the matrix (with implicit gradients when recorded) and its inliers."""
    with torch.no_grad():
        F1 = _refine_fundamental(F.detach(), points1[inl], points2[inl])
        e1 = _sampson2_cols(F1[None], hom1, hom2)[0]
        c1 = float(e1.clamp(max=thr2).sum())
        for _ in range(3):
            new = e1 <= thr2
            if int(new.sum()) < 8 or torch.equal(new, inl):
                break
            F2 = _refine_fundamental(F1, points1[new], points2[new])
            e2 = _sampson2_cols(F2[None], hom1, hom2)[0]
            c2 = float(e2.clamp(max=thr2).sum())
            if not c2 < c1:
                break
            F1, inl, e1, c1 = F2, new, e2, c2
    if torch.is_grad_enabled() and any(a.requires_grad for a in (F, points1, points2)):
        F1 = _refine_fundamental_lm(F1, points1[inl], points2[inl], 0)
    return F1, inl
