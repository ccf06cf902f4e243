"""Sparse normal equations of bundle adjustment and their Schur complement on the point blocks.

Layout. The *camera side* holds every parameter that is not a point: the poses (6 per camera,
at ``[6 i, 6 i + 6)``) followed by the intrinsics of each group (``q`` per group). Observation
``k`` depends on ``m = 6 + q`` camera-side parameters whose indices are ``cidx[k]`` ``(m,)`` and
on the 3 coordinates of point ``point_index[k]``. Fixed parameters keep their slots; their
Jacobian columns are zero and the solvers return exactly zero for them.

With ``J = [Jc, Jp]`` and residuals ``r`` the damped normal equations are

    [U + lam Dc   W          ] [dc]     [gc]
    [W^T          V + lam Dp ] [dp] = - [gp]

with ``U = Jc^T Jc`` (camera side), ``V = blockdiag(Jp^T Jp)`` (3x3 per point),
``W = Jc^T Jp``. Eliminating the points gives the reduced camera system

    S dc = -gc + W V^-1 gp,   S = U - W V^-1 W^T,    dp = -V^-1 (gp + W^T dc),

which is solved densely (Cholesky) or by conjugate gradients with a block-Jacobi preconditioner
and matrix-free products with ``W`` (Triggs et al. 2000, "Bundle adjustment - a modern
synthesis", section 6.1; Agarwal et al. 2010, "Bundle adjustment in the large").
All products are per-observation batched matrix products followed by ``index_add_``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Linearization", "point_pairs", "solve_damped"]

# Marquardt's scaling of the damping uses diag(J^T J), clamped like Ceres' LM strategy.
_MIN_DIAGONAL = 1e-6
_MAX_DIAGONAL = 1e32


@dataclass
class Linearization:
    """Residuals and Jacobians at the current estimate, plus their point-side reductions.

    Attributes:
        r: ``(M, 2)`` residuals (predicted minus observed, possibly robustified).
        Jc: ``(M, 2, m)`` camera-side Jacobian per observation.
        Jp: ``(M, 2, 3)`` point Jacobian per observation.
        cidx: ``(M, m)`` camera-side parameter indices per observation.
        point_index: ``(M,)``.
        num_camera_params: size ``n`` of the camera side.
        num_points: ``P``.
        free: ``(n,)`` bool, False for fixed camera-side parameters.
    """

    r: torch.Tensor
    Jc: torch.Tensor
    Jp: torch.Tensor
    cidx: torch.Tensor
    point_index: torch.Tensor
    num_camera_params: int
    num_points: int
    free: torch.Tensor

    def __post_init__(self) -> None:
        M, _, m = self.Jc.shape
        Jct = self.Jc.transpose(-1, -2)
        self.W = Jct @ self.Jp  # (M, m, 3)
        self.U_obs = Jct @ self.Jc  # (M, m, m)
        self.V = self._scatter_points((self.Jp.transpose(-1, -2) @ self.Jp).reshape(M, 9))
        self.V = self.V.reshape(-1, 3, 3)
        self.gp = self._scatter_points((self.Jp.transpose(-1, -2) @ self.r.unsqueeze(-1))[..., 0])
        self.gc = self.scatter_cameras((Jct @ self.r.unsqueeze(-1))[..., 0])
        diag_u = self.scatter_cameras(torch.diagonal(self.U_obs, dim1=-2, dim2=-1))
        self.Dc = diag_u.clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)
        self.Dp = torch.diagonal(self.V, dim1=-2, dim2=-1).clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)

    def _scatter_points(self, values: torch.Tensor) -> torch.Tensor:
        out = values.new_zeros(self.num_points, values.shape[-1])
        return out.index_add_(0, self.point_index, values)

    def scatter_cameras(self, values: torch.Tensor) -> torch.Tensor:
        """``(M, m)`` per-observation values -> ``(n,)`` summed into the camera side."""
        out = values.new_zeros(self.num_camera_params)
        out.index_add_(0, self.cidx.reshape(-1), values.reshape(-1))
        return out * self.free

    @property
    def gradient(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(J^T r)`` as camera side ``(n,)`` and points ``(P, 3)``."""
        return self.gc, self.gp

    def linearized_residuals(self, dc: torch.Tensor, dp: torch.Tensor) -> torch.Tensor:
        """``r + Jc dc + Jp dp`` ``(M, 2)``."""
        return (
            self.r
            + (self.Jc @ dc[self.cidx].unsqueeze(-1))[..., 0]
            + (self.Jp @ dp[self.point_index].unsqueeze(-1))[..., 0]
        )


