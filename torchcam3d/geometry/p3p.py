"""Minimal perspective-three-point solver (the RANSAC hypothesis generator of PnP).

Grunert's formulation (1841, as reviewed by Haralick, Lee, Ottenberg & Noelle, IJCV 1994):
with unit bearings ``f_i`` and unknown depths ``s_i`` the camera-frame points ``s_i f_i`` must
keep the three pairwise world distances.  Writing ``s2 = u s1``, ``s3 = v s1`` and eliminating
``u`` (linear in the difference of two of the law-of-cosines equations) leaves a quartic in
``v``.  Its roots are the eigenvalues of the companion matrix (polishing them by a Newton
step did not change the measured accuracy); each real positive root gives the three camera
points, and the pose follows in closed form from the two triangle frames.  Everything is
vectorised over the samples: one call solves all the RANSAC samples of a round with a fixed
number of tensor operations (~300 besides views), whatever their number.
"""

from __future__ import annotations

import functools

import torch

from .._checks import (
    broadcast_batch,
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
)

__all__ = ["p3p"]


@functools.lru_cache(maxsize=32)
def _product_matrix(a: int, b: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(a * b, a + b - 1)`` 0/1 matrix that sums the outer product of two coefficient vectors
    (ascending powers) into the coefficients of the product polynomial."""
    rows = [
        [1.0 if i + j == k else 0.0 for k in range(a + b - 1)] for i in range(a) for j in range(b)
    ]
    return torch.tensor(rows, dtype=dtype, device=device)


def _polymul(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    M = _product_matrix(p.shape[-1], q.shape[-1], p.dtype, p.device)
    return (p.unsqueeze(-1) * q.unsqueeze(-2)).flatten(-2) @ M


def _frames(A: torch.Tensor) -> torch.Tensor:
    """Orthonormal frames ``(..., 3, 3)`` (columns) of triangles ``A (..., 3, 3)`` (rows are
    points): first axis along ``A1 - A0``, third along the triangle's normal."""
    a, b = A[..., 1, :] - A[..., 0, :], A[..., 2, :] - A[..., 0, :]
    e1 = a / a.norm(dim=-1, keepdim=True)
    e3 = torch.linalg.cross(a, b)
    e3 = e3 / e3.norm(dim=-1, keepdim=True)
    return torch.stack([e1, torch.linalg.cross(e3, e1), e3], -1)


def p3p(
    points_world: torch.Tensor, pixels: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """All poses (up to four) that map three world points onto three pixels.

    Args:
        points_world: ``(..., 3, 3)`` three world points per problem.
        pixels: ``(..., 3, 2)`` their torchcam3d pixels.
        K: ``(3, 3)`` intrinsics (zero skew).

    Returns:
        ``(cam_from_world (..., 4, 4, 4), valid (..., 4))``: one pose per root of the quartic;
        ``valid`` marks the real roots with positive depths and a finite pose (invalid slots
        hold arbitrary values).  Degenerate samples (collinear points, coincident bearings)
        have no valid slot.

    Meant for hypothesis generation (RANSAC): the solutions are exact for exact data, but the
    four slots are not ordered and no gradient is provided through the root finding.  The
    quartic is solved in float64 whatever the input dtype (its coefficients span many orders of
    magnitude: in float32 the median pose error would be ~1e-3 relative); the poses come back
    in the input dtype.

    Examples:
        >>> K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64)
        >>> X = torch.tensor([[0.0, 0, 4], [1, 0, 5], [0, 1, 6]], dtype=torch.float64)
        >>> uv = X[:, :2] / X[:, 2:] * 500 + torch.tensor([320.0, 240.0], dtype=torch.float64)
        >>> Ts, ok = p3p(X, uv, K)
        >>> err = (Ts - torch.eye(4, dtype=torch.float64)).flatten(-2).norm(dim=-1)
        >>> bool((err[ok] < 1e-9).any())
        True
    """
    check_shape(points_world, ("...", 3, 3), "points_world")
    check_shape(pixels, ("...", 3, 2), "pixels")
    check_shape(K, (3, 3), "K")
    for name, t in (("points_world", points_world), ("pixels", pixels), ("K", K)):
        check_floating(t, name)
    check_same_device_dtype(("points_world", points_world), ("pixels", pixels), ("K", K))
    batch = broadcast_batch(("points_world", points_world.shape[:-2]),
                            ("pixels", pixels.shape[:-2]))
    for name, t in (("points_world", points_world), ("pixels", pixels), ("K", K)):
        check_finite(t, name)
    points_world = points_world.expand(*batch, 3, 3)
    pixels = pixels.expand(*batch, 3, 2)
    dt = points_world.dtype
    wide = torch.promote_types(dt, torch.float64)  # the quartic is ill-conditioned in float32
    with torch.no_grad():
        T, valid = _p3p(points_world.to(wide), pixels.to(wide), K.to(wide))
    return T.to(dt), valid


def _p3p(P: torch.Tensor, x: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dt, dev = P.dtype, P.device
    f = torch.cat([(x - K[:2, 2]) / K.diagonal()[:2], torch.ones_like(x[..., :1])], -1)
    f = f / f.norm(dim=-1, keepdim=True)  # unit bearings (..., 3, 3)
    i, j = torch.tensor([0, 0, 1], device=dev), torch.tensor([1, 2, 2], device=dev)
    c12, c13, c23 = (f[..., i, :] * f[..., j, :]).sum(-1).unbind(-1)  # bearing cosines
    d2 = (P[..., i, :] - P[..., j, :]).square().sum(-1)  # squared distances d12, d13, d23
    k1 = d2[..., 0] / d2[..., 1]
    k = d2[..., 2] / d2[..., 1] - k1
    one = torch.ones_like(k)
    # polynomials in v, ascending coefficients: u = n(v) / e(v), q(v) = 1 + v^2 - 2 v c13
    n = torch.stack([k + 1, -2 * c13 * k, k - 1], -1)
    e = torch.stack([2 * c12, -2 * c23], -1)
    q = torch.stack([one, -2 * c13, one], -1)
    e2 = _polymul(e, e)
    # (1 + u^2 - 2 u c12 - k1 q) e^2 = e^2 + n^2 - 2 c12 n e - k1 q e^2
    quartic = _polymul(n, n) - k1.unsqueeze(-1) * _polymul(q, e2)
    quartic = quartic - 2 * c12.unsqueeze(-1) * torch.nn.functional.pad(_polymul(n, e), (0, 1))
    quartic = quartic + torch.nn.functional.pad(e2, (0, 2))
    shift = torch.diag_embed(torch.ones(3, dtype=dt, device=dev), -1)  # companion sub-diagonal
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dt, device=dev)
    monic = quartic[..., :4] / quartic[..., 4:]
    solvable = torch.isfinite(monic).all(-1, keepdim=True)  # degenerate samples: no solution
    monic = torch.where(solvable, monic, torch.zeros_like(monic))
    companion = shift - monic.unsqueeze(-1) * last
    roots = torch.linalg.eigvals(companion)
    v = roots.real
    real = roots.imag.abs() <= 1e-3 * v.abs()
    v2 = v * v
    qv = 1 + v2 - 2 * c13.unsqueeze(-1) * v
    u = (k.unsqueeze(-1) * qv + 1 - v2) / (2 * (c12.unsqueeze(-1) - c23.unsqueeze(-1) * v))
    s1 = (d2[..., 1:2] / qv).sqrt()
    s = torch.stack([s1, u * s1, v * s1], -1)  # depths (..., 4, 3)
    Q = s.unsqueeze(-1) * f.unsqueeze(-3)  # camera-frame points (..., 4, 3, 3)
    frames = _frames(torch.cat([P.unsqueeze(-3), Q], -3))  # (..., 5, 3, 3)
    R = frames[..., 1:, :, :] @ frames[..., :1, :, :].transpose(-1, -2)
    t = Q.mean(-2) - (R @ P.mean(-2)[..., None, :, None]).squeeze(-1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dt, device=dev).expand(R.shape[:-2] + (1, 4))
    T = torch.cat([torch.cat([R, t.unsqueeze(-1)], -1), bottom], -2)
    valid = solvable & real & (u > 0) & (v > 0) & (qv > 0) & torch.isfinite(T).flatten(-2).all(-1)
    return T, valid
