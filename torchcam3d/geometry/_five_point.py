"""Five-point relative pose (essential matrix) by the action-matrix method, batched.

Stewenius, Engels & Nister, "Recent developments on direct relative orientation", ISPRS J.
Photogrammetry 2006 (the Groebner-basis form of Nister's 2004 solver): with
``E = x X + y Y + z Z + W`` spanning the null space of the five epipolar constraints, the ten
cubic constraints ``det E = 0`` and ``2 E E^T E - tr(E E^T) E = 0`` are reduced by Gauss-Jordan
elimination of their 10 x 20 coefficient matrix, and the solutions are eigenvectors of the
10 x 10 action matrix of multiplication by ``x`` on the basis
``(x^2, xy, xz, y^2, yz, z^2, x, y, z, 1)``.
"""

from __future__ import annotations

import torch

__all__ = ["essential_five_point"]

_CUBIC = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
]
_BASIS = [
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
]
_MONOS = _CUBIC + _BASIS
_INDEX = {m: i for i, m in enumerate(_MONOS)}
_TABLES: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}
_v = torch.tensor([1.0, -2.0, 3.0, 1.5], dtype=torch.float64)
_MIX = torch.eye(4, dtype=torch.float64) - 2 * torch.outer(_v, _v) / (_v @ _v)  # Householder


def _mul_table(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    key = (dtype, device)
    if key not in _TABLES:
        M = torch.zeros(20, 20, 20, dtype=dtype)
        for i, a in enumerate(_MONOS):
            for j, b in enumerate(_MONOS):
                c = (a[0] + b[0], a[1] + b[1], a[2] + b[2])
                if c in _INDEX:
                    M[i, j, _INDEX[c]] = 1.0
        _TABLES[key] = M.to(device)
    return _TABLES[key]


def _mul(p: torch.Tensor, q: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    return torch.einsum("...i,...j,ijk->...k", p, q, M)


def essential_five_point(m1: torch.Tensor, m2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ten essential matrices per sample of five calibrated correspondences.

    Args:
        m1, m2: ``(K, 5, 2)`` normalised image coordinates (``K^-1`` applied) in views 1, 2.

    Returns:
        ``E (K, 10, 3, 3)`` (unit Frobenius norm) and a ``(K, 10)`` mask of the real solutions.
    """
    K = m1.shape[0]
    dt, dev = m1.dtype, m1.device
    h1 = torch.cat([m1, torch.ones_like(m1[..., :1])], -1)
    h2 = torch.cat([m2, torch.ones_like(m2[..., :1])], -1)
    Q = (h2.unsqueeze(-1) * h1.unsqueeze(-2)).flatten(-2)  # (K, 5, 9)
    Q = torch.cat([Q, torch.zeros(K, 4, 9, dtype=dt, device=dev)], -2)
    Vh = torch.linalg.svd(Q).Vh  # (K, 9, 9)
    # Mix the null-space basis with a fixed orthogonal matrix: the parametrisation
    # E = xX + yY + zZ + W misses solutions with a zero W coefficient, which happens with the
    # raw SVD basis for coplanar points (the true E is orthogonal to the last singular vector).
    N = _MIX.to(dt).to(dev) @ Vh[:, 5:9]  # (K, 4, 9)
    X, Y, Z, W = N[:, 0], N[:, 1], N[:, 2], N[:, 3]  # (K, 9)
    # E entries as polynomials in the 20-monomial representation
    Ep = torch.zeros(K, 9, 20, dtype=dt, device=dev)
    Ep[..., _INDEX[(1, 0, 0)]] = X
    Ep[..., _INDEX[(0, 1, 0)]] = Y
    Ep[..., _INDEX[(0, 0, 1)]] = Z
    Ep[..., _INDEX[(0, 0, 0)]] = W
    Ep = Ep.reshape(K, 3, 3, 20)
    M = _mul_table(dt, dev)
    EEt = torch.einsum("kiap,kjaq,pqr->kijr", Ep, Ep, M)  # (K, 3, 3, 20), degree 2
    EEtE = torch.einsum("kiap,kajq,pqr->kijr", EEt, Ep, M)  # degree 3
    tr = EEt[:, 0, 0] + EEt[:, 1, 1] + EEt[:, 2, 2]  # (K, 20)
    trE = torch.einsum("kp,kijq,pqr->kijr", tr, Ep, M)
    C = (2 * EEtE - trE).reshape(K, 9, 20)
    e = Ep
    minor = _mul(e[:, 1, 1], e[:, 2, 2], M) - _mul(e[:, 1, 2], e[:, 2, 1], M)
    det = _mul(e[:, 0, 0], minor, M)
    det = det - _mul(
        e[:, 0, 1], _mul(e[:, 1, 0], e[:, 2, 2], M) - _mul(e[:, 1, 2], e[:, 2, 0], M), M
    )
    det = det + _mul(
        e[:, 0, 2], _mul(e[:, 1, 0], e[:, 2, 1], M) - _mul(e[:, 1, 1], e[:, 2, 0], M), M
    )
    A = torch.cat([det.unsqueeze(1), C], 1)  # (K, 10, 20)
    B, info = torch.linalg.solve_ex(A[..., :10], A[..., 10:])
    ok = (info == 0) & torch.isfinite(B).flatten(1).all(-1)
    B = torch.where(ok[:, None, None], B, torch.zeros_like(B))
    At = torch.zeros(K, 10, 10, dtype=dt, device=dev)
    At[:, :6] = -B[:, :6]  # x * (x^2, xy, xz, y^2, yz, z^2) are the first six cubic monomials
    At[:, 6, 0] = 1  # x * x = x^2
    At[:, 7, 1] = 1  # x * y = xy
    At[:, 8, 2] = 1  # x * z = xz
    At[:, 9, 6] = 1  # x * 1 = x
    evals, evecs = torch.linalg.eig(At)  # right eigenvectors: At b = x b
    v = evecs  # (K, 10, 10) columns
    real = evals.imag.abs() <= 1e-8 * (1 + evals.real.abs())
    vr = v.real
    w = vr[:, 9, :]
    good = real & (w.abs() > 1e-12 * vr.abs().amax(1)) & ok[:, None]
    wsafe = torch.where(good, w, torch.ones_like(w))
    x, y, z = vr[:, 6] / wsafe, vr[:, 7] / wsafe, vr[:, 8] / wsafe  # (K, 10)
    E = (
        x[..., None] * X[:, None]
        + y[..., None] * Y[:, None]
        + z[..., None] * Z[:, None]
        + W[:, None]
    )
    E = E.unflatten(-1, (3, 3))
    E = E / E.flatten(-2).norm(dim=-1).clamp_min(torch.finfo(dt).tiny)[..., None, None]
    return E, good
