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
from functools import cached_property

import torch

__all__ = ["DensePlan", "Linearization", "small_matmul", "small_matvec", "solve_damped"]

def small_matmul(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for batches of tiny matrices ``(..., i, k) @ (..., k, j)``, as a sum of ``k``
    outer products (much faster than ``bmm`` on CPU for ``k <= 3`` and tiny ``i``, ``j``).

    Example:
        >>> A, B = torch.randn(5, 4, 2), torch.randn(5, 2, 3)
        >>> torch.allclose(small_matmul(A, B), A @ B, atol=1e-6)
        True
    """
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out = out.addcmul_(A[..., :, k, None], B[..., None, k, :])
    return out


def small_matvec(A: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``(A @ x[..., None])[..., 0]`` for batches of tiny matrices ``(..., i, k)``, ``(..., k)``.

    A sum of ``k`` scaled columns for ``k <= 3``, ``bmm`` otherwise (both beat a broadcast
    product followed by a reduction over a tiny axis on CPU).

    Example:
        >>> A, x = torch.randn(5, 2, 9), torch.randn(5, 9)
        >>> torch.allclose(small_matvec(A, x), (A @ x[..., None])[..., 0], atol=1e-6)
        True
    """
    k = A.shape[-1]
    if k > 3:
        return torch.bmm(A.reshape(-1, A.shape[-2], k), x.reshape(-1, k, 1)).reshape(
            A.shape[:-1]
        )
    out = A[..., :, 0] * x[..., 0:1]
    for j in range(1, k):
        out = out.addcmul_(A[..., :, j], x[..., j : j + 1])
    return out


# Marquardt's scaling of the damping uses diag(J^T J), clamped like Ceres' LM strategy.
_MIN_DIAGONAL = 1e-6
_MAX_DIAGONAL = 1e32


@dataclass
class Linearization:
    """Residuals and Jacobians at the current estimate, plus their point-side reductions.

    Attributes:
        r: ``(M, 2)`` residuals (predicted minus observed, possibly robustified).
        Jc: ``(M, 2, m)`` camera-side Jacobian per observation (columns of fixed parameters
            may be non-zero: every reduction masks them with ``free``).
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
        Jpt = self.Jp.transpose(-1, -2)
        self.W = small_matmul(Jct, self.Jp)  # (M, m, 3)
        self.V = self._scatter_points(small_matmul(Jpt, self.Jp).reshape(M, 9)).reshape(-1, 3, 3)
        self.gp = self._scatter_points(small_matvec(Jpt, self.r))
        self.gc = self.scatter_cameras(small_matvec(Jct, self.r))
        diag_u = self.scatter_cameras(self.Jc[:, 0] ** 2 + self.Jc[:, 1] ** 2)  # diag(U)
        self.Dc = diag_u.clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)
        self.Dp = torch.diagonal(self.V, dim1=-2, dim2=-1).clamp(_MIN_DIAGONAL, _MAX_DIAGONAL)

    @cached_property
    def U_obs(self) -> torch.Tensor:
        """``(M, m, m)`` per-observation ``Jc^T Jc`` (conjugate-gradient path only)."""
        return small_matmul(self.Jc.transpose(-1, -2), self.Jc)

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
            + small_matvec(self.Jc, dc[self.cidx])
            + small_matvec(self.Jp, dp[self.point_index])
        )


def _observation_pairs(point_index: torch.Tensor, num_points: int):
    """All ordered pairs ``(a, b)`` of observations of one point (``a == b`` included)."""
    order = torch.argsort(point_index, stable=True)
    counts = torch.bincount(point_index, minlength=num_points)
    starts = torch.cumsum(counts, 0) - counts
    sorted_points = point_index[order]
    k = counts[sorted_points]  # (M,) track length of each observation's point
    a = torch.repeat_interleave(order, k)
    p_rep = torch.repeat_interleave(sorted_points, k)
    first = torch.cumsum(k, 0) - k
    j = torch.arange(a.numel(), device=a.device) - torch.repeat_interleave(first, k)
    return a, order[starts[p_rep] + j]


class DensePlan:
    """Observation structure for assembling the dense reduced camera system, built once.

    ``S = U - sum_p W_p V_p^-1 W_p^T``: the block of cameras ``(i, j)`` sums, over the points
    both see, ``Y_a W_b^T`` (``Y = W V^-1`` per observation, ``a``, ``b`` the observations of
    one point by ``i`` and ``j``); only ``i <= j`` is computed, ``(j, i)`` is its transpose.
    The observation pairs are sorted by camera pair here, once;
    each camera pair's block is then one matrix product ``(m, 3 L) @ (3 L, m)`` over its ``L``
    pairs, batched over camera pairs with similar ``L`` (padded by at most 25 % with a zero
    observation), so no per-pair ``m x m`` block is ever materialised.

    Example:
        >>> plan = DensePlan(torch.tensor([0, 1, 1, 0]), torch.tensor([0, 0, 1, 1]),
        ...                  torch.tensor([0, 0]), num_points=2, num_cameras=2, num_groups=1,
        ...                  num_intrinsics=0)
        >>> sorted(k for keys, *_ in plan.buckets for k in keys.tolist())  # i <= j only
        [0, 1, 3]
    """

    _CHUNK = 1 << 17  # padded pairs per batched product (bounds the gathered memory)

    def __init__(self, camera_index, point_index, group, *, num_points, num_cameras,
                 num_groups, num_intrinsics):
        N, q = num_cameras, num_intrinsics
        m = 6 + q
        self.num_cameras, self.num_groups, self.m = N, num_groups, m
        M = camera_index.numel()
        dev = camera_index.device
        a, b = _observation_pairs(point_index, num_points)
        ca, cb = camera_index[a], camera_index[b]
        upper = ca <= cb  # S is symmetric: blocks (j, i) are the transposes of (i, j)
        a, b = a[upper], b[upper]
        key = ca[upper] * N + cb[upper]
        order = torch.argsort(key, stable=True)
        a, b, key = a[order], b[order], key[order]
        keys, lengths = torch.unique_consecutive(key, return_counts=True)
        starts = torch.cumsum(lengths, 0) - lengths
        # pad lengths up to 4 steps per octave (<= 25 % padding, few distinct batch shapes)
        step = (2 ** (torch.floor(torch.log2(lengths.double())).long() - 2)).clamp_min(1)
        padded = (lengths + step - 1) // step * step
        self.buckets = []
        for L in torch.unique(padded).tolist():
            sel = torch.nonzero(padded == L).flatten()
            per_chunk = max(1, self._CHUNK // L)
            for c in range(0, sel.numel(), per_chunk):
                s = sel[c : c + per_chunk]
                slot = torch.arange(L, device=dev)
                valid = slot < lengths[s, None]
                idx = (starts[s, None] + slot).clamp_max(a.numel() - 1)
                a_idx = torch.where(valid, a[idx], M)  # M: the appended zero observation
                b_idx = torch.where(valid, b[idx], M)
                ki, kj = torch.div(keys[s], N, rounding_mode="floor"), keys[s] % N
                off = torch.nonzero(ki != kj).flatten()
                self.buckets.append((keys[s], a_idx, b_idx, off, kj[off] * N + ki[off]))
        # observations grouped by camera, for U_ii = Jc_i^T Jc_i as one product per camera
        by_cam = torch.argsort(camera_index, stable=True)
        per_cam = torch.bincount(camera_index, minlength=N)
        cam_start = torch.cumsum(per_cam, 0) - per_cam
        step = (2 ** (torch.floor(torch.log2(per_cam.clamp_min(1).double())).long() - 2))
        cam_padded = (per_cam + step.clamp_min(1) - 1) // step.clamp_min(1) * step.clamp_min(1)
        self.camera_buckets = []
        for L in torch.unique(cam_padded[per_cam > 0]).tolist():
            sel = torch.nonzero((cam_padded == L) & (per_cam > 0)).flatten()
            slot = torch.arange(L, device=dev)
            idx = (cam_start[sel, None] + slot).clamp_max(M - 1)
            obs = torch.where(slot < per_cam[sel, None], by_cam[idx], M)
            self.camera_buckets.append((sel * N + sel, obs))
        cams = torch.arange(N, device=dev)
        pose = 6 * cams[:, None] + torch.arange(6, device=dev)
        intr = 6 * N + q * group[:, None] + torch.arange(q, device=dev)
        self.to_layout = torch.cat((pose, intr), dim=1).reshape(-1)  # (N m,) camera-major
        self.size = 6 * N + q * num_groups


def _inverse_point_blocks(lin: Linearization, lam: float) -> torch.Tensor | None:
    """``(V + lam Dp)^-1`` ``(P, 3, 3)``; None if a block is not positive definite."""
    Vd = lin.V + torch.diag_embed(lam * lin.Dp)
    L, info = torch.linalg.cholesky_ex(Vd)
    if bool((info != 0).any()):
        return None
    eye = torch.eye(3, dtype=Vd.dtype, device=Vd.device).expand_as(Vd)
    return torch.cholesky_solve(eye, L)


def _dense_reduced_system(lin: Linearization, Y: torch.Tensor, plan: DensePlan, lam: float):
    """Dense ``S + lam Dc`` ``(n, n)`` with identity rows for the fixed parameters."""
    N, m = plan.num_cameras, plan.m
    pair = lin.W.new_zeros(N * N, m, m)  # m x m blocks per ordered camera pair
    Jz = torch.cat((lin.Jc, lin.Jc.new_zeros(1, 2, m)))  # (M + 1, 2, m)
    for keys, obs in plan.camera_buckets:  # U_ii = Jc_i^T Jc_i
        K, L = obs.shape
        Jg = Jz.index_select(0, obs.reshape(-1)).reshape(K, 2 * L, m)
        pair.index_add_(0, keys, torch.bmm(Jg.transpose(1, 2), Jg))
    zero = Y.new_zeros(1, 3, m)
    Yt = torch.cat((Y.transpose(1, 2), zero))  # (M + 1, 3, m), last row the zero observation
    Wt = torch.cat((lin.W.transpose(1, 2), zero))
    for keys, a_idx, b_idx, off, keys_t in plan.buckets:
        K, L = a_idx.shape
        Ya = Yt.index_select(0, a_idx.reshape(-1)).reshape(K, 3 * L, m)  # row gathers
        Wb = Wt.index_select(0, b_idx.reshape(-1)).reshape(K, 3 * L, m)
        blocks = torch.bmm(Ya.transpose(1, 2), Wb)  # (K, m, m) blocks (i, j), i <= j
        pair.index_add_(0, keys, blocks, alpha=-1)
        if off.numel():
            pair.index_add_(0, keys_t, blocks[off].transpose(1, 2), alpha=-1)
    major = pair.reshape(N, N, m, m).permute(0, 2, 1, 3).reshape(N * m, N * m)
    n = plan.size
    if n == N * m and bool((plan.to_layout[:-1] < plan.to_layout[1:]).all()):
        S = major  # layouts coincide (no intrinsics)
    else:  # map camera-major onto the layout, summing the cameras of an intrinsics group
        S = major.new_zeros(n, N * m).index_add_(0, plan.to_layout, major)
        S = major.new_zeros(n, n).index_add_(1, plan.to_layout, S)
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
    per_obs = lin.U_obs - small_matmul(Y, lin.W.transpose(-1, -2))  # (M, m, m)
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
        parts.append(small_matvec(Binv, x[offset : offset + k * s].reshape(k, s)).reshape(-1))
        offset += k * s
    return torch.cat(parts)


def _reduced_matvec(lin: Linearization, Vinv: torch.Tensor, lam: float, x: torch.Tensor):
    """``(S + lam Dc) x`` without forming ``S`` (fixed entries of ``x`` are zero)."""
    xo = x[lin.cidx]  # (M, m)
    Jx = small_matvec(lin.Jc, xo)  # (M, 2)
    Wtx = lin.W.new_zeros(lin.num_points, 3)
    Wtx.index_add_(0, lin.point_index, small_matvec(lin.W.transpose(-1, -2), xo))
    z = small_matvec(Vinv, Wtx)[lin.point_index]  # (M, 3)
    # per observation Jc^T Jc x - W V^-1 W^T x, scattered once
    per_obs = small_matvec(lin.Jc.transpose(-1, -2), Jx) - small_matvec(lin.W, z)
    return lin.scatter_cameras(per_obs) + lam * lin.Dc * x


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
    plan: DensePlan | None,
    cg_tolerance: float,
    cg_max_iterations: int,
):
    """Solve the damped normal equations by the Schur complement on the point blocks.

    Args:
        lin: the linearisation.
        lam: damping ``lambda`` (Marquardt scaling by the clamped diagonal).
        num_cameras: ``N`` (the pose blocks come first on the camera side).
        solver: ``"dense"`` (Cholesky of ``S``) or ``"cg"`` (block-Jacobi PCG).
        plan: :class:`DensePlan` of the observations (dense solver only).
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
    Y = small_matmul(lin.W, Vinv_obs)  # (M, m, 3) = W V^-1 per observation
    rhs = -lin.gc + lin.scatter_cameras(small_matvec(Y, lin.gp[lin.point_index]))
    cg_iterations = 0
    if solver == "dense":
        S = _dense_reduced_system(lin, Y, plan, lam)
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
    Wtdc.index_add_(0, lin.point_index, small_matvec(lin.W.transpose(-1, -2), dc[lin.cidx]))
    dp = -small_matvec(Vinv, lin.gp + Wtdc)
    return dc, dp, cg_iterations