def point_pairs(point_index: torch.Tensor, num_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """All ordered pairs ``(a, b)`` of observations of one point (``a == b`` included).

    Returns:
        ``(a, b)`` long tensors of length ``sum_p count_p ** 2``.

    Example:
        >>> a, b = point_pairs(torch.tensor([0, 1, 0]), 2)
        >>> sorted(zip(a.tolist(), b.tolist()))
        [(0, 0), (0, 2), (1, 1), (2, 0), (2, 2)]
    """
    order = torch.argsort(point_index, stable=True)
    counts = torch.bincount(point_index, minlength=num_points)
    starts = torch.cumsum(counts, 0) - counts
    sorted_points = point_index[order]
    k = counts[sorted_points]  # (M,) observations of each observation's point
    a = torch.repeat_interleave(order, k)
    p_rep = torch.repeat_interleave(sorted_points, k)
    first = torch.cumsum(k, 0) - k
    j = torch.arange(a.numel(), device=a.device) - torch.repeat_interleave(first, k)
    b = order[starts[p_rep] + j]
    return a, b


def _inverse_point_blocks(lin: Linearization, lam: float) -> torch.Tensor | None:
    """``(V + lam Dp)^-1`` ``(P, 3, 3)``; None if a block is not positive definite."""
    Vd = lin.V + torch.diag_embed(lam * lin.Dp)
    L, info = torch.linalg.cholesky_ex(Vd)
    if bool((info != 0).any()):
        return None
    eye = torch.eye(3, dtype=Vd.dtype, device=Vd.device).expand_as(Vd)
    return torch.cholesky_solve(eye, L)


def _dense_reduced_system(lin: Linearization, Y: torch.Tensor, pairs, lam: float) -> torch.Tensor:
    """Dense ``S + lam Dc`` ``(n, n)`` with identity rows for the fixed parameters."""
    n = lin.num_camera_params
    M, m, _ = lin.W.shape
    cidx = lin.cidx
    S = lin.U_obs.new_zeros(n * n)
    flat_obs = (cidx.unsqueeze(-1) * n + cidx.unsqueeze(-2)).reshape(-1)
    S.index_add_(0, flat_obs, lin.U_obs.reshape(-1))
    a, b = pairs
    chunk = max(1, (1 << 22) // (m * m))
    for start in range(0, a.numel(), chunk):
        aa, bb = a[start : start + chunk], b[start : start + chunk]
        blocks = Y[aa] @ lin.W[bb].transpose(-1, -2)  # (chunk, m, m)
        flat = (cidx[aa].unsqueeze(-1) * n + cidx[bb].unsqueeze(-2)).reshape(-1)
        S.index_add_(0, flat, blocks.reshape(-1), alpha=-1)
    S = S.reshape(n, n)
    free = lin.free
    S = S * (free.unsqueeze(0) & free.unsqueeze(1))
    S.diagonal().add_(torch.where(free, lam * lin.Dc, torch.ones_like(lin.Dc)))
    return S


def _block_jacobi(lin: Linearization, Y: torch.Tensor, lam: float, num_cameras: int):
    """Inverse diagonal blocks of ``S + lam Dc``: ``(N, 6, 6)`` poses and ``(G, q, q)`` groups.

    Uses the same-observation terms of ``W V^-1 W^T`` (exact for the pose blocks when a camera
    sees each point once; an approximation for the intrinsics blocks of shared groups).
    """
    m = lin.W.shape[1]
    q = m - 6
    per_obs = lin.U_obs - Y @ lin.W.transpose(-1, -2)  # (M, m, m)
    cam = torch.div(lin.cidx[:, 0], 6, rounding_mode="floor")
    pose = per_obs.new_zeros(num_cameras, 36).index_add_(0, cam, per_obs[:, :6, :6].reshape(-1, 36))
    blocks = [pose.reshape(num_cameras, 6, 6)]
    if q:
        num_groups = (lin.num_camera_params - 6 * num_cameras) // q
        grp = torch.div(lin.cidx[:, 6] - 6 * num_cameras, q, rounding_mode="floor")
        intr = per_obs.new_zeros(num_groups, q * q)
        intr.index_add_(0, grp, per_obs[:, 6:, 6:].reshape(-1, q * q))
        blocks.append(intr.reshape(num_groups, q, q))
    inverses = []
    offset = 0
    for B in blocks:
        k, s, _ = B.shape
        free = lin.free[offset : offset + k * s].reshape(k, s)
        diag = lin.Dc[offset : offset + k * s].reshape(k, s)
        mask = free.unsqueeze(-1) & free.unsqueeze(-2)
        B = B * mask + torch.diag_embed(torch.where(free, lam * diag, torch.ones_like(diag)))
        L, info = torch.linalg.cholesky_ex(B)
        bad = info != 0
        if bool(bad.any()):  # fall back to the diagonal for indefinite blocks
            diag_b = torch.diagonal(B, dim1=-2, dim2=-1).abs().clamp_min(_MIN_DIAGONAL)
            Bd = torch.diag_embed(diag_b)
            L = torch.where(bad[:, None, None], torch.linalg.cholesky(Bd), L)
        eye = torch.eye(s, dtype=B.dtype, device=B.device).expand_as(B)
        inverses.append(torch.cholesky_solve(eye, L))
        offset += k * s
    return inverses


def _apply_block_jacobi(inverses, x: torch.Tensor) -> torch.Tensor:
    parts, offset = [], 0
    for Binv in inverses:
        k, s, _ = Binv.shape
        xi = x[offset : offset + k * s].reshape(k, s, 1)
        parts.append((Binv @ xi).reshape(-1))
        offset += k * s
    return torch.cat(parts)


def _reduced_matvec(lin: Linearization, Vinv: torch.Tensor, lam: float, x: torch.Tensor):
    """``(S + lam Dc) x`` without forming ``S`` (fixed entries of ``x`` are zero)."""
    xo = x[lin.cidx].unsqueeze(-1)  # (M, m, 1)
    Ux = lin.scatter_cameras((lin.U_obs @ xo)[..., 0])
    Wtx = lin.W.new_zeros(lin.num_points, 3)
    Wtx.index_add_(0, lin.point_index, (lin.W.transpose(-1, -2) @ xo)[..., 0])
    z = (Vinv @ Wtx.unsqueeze(-1))[..., 0]  # (P, 3)
    Wz = lin.scatter_cameras((lin.W @ z[lin.point_index].unsqueeze(-1))[..., 0])
    return Ux - Wz + lam * lin.Dc * x


def _pcg(matvec, precond, b: torch.Tensor, tol: float, max_iter: int):
    """Preconditioned conjugate gradients from zero; returns ``(x, iterations)``."""
    x = torch.zeros_like(b)
    r = b.clone()
    z = precond(r)
    p = z.clone()
    rz = torch.dot(r, z)
    b_norm = torch.linalg.vector_norm(b)
    if float(b_norm) == 0.0:
        return x, 0
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        Ap = matvec(p)
        pAp = torch.dot(p, Ap)
        if not float(pAp) > 0.0:
            break
        alpha = rz / pAp
        x = x + alpha * p
        r = r - alpha * Ap
        if float(torch.linalg.vector_norm(r)) <= tol * float(b_norm):
            break
        z = precond(r)
        rz_new = torch.dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, it


def solve_damped(
    lin: Linearization,
    lam: float,
    *,
    num_cameras: int,
    solver: str,
    pairs: tuple[torch.Tensor, torch.Tensor] | None,
    cg_tolerance: float,
    cg_max_iterations: int,
):
    """Solve the damped normal equations by the Schur complement on the point blocks.

    Args:
        lin: the linearisation.
        lam: damping ``lambda`` (Marquardt scaling by the clamped diagonal).
        num_cameras: ``N`` (the pose blocks come first on the camera side).
        solver: ``"dense"`` (Cholesky of ``S``) or ``"cg"`` (block-Jacobi PCG).
        pairs: :func:`point_pairs` of the observations (dense solver only).
        cg_tolerance: relative residual at which PCG stops.
        cg_max_iterations: PCG iteration cap.

    Returns:
        ``(dc (n,), dp (P, 3), cg_iterations)``, or None when the damped system is not
        positive definite (the caller then increases the damping).
    """
    Vinv = _inverse_point_blocks(lin, lam)
    if Vinv is None:
        return None
    Vinv_obs = Vinv[lin.point_index]  # (M, 3, 3)
    Y = lin.W @ Vinv_obs  # (M, m, 3) = W V^-1 per observation
    rhs = -lin.gc + lin.scatter_cameras((Y @ lin.gp[lin.point_index].unsqueeze(-1))[..., 0])
    cg_iterations = 0
    if solver == "dense":
        S = _dense_reduced_system(lin, Y, pairs, lam)
        L, info = torch.linalg.cholesky_ex(S)
        if int(info) != 0:
            return None
        dc = torch.cholesky_solve(rhs.unsqueeze(-1), L)[..., 0]
    else:
        inverses = _block_jacobi(lin, Y, lam, num_cameras)
        dc, cg_iterations = _pcg(
            lambda v: _reduced_matvec(lin, Vinv, lam, v) * lin.free,
            lambda v: _apply_block_jacobi(inverses, v) * lin.free,
            rhs,
            cg_tolerance,
            cg_max_iterations,
        )
    dc = dc * lin.free
    Wtdc = lin.W.new_zeros(lin.num_points, 3)
    Wt_dc = (lin.W.transpose(-1, -2) @ dc[lin.cidx].unsqueeze(-1))[..., 0]  # (M, 3)
    Wtdc.index_add_(0, lin.point_index, Wt_dc)
    dp = -(Vinv @ (lin.gp + Wtdc).unsqueeze(-1))[..., 0]
    return dc, dp, cg_iterations
